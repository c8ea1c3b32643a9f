"""ArduCopter's flight laws as the simulator flies them, as pure functions.

* :func:`guided_thrust01`: the thrust of guided's angle submode
  (``ModeGuided::angle_control_run``). With GUID_OPTIONS bit 3 the target's thrust is
  thrust, raised by 1 / cos(target tilt) while ATC_ANGLE_BOOST is 1 and faded out as the
  actual tilt nears 90 degrees (``get_throttle_boosted``); without it the target's thrust
  is a climb rate, clipped to WPNAV_SPEED_UP / WPNAV_SPEED_DN and flown by the vertical
  velocity loop.
* :func:`rtl_step`: the stages of RTL (``ModeRTL``): climb to RTL_ALT (or stay higher),
  fly home at that altitude, land there.
"""

from __future__ import annotations

import math

from sim_vehicle.arducopter_params import CopterParams
from sim_vehicle.autopilot import AutopilotParams
from sim_vehicle.position_controller import AttitudeThrust

Ned = tuple[float, float, float]


def guided_thrust01(
    target: AttitudeThrust,
    actual_roll_pitch_rad: tuple[float, float],
    vel_down_m_s: float,
    reading: tuple[bool, float],
    copter: CopterParams,
    params: AutopilotParams,
) -> float:
    """The thrust01 flown for an attitude target; ``reading`` is (thrust is thrust, value)."""
    use_thrust, value = reading
    cos_tilt = math.cos(target.roll_rad) * math.cos(target.pitch_rad)
    hexp = params.hex
    if use_thrust:
        thrust01 = max(value, 0.0)
        if copter["ATC_ANGLE_BOOST"]:
            roll, pitch = actual_roll_pitch_rad
            actual = math.cos(roll) * math.cos(pitch)
            thrust01 *= min(max(10.0 * actual, 0.0), 1.0) / min(max(cos_tilt, 0.1), 1.0)
    else:
        climb = min(max(value, -copter.descent_max_m_s), copter.climb_max_m_s)
        vd = vel_down_m_s
        up_m_s2 = hexp.g_m_s2 + params.control.kv_z_per_s * (vd + climb) - hexp.c_dz_per_s * vd
        thrust01 = up_m_s2 / (hexp.thrust_to_weight * hexp.g_m_s2 * max(cos_tilt, 0.1))
    return min(max(thrust01, params.idle_thrust01), hexp.thrust01_max)


def rtl_step(stage: str, hold_ned_m: Ned, pos_ned_m: Ned, rtl_alt_m: float) -> tuple[str, Ned]:
    """One RTL update: the next (stage, position target) from the present ones.

    >>> rtl_step("climb", (5.0, 0.0, -10.0), (5.0, 0.0, -15.0), 15.0)
    ('return', (0.0, 0.0, -15.0))
    >>> rtl_step("return", (0.0, 0.0, -15.0), (0.5, 0.0, -15.0), 15.0)
    ('land', (0.0, 0.0, -15.0))
    """
    if stage == "climb":
        alt_m = max(rtl_alt_m, -pos_ned_m[2])
        if -pos_ned_m[2] >= alt_m - 0.5:
            return "return", (0.0, 0.0, -alt_m)
        return stage, (hold_ned_m[0], hold_ned_m[1], -alt_m)
    if stage == "return" and math.hypot(pos_ned_m[0], pos_ned_m[1]) < 1.0:
        return "land", (0.0, 0.0, pos_ned_m[2])
    return stage, hold_ned_m
