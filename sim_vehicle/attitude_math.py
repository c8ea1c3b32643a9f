"""Attitude conversions the autopilot needs (scalars; MAVLink conventions).

Quaternions are (w, x, y, z), rotating body to NED, as in SET_ATTITUDE_TARGET.q and
ATTITUDE_QUATERNION; Euler angles are Z-Y-X (yaw, then pitch, then roll) as in ATTITUDE.
"""

from __future__ import annotations

import math


def euler_to_quaternion(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """(w, x, y, z) of ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quaternion_to_euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (roll, pitch, yaw) of a unit quaternion (w, x, y, z).

    Pitch is clamped to +-pi/2 at the gimbal-lock singularity.
    """
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def body_rates_to_euler_rates(
    roll_rad: float, pitch_rad: float, p_rad_s: float, q_rad_s: float, r_rad_s: float
) -> tuple[float, float, float]:
    """Euler-angle rates from body rates (p, q, r), Z-Y-X kinematics.

    Singular at pitch = +-90 deg; the pitch is kept 1e-6 away from it.
    """
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp = math.cos(pitch_rad)
    cp = math.copysign(max(abs(cp), 1e-6), cp)
    tp = math.sin(pitch_rad) / cp
    roll_dot = p_rad_s + (q_rad_s * sr + r_rad_s * cr) * tp
    pitch_dot = q_rad_s * cr - r_rad_s * sr
    yaw_dot = (q_rad_s * sr + r_rad_s * cr) / cp
    return roll_dot, pitch_dot, yaw_dot


def euler_rates_to_body_rates(
    roll_rad: float, pitch_rad: float, roll_dot: float, pitch_dot: float, yaw_dot: float
) -> tuple[float, float, float]:
    """Body rates (p, q, r) from Euler-angle rates, Z-Y-X kinematics (ATTITUDE.rollspeed ...)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    return (
        roll_dot - sp * yaw_dot,
        cr * pitch_dot + sr * cp * yaw_dot,
        -sr * pitch_dot + cr * cp * yaw_dot,
    )


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
