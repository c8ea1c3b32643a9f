"""The sections (TOML tables) of the service configuration, each a frozen pydantic model.

Defaults are the paper's Table 3.1 with the unit fixes of docs/MODEL.md; angles are
degrees here and converted to radians by each ``to_params``. :mod:`config.settings`
assembles them into :class:`config.settings.Settings`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator

from gcs_tracker.config.addresses import parse_mqtt_url
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.core.params import CameraParams, VehicleParams
from gcs_tracker.service.adapters.mqtt.connection import (
    MqttSecurity,
    read_password_file,
)
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig
from gcs_tracker.service.domain.fix_gate import GateConfig
from gcs_tracker.service.domain.fix_plausibility import PlausibilityConfig
from gcs_tracker.service.domain.fix_schema import (
    FIX_TOPIC_FILTER,
    ID_CHARS_LIMIT,
    MAX_OWNTRACKS_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    OWNTRACKS_TOPIC_FILTER,
)
from gcs_tracker.service.domain.fix_topics import FixTopics
from gcs_tracker.service.domain.gimbal_report import GimbalPointingConfig
from gcs_tracker.service.domain.link_address import parse_link_address
from gcs_tracker.service.domain.target_conflict import ConflictConfig

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class Section(BaseModel):
    """A table of the configuration file: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class VehicleSection(Section):
    """Hexcopter model and limits (Table 3.1)."""

    att_rate_per_s: Pos = 5.0  # tau_phi = tau_theta, a rate (notes)
    thrust_rate_per_s: Pos = 2.0  # tau_T
    v_max_m_s: Pos = 22.0
    c_dz_g: Pos = 0.06
    thrust_min: Annotated[float, Field(gt=-1.0, lt=0.0)] = -0.8
    thrust_max: Annotated[float, Field(gt=0.0, le=2.0)] = 1.0
    tilt_max_deg: Annotated[float, Field(gt=0.0, lt=90.0)] = 45.0
    rate_max_deg_s: Annotated[float, Field(gt=0.0, le=720.0)] = 90.0
    # MAVLink thrust01 that hovers (PX4 MPC_THR_HOVER): the service's start value for its
    # estimate (service/domain/hover_thrust.py); not a core parameter (the core's T = 0 hovers)
    hover_thrust01: Annotated[float, Field(ge=0.1, le=0.9)] = 0.5
    estimate_hover_thrust: bool = True  # false: fly hover_thrust01 as configured

    def to_params(self) -> VehicleParams:
        return VehicleParams(
            att_rate_per_s=self.att_rate_per_s,
            thrust_rate_per_s=self.thrust_rate_per_s,
            v_max_m_s=self.v_max_m_s,
            c_dz_g=self.c_dz_g,
            thrust_min=self.thrust_min,
            thrust_max=self.thrust_max,
            tilt_max_rad=math.radians(self.tilt_max_deg),
            rate_max_rad_s=math.radians(self.rate_max_deg_s),
        )


class CameraSection(Section):
    """Downward camera: ``gimbaled`` (nadir) or ``fixed`` (body-fixed)."""

    mount: Literal["gimbaled", "fixed"] = "gimbaled"
    fov_h_deg: Annotated[float, Field(gt=0.0, lt=180.0)] = 70.0
    fov_v_deg: Annotated[float, Field(gt=0.0, lt=180.0)] = 70.0
    buffer: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0
    # the gimbaled camera's gimbal over MAVLink gimbal protocol v2 (app/gimbal_pointing.py)
    gimbal_control: Literal["command", "require", "off"] = "command"
    gimbal_nadir_timeout_s: Pos = 10.0
    gimbal_tolerance_deg: Annotated[float, Field(gt=0.0, le=45.0)] = 2.0

    def to_gimbal_config(self) -> GimbalPointingConfig | None:
        """What the service does with the gimbal; None: nothing (fixed camera, or off)."""
        if self.mount != "gimbaled" or self.gimbal_control == "off":
            return None
        return GimbalPointingConfig(
            control=self.gimbal_control,
            tolerance_deg=self.gimbal_tolerance_deg,
            nadir_timeout_s=self.gimbal_nadir_timeout_s,
        )

    def to_params(self) -> CameraParams:
        return CameraParams(
            gimbaled=self.mount == "gimbaled",
            fov_h_rad=math.radians(self.fov_h_deg),
            fov_v_rad=math.radians(self.fov_v_deg),
            buffer=self.buffer,
        )


class HorizonSection(Section):
    horizon_s: Pos = 5.0
    dt_s: Pos = 0.1


class EstimatorSection(Section):
    window_n: Annotated[int, Field(ge=2, le=10_000)] = 10
    n_particles: Annotated[int, Field(ge=1, le=100_000)] = 200
    min_speed_m_s: NonNeg = 0.05


class AltitudeSection(Section):
    z_min_m: Pos = 10.0
    z_max_m: Pos = 200.0
    n_bands: Annotated[int, Field(ge=1, le=100)] = 10
    start_alt_m: Pos = 30.0  # take-off altitude before tracking starts

    @model_validator(mode="after")
    def _ordered(self) -> AltitudeSection:
        if not self.z_min_m < self.z_max_m:
            raise ValueError(f"z_min_m ({self.z_min_m}) must be below z_max_m ({self.z_max_m})")
        if not self.z_min_m <= self.start_alt_m <= self.z_max_m:
            raise ValueError(
                f"start_alt_m ({self.start_alt_m}) must lie in [z_min_m, z_max_m] = "
                f"[{self.z_min_m}, {self.z_max_m}]"
            )
        return self


class WeightsSection(Section):
    """Per-step Q and R diagonals (eq. 2.22); our tuning (docs/MODEL.md, "Weights")."""

    q_xy: NonNeg = 1.0
    q_z: NonNeg = 0.3
    q_att: NonNeg = 5.0
    q_cam: NonNeg = 0.02
    r_rate: Pos = 2.0
    r_thrust: Pos = 20.0


class MpcSection(Section):
    mode: Literal["gain", "qp"] = "qp"  # constrained MPC (DAQP), or the paper's k_min + saturation


class RejectionSection(Section):
    enabled: bool = True
    ceiling_fraction: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.10
    dwell_s: NonNeg = 2.0
    w_distance: NonNeg = 1.0
    w_course: NonNeg = 1.0
    w_edge: NonNeg = 1.0
    edge_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 0.9
    min_active: Annotated[int, Field(ge=1)] = 2


class MqttSection(Section):
    """Broker, credentials, TLS, topics and connection behaviour.

    ``mqtts://`` connects over TLS (port 8883 by default), checking the broker against
    ``ca_file`` (the system's CAs without one); ``cert_file`` / ``key_file`` are the
    client's certificate. The password comes from ``password`` (set it through the
    environment, ``GCS_TRACKER_MQTT__PASSWORD``, never in a file that is shared) or from
    the first line of ``password_file``, not both.
    """

    url: str = "mqtt://127.0.0.1:1883"
    client_id: str = "gcs-tracker"
    username: str | None = None
    password: SecretStr | None = None
    password_file: Path | None = None
    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None
    fix_topic: str = FIX_TOPIC_FILTER
    owntracks_enabled: bool = True
    owntracks_topic: str = OWNTRACKS_TOPIC_FILTER
    status_topic: str = "gcs-tracker/status"
    events_topic: str = "gcs-tracker/events"
    max_payload_bytes: Annotated[int, Field(ge=64, le=1_048_576)] = MAX_PAYLOAD_BYTES
    max_owntracks_payload_bytes: Annotated[int, Field(ge=64, le=1_048_576)] = (
        MAX_OWNTRACKS_PAYLOAD_BYTES
    )
    connect_timeout_s: Pos = 5.0
    operation_timeout_s: Pos = 5.0
    keepalive_s: Annotated[int, Field(ge=1, le=3600)] = 10
    reconnect_min_s: Pos = 0.1
    reconnect_max_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.5

    @model_validator(mode="after")
    def _check(self) -> MqttSection:
        self.host_port()  # raises ValueError with a clear message
        if self.reconnect_min_s > self.reconnect_max_s:
            raise ValueError("reconnect_min_s must not exceed reconnect_max_s")
        for name in ("status_topic", "events_topic"):
            topic = getattr(self, name)
            if not topic or "+" in topic or "#" in topic:
                raise ValueError(f"{name} {topic!r} must be a concrete topic (no wildcards)")
        if self.password is not None and self.password_file is not None:
            raise ValueError("give the MQTT password or password_file, not both")
        self.security()  # files exist, a password has its username, TLS files need mqtts
        self.fix_topics()  # each filter has its '+' levels (ConfigError, a ValueError)
        return self

    def host_port(self) -> tuple[str, int]:
        """Broker host and port from ``url`` (``mqtt[s]://host[:port]``; 1883, or 8883).

        Raises ConfigError, a ValueError (so pydantic reports it at ``mqtt.url``).
        """
        return parse_mqtt_url(self.url)

    def security(self) -> MqttSecurity:
        """Credentials and TLS (ConfigError, a ValueError, for unreadable files)."""
        password = None if self.password is None else self.password.get_secret_value()
        if self.password_file is not None:
            password = read_password_file(self.password_file)
        return MqttSecurity(
            username=self.username,
            password=password,
            tls=urlsplit(self.url).scheme == "mqtts",
            ca_file=self.ca_file,
            cert_file=self.cert_file,
            key_file=self.key_file,
        )

    def fix_topics(self) -> FixTopics:
        """The fix topic filters the intake matches topics against."""
        return FixTopics(self.fix_topic, self.owntracks_topic if self.owntracks_enabled else None)

    def topics(self) -> tuple[str, ...]:
        """Topic filters to subscribe to."""
        return self.fix_topics().filters()

    def to_mqtt_config(self) -> MqttConfig:
        host, port = self.host_port()
        return MqttConfig(
            hostname=host,
            port=port,
            topics=self.topics(),
            identifier=self.client_id,
            security=self.security(),
            connect_timeout_s=self.connect_timeout_s,
            operation_timeout_s=self.operation_timeout_s,
            keepalive_s=self.keepalive_s,
            backoff_min_s=self.reconnect_min_s,
            backoff_max_s=self.reconnect_max_s,
        )


class MavlinkSection(Section):
    """Vehicle link: a connection string as pymavlink writes it (``domain.link_address``).

    ``link``: ``udpin:HOST:PORT`` (or ``udp:``) listens, by default on loopback port
    14540 where PX4's offboard link sends; ``udpout:HOST:PORT`` sends to a vehicle
    listening there; ``tcp:HOST:PORT`` connects, ``tcpin:HOST:PORT`` listens for TCP;
    ``/dev/ttyAMA0:921600`` (or ``serial:/dev/ttyAMA0:921600``) opens a serial port.
    Checked when the settings load (a bad string is a configuration error).

    ``system_id`` / ``component_id``: the tracker's MAVLink identity, by default a
    companion of the vehicle (1:191, MAV_COMP_ID_ONBOARD_COMPUTER), never a ground
    station's. ``signing_key_file``: a 32-byte key (raw, or 64 hex digits) that turns on
    MAVLink 2 signing (env ``GCS_TRACKER_MAVLINK__SIGNING_KEY_FILE``); pymavlink backend
    only (MAVSDK cannot sign). The key itself is never logged.

    ArduCopter's GCS failsafe (``domain/gcs_failsafe.py``): the tracker takes no command
    of an ArduCopter whose failsafe would not end a flight if the tracker died, unless
    ``gcs_failsafe_sysid`` names another system id whose HEARTBEAT stops with the tracker
    (the failsafe may watch that one), or ``allow_without_gcs_failsafe`` accepts the risk
    (not checked; a warning at every start).
    """

    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    link: str = "udpin:127.0.0.1:14540"
    system_id: Annotated[int, Field(ge=1, le=255)] = 1
    component_id: Annotated[int, Field(ge=1, le=255)] = 191
    signing_key_file: Path | None = None
    heartbeat_timeout_s: Pos = 10.0
    command_timeout_s: Pos = 5.0
    takeoff_timeout_s: Pos = 60.0
    telemetry_timeout_s: Pos = 3.0
    on_exit: Literal["hold", "land"] = "hold"
    delay_compensation: bool = True  # predict the state over the measured link delay
    max_delay_ms: Pos = 600.0  # one-way delay (TIMESYNC) beyond which the tracker holds
    max_telemetry_age_ms: Pos = 2000.0  # telemetry older than this: the tracker holds
    # battery below this share of its charge (0..1) while tracking: stop and command RTL
    # (exit BATTERY_LOW); 0 turns it off. Above PX4's BAT_LOW_THR (0.15), so the tracker
    # hands the vehicle back before the autopilot's own failsafe has to take it.
    return_below_battery_share: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.25
    allow_without_gcs_failsafe: bool = False  # ArduCopter: fly even if its death is uncovered
    gcs_failsafe_sysid: Annotated[int, Field(ge=1, le=255)] | None = None  # stops with us

    @field_validator("link")
    @classmethod
    def _link_parses(cls, value: str) -> str:
        parse_link_address(value)  # ConfigError (a ValueError) names what is wrong
        return value.strip()

    @model_validator(mode="after")
    def _signing_needs_pymavlink(self) -> MavlinkSection:
        if self.signing_key_file is not None and self.backend == "mavsdk":
            raise ValueError(
                "mavlink.signing_key_file is set but the mavsdk backend cannot sign "
                "MAVLink 2 messages: use backend pymavlink, or no key"
            )
        return self


class RatesSection(Section):
    control_hz: Annotated[float, Field(gt=0.0, le=100.0)] = 10.0  # MPC step
    setpoint_hz: Annotated[float, Field(ge=20.0, le=50.0)] = 50.0  # SET_ATTITUDE_TARGET
    heartbeat_hz: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    status_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 2.0

    @model_validator(mode="after")
    def _setpoints_faster(self) -> RatesSection:
        if self.setpoint_hz < self.control_hz:
            raise ValueError(
                f"setpoint_hz ({self.setpoint_hz}) must be at least control_hz ({self.control_hz})"
            )
        return self


class TargetsSection(Section):
    """Fix admission, plausibility, conflict and staleness (:class:`fix_gate.GateConfig`).

    ``allow``: glob patterns of the trusted ids (empty: any id, once a second fix
    confirms it; ``["*"]`` trusts every id from its first fix). Speeds in m/s per
    declared kind (``max_speed_m_s`` when undeclared); ``max_distance_m`` from the
    origin (or the vehicle's home), ``0`` turns that check off.
    """

    stale_after_s: NonNeg = 5.0
    drop_after_s: Pos = 60.0
    future_tolerance_s: NonNeg = 0.5
    max_age_s: Pos = 30.0
    max_targets: Annotated[int, Field(ge=1, le=10_000)] = 64
    allow: tuple[Annotated[str, Field(min_length=1, max_length=ID_CHARS_LIMIT)], ...] = ()
    max_id_chars: Annotated[int, Field(ge=1, le=ID_CHARS_LIMIT)] = 64
    walk_max_speed_m_s: Pos = 8.0
    bike_max_speed_m_s: Pos = 25.0
    car_max_speed_m_s: Pos = 70.0
    max_speed_m_s: Pos = 70.0
    position_slack_m: NonNeg = 10.0
    max_distance_m: NonNeg = 5_000.0
    candidate_slots: Annotated[int, Field(ge=1, le=1_048_576)] = 16_384
    candidate_ttl_s: Pos = 5.0
    conflict_evidence: Annotated[int, Field(ge=1, le=1000)] = 3
    conflict_window_s: Pos = 5.0
    conflict_reversal_m: Pos = 20.0
    conflict_release_s: Pos | None = None  # None: a conflicting id stays refused
    status_forget_s: Pos = 120.0  # dropped/conflicting targets leave the status then
    log_interval_s: Pos = 10.0  # one rejection warning per reason per interval

    @model_validator(mode="after")
    def _ordered(self) -> TargetsSection:
        if not self.drop_after_s > self.stale_after_s:
            raise ValueError(
                f"drop_after_s ({self.drop_after_s}) must exceed stale_after_s "
                f"({self.stale_after_s})"
            )
        if not self.drop_after_s > self.max_age_s + self.future_tolerance_s:
            raise ValueError(
                f"drop_after_s ({self.drop_after_s}) must exceed max_age_s + "
                f"future_tolerance_s ({self.max_age_s} + {self.future_tolerance_s})"
            )
        return self

    def to_gate_config(self) -> GateConfig:
        return GateConfig(
            future_tolerance_s=self.future_tolerance_s,
            max_age_s=self.max_age_s,
            stale_after_s=self.stale_after_s,
            drop_after_s=self.drop_after_s,
            max_targets=self.max_targets,
            max_id_chars=self.max_id_chars,
            allow=tuple(self.allow),
            candidate_slots=self.candidate_slots,
            candidate_ttl_s=self.candidate_ttl_s,
            plausibility=PlausibilityConfig(
                walk_max_speed_m_s=self.walk_max_speed_m_s,
                bike_max_speed_m_s=self.bike_max_speed_m_s,
                car_max_speed_m_s=self.car_max_speed_m_s,
                max_speed_m_s=self.max_speed_m_s,
                position_slack_m=self.position_slack_m,
                max_distance_m=self.max_distance_m or None,
            ),
            conflict=ConflictConfig(
                n_evidence=self.conflict_evidence,
                window_s=self.conflict_window_s,
                reversal_min_m=self.conflict_reversal_m,
                release_after_s=self.conflict_release_s,
            ),
        )


class OriginSection(Section):
    """Origin of the local plane: a fixed point, the first fix, or the vehicle's home."""

    mode: Literal["first_fix", "home", "fixed"] = "first_fix"
    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)] | None = None
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)] | None = None
    alt_m: float = 0.0

    @model_validator(mode="after")
    def _fixed_needs_point(self) -> OriginSection:
        given = (self.lat_deg is not None, self.lon_deg is not None)
        if self.mode == "fixed" and not all(given):
            raise ValueError("mode 'fixed' needs both lat_deg and lon_deg")
        if self.mode != "fixed" and any(given):
            raise ValueError(f"lat_deg/lon_deg are only used with mode 'fixed', not {self.mode!r}")
        return self

    def to_geo_origin(self) -> GeoOrigin | None:
        """The fixed origin, or ``None`` for ``first_fix``/``home`` (decided at run time)."""
        if self.lat_deg is None or self.lon_deg is None:
            return None
        return GeoOrigin(self.lat_deg, self.lon_deg, self.alt_m)
