"""The simulated autopilot's value types: command results, landed states, setpoint
outcomes, announcements (STATUSTEXT severities), the decoded attitude setpoint and the
autopilot's parameters. Shared by both personalities (:mod:`autopilot`, PX4;
:mod:`arducopter`) and the MAVLink endpoint; :mod:`autopilot` re-exports them.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from sim_vehicle import return_to_launch as rtl
from sim_vehicle.battery import BatteryParams
from sim_vehicle.dynamics import HexParams
from sim_vehicle.errors import ParamError
from sim_vehicle.position_controller import PositionControlParams
from sim_vehicle.wind import WindParams


class CommandResult(enum.IntEnum):
    """Outcome of a command; values are MAVLink's MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values reported in EXTENDED_SYS_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class SetpointOutcome(enum.Enum):
    """What happened to an attitude setpoint."""

    APPLIED = "applied"  # armed and in OFFBOARD: it steers the vehicle
    STORED = "stored"  # armed, not in OFFBOARD: keeps the stream alive only
    IGNORED_DISARMED = "ignored_disarmed"  # disarmed: does not steer anything
    REJECTED_INVALID = "rejected_invalid"  # non-finite or out-of-range values


@dataclass(frozen=True)
class Outcome:
    """Result of a command and, unless accepted, the reason (sent as STATUSTEXT)."""

    result: CommandResult
    reason: str = ""


@dataclass(frozen=True)
class StatusEvent:
    """Something the autopilot announces (STATUSTEXT); severity is MAV_SEVERITY."""

    t_s: float
    severity: int
    text: str


SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6


@dataclass(frozen=True)
class AttitudeSetpoint:
    """An offboard attitude setpoint, already decoded from SET_ATTITUDE_TARGET.

    ``roll_rad``/``pitch_rad``/``yaw_rad`` are None when the attitude is ignored (rate-only
    type mask); then ``body_rates_rad_s`` (p, q, r) must be given and is integrated into
    the commanded attitude. ``thrust01`` None keeps the previous thrust (throttle ignored).
    """

    roll_rad: float | None
    pitch_rad: float | None
    yaw_rad: float | None
    thrust01: float | None
    body_rates_rad_s: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class AutopilotParams:
    """Autopilot behaviour; every duration is in simulated seconds."""

    physics_dt_s: float = 0.02  # 50 Hz physics and attitude loop
    takeoff_alt_m: float = 10.0  # MIS_TAKEOFF_ALT (PX4's default is 2.5 m)
    offboard_loss_timeout_s: float = 1.0  # COM_OF_LOSS_T
    failsafe_land_after_s: float = 10.0  # hold this long after setpoint loss, then land
    land_speed_m_s: float = 1.0  # MPC_LAND_SPEED-like final descent speed
    takeoff_done_margin_m: float = 0.3
    idle_thrust01: float = 0.1  # armed minimum (T = -0.8 of Table 3.1)
    landed_disarm_s: float = 2.0  # COM_DISARM_LAND
    preflight_disarm_s: float = 10.0  # COM_DISARM_PRFLT; <= 0 disables
    hex: HexParams = field(default_factory=lambda: HexParams(thrust01_min=0.0))
    control: PositionControlParams = field(default_factory=PositionControlParams)
    wind: WindParams = field(default_factory=WindParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    rtl: rtl.RtlParams = field(default_factory=rtl.RtlParams)

    def __post_init__(self) -> None:
        for name in (
            "physics_dt_s",
            "takeoff_alt_m",
            "offboard_loss_timeout_s",
            "failsafe_land_after_s",
            "land_speed_m_s",
            "takeoff_done_margin_m",
            "landed_disarm_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParamError(f"AutopilotParams.{name} must be finite and > 0, got {value!r}")
        if not 0.0 <= self.idle_thrust01 < self.hex.hover_thrust01:
            raise ParamError("AutopilotParams.idle_thrust01 must be in [0, hover thrust)")
