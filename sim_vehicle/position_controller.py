"""The autopilot's own simple position controller (takeoff, hold, land).

A cascade, PX4-like in shape: position error -> velocity setpoint (P, capped) ->
acceleration setpoint (P on velocity) -> thrust vector, with gravity and the truth
model's linear drag fed forward, tilt-limited, then converted to roll, pitch and
normalised thrust for the attitude loop of ``dynamics.step``. Scalars, one vehicle.

Gains were chosen against the lags of the truth model (attitude 5 1/s, thrust 2 1/s):
the vertical velocity loop ``0.5 s^2 + s + kv_z`` has damping 0.5 at ``kv_z = 2``, the
horizontal one ``0.2 s^2 + s + kv_xy`` 0.79 at ``kv_xy = 2``; the position loops are
kept slower (``kp = 0.8 1/s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.dynamics import HexParams
from sim_vehicle.errors import ParamError


@dataclass(frozen=True)
class PositionControlParams:
    """Gains and limits of the internal position controller (SI units)."""

    kp_xy_per_s: float = 0.8
    kp_z_per_s: float = 0.8
    kv_xy_per_s: float = 2.0
    kv_z_per_s: float = 2.0
    max_speed_xy_m_s: float = 8.0
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 1.5
    max_tilt_rad: float = math.radians(30.0)
    min_up_thrust_g: float = 0.2  # never command less vertical thrust than this (in g)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ParamError(
                    f"PositionControlParams.{name} must be finite and > 0, got {value!r}"
                )


@dataclass(frozen=True)
class AttitudeThrust:
    """An attitude-loop command: Z-Y-X Euler angles (rad) and normalised thrust 0..1."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust01: float


def velocity_setpoint(
    pos_ned_m: tuple[float, float, float],
    target_ned_m: tuple[float, float, float],
    ctrl: PositionControlParams,
) -> tuple[float, float, float]:
    """P position loop: velocity setpoint (NED m/s), horizontal speed and climb/descent capped."""
    vn = ctrl.kp_xy_per_s * (target_ned_m[0] - pos_ned_m[0])
    ve = ctrl.kp_xy_per_s * (target_ned_m[1] - pos_ned_m[1])
    vd = ctrl.kp_z_per_s * (target_ned_m[2] - pos_ned_m[2])
    speed = math.hypot(vn, ve)
    if speed > ctrl.max_speed_xy_m_s:
        vn, ve = vn * ctrl.max_speed_xy_m_s / speed, ve * ctrl.max_speed_xy_m_s / speed
    vd = min(max(vd, -ctrl.max_climb_m_s), ctrl.max_descent_m_s)
    return vn, ve, vd


def attitude_for_velocity(
    vel_ned_m_s: tuple[float, float, float],
    vel_sp_ned_m_s: tuple[float, float, float],
    yaw_rad: float,
    hexp: HexParams,
    ctrl: PositionControlParams,
) -> AttitudeThrust:
    """Attitude and thrust that drive the velocity towards ``vel_sp_ned_m_s``.

    Specific thrust needed (NED): ``f = a_sp - g e_down + D v`` (the truth model's drag
    fed forward), with ``a_sp = kv (v_sp - v)``; its direction gives roll and pitch at the
    current yaw, its magnitude the thrust (``|f| / (TW g)``).
    """
    g = hexp.g_m_s2
    an = ctrl.kv_xy_per_s * (vel_sp_ned_m_s[0] - vel_ned_m_s[0])
    ae = ctrl.kv_xy_per_s * (vel_sp_ned_m_s[1] - vel_ned_m_s[1])
    ad = ctrl.kv_z_per_s * (vel_sp_ned_m_s[2] - vel_ned_m_s[2])
    fn = an + hexp.c_d_per_s * vel_ned_m_s[0]
    fe = ae + hexp.c_d_per_s * vel_ned_m_s[1]
    fd = ad - g + hexp.c_dz_per_s * vel_ned_m_s[2]
    fd = min(fd, -ctrl.min_up_thrust_g * g)  # thrust always has an upward part
    # Tilt limit: |f_horizontal| <= |f_down| tan(max_tilt), direction kept.
    f_h = math.hypot(fn, fe)
    f_h_max = -fd * math.tan(ctrl.max_tilt_rad)
    if f_h > f_h_max:
        fn, fe = fn * f_h_max / f_h, fe * f_h_max / f_h
    f = math.sqrt(fn * fn + fe * fe + fd * fd)
    # Into the heading frame, then invert thrust_axis_ned at yaw 0:
    # axis = (-sin p cos r, sin r, -cos p cos r).
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    ax = (cy * fn + sy * fe) / f
    ay = (-sy * fn + cy * fe) / f
    az = fd / f
    roll = math.asin(max(-1.0, min(1.0, ay)))
    pitch = math.atan2(-ax, -az)
    thrust01 = f / (hexp.thrust_to_weight * g)
    return AttitudeThrust(roll, pitch, yaw_rad, min(thrust01, hexp.thrust01_max))
