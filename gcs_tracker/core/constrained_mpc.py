"""Constrained MPC: the cost of eq. 2.22 under the vehicle's limits, solved by DAQP. (batch)

The default controller (``mpc_mode = "qp"``); the paper's unconstrained gain (eq. 2.27,
:func:`gcs_tracker.core.mpc.mpc_gain_step`) stays selectable as ``"gain"``. Same condensed
prediction (eq. 2.23-2.25), weights and altitude bands; the differences are the
constraints and a coarser input sequence.

Move blocking. The ``K`` inputs of the horizon are held constant over blocks of
``1, 1, 2, 2, 4, 5, 5, 10, 10, 10`` steps (``K = 50``; :func:`block_lengths` for other
``K``), so the QP has ``3 x 10`` unknowns instead of 150: ``[u] = T v`` with the 0/1
expansion matrix ``T``. The first block is one step, so the applied input is the
optimum's first entry. Without active constraints the law is linear; its closed loop
has the same spectral radius as eq. 2.27's to three decimals in every band
(``tests/test_constrained_mpc.py`` checks every band of both cameras).

QP (``0.5 v' H v + f' v`` with ``H = T' (kcab' Q kcab + R) T`` and
``f = -T' kcab' Q ([Y~] - kca x_k)``), subject to

- rates: ``|phidot_c|, |thetadot_c| <= rate_max`` per block (simple bounds);
- thrust: ``thrust_min <= T_d <= (1 + thrust_max) cos(lean_max) - 1``, the vertical thrust
  still available at the full lean once :func:`apply_limits` adds the 1/cos feed-forward;
- lean: at every block end the predicted commanded angles
  ``phi_c(k+i) = phi_c(k) + dt sum_{j<i} phidot_c(k+j)`` (eq. 2.12) lie in the octagon whose
  vertices are on the exact boundary ``acos(cos phi cos theta) = lean_max`` at 0, 45, 90 ...
  deg: the set is convex, so the octagon is an inner approximation, and its on-axis
  vertices also bound each angle (the per-axis limit); ``lean_max`` is
  ``VehicleParams.lean_qp_rad`` (38 deg, capped at ``tilt_max``), below the 45 deg that
  :func:`apply_limits` enforces, so the attitude loop's overshoot stays under 40 deg;
- altitude: at every block end the predicted altitude lies in ``[z_min, z_max]`` (state
  constraints, soft: DAQP relaxes them only when no input can meet them, e.g. a vehicle
  already above the ceiling).

DAQP (dual active set for small dense QPs) solves each run's QP. Each run keeps one DAQP
workspace per band it has flown in (``H`` factorised once); a step updates ``f`` and the
bounds and starts from the working set of the previous solve (warm start). A solve
that fails falls back to the gain step for that run and is counted in ``n_fallbacks``.
Measured against OSQP, proxsuite and piqp on the same QP: docs/MODEL.md ("Constraints").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import daqp
import numpy as np
import numpy.typing as npt

from gcs_tracker.core.mpc import MpcTables, mpc_gain_step
from gcs_tracker.core.params import AltitudeParams, VehicleParams
from gcs_tracker.core.vehicle_model import (
    NU,
    NX,
    PHI_C,
    THETA_C,
    U_PHI_RATE,
    U_THETA_RATE,
    band_index,
)

FloatArray = npt.NDArray[np.float64]

#: block lengths (steps) of the input sequence, then blocks of 10 steps to the horizon
BLOCK_PATTERN = (1, 1, 2, 2, 4, 5, 5)
BLOCK_TAIL = 10
#: DAQP's constraint type (its ``sense``) of a soft constraint
_SOFT = 8
#: the output row of the altitude in a step of [Y] (both cameras: x, y, z, ...)
_Z_ROW = 2


def block_lengths(n_steps: int) -> tuple[int, ...]:
    """The blocks of constant input over ``n_steps`` (:data:`BLOCK_PATTERN`, then 10s)."""
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    out: list[int] = []
    while sum(out) < n_steps:
        i = len(out)
        step = BLOCK_PATTERN[i] if i < len(BLOCK_PATTERN) else BLOCK_TAIL
        out.append(min(step, n_steps - sum(out)))
    return tuple(out)


def expansion_matrix(lengths: tuple[int, ...]) -> FloatArray:
    """``T`` with ``[u] = T v``: block ``j``'s three inputs repeated over its steps."""
    n_steps = sum(lengths)
    t = np.zeros((n_steps * NU, len(lengths) * NU))
    k = 0
    for j, n in enumerate(lengths):
        for i in range(k, k + n):
            t[i * NU : (i + 1) * NU, j * NU : (j + 1) * NU] = np.eye(NU)
        k += n
    return t


def lean_octagon(lean_max_rad: float) -> tuple[FloatArray, float]:
    """Normals (4, 2) and offset ``h`` of the octagon ``|n_d . (phi, theta)| <= h``.

    Its vertices lie on ``acos(cos phi cos theta) = lean_max_rad`` at 0, 45, ..., 315 deg.
    """
    if not 0.0 < lean_max_rad < math.pi / 2:
        raise ValueError(f"lean_max_rad must be in (0, pi/2), got {lean_max_rad!r}")
    # on the diagonal cos^2(r / sqrt 2) = cos(lean_max); on the axes r = lean_max
    r_diag = math.sqrt(2.0) * math.acos(math.sqrt(math.cos(lean_max_rad)))
    verts = []
    for k in range(5):
        a = k * math.pi / 4
        r = r_diag if k % 2 else lean_max_rad
        verts.append(np.array([r * math.cos(a), r * math.sin(a)]))
    normals = np.empty((4, 2))
    for k in range(4):
        e = verts[k + 1] - verts[k]
        n = np.array([e[1], -e[0]])
        normals[k] = n / np.linalg.norm(n)
    h = float(normals[0] @ verts[0])
    return normals, h


@dataclass(frozen=True)
class ConstrainedTables:
    """Per-band QP data (``nv = 3 x blocks``; ``m`` general constraint rows).

    Attributes
    ----------
    lengths : tuple of int
    hess : ndarray, shape (nb, nv, nv)
    grad_y, grad_x : ndarray, shape (nb, nv, K*ny) and (nb, nv, 11)
        ``f = grad_x x_k - grad_y [Y~]``.
    a_con : ndarray, shape (nb, m, nv)
        Lean rows (4 normals x blocks), then altitude rows (blocks).
    con_x : ndarray, shape (nb, m, 11)
        The rows' dependence on ``x_k`` (moved to the bounds).
    con_lo, con_hi : ndarray, shape (m,)
        Bounds before the ``x_k`` term.
    v_lo, v_hi : ndarray, shape (nv,)
        Simple bounds (rates, thrust).
    first_gain : ndarray, shape (nb, 3, K*ny)
        The unconstrained law's ``[u]_0 = first_gain [Y~] - first_gain_x x_k``.
    first_gain_x : ndarray, shape (nb, 3, 11)
    lean_normals : ndarray, shape (4 x blocks, 2)
        The octagon normal of each lean row.
    """

    lengths: tuple[int, ...]
    hess: FloatArray
    grad_y: FloatArray
    grad_x: FloatArray
    a_con: FloatArray
    con_x: FloatArray
    con_lo: FloatArray
    con_hi: FloatArray
    v_lo: FloatArray
    v_hi: FloatArray
    first_gain: FloatArray
    first_gain_x: FloatArray
    lean_normals: FloatArray

    @property
    def n_lean_rows(self) -> int:
        return 4 * len(self.lengths)


def build_constrained(
    tables: MpcTables, vehicle: VehicleParams, altitude: AltitudeParams
) -> ConstrainedTables:
    """The QP of every altitude band (module docstring)."""
    lengths = block_lengths(tables.n_steps)
    n_blk = len(lengths)
    t_exp = expansion_matrix(lengths)
    nv = n_blk * NU
    ends = np.cumsum(lengths)  # step index (1-based) of each block end
    integ = np.tril(np.ones((n_blk, n_blk))) * (np.asarray(lengths) * tables.dt_s)[None, :]
    l_phi, l_theta = np.zeros((n_blk, nv)), np.zeros((n_blk, nv))
    l_phi[:, U_PHI_RATE::NU], l_theta[:, U_THETA_RATE::NU] = integ, integ
    normals, h = lean_octagon(vehicle.lean_qp_rad)
    a_lean = np.vstack([n[0] * l_phi + n[1] * l_theta for n in normals])
    x_lean = np.zeros((4 * n_blk, NX))
    x_lean[:, PHI_C] = np.repeat(normals[:, 0], n_blk)
    x_lean[:, THETA_C] = np.repeat(normals[:, 1], n_blk)
    z_rows = (ends - 1) * tables.ny + _Z_ROW
    nb = tables.n_bands
    hess = np.empty((nb, nv, nv))
    grad_y = np.empty((nb, nv, tables.n_steps * tables.ny))
    a_con = np.empty((nb, 5 * n_blk, nv))
    con_x = np.empty((nb, 5 * n_blk, NX))
    for b in range(nb):
        kcab_t = tables.kcab[b] @ t_exp
        kq = kcab_t.T * tables.q_diag
        hess[b] = kq @ kcab_t + t_exp.T @ (tables.r_diag[:, None] * t_exp)
        grad_y[b] = kq
        a_con[b] = np.vstack([a_lean, kcab_t[z_rows]])
        con_x[b] = np.vstack([x_lean, tables.kca[b][z_rows]])
    grad_x = np.einsum("bij,bjk->bik", grad_y, tables.kca)
    first = np.asarray(np.linalg.solve(hess, grad_y)[:, :NU], dtype=np.float64)
    v = vehicle
    t_top = (1.0 + v.thrust_max) * math.cos(v.lean_qp_rad) - 1.0
    return ConstrainedTables(
        lengths=lengths,
        hess=hess,
        grad_y=grad_y,
        grad_x=grad_x,
        a_con=a_con,
        con_x=con_x,
        con_lo=np.concatenate([np.full(4 * n_blk, -h), np.full(n_blk, altitude.z_min_m)]),
        con_hi=np.concatenate([np.full(4 * n_blk, h), np.full(n_blk, altitude.z_max_m)]),
        v_lo=np.tile([-v.rate_max_rad_s, -v.rate_max_rad_s, v.thrust_min], n_blk),
        v_hi=np.tile([v.rate_max_rad_s, v.rate_max_rad_s, t_top], n_blk),
        first_gain=first,
        first_gain_x=np.einsum("bij,bjk->bik", first, tables.kca),
        lean_normals=np.repeat(normals, n_blk, axis=0),
    )


class ConstrainedMpc:
    """The constrained MPC of ``B`` runs, one DAQP solve per run and step (module docstring).

    Parameters
    ----------
    tables : MpcTables
    vehicle : VehicleParams
    altitude : AltitudeParams
    n_runs : int

    Attributes
    ----------
    n_fallbacks : ndarray of int, shape (B,)
        Steps at which DAQP returned no solution and the gain step was used.
    last_v : ndarray, shape (B, 3 x blocks)
        Each run's last optimal block sequence ``v`` (``[u] = T v``; zeros after a fallback).
    """

    def __init__(
        self, tables: MpcTables, vehicle: VehicleParams, altitude: AltitudeParams, n_runs: int
    ) -> None:
        self._tables = tables
        self.qp = build_constrained(tables, vehicle, altitude)
        nv, m = self.qp.hess.shape[1], self.qp.a_con.shape[1]
        self._sense = np.zeros(nv + m, dtype=np.int32)
        self._sense[nv + self.qp.n_lean_rows :] = _SOFT
        self._hi0 = np.concatenate([self.qp.v_hi, self.qp.con_hi])  # bounds before x_k
        self._lo0 = np.concatenate([self.qp.v_lo, self.qp.con_lo])
        self._n_runs = n_runs
        self._models: dict[tuple[int, int], Any] = {}  # (run, band) -> daqp.Model
        self.n_fallbacks = np.zeros(n_runs, dtype=np.int64)
        self.last_v = np.zeros((n_runs, nv))

    def _new_model(self, run: int, band: int, f: FloatArray, hi: FloatArray, lo: FloatArray) -> Any:
        """A DAQP workspace for one run's QP in one band (``H`` factorised once)."""
        model = daqp.Model()
        q = self.qp
        model.setup(q.hess[band], f, q.a_con[band], hi, lo, self._sense)
        self._models[(run, band)] = model
        return model

    def _qp_data(
        self, band: list[int], x: FloatArray, y: FloatArray, shift: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Every run's ``f`` (B, nv) and bounds (B, nv + m), in stacked products.

        The stacked products are the matrix-vector products of each run, as a loop over
        the runs computes them (the ``x_k`` terms with each run's band matrices gathered,
        the reference term one product per band); the simple bounds get a zero ``x_k`` term.
        """
        q = self.qp
        nv = q.v_hi.size
        n_b = x.shape[0]
        x_term = np.zeros((n_b, self._hi0.size))  # the rows' x_k term, moved to the bounds
        if n_b == 1:  # the live tracker's case: no stacking
            b = band[0]
            f = (q.grad_x[b] @ x[0] - q.grad_y[b] @ y[0])[None]
            x_term[0, nv:] = q.con_x[b] @ x[0]
        else:  # each run's own band matrices gathered; the reference products per band
            bands = np.asarray(band)
            xs = x[:, :, None]
            gx = np.matmul(q.grad_x[bands], xs)[..., 0]
            x_term[:, nv:] = np.matmul(q.con_x[bands], xs)[..., 0]
            gy = np.empty((n_b, nv))
            for b in set(band):
                runs = np.flatnonzero(bands == b)
                ys = y[:, :, None] if runs.size == n_b else y[runs, :, None]
                gy[runs] = np.matmul(q.grad_y[b], ys)[..., 0]
            f = gx - gy
        if shift is not None:  # lean rows on the true angles
            lean = np.matmul(q.lean_normals, shift[:, :, None])[..., 0]
            x_term[:, nv : nv + q.n_lean_rows] -= lean
        return f, self._hi0 - x_term, self._lo0 - x_term

    def solve(
        self,
        x_k: npt.ArrayLike,
        y_ref: npt.ArrayLike,
        z_m: npt.ArrayLike,
        angle_shift_rad: FloatArray | None = None,
    ) -> FloatArray:
        """First input of each run's constrained optimum.

        Parameters
        ----------
        x_k : array_like, shape (B, 11)
        y_ref : array_like, shape (B, K*ny)
        z_m : array_like, shape (B,)
            Selects each run's altitude band.
        angle_shift_rad : ndarray, shape (B, 2), optional
            How far the attitude of ``x_k`` is shifted from the true one (the offset-free
            state of :mod:`core.disturbance`): the lean limit applies to the true angles.

        Returns
        -------
        ndarray, shape (B, 3)
            ``[phidot_c, thetadot_c, T_d]`` (within the rate and thrust bounds).
        """
        t = self._tables
        x = np.asarray(x_k, dtype=np.float64)
        y = np.asarray(y_ref, dtype=np.float64)
        n_b = self._n_runs
        if x.shape != (n_b, NX) or y.shape != (n_b, t.n_steps * t.ny):
            raise ValueError(
                f"ConstrainedMpc.solve wants x_k ({n_b}, 11) and y_ref ({n_b}, "
                f"{t.n_steps * t.ny}), got {x.shape} and {y.shape}"
            )
        band = np.asarray(band_index(np.asarray(z_m, dtype=np.float64), t.edges)).tolist()
        f, hi, lo = self._qp_data(band, x, y, angle_shift_rad)
        # each run's workspace for its band keeps the last working set (warm start)
        v_all = np.zeros((n_b, self.last_v.shape[1]))
        flags = np.zeros(n_b)
        models = self._models
        for r, bi in enumerate(band):
            model = models.get((r, bi))
            if model is None:
                model = self._new_model(r, bi, f[r], hi[r], lo[r])
            else:
                model.update(f=f[r], bupper=hi[r], blower=lo[r])
            v, _, flag, _ = model.solve()
            flags[r] = flag
            if flag >= 1:  # a failed solve's v is not used
                v_all[r] = v
        failed = (flags < 1) | ~np.isfinite(v_all.sum(axis=1))
        u = v_all[:, :NU].copy()
        for r in np.flatnonzero(failed).tolist():
            bi = band[r]
            self.n_fallbacks[r] += 1
            del models[(r, bi)]  # set up afresh next time
            u[r] = mpc_gain_step(t, x[r], y[r], float(t.z_rep[bi]))
            v_all[r] = 0.0
        self.last_v = v_all
        return u


__all__ = [
    "ConstrainedMpc",
    "ConstrainedTables",
    "block_lengths",
    "build_constrained",
    "expansion_matrix",
    "lean_octagon",
]
