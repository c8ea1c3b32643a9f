"""Linear multirotor model of the paper (eq. 2.9-2.20), corrected as in docs/MODEL.md.

State (eq. 2.9), ``NX = 11``::

    x = [phi, theta, T, x, y, z, xdot, ydot, zdot, phi_c, theta_c]

Control (eq. 2.10), ``NU = 3``: ``u = [phidot_c, thetadot_c, T_d]``.

Continuous dynamics (eq. 2.11-2.12 as corrected in docs/MODEL.md, "Linear vehicle model")::

    phidot   = tau_phi   * (phi_c - phi)            tau_phi = tau_theta = 5 1/s
    thetadot = tau_theta * (theta_c - theta)
    Tdot     = tau_T     * (T_d - T)                tau_T = 2 1/s
    xddot    = g * phi   - c_d'  * xdot             c_d' = g tan(phi_max) / v_max
    yddot    = g * theta - c_d'  * ydot
    zddot    = g * T     - c_dz' * zdot
    phidot_c = u_0,  thetadot_c = u_1

Departures from the printed paper: the drag diagonal is ``-c_d`` (the printed ``+c_d``
is an extraction error; drag opposes velocity) and accelerations are in m/s^2, so the
attitude and thrust columns carry ``g`` and the drag coefficients are the physical
``c_d' = g tan(phi_max)/v_max`` (about 0.446 1/s) and ``c_dz' = g c_dz``. Terminal
speeds are the paper's (22 m/s at 45 deg).

Outputs (eq. 2.13-2.18): gimbaled ``[x, y, z, phi, theta]``; non-gimbaled adds the
small-angle camera centre ``x_cam = x - z phi``, ``y_cam = y - z theta`` with ``z`` frozen
per altitude band (gain scheduling, eq. 2.16).
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
import numpy.typing as npt
import scipy.linalg

from gcs_tracker.core.params import AltitudeParams, VehicleParams

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

PHI, THETA, THRUST, X, Y, Z, VX, VY, VZ, PHI_C, THETA_C = range(11)
NX = 11
NU = 3
# Control indices.
U_PHI_RATE, U_THETA_RATE, U_THRUST = range(3)
# Output sizes (eq. 2.13).
NY_GIMBALED = 5
NY_FIXED = 7


def n_outputs(gimbaled: bool) -> int:
    """Number of output rows ``ny`` of eq. 2.13 (5 gimbaled, 7 non-gimbaled)."""
    return NY_GIMBALED if gimbaled else NY_FIXED


def continuous_model(vehicle: VehicleParams) -> tuple[FloatArray, FloatArray]:
    """Continuous-time ``A`` and ``B`` of eq. 2.11-2.12 (corrected, see module docstring).

    Parameters
    ----------
    vehicle : VehicleParams
        Rates, drag and gravity.

    Returns
    -------
    A : ndarray, shape (11, 11)
    B : ndarray, shape (11, 3)

    Examples
    --------
    >>> A, B = continuous_model(VehicleParams())
    >>> round(float(A[VX, PHI]), 3), round(float(A[VX, VX]), 3)
    (9.807, -0.446)
    """
    g = vehicle.g_m_s2
    tau_att = vehicle.att_rate_per_s
    tau_t = vehicle.thrust_rate_per_s
    a = np.zeros((NX, NX))
    # eq. 2.11 rows 1-3: first-order attitude and thrust response (rates in 1/s).
    a[PHI, PHI], a[PHI, PHI_C] = -tau_att, tau_att
    a[THETA, THETA], a[THETA, THETA_C] = -tau_att, tau_att
    a[THRUST, THRUST] = -tau_t
    # eq. 2.11 rows 4-6: kinematics.
    a[X, VX] = a[Y, VY] = a[Z, VZ] = 1.0
    # eq. 2.11 rows 7-9 in m/s^2: g * angle (or thrust) minus linear drag.
    a[VX, PHI], a[VX, VX] = g, -vehicle.c_d_per_s
    a[VY, THETA], a[VY, VY] = g, -vehicle.c_d_per_s
    a[VZ, THRUST], a[VZ, VZ] = g, -vehicle.c_dz_per_s
    # eq. 2.12: phi_c, theta_c integrate the commanded rates; T_d drives T.
    b = np.zeros((NX, NU))
    b[PHI_C, U_PHI_RATE] = 1.0
    b[THETA_C, U_THETA_RATE] = 1.0
    b[THRUST, U_THRUST] = tau_t
    return a, b


@overload
def thrust_response(
    thrust: float, thrust_cmd: float, elapsed_s: float, vehicle: VehicleParams
) -> float: ...
@overload
def thrust_response(
    thrust: FloatArray, thrust_cmd: FloatArray, elapsed_s: float, vehicle: VehicleParams
) -> FloatArray: ...
def thrust_response(
    thrust: float | FloatArray,
    thrust_cmd: float | FloatArray,
    elapsed_s: float,
    vehicle: VehicleParams,
) -> float | FloatArray:
    """Model thrust ``T`` after holding ``T_d`` for ``elapsed_s`` (eq. 2.11 row 3, exact). (batch)

    ``Tdot = tau_T (T_d - T)`` integrated over the interval with the command held:
    ``T(t + e) = T_d + (T(t) - T_d) exp(-tau_T e)``. The controller's estimate of the
    state's ``T``, which no sensor measures.

    Examples
    --------
    >>> round(thrust_response(0.0, 1.0, 0.5, VehicleParams()), 4)  # one time constant
    0.6321
    """
    decay = math.exp(-vehicle.thrust_rate_per_s * elapsed_s)
    return thrust_cmd + (thrust - thrust_cmd) * decay


def output_matrix(gimbaled: bool, z_m: float) -> FloatArray:
    """Output matrix ``C`` of eq. 2.18 (gimbaled) or eq. 2.16 (non-gimbaled at altitude ``z_m``).

    Returns
    -------
    C : ndarray, shape (5, 11) gimbaled or (7, 11) non-gimbaled
        Rows ``x, y, z, phi, theta`` (+ ``x_cam, y_cam``).
    """
    if not math.isfinite(z_m):
        raise ValueError(f"z_m must be finite, got {z_m!r}")
    c = np.zeros((n_outputs(gimbaled), NX))
    for row, col in enumerate((X, Y, Z, PHI, THETA)):
        c[row, col] = 1.0
    if not gimbaled:
        # eq. 2.14: x_cam = x - z phi; eq. 2.15: y_cam = y - z theta (z frozen per band).
        c[5, X], c[5, PHI] = 1.0, -z_m
        c[6, Y], c[6, THETA] = 1.0, -z_m
    return c


def discretize_zoh(a: FloatArray, b: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation (eq. 2.19) via the augmented matrix exponential.

    ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``.

    Parameters
    ----------
    a : ndarray, shape (n, n)
    b : ndarray, shape (n, m)
    dt_s : float
        Sample period, > 0.

    Returns
    -------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"A must be square, got shape {a.shape}")
    if b.ndim != 2 or b.shape[0] != a.shape[0]:
        raise ValueError(f"B must have {a.shape[0]} rows, got shape {b.shape}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = scipy.linalg.expm(aug * dt_s)
    return np.ascontiguousarray(e[:n, :n]), np.ascontiguousarray(e[:n, n:])


def altitude_bands(altitude: AltitudeParams) -> tuple[FloatArray, FloatArray]:
    """Log-spaced gain-scheduling bands over ``[z_min, z_max]`` (section 2.3).

    Returns
    -------
    edges : ndarray, shape (n_bands + 1,)
        ``geomspace(z_min, z_max, n_bands + 1)``.
    z_rep : ndarray, shape (n_bands,)
        Representative altitude of each band (geometric mean of its edges), used for
        the band's ``C(z)``.
    """
    edges = np.geomspace(altitude.z_min_m, altitude.z_max_m, altitude.n_bands + 1)
    z_rep = np.sqrt(edges[:-1] * edges[1:])
    return edges, z_rep


@overload
def band_index(z_m: float, edges: FloatArray) -> int: ...
@overload
def band_index(z_m: FloatArray, edges: FloatArray) -> IntArray: ...
def band_index(z_m: float | FloatArray, edges: FloatArray) -> int | IntArray:
    """Index of the altitude band holding ``z_m``; altitudes outside clamp to the end bands.

    Parameters
    ----------
    z_m : float or ndarray, shape (...)
    edges : ndarray, shape (n_bands + 1,)

    Returns
    -------
    int for a scalar ``z_m``, else an integer array of the shape of ``z_m``.
    """
    z = np.asarray(z_m, dtype=np.float64)
    if not np.all(np.isfinite(z)):
        raise ValueError("band_index: altitude must be finite")
    # the interior edges at or below z: clamped to [0, n_bands - 1] by construction
    # (np.clip costs ~10x more than the search itself on these small arrays)
    idx = np.searchsorted(edges[1:-1], z, side="right")
    if z.ndim == 0:
        return int(idx)
    return np.asarray(idx, dtype=np.intp)
