"""The service's rates, timeouts, handshake and exit policy (durations in scaled seconds)."""

from __future__ import annotations

from dataclasses import dataclass

from gcs_tracker import frames
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.service.domain.fix_schema import MAX_OWNTRACKS_PAYLOAD_BYTES, MAX_PAYLOAD_BYTES
from gcs_tracker.service.domain.fix_topics import DEFAULT_TOPICS, FixTopics
from gcs_tracker.service.domain.hover_thrust import HoverThrustConfig


@dataclass(frozen=True)
class ServiceConfig:
    """Rates, timeouts and the handshake; durations in scaled seconds."""

    setpoint_rate_hz: float = 50.0
    control_rate_hz: float = 10.0
    status_rate_hz: float = 1.0
    start_alt_m: float = 30.0
    heartbeat_timeout_s: float = 10.0
    takeoff_timeout_s: float = 60.0
    command_timeout_s: float = 5.0
    telemetry_timeout_s: float = 3.0
    on_exit: str = "hold"  # "hold" (AUTO.LOITER) or "land"
    origin_mode: str = "home"  # "home" (the vehicle's), "first_fix" or "fixed" (origin)
    origin: GeoOrigin | None = None  # the fixed origin (origin_mode "fixed")
    max_duration_s: float | None = None  # stop (cleanly) after this long tracking
    # A command older than this is never re-sent: the stream stops and the vehicle is held
    # (a hung or failing tracker must not leave the vehicle flying its last attitude).
    max_command_age_s: float = (
        1.0  # as the autopilot's own offboard-loss timeout (PX4 COM_OF_LOSS_T)
    )
    # MAVLink thrust01 that hovers: T -> hover01 * (1 + T) (frames); with an estimator
    # config it is only the start value of the in-flight estimate (domain/hover_thrust.py)
    hover_thrust01: float = frames.HOVER_THRUST01
    hover_estimator: HoverThrustConfig | None = None  # None: fly hover_thrust01 as set
    status_forget_s: float = 120.0  # dropped and conflicting targets leave the status then
    log_interval_s: float = 10.0  # at most one rejection warning per reason per interval
    # predict the state over the measured link delay (app/link_health.py); False: blind
    delay_compensation: bool = True
    max_delay_s: float = 0.6  # one-way (half the median round trip): beyond it, stop and hold
    max_telemetry_age_s: float = 2.0  # newest telemetry older than this: stop and hold
    fix_topics: FixTopics = DEFAULT_TOPICS  # the intake's topic filters ([mqtt])
    max_payload_bytes: int = MAX_PAYLOAD_BYTES  # native fixes larger are refused unread
    max_owntracks_payload_bytes: int = MAX_OWNTRACKS_PAYLOAD_BYTES  # OwnTracks ones
    return_below_battery_share: float = 0.0  # tracking below it: stop, RTL (0: never)

    def __post_init__(self) -> None:
        if not 20.0 <= self.setpoint_rate_hz <= 50.0:
            raise ValueError(f"setpoint_rate_hz must be in [20, 50], got {self.setpoint_rate_hz}")
        for name, value in (
            ("control_rate_hz", self.control_rate_hz),
            ("status_rate_hz", self.status_rate_hz),
            ("start_alt_m", self.start_alt_m),
            ("max_command_age_s", self.max_command_age_s),
            ("status_forget_s", self.status_forget_s),
            ("log_interval_s", self.log_interval_s),
            ("max_delay_s", self.max_delay_s),
            ("max_telemetry_age_s", self.max_telemetry_age_s),
        ):
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if self.on_exit not in ("hold", "land"):
            raise ValueError(f"on_exit must be 'hold' or 'land', got {self.on_exit!r}")
        if self.origin_mode not in ("home", "first_fix", "fixed"):
            raise ValueError(f"origin_mode must be home, first_fix or fixed: {self.origin_mode!r}")
        if (self.origin_mode == "fixed") != (self.origin is not None):
            raise ValueError("origin_mode 'fixed' needs an origin, and only it uses one")
        if not frames.HOVER_THRUST01_MIN <= self.hover_thrust01 <= frames.HOVER_THRUST01_MAX:
            raise ValueError(f"hover_thrust01 must be in [0.1, 0.9], got {self.hover_thrust01!r}")
        if self.hover_estimator is not None and (
            self.hover_estimator.initial01 != self.hover_thrust01
        ):
            raise ValueError("hover_estimator.initial01 must be hover_thrust01")
