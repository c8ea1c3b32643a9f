"""Gain-scheduled linear MPC (eq. 2.21-2.27) and the command limits.

The box-constrained QP variant of the same cost is :mod:`gcs_tracker.core.qp_mpc`.

Condensed prediction over ``K`` steps (eq. 2.23-2.25)::

    [Y] = kca x_k + kcab [u],   kca = [C Ad; C Ad^2; ...; C Ad^K],
    kcab[i, j] = C Ad^(i-j) Bd  for j <= i (block lower triangular)

Cost (eq. 2.22) ``J = ([Y] - [Y~])' Q ([Y] - [Y~]) + [u]' R [u]`` with diagonal Q and R
repeated per step. Its minimiser (eq. 2.26) is ``[u] = [k]([Y~] - kca x_k)`` with
``[k] = (kcab' Q kcab + R)^-1 kcab' Q``, computed by a Cholesky solve (never an
inverse); only the first block row ``k_min`` is applied (eq. 2.27).

Tuning (``MpcWeights`` defaults, docs/MODEL.md "Weights"): per step ``q_xy = 1``,
``q_z = 0.3``, ``q_att = 5``, ``q_cam = 0.02``, ``r_rate = 2``, ``r_thrust = 20``. The
gravity-removed model makes ``T = 0`` hover, so the thrust reference is implicitly 0 and
``r_thrust`` pulls the thrust command towards hover. No terminal cost is used: with
``q_cam`` at 0.02 (not 1, which destabilises the upper bands of the non-gimbaled camera)
every band's closed loop ``Ad - Bd k_min kca`` has spectral radius < 1 for ceilings up to
1000 m, which ``tests/test_mpc.py`` checks for both cameras. Measured (dt 0.1 s, H 5 s):
gimbaled 0.9269 in every band (the altitude mode, time constant 1.3 s); non-gimbaled
with z_max 200 m 0.9269 ... 0.9491 and with z_max 1000 m 0.9269 ... 0.9919 (top band at
794 m). The upper non-gimbaled bands are slow rather than unstable: ``q_cam z^2`` there
dwarfs ``q_att``, so the loop keeps the camera pointed and hardly tilts (a 12 s position
time constant at 794 m, where the footprint is over 1 km wide). With ``q_cam = 0.1`` the
top band goes unstable (1.0004). A discrete-Riccati terminal cost would bring the top
band to the infinite-horizon LQR's 0.979; it is not needed at these weights and not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg

from gcs_tracker.core.params import MpcWeights, TrackerParams, VehicleParams
from gcs_tracker.core.vehicle_model import (
    NU,
    NX,
    U_PHI_RATE,
    U_THETA_RATE,
    U_THRUST,
    altitude_bands,
    band_index,
    continuous_model,
    discretize_zoh,
    n_outputs,
    output_matrix,
)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MpcTables:
    """Precomputed per-band MPC matrices (eq. 2.24-2.27).

    Attributes
    ----------
    ad : ndarray, shape (11, 11)
        Discrete state matrix (eq. 2.19).
    bd : ndarray, shape (11, 3)
    dt_s : float
    n_steps : int
        ``K``.
    ny : int
        Output rows per step (5 gimbaled, 7 non-gimbaled).
    edges : ndarray, shape (nb + 1,)
        Altitude band edges.
    z_rep : ndarray, shape (nb,)
        Altitude each band's ``C(z)`` was built at.
    c : ndarray, shape (nb, ny, 11)
    kca : ndarray, shape (nb, K*ny, 11)
        eq. 2.24.
    kcab : ndarray, shape (nb, K*ny, K*3)
        eq. 2.25.
    q_diag : ndarray, shape (K*ny,)
        Diagonal of Q (identical for all bands).
    r_diag : ndarray, shape (K*3,)
        Diagonal of R.
    k_min : ndarray, shape (nb, 3, K*ny)
        First block row of ``[k]`` (eq. 2.27).
    k_min_kca : ndarray, shape (nb, 3, 11)
        ``k_min @ kca``, so a step is ``k_min y_ref - k_min_kca x_k``.
    """

    ad: FloatArray
    bd: FloatArray
    dt_s: float
    n_steps: int
    ny: int
    edges: FloatArray
    z_rep: FloatArray
    c: FloatArray
    kca: FloatArray
    kcab: FloatArray
    q_diag: FloatArray
    r_diag: FloatArray
    k_min: FloatArray
    k_min_kca: FloatArray

    @property
    def n_bands(self) -> int:
        return int(self.z_rep.shape[0])


def output_weights(gimbaled: bool, weights: MpcWeights) -> FloatArray:
    """Diagonal of Q for one step, shape (ny,): x, y, z, phi, theta (+ x_cam, y_cam)."""
    w = [weights.q_xy, weights.q_xy, weights.q_z, weights.q_att, weights.q_att]
    if not gimbaled:
        w += [weights.q_cam, weights.q_cam]
    return np.asarray(w, dtype=np.float64)


def prediction_matrices(
    ad: FloatArray, bd: FloatArray, c: FloatArray, n_steps: int
) -> tuple[FloatArray, FloatArray]:
    """Condensed prediction matrices (eq. 2.24-2.25).

    Returns
    -------
    kca : ndarray, shape (K*ny, nx)
    kcab : ndarray, shape (K*ny, K*nu)
    """
    ny, nx = c.shape
    nu = bd.shape[1]
    kca = np.empty((n_steps * ny, nx))
    # markov[i] = C Ad^i Bd, i = 0 .. K-1
    markov = np.empty((n_steps, ny, nu))
    ca_pow = c.copy()  # C Ad^i
    for i in range(n_steps):
        markov[i] = ca_pow @ bd
        ca_pow = ca_pow @ ad
        kca[i * ny : (i + 1) * ny] = ca_pow  # eq. 2.24: row block i holds C Ad^(i+1)
    kcab = np.zeros((n_steps * ny, n_steps * nu))
    for i in range(n_steps):
        for j in range(i + 1):
            # eq. 2.25: Y_{k+i+1} depends on u_{k+j+1} through C Ad^(i-j) Bd
            kcab[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = markov[i - j]
    return kca, kcab


def mpc_gain(kcab: FloatArray, q_diag: FloatArray, r_diag: FloatArray) -> FloatArray:
    """``[k] = (kcab' Q kcab + R)^-1 kcab' Q`` (eq. 2.26) by a Cholesky solve.

    Returns
    -------
    k : ndarray, shape (K*nu, K*ny)
    """
    kq = kcab.T * q_diag  # kcab' Q, shape (K*nu, K*ny)
    hess = kq @ kcab + np.diag(r_diag)
    return np.asarray(scipy.linalg.solve(hess, kq, assume_a="pos"), dtype=np.float64)


def build_mpc(params: TrackerParams) -> MpcTables:
    """Precompute every band's ``kca``, ``kcab`` and ``k_min`` (eq. 2.24-2.27).

    Parameters
    ----------
    params : TrackerParams
        Uses ``vehicle``, ``camera.gimbaled``, ``horizon``, ``altitude`` and ``weights``.
    """
    a, b = continuous_model(params.vehicle)
    dt_s = params.horizon.dt_s
    n_steps = params.horizon.n_steps
    ad, bd = discretize_zoh(a, b, dt_s)
    edges, z_rep = altitude_bands(params.altitude)
    gimbaled = params.camera.gimbaled
    ny = n_outputs(gimbaled)
    q_diag = np.tile(output_weights(gimbaled, params.weights), n_steps)
    w = params.weights
    r_diag = np.tile(np.array([w.r_rate, w.r_rate, w.r_thrust]), n_steps)
    if np.any(q_diag < 0) or np.any(r_diag <= 0):
        raise ValueError("MPC weights: Q must be >= 0 and R > 0")
    nb = len(z_rep)
    cs = np.empty((nb, ny, NX))
    kcas = np.empty((nb, n_steps * ny, NX))
    kcabs = np.empty((nb, n_steps * ny, n_steps * NU))
    k_mins = np.empty((nb, NU, n_steps * ny))
    for i, z in enumerate(z_rep):
        cs[i] = output_matrix(gimbaled, float(z))
        kcas[i], kcabs[i] = prediction_matrices(ad, bd, cs[i], n_steps)
        k_mins[i] = mpc_gain(kcabs[i], q_diag, r_diag)[:NU]  # eq. 2.27: first block row
    return MpcTables(
        ad=ad,
        bd=bd,
        dt_s=dt_s,
        n_steps=n_steps,
        ny=ny,
        edges=edges,
        z_rep=z_rep,
        c=cs,
        kca=kcas,
        kcab=kcabs,
        q_diag=q_diag,
        r_diag=r_diag,
        k_min=k_mins,
        k_min_kca=np.einsum("bij,bjk->bik", k_mins, kcas),
    )


def mpc_gain_step(
    tables: MpcTables, x_k: npt.ArrayLike, y_ref: npt.ArrayLike, z_m: npt.ArrayLike
) -> FloatArray:
    """Raw eq. 2.27: ``u = k_min[band(z)] ([Y~] - kca x_k)``, batched over leading dims.

    Parameters
    ----------
    tables : MpcTables
    x_k : array_like, shape (..., 11)
    y_ref : array_like, shape (..., K*ny)
    z_m : array_like, shape (...)
        Altitude that selects the band (gain scheduling).

    Returns
    -------
    u : ndarray, shape (..., 3)
        ``[phidot_c, thetadot_c, T_d]`` before limits.
    """
    x = np.asarray(x_k, dtype=np.float64)
    y = np.asarray(y_ref, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    if x.shape[-1:] != (NX,):
        raise ValueError(f"x_k must have last dimension {NX}, got shape {x.shape}")
    if y.shape[-1:] != (tables.n_steps * tables.ny,):
        raise ValueError(
            f"y_ref must have last dimension {tables.n_steps * tables.ny}, got shape {y.shape}"
        )
    band = band_index(z, tables.edges)
    # k_min y_ref - (k_min kca) x_k == k_min (y_ref - kca x_k)
    u = np.einsum("...ij,...j->...i", tables.k_min[band], y) - np.einsum(
        "...ij,...j->...i", tables.k_min_kca[band], x
    )
    return np.asarray(u, dtype=np.float64)


@dataclass(frozen=True)
class AttitudeCommand:
    """Attitude and thrust command in the paper frame (scalars or batch arrays).

    Attributes
    ----------
    phi_rad, theta_rad : float or ndarray (...)
        Commanded roll and paper-pitch (theta > 0 accelerates north).
    thrust : float or ndarray (...)
        Non-dimensional total thrust with gravity removed (0 hovers), including the
        1/cos(tilt) feed-forward, within ``[thrust_min, thrust_max]``.
    """

    phi_rad: Any
    theta_rad: Any
    thrust: Any


def lean_rad(phi_rad: npt.ArrayLike, theta_rad: npt.ArrayLike) -> FloatArray:
    """Total lean (tilt of the thrust axis from vertical): ``acos(cos phi cos theta)``."""
    c = np.cos(np.asarray(phi_rad, dtype=np.float64)) * np.cos(
        np.asarray(theta_rad, dtype=np.float64)
    )
    return np.asarray(np.arccos(np.clip(c, -1.0, 1.0)), dtype=np.float64)


def _limit_lean(
    phi: FloatArray, theta: FloatArray, lean_max_rad: float
) -> tuple[FloatArray, FloatArray]:
    """Scale (phi, theta) by one factor so the total lean is at most ``lean_max_rad``.

    ``cos(s phi) cos(s theta)`` decreases monotonically in ``s`` on [0, 1] for angles
    below pi/2, so a bisection finds the scale; the lower bracket is kept, so the
    result never exceeds the limit.
    """
    over = lean_rad(phi, theta) > lean_max_rad
    if not np.any(over):
        return phi, theta
    cos_max = math.cos(lean_max_rad)
    lo = np.zeros_like(phi)
    hi = np.ones_like(phi)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        ok = np.cos(mid * phi) * np.cos(mid * theta) >= cos_max
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    s = np.where(over, lo, 1.0)
    return phi * s, theta * s


def _clip(x: FloatArray, lo: float, hi: float) -> FloatArray:
    """``np.clip(x, lo, hi)``, the same numbers at half the cost on these small arrays."""
    out: FloatArray = np.minimum(np.maximum(x, lo), hi)
    return out


def apply_limits(
    u: npt.ArrayLike,
    phi_c: npt.ArrayLike,
    theta_c: npt.ArrayLike,
    dt_s: float,
    vehicle: VehicleParams,
) -> AttitudeCommand:
    """Turn the raw MPC output into a limited attitude command (Table 3.1).

    1. clamp the commanded rates to ``rate_max`` (90 deg/s);
    2. integrate them over ``dt_s`` into ``phi_c``, ``theta_c`` (eq. 2.12);
    3. clamp each angle to ``tilt_max`` (45 deg), then scale both together so the total
       lean ``acos(cos phi cos theta)`` is at most ``tilt_max`` (docs/MODEL.md: separate
       clamps allow ~55 deg of lean; autopilots limit the total);
    4. thrust: clamp ``T_d`` to the limits, add the **1/cos(tilt) feed-forward**
       ``T = (1 + T_d) / (cos phi cos theta) - 1`` so the vertical component of thrust is
       the one the linear model asked for (a departure from the paper, whose model ignores
       the loss of lift when tilted), and clamp again to ``[thrust_min, thrust_max]``.

    Parameters
    ----------
    u : array_like, shape (..., 3)
    phi_c, theta_c : array_like, shape (...)
        The previous commanded angles (the controller's memory).
    dt_s : float
    vehicle : VehicleParams

    Returns
    -------
    AttitudeCommand with arrays of shape (...) (0-d arrays for a single command).
    """
    uu = np.asarray(u, dtype=np.float64)
    if uu.shape[-1:] != (NU,):
        raise ValueError(f"u must have last dimension {NU}, got shape {uu.shape}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    rmax = vehicle.rate_max_rad_s
    amax = vehicle.tilt_max_rad
    t_lo, t_hi = vehicle.thrust_min, vehicle.thrust_max
    rates = _clip(uu[..., :2], -rmax, rmax)
    phi = _clip(np.asarray(phi_c, dtype=np.float64) + dt_s * rates[..., U_PHI_RATE], -amax, amax)
    theta = _clip(
        np.asarray(theta_c, dtype=np.float64) + dt_s * rates[..., U_THETA_RATE], -amax, amax
    )
    phi, theta = _limit_lean(phi, theta, amax)
    t_d = _clip(uu[..., U_THRUST], t_lo, t_hi)
    thrust = _clip((1.0 + t_d) / (np.cos(phi) * np.cos(theta)) - 1.0, t_lo, t_hi)
    return AttitudeCommand(phi_rad=phi, theta_rad=theta, thrust=thrust)


def vertical_thrust(cmd: AttitudeCommand) -> FloatArray:
    """The model-frame thrust a command produces: ``(1 + T) cos phi cos theta - 1``.

    This undoes the feed-forward of :func:`apply_limits` and is what the linear model's
    ``T`` state responds to.
    """
    return np.asarray(
        (1.0 + np.asarray(cmd.thrust)) * np.cos(cmd.phi_rad) * np.cos(cmd.theta_rad) - 1.0,
        dtype=np.float64,
    )


__all__ = [
    "AttitudeCommand",
    "MpcTables",
    "apply_limits",
    "build_mpc",
    "lean_rad",
    "mpc_gain",
    "mpc_gain_step",
    "output_weights",
    "prediction_matrices",
    "vertical_thrust",
]
