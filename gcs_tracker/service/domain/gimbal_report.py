"""The camera gimbal as the service sees it: its attitude, its manager, the pointing's state.

Value types only (the MAVLink decoding is the adapter's, the sequence the app's
``gimbal_pointing`` task). Angles in degrees, as the gimbal protocol's commands carry them:
pitch from the horizon (-90 is nadir, positive up), yaw from north (earth frame).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Literal

GimbalControlMode = Literal["command", "require", "off"]


class GimbalState(enum.StrEnum):
    """Where pointing the gimbal stands (the status document's ``gimbal.state``)."""

    OFF = "off"  # not commanded (fixed camera, or ``gimbal_control = off``)
    UNSUPPORTED = "unsupported"  # the backend cannot command a gimbal
    DISCOVERING = "discovering"  # GIMBAL_MANAGER_INFORMATION requested
    ABSENT = "absent"  # no gimbal manager answered: nadir is assumed, not known
    HELD_BY_OTHER = "held_by_other"  # someone else is in primary control: left alone
    COMMANDING = "commanding"  # taking control / PITCHYAW sent, no ACK yet
    REFUSED = "refused"  # the manager refused (or never acknowledged) a command
    SLEWING = "slewing"  # accepted, on its way to the commanded pitch
    AT_NADIR = "at_nadir"  # within the tolerance of the commanded pitch
    NOT_AT_NADIR = "not_at_nadir"  # not there within the bound, or drifted away
    TAKEN_OVER = "taken_over"  # another controller took primary control: not fought
    RELEASED = "released"  # control handed back when the service ended


@dataclass(frozen=True)
class GimbalAttitude:
    """One GIMBAL_DEVICE_ATTITUDE_STATUS, decoded.

    ``t_s`` is the vehicle's time since boot; ``pitch_deg`` from the horizon; ``yaw_deg``
    from north (NaN when the status is in the vehicle frame and no heading is known);
    ``q_earth`` (w, x, y, z) the camera's attitude in NED (None without a heading).
    """

    t_s: float
    pitch_deg: float
    yaw_deg: float
    q_earth: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class GimbalManagerInfo:
    """GIMBAL_MANAGER_INFORMATION: which device it drives, its pitch range (deg)."""

    device_id: int
    pitch_min_deg: float
    pitch_max_deg: float
    cap_flags: int = 0


@dataclass(frozen=True)
class GimbalPointingConfig:
    """What the service does with the gimbal (``[camera]`` settings); durations scaled s.

    ``control``: ``command`` points it and reports a vehicle without a gimbal manager;
    ``require`` refuses to fly without one (the handshake fails); ``off`` leaves it alone
    (nadir is assumed, as a stabilised camera without MAVLink control).
    """

    control: GimbalControlMode = "command"
    pitch_deg: float = -90.0  # nadir
    tolerance_deg: float = 2.0  # at the commanded pitch when this close
    discovery_timeout_s: float = 3.0
    nadir_timeout_s: float = 10.0  # not there by then: reported, the flight goes on

    def __post_init__(self) -> None:
        if self.control not in ("command", "require", "off"):
            raise ValueError(f"gimbal control must be command, require or off: {self.control!r}")
        if not -90.0 <= self.pitch_deg <= 90.0:
            raise ValueError(f"gimbal pitch must be in [-90, 90] deg, got {self.pitch_deg!r}")
        for name in ("tolerance_deg", "discovery_timeout_s", "nadir_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"gimbal {name} must be > 0, got {value!r}")


@dataclass
class GimbalReport:
    """The pointing's progress, as the status document shows it (``to_status``)."""

    state: GimbalState = GimbalState.OFF
    detail: str = ""
    pitch_deg: float | None = None  # the latest reported pitch
    ack_wall_s: float | None = None  # PITCHYAW sent -> COMMAND_ACK ACCEPTED, wall s
    nadir_after_s: float | None = None  # ACK -> at the pitch, vehicle s (status time)
    primary: tuple[int, int] | None = None  # who the manager says is in primary control
    in_control: bool = False  # our CONFIGURE was accepted (released at the end)
    history: list[str] = field(default_factory=list)  # the states passed through

    def enter(self, state: GimbalState, detail: str = "") -> None:
        self.state = state
        self.detail = detail
        self.history.append(state.value)

    def to_status(self) -> dict[str, Any]:
        pitch = self.pitch_deg
        return {
            "state": self.state.value,
            "detail": self.detail or None,
            "pitch_deg": None if pitch is None or not math.isfinite(pitch) else round(pitch, 2),
            "ack_ms": None if self.ack_wall_s is None else round(self.ack_wall_s * 1e3, 1),
            "nadir_after_s": None if self.nadir_after_s is None else round(self.nadir_after_s, 3),
            "primary": None if self.primary is None else list(self.primary),
        }
