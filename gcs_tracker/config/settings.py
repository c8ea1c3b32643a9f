"""Service configuration: pydantic-settings over a TOML file, env vars and CLI overrides.

Precedence, highest first: CLI overrides (``section.key=value`` strings), environment
variables (``GCS_TRACKER_SECTION__KEY``, e.g. ``GCS_TRACKER_CAMERA__FOV_H_DEG=60``), the
TOML file (``config/default.toml``), then the defaults below (the paper's Table 3.1 with
the unit fixes of docs/MODEL.md). Angles are degrees in the file and radians inside:
:meth:`Settings.to_tracker_params` builds :class:`gcs_tracker.core.params.TrackerParams`.
Unknown keys are errors (a typo must not silently fall back to a default), and
:func:`load_settings` turns every problem into one :class:`ConfigError` listing all of
them with their dotted paths.
"""

from __future__ import annotations

import argparse
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator
from pydantic_settings import (
    BaseSettings,
    InitSettingsSource,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from gcs_tracker.config.sections import (
    AltitudeSection,
    CameraSection,
    EstimatorSection,
    HorizonSection,
    MavlinkSection,
    MpcSection,
    MqttSection,
    OriginSection,
    RatesSection,
    RejectionSection,
    TargetsSection,
    VehicleSection,
    WeightsSection,
)
from gcs_tracker.config.ui_section import UiSection
from gcs_tracker.core.params import (
    AltitudeParams,
    EstimatorParams,
    HorizonParams,
    MpcWeights,
    RejectionParams,
    TrackerParams,
)
from gcs_tracker.errors import ConfigError
from gcs_tracker.flags import SETTINGS_FLAGS, setting_overrides
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig
from gcs_tracker.service.domain.fix_gate import GateConfig

ENV_PREFIX = "GCS_TRACKER_"
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "default.toml"


class Settings(BaseSettings):
    """Every setting of the service; see config/default.toml for the documented file."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX,
        env_nested_delimiter="__",
        extra="forbid",
        frozen=True,
        case_sensitive=False,
    )

    config_file: Path | None = None
    seed: Annotated[int, Field(ge=0)] | None = None  # numpy Generator seed; None: fresh
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    vehicle: VehicleSection = VehicleSection()
    camera: CameraSection = CameraSection()
    horizon: HorizonSection = HorizonSection()
    estimator: EstimatorSection = EstimatorSection()
    altitude: AltitudeSection = AltitudeSection()
    weights: WeightsSection = WeightsSection()
    mpc: MpcSection = MpcSection()
    rejection: RejectionSection = RejectionSection()
    mqtt: MqttSection = MqttSection()
    mavlink: MavlinkSection = MavlinkSection()
    rates: RatesSection = RatesSection()
    targets: TargetsSection = TargetsSection()
    origin: OriginSection = OriginSection()
    ui: UiSection = UiSection()

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """CLI/init values, then the environment, then the TOML file named by ``config_file``."""
        path = None
        if isinstance(init_settings, InitSettingsSource):
            path = init_settings.init_kwargs.get("config_file")
        if path is None:
            path = os.environ.get(f"{ENV_PREFIX}CONFIG_FILE")
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        if path is not None:
            sources.append(InitSettingsSource(settings_cls, init_kwargs=read_toml(Path(path))))
        return tuple(sources)

    @model_validator(mode="after")
    def _params_consistent(self) -> Settings:
        try:
            self.to_tracker_params()
        except ValueError as exc:  # the core's own checks (e.g. H / dt not an integer)
            raise ValueError(f"parameters are inconsistent: {exc}") from None
        return self

    def to_tracker_params(self) -> TrackerParams:
        """The core's parameters (degrees converted to radians)."""
        return TrackerParams(
            vehicle=self.vehicle.to_params(),
            camera=self.camera.to_params(),
            horizon=HorizonParams(horizon_s=self.horizon.horizon_s, dt_s=self.horizon.dt_s),
            estimator=EstimatorParams(**self.estimator.model_dump()),
            altitude=AltitudeParams(
                z_min_m=self.altitude.z_min_m,
                z_max_m=self.altitude.z_max_m,
                n_bands=self.altitude.n_bands,
            ),
            weights=MpcWeights(**self.weights.model_dump()),
            rejection=RejectionParams(**self.rejection.model_dump()),
            mpc_mode=self.mpc.mode,
        )

    def to_gate_config(self) -> GateConfig:
        return self.targets.to_gate_config()

    def to_mqtt_config(self) -> MqttConfig:
        return self.mqtt.to_mqtt_config()


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML configuration file; :class:`ConfigError` if missing or invalid."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"configuration file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read configuration file {str(path)!r}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def parse_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``["camera.fov_h_deg=60", "seed=3"]`` -> ``{"camera": {"fov_h_deg": "60"}, "seed": "3"}``.

    Values stay strings; pydantic converts them like environment variables.
    """
    out: dict[str, Any] = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        path = [p.strip() for p in key.split(".")]
        if not sep or not all(path):
            raise ConfigError(f"override {item!r} must look like section.key=value")
        node = out
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {item!r} conflicts with an earlier one")
            node = child
        node[path[-1]] = value.strip()
    return out


def format_validation_error(exc: ValidationError) -> str:
    """One line per problem: ``camera.fov_h_deg: Input should be less than 180 (got 200)``."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in err["loc"]) or "settings"
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = "" if isinstance(got, Mapping) or err["type"] == "missing" else f" (got {got!r})"
        lines.append(f"{loc}: {msg}{shown}")
    return "\n".join(lines)


def load_settings(
    config_file: str | Path | None = DEFAULT_CONFIG, overrides: Sequence[str] = ()
) -> Settings:
    """Load and validate the settings.

    Parameters
    ----------
    config_file : path or None
        TOML file (default ``config/default.toml``); ``None`` uses only the environment
        (``GCS_TRACKER_CONFIG_FILE`` may still name a file) and the built-in defaults.
    overrides : sequence of str
        ``section.key=value`` strings from the command line; they win over everything.

    Raises
    ------
    ConfigError
        Listing every invalid, unknown or inconsistent value with its dotted path.
    """
    init: dict[str, Any] = parse_overrides(overrides)
    if config_file is not None:
        init["config_file"] = Path(config_file)
    try:
        return Settings(**init)
    except ValidationError as exc:
        where = f" in {config_file}" if config_file is not None else ""
        raise ConfigError(f"invalid settings{where}:\n{format_validation_error(exc)}") from None


def settings_from_args(args: argparse.Namespace) -> Settings:
    """The validated settings named by parsed :data:`gcs_tracker.flags.SETTINGS_FLAGS`.

    Precedence, highest first: ``--set``, the named flags (``--z-max-m``, ...), the
    environment, the file (``--config``, default ``config/default.toml``).
    """
    config = args.config if args.config is not None else DEFAULT_CONFIG
    return load_settings(config, setting_overrides(args, SETTINGS_FLAGS))


def configured_values() -> dict[str, object]:
    """The default configuration's values by dotted key, for ``--help`` (empty if invalid)."""
    try:
        values = load_settings(DEFAULT_CONFIG).model_dump(mode="json")
    except ConfigError:
        return {}
    flat: dict[str, object] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    return flat
