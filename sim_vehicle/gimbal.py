"""A stabilised two-axis camera gimbal with a slew-rate limit, and its manager's control.

Pure logic, no I/O: :meth:`Gimbal.tick` advances it by ``dt_s`` given the vehicle's
attitude; :mod:`gimbal_manager` turns MAVLink gimbal protocol v2 into the calls here.

Model (this simulator's; a real gimbal has its own bandwidth and limits):

* The camera is stabilised in roll (level with the horizon) and ideally compensates the
  vehicle's tilt: its pitch is kept relative to the horizon, its yaw relative to the
  vehicle's heading (the MAVLink "vehicle frame": the earth frame rotated by the heading).
* A commanded pitch and yaw are reached by slewing at no more than ``rate_max_deg_s``
  on each axis (a commanded rate, if smaller, slows the slew). A target given with
  ``PITCH_LOCK`` is relative to the horizon; without it, relative to the vehicle's body
  (the horizon target is the command plus the vehicle's pitch, a small-roll
  approximation). With ``YAW_LOCK`` the yaw target is absolute (from north), else
  relative to the heading. A NaN angle with a finite rate turns the axis at that rate
  (clamped to the limit); NaN angle and rate leave the axis where it is.
* Angles are clamped to the mechanical range: pitch ``[pitch_min_deg, pitch_max_deg]``
  (-90 is nadir), yaw ``[-yaw_range_deg / 2, +yaw_range_deg / 2]`` from the heading.

Control (as PX4's gimbal manager, ``src/modules/gimbal/input_mavlink.cpp``): nobody is in
primary control at boot; MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE sets who is (param1/param2
0..255 a system/component id, -1 unchanged, -2 the manager itself, -3 release if the
sender is in control: PX4 compares system and component apart, here the pair must
match); MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW is obeyed only from the
primary controller and DENIED for anyone else.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sim_vehicle.attitude_math import euler_to_quaternion, wrap_pi
from sim_vehicle.errors import ParamError

# GIMBAL_MANAGER_FLAGS / GIMBAL_DEVICE_FLAGS (same values)
FLAG_RETRACT = 1
FLAG_NEUTRAL = 2
FLAG_ROLL_LOCK = 4
FLAG_PITCH_LOCK = 8
FLAG_YAW_LOCK = 16
FLAG_YAW_IN_VEHICLE_FRAME = 32
FLAG_YAW_IN_EARTH_FRAME = 64

CONFIGURE_UNCHANGED = -1
CONFIGURE_SELF = -2
CONFIGURE_RELEASE = -3


class GimbalResult(enum.IntEnum):
    """Outcome of a gimbal command; values are MAV_RESULT."""

    ACCEPTED = 0
    DENIED = 2


@dataclass(frozen=True)
class GimbalOutcome:
    result: GimbalResult
    reason: str = ""


@dataclass(frozen=True)
class GimbalParams:
    """Limits of the simulated gimbal (degrees, as the protocol's commands)."""

    rate_max_deg_s: float = 60.0  # slew-rate limit on each axis
    pitch_min_deg: float = -90.0  # nadir
    pitch_max_deg: float = 30.0
    yaw_range_deg: float = 320.0  # total, centred on the heading

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_max_deg_s) and self.rate_max_deg_s > 0.0):
            raise ParamError(f"gimbal rate limit must be > 0 deg/s, got {self.rate_max_deg_s!r}")
        if not -180.0 <= self.pitch_min_deg < self.pitch_max_deg <= 180.0:
            raise ParamError("gimbal pitch range must satisfy -180 <= min < max <= 180")
        if not 0.0 <= self.yaw_range_deg <= 360.0:
            raise ParamError("gimbal yaw range must be in [0, 360] deg")


@dataclass(frozen=True)
class _Target:
    pitch_deg: float  # NaN: no angle (rate or hold)
    yaw_deg: float
    pitch_rate_deg_s: float  # NaN: the limit
    yaw_rate_deg_s: float
    flags: int


class Gimbal:
    """The device's state and the manager's primary controller.

    Parameters
    ----------
    params : GimbalParams
    manager_ids : (int, int)
        The manager's own system and component id (CONFIGURE's "-2: itself").
    """

    def __init__(self, params: GimbalParams, manager_ids: tuple[int, int] = (1, 1)) -> None:
        self.params = params
        self.manager_ids = manager_ids
        self.primary: tuple[int, int] = (0, 0)  # nobody in control at boot
        self.secondary: tuple[int, int] = (0, 0)
        self.pitch_deg = 0.0  # relative to the horizon (negative: down)
        self.yaw_deg = 0.0  # relative to the vehicle's heading (positive: right)
        self.pitch_rate_deg_s = 0.0  # over the last tick
        self.yaw_rate_deg_s = 0.0
        self._target = _Target(0.0, 0.0, math.nan, math.nan, FLAG_ROLL_LOCK | FLAG_PITCH_LOCK)
        self._vehicle_yaw_rad = 0.0
        self._vehicle_yaw_rate_rad_s = 0.0
        self.counters: dict[str, int] = {}

    # -------------------------------------------------------------- control
    def configure(self, sender: tuple[int, int], sysid: float, compid: float) -> GimbalOutcome:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE's primary-control part (param1, param2)."""
        new = []
        in_control = sender == self.primary  # -3 releases only the controller's own hold
        for value, current, own in (
            (sysid, self.primary[0], self.manager_ids[0]),
            (compid, self.primary[1], self.manager_ids[1]),
        ):
            if not (math.isfinite(value) and value == round(value) and -3 <= value <= 255):
                return self._deny(f"Gimbal configure: id {value!r} not -3..255")
            v = int(value)
            if v == CONFIGURE_UNCHANGED:
                new.append(current)
            elif v == CONFIGURE_SELF:
                new.append(own)
            elif v == CONFIGURE_RELEASE:
                new.append(0 if in_control else current)
            else:
                new.append(v)
        self.primary = (new[0], new[1])
        self._count("configure_accepted")
        return GimbalOutcome(GimbalResult.ACCEPTED)

    def pitch_yaw(
        self,
        sender: tuple[int, int],
        pitch_deg: float,
        yaw_deg: float,
        pitch_rate_deg_s: float,
        yaw_rate_deg_s: float,
        flags: float,
    ) -> GimbalOutcome:
        """MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (params 1-5): only from the primary controller."""
        if sender != self.primary:
            self._count("pitchyaw_denied_not_in_control")
            return self._deny(
                f"Gimbal: {sender[0]}/{sender[1]} not in control "
                f"({self.primary[0]}/{self.primary[1]} is)"
            )
        if not (math.isfinite(flags) and flags == round(flags) and 0 <= flags < 2**32):
            return self._deny(f"Gimbal: flags {flags!r} invalid")
        p = self.params
        for name, angle, lo, hi in (
            ("pitch", pitch_deg, p.pitch_min_deg, p.pitch_max_deg),
            ("yaw", yaw_deg, -180.0, 180.0),
        ):
            if math.isinf(angle) or (math.isfinite(angle) and not lo <= angle <= hi):
                return self._deny(f"Gimbal: {name} {angle:g} deg outside [{lo:g}, {hi:g}]")
        for name, rate in (("pitch", pitch_rate_deg_s), ("yaw", yaw_rate_deg_s)):
            if math.isinf(rate):
                return self._deny(f"Gimbal: {name} rate {rate!r} invalid")
        self._target = _Target(pitch_deg, yaw_deg, pitch_rate_deg_s, yaw_rate_deg_s, int(flags))
        self._count("pitchyaw_accepted")
        return GimbalOutcome(GimbalResult.ACCEPTED)

    def _deny(self, reason: str) -> GimbalOutcome:
        self._count("command_denied")
        return GimbalOutcome(GimbalResult.DENIED, reason)

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    # ----------------------------------------------------------------- tick
    def tick(self, dt_s: float, vehicle_pitch_rad: float, vehicle_yaw_rad: float) -> None:
        """Slew toward the target for ``dt_s`` seconds, at most the rate limit per axis."""
        t, p = self._target, self.params
        self._vehicle_yaw_rate_rad_s = wrap_pi(vehicle_yaw_rad - self._vehicle_yaw_rad) / dt_s
        self._vehicle_yaw_rad = vehicle_yaw_rad
        if t.flags & FLAG_NEUTRAL:
            pitch_goal, yaw_goal = 0.0, 0.0
        else:
            pitch_goal = t.pitch_deg
            if math.isfinite(pitch_goal) and not t.flags & FLAG_PITCH_LOCK:
                pitch_goal += math.degrees(vehicle_pitch_rad)  # follow: relative to the body
            yaw_goal = t.yaw_deg
            if math.isfinite(yaw_goal) and t.flags & FLAG_YAW_LOCK:
                yaw_goal = math.degrees(wrap_pi(math.radians(yaw_goal) - vehicle_yaw_rad))
        half_yaw = p.yaw_range_deg / 2.0
        new_pitch = _slew(self.pitch_deg, pitch_goal, t.pitch_rate_deg_s, p.rate_max_deg_s, dt_s)
        new_yaw = _slew(self.yaw_deg, yaw_goal, t.yaw_rate_deg_s, p.rate_max_deg_s, dt_s)
        new_pitch = min(max(new_pitch, p.pitch_min_deg), p.pitch_max_deg)
        new_yaw = min(max(new_yaw, -half_yaw), half_yaw)
        self.pitch_rate_deg_s = (new_pitch - self.pitch_deg) / dt_s
        self.yaw_rate_deg_s = (new_yaw - self.yaw_deg) / dt_s
        self.pitch_deg, self.yaw_deg = new_pitch, new_yaw

    # ------------------------------------------------------------ attitude
    @property
    def yaw_locked(self) -> bool:
        return bool(self._target.flags & FLAG_YAW_LOCK)

    def device_flags(self) -> int:
        """GIMBAL_DEVICE_FLAGS reported: roll and pitch locked to the horizon, the yaw frame."""
        frame = FLAG_YAW_IN_EARTH_FRAME if self.yaw_locked else FLAG_YAW_IN_VEHICLE_FRAME
        lock = FLAG_YAW_LOCK if self.yaw_locked else 0
        return FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | lock | frame

    def quaternion_vehicle(self) -> tuple[float, float, float, float]:
        """(w, x, y, z) in the vehicle frame (earth frame rotated by the heading)."""
        return euler_to_quaternion(0.0, math.radians(self.pitch_deg), math.radians(self.yaw_deg))

    def quaternion_earth(self) -> tuple[float, float, float, float]:
        """(w, x, y, z) in the earth frame (NED, yaw from north): the camera's actual attitude."""
        yaw = wrap_pi(self._vehicle_yaw_rad + math.radians(self.yaw_deg))
        return euler_to_quaternion(0.0, math.radians(self.pitch_deg), yaw)

    @property
    def delta_yaw_rad(self) -> float:
        """The vehicle's heading: ``q_earth = q_delta_yaw * q_vehicle``."""
        return self._vehicle_yaw_rad

    @property
    def delta_yaw_rate_rad_s(self) -> float:
        return self._vehicle_yaw_rate_rad_s


def _slew(
    angle_deg: float, goal_deg: float, rate_deg_s: float, max_deg_s: float, dt_s: float
) -> float:
    """One tick of a rate-limited move toward ``goal_deg`` (or at ``rate_deg_s`` if no goal)."""
    limit = max_deg_s if not math.isfinite(rate_deg_s) else min(abs(rate_deg_s), max_deg_s)
    if math.isfinite(goal_deg):
        if rate_deg_s == 0.0:
            limit = max_deg_s  # a zero feed-forward rate is no slower slew
        step = min(max(goal_deg - angle_deg, -limit * dt_s), limit * dt_s)
        return angle_deg + step
    if math.isfinite(rate_deg_s):
        return angle_deg + math.copysign(limit, rate_deg_s) * dt_s
    return angle_deg
