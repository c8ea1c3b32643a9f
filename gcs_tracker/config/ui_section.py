"""The ``[ui]`` settings: the operator's page the service serves, and how it is built.

Off by default in ``run`` (``ui.enabled``); ``demo`` turns it on. It listens on loopback
unless told otherwise; on any other address it needs credentials: a bearer token
(``ui.token_file``, or ``GCS_TRACKER_UI__TOKEN``) or, with ``ui.auth = "mqtt"``, the
tracker's own MQTT username and password (HTTP Basic). Without them the settings are
refused (exit 2): the page is one more client and must not open a door.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, SecretStr, model_validator

from gcs_tracker.config.sections import MqttSection, Section
from gcs_tracker.errors import ConfigError

if TYPE_CHECKING:
    from gcs_tracker.core.params import TrackerParams
    from gcs_tracker.service.adapters.web.server import PageServer
    from gcs_tracker.service.app.view import ViewConfig


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class UiSection(Section):
    """The operator's page (``service/adapters/web``); see the module docstring."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8765  # 0: any free port (the log says which)
    rate_hz: Annotated[float, Field(ge=1.0, le=60.0)] = 10.0  # snapshots per wall second
    auth: Literal["token", "mqtt"] = "token"
    token: SecretStr | None = None  # better in the environment: GCS_TRACKER_UI__TOKEN
    token_file: Path | None = None  # first line is the token
    track_points: Annotated[int, Field(ge=2, le=10_000)] = 300
    fixes_per_target: Annotated[int, Field(ge=1, le=1000)] = 30

    @model_validator(mode="after")
    def _token_sources(self) -> UiSection:
        if self.token is not None and self.token_file is not None:
            raise ValueError("ui.token and ui.token_file are both set: give one")
        if self.auth == "mqtt" and (self.token is not None or self.token_file is not None):
            raise ValueError("ui.auth = 'mqtt' uses the MQTT credentials: no ui.token")
        open_page = self.auth == "token" and self.token is None and self.token_file is None
        if open_page and not is_loopback(self.host):
            raise ValueError(
                f"ui.host {self.host!r} is not loopback: set ui.token_file (or "
                "GCS_TRACKER_UI__TOKEN), or ui.auth = 'mqtt', so the page needs credentials"
            )
        return self

    def read_token(self) -> str | None:
        """The bearer token (ConfigError for an unreadable, empty or short file)."""
        if self.token is not None:
            text = self.token.get_secret_value().strip()
        elif self.token_file is not None:
            try:
                lines = self.token_file.read_text(encoding="utf-8").splitlines()
            except OSError as exc:
                raise ConfigError(f"ui.token_file {str(self.token_file)!r}: {exc}") from None
            text = lines[0].strip() if lines else ""
        else:
            return None
        if len(text) < 16:
            raise ConfigError("ui token: at least 16 characters, please")
        return text


def page_auth_parts(ui: UiSection, mqtt: MqttSection) -> tuple[str | None, tuple[str, str] | None]:
    """(token, (username, password)) the page requires; ConfigError where it cannot be
    open (not loopback, no credentials) or its MQTT credentials are missing."""
    token = ui.read_token() if ui.auth == "token" else None
    basic = None
    if ui.auth == "mqtt":
        password = mqtt.security().password
        if mqtt.username is None or password is None:
            raise ConfigError("ui.auth = 'mqtt' needs mqtt.username and its password")
        basic = (mqtt.username, password)
    if token is None and basic is None and not is_loopback(ui.host):
        raise ConfigError(
            f"ui.host {ui.host!r} is not loopback: set ui.token_file (or "
            "GCS_TRACKER_UI__TOKEN), or ui.auth = 'mqtt', so the page needs credentials"
        )
    return token, basic


def make_page(
    ui: UiSection, mqtt: MqttSection, params: TrackerParams
) -> tuple[PageServer, ViewConfig] | None:
    """The page's server (socket bound) and what it shows; None when ``ui.enabled`` is off.

    Raises
    ------
    ConfigError
        For missing credentials (see :func:`page_auth_parts`) or an address in use.
    """
    if not ui.enabled:
        return None
    from gcs_tracker.service.adapters.web.server import PageAuth, PageServer
    from gcs_tracker.service.app.view import ViewConfig

    token, basic = page_auth_parts(ui, mqtt)
    view = ViewConfig(
        camera=params.camera,
        z_min_m=params.altitude.z_min_m,
        z_max_m=params.altitude.z_max_m,
        tilt_max_rad=params.vehicle.tilt_max_rad,
        horizon_s=params.horizon.horizon_s,
        rate_hz=ui.rate_hz,
        track_points=ui.track_points,
        fixes_per_target=ui.fixes_per_target,
    )
    server = PageServer(ui.host, ui.port, PageAuth(token=token, basic=basic))
    server.bind()
    return server, view
