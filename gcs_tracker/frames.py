"""The one place where the paper's frame meets MAVLink's (docs/ARCHITECTURE.md, "Frames").

Paper/core: x east, y north, z up; phi > 0 accelerates +x (east), theta > 0 accelerates
+y (north); thrust T is non-dimensional with gravity removed (0 hovers, [-0.8, 1]).
MAVLink: NED positions and velocities, aerospace roll/pitch/yaw (yaw 0 = north),
roll > 0 right wing down (accelerates east with yaw 0), pitch > 0 nose up (accelerates
south), thrust normalised 0..1. With a thrust-to-weight ratio of 2, thrust01 = (1 + T)/2.

A real airframe hovers at some other thrust01 (PX4's MPC_THR_HOVER, 0.3-0.6): with the
hover thrust ``hover01`` the mapping is thrust01 = hover01 * (1 + T), clipped to [0, 1]
(:func:`paper_thrust_to_thrust01`; hover01 = 0.5 is the mapping above exactly).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

THRUST_TO_WEIGHT = 2.0
HOVER_THRUST01 = 1.0 / THRUST_TO_WEIGHT  # thrust01 that hovers with THRUST_TO_WEIGHT
HOVER_THRUST01_MIN = 0.1  # the hover thrusts a mapping accepts (real airframes: 0.3-0.6)
HOVER_THRUST01_MAX = 0.9

FloatArray = npt.NDArray[np.float64]


def paper_to_mavlink_attitude(
    phi_rad: float, theta_rad: float, thrust: float
) -> tuple[float, float, float]:
    """(phi, theta, T) of the paper -> (roll_rad, pitch_rad, thrust01) of MAVLink."""
    thrust01 = (1.0 + thrust) / THRUST_TO_WEIGHT
    return float(phi_rad), float(-theta_rad), float(np.clip(thrust01, 0.0, 1.0))


def mavlink_to_paper_attitude(
    roll_rad: float, pitch_rad: float, thrust01: float
) -> tuple[float, float, float]:
    """(roll_rad, pitch_rad, thrust01) of MAVLink -> (phi, theta, T) of the paper."""
    return float(roll_rad), float(-pitch_rad), float(THRUST_TO_WEIGHT * thrust01 - 1.0)


def ned_to_enu(ned: npt.ArrayLike) -> FloatArray:
    """North/east/down -> east/north/up (positions or velocities, shape (..., 3))."""
    a = np.asarray(ned, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def enu_to_ned(enu: npt.ArrayLike) -> FloatArray:
    """East/north/up -> north/east/down (shape (..., 3))."""
    a = np.asarray(enu, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def paper_to_mavlink_attitude_array(
    phi_rad: npt.ArrayLike, theta_rad: npt.ArrayLike, thrust: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Element-wise :func:`paper_to_mavlink_attitude` for arrays of any (equal) shape."""
    thrust01 = np.clip((1.0 + np.asarray(thrust, dtype=np.float64)) / THRUST_TO_WEIGHT, 0.0, 1.0)
    return (
        np.asarray(phi_rad, dtype=np.float64).copy(),
        -np.asarray(theta_rad, dtype=np.float64),
        thrust01,
    )


def mavlink_to_paper_attitude_array(
    roll_rad: npt.ArrayLike, pitch_rad: npt.ArrayLike, thrust01: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Element-wise :func:`mavlink_to_paper_attitude` for arrays of any (equal) shape."""
    return (
        np.asarray(roll_rad, dtype=np.float64).copy(),
        -np.asarray(pitch_rad, dtype=np.float64),
        THRUST_TO_WEIGHT * np.asarray(thrust01, dtype=np.float64) - 1.0,
    )


def _check_hover01(hover01: float) -> float:
    h = float(hover01)
    if not HOVER_THRUST01_MIN <= h <= HOVER_THRUST01_MAX:  # also False for NaN
        raise ValueError(
            f"hover01 must be in [{HOVER_THRUST01_MIN}, {HOVER_THRUST01_MAX}], got {hover01!r}"
        )
    return h


def paper_thrust_to_thrust01(thrust: float, hover01: float = HOVER_THRUST01) -> float:
    """Paper thrust T (0 hovers) -> MAVLink thrust01 = hover01 * (1 + T), clipped to [0, 1].

    ``hover01`` is the thrust01 that hovers (thrust-to-weight 1 / hover01); 0.5 gives
    ``(1 + T) / 2`` as :func:`paper_to_mavlink_attitude`. ValueError outside [0.1, 0.9].
    """
    h = _check_hover01(hover01)
    return float(np.clip(h * (1.0 + float(thrust)), 0.0, 1.0))


def thrust01_to_paper_thrust(thrust01: float, hover01: float = HOVER_THRUST01) -> float:
    """MAVLink thrust01 -> paper thrust T = thrust01 / hover01 - 1 (inverse, unclipped)."""
    h = _check_hover01(hover01)
    return float(thrust01) / h - 1.0


def paper_to_mavlink_attitude_hover(
    phi_rad: float, theta_rad: float, thrust: float, hover01: float
) -> tuple[float, float, float]:
    """:func:`paper_to_mavlink_attitude` for a vehicle hovering at thrust01 ``hover01``."""
    roll, pitch, _ = paper_to_mavlink_attitude(phi_rad, theta_rad, 0.0)
    return roll, pitch, paper_thrust_to_thrust01(thrust, hover01)
