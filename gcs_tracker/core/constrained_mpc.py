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

Each step first computes every run's unconstrained optimum ``v* = -H^-1 f`` (the
precomputed ``H^-1 T' kcab' Q``, in stacked products) and checks it against every bound
and constraint row: a strictly convex QP whose unconstrained optimum is feasible has it
as its solution, so such a run needs no solver (in tracking, about 99 % of the runs'
steps). The other runs are solved by DAQP (dual active set for small dense QPs): each
keeps one DAQP workspace per band it has needed one in (``H`` factorised once); a solve
updates ``f`` and the bounds and starts from the working set of that workspace's last
solve (warm start). A run whose last solve had an active limit goes to DAQP again
without the check (limits stay active for many steps in a row); once DAQP's answer has
no active limit, the check applies again. A solve that fails falls back to the gain
step for that run and is counted in ``n_fallbacks``; ``n_solves`` counts the solves.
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
    gain_y, gain_x : ndarray, shape (nb, nv, K*ny) and (nb, nv, 11)
        The unconstrained optimum ``v* = gain_y [Y~] - gain_x x_k`` (``H^-1`` times
        ``grad_y`` and ``grad_x``).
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
    gain_y: FloatArray
    gain_x: FloatArray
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
    gain_y = np.asarray(np.linalg.solve(hess, grad_y), dtype=np.float64)
    gain_x = np.einsum("bij,bjk->bik", gain_y, tables.kca)
    first = np.ascontiguousarray(gain_y[:, :NU])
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
        gain_y=gain_y,
        gain_x=gain_x,
        first_gain=first,
        first_gain_x=np.ascontiguousarray(gain_x[:, :NU]),
        lean_normals=np.repeat(normals, n_blk, axis=0),
    )


def _stacked(mats: FloatArray, band: list[int], vecs: FloatArray) -> FloatArray:
    """Each run's ``mats[band[r]] @ vecs[r]``, shape (B, rows): one stacked product per band.

    A run's product is computed as it is for that run alone, whichever runs share its band.
    """
    distinct = set(band)
    if len(distinct) == 1:  # every run in one band (the live tracker's single run)
        return np.asarray(np.matmul(mats[band[0]], vecs[:, :, None])[..., 0], dtype=np.float64)
    bands = np.asarray(band)
    out = np.empty((len(band), mats.shape[1]))
    for b in distinct:
        runs = np.flatnonzero(bands == b)
        vs = vecs[:, :, None] if runs.size == len(band) else vecs[runs, :, None]
        out[runs] = np.matmul(mats[b], vs)[..., 0]
    return out


class ConstrainedMpc:
    """The constrained MPC of ``B`` runs: the unconstrained optimum where it is feasible,
    else one DAQP solve (module docstring).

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
    n_solves : ndarray of int, shape (B,)
        Steps at which the unconstrained optimum was infeasible and DAQP solved the QP.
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
        # one product: the x_k terms of v* and of f, then the bounds' (zero for the simple
        # bounds)
        q, zeros = self.qp, np.zeros((self.qp.hess.shape[0], nv, NX))
        self._x_mats = np.concatenate([q.gain_x, q.grad_x, zeros, q.con_x], axis=1)
        self._n_runs = n_runs
        self._models: dict[tuple[int, int], Any] = {}  # (run, band) -> daqp.Model
        self.n_fallbacks = np.zeros(n_runs, dtype=np.int64)
        self.n_solves = np.zeros(n_runs, dtype=np.int64)
        self._active = np.zeros(n_runs, dtype=np.bool_)  # a limit active at the last solve
        self._n_active = 0
        self.last_v = np.zeros((n_runs, nv))

    def _new_model(self, run: int, band: int, f: FloatArray, hi: FloatArray, lo: FloatArray) -> Any:
        """A DAQP workspace for one run's QP in one band (``H`` factorised once)."""
        model = daqp.Model()
        q = self.qp
        model.setup(q.hess[band], f, q.a_con[band], hi, lo, self._sense)
        self._models[(run, band)] = model
        return model

    def _x_terms(
        self, band: list[int], x: FloatArray, shift: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Every run's ``x_k`` products (B, 2 nv) (``gain_x x_k``, ``grad_x x_k``) and bounds.

        The bounds (B, nv + m) are those of ``[v; A v]``: the rows' ``x_k`` term (and the
        shift of the lean rows to the true angles) moved to them; the simple bounds have none.
        """
        q = self.qp
        nv = q.v_hi.size
        xv = _stacked(self._x_mats, band, x)
        x_term = xv[:, 2 * nv :]
        if shift is not None:  # lean rows on the true angles
            lean = np.matmul(q.lean_normals, shift[:, :, None])[..., 0]
            x_term[:, nv : nv + q.n_lean_rows] -= lean
        return xv[:, : 2 * nv], self._hi0 - x_term, self._lo0 - x_term

    def _set_active(self, run: int, active: bool) -> None:
        if bool(self._active[run]) != active:
            self._active[run] = active
            self._n_active += 1 if active else -1

    def _solve_qp(self, run: int, bi: int, f: FloatArray, hi: FloatArray, lo: FloatArray) -> Any:
        """DAQP's ``(v, exitflag)`` for one run's QP, from its band's workspace (warm)."""
        model = self._models.get((run, bi))
        if model is None:
            model = self._new_model(run, bi, f, hi, lo)
        else:
            model.update(f=f, bupper=hi, blower=lo)
        self.n_solves[run] += 1
        v, _, flag, info = model.solve()
        self._set_active(run, flag >= 1 and bool(info["lam"].any()))
        return v, flag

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
        q = self.qp
        nv = q.v_hi.size
        xv, hi, lo = self._x_terms(band, x, angle_shift_rad)
        if self._n_active == n_b:  # a limit active in every run's last solve: DAQP again
            need = list(range(n_b))
            v_all = np.zeros((n_b, nv))
        else:  # v*, and the runs where it breaks a limit or a limit was active last time
            v_all = _stacked(q.gain_y, band, y) - xv[:, :nv]
            rows = np.concatenate([v_all, _stacked(q.a_con, band, v_all)], axis=1)
            solver = ~((rows <= hi) & (rows >= lo)).all(axis=1)  # True for a NaN
            if self._n_active:
                solver |= self._active
            need = np.flatnonzero(solver).tolist()
        failed = []  # a feasible v* is finite: only a solved run can fail
        if need:  # each run's gradient f = grad_x x_k - grad_y [Y~], as for that run alone
            ys = y if len(need) == n_b else y[need]
            f = xv[need, nv:] - _stacked(q.grad_y, [band[r] for r in need], ys)
            for i, r in enumerate(need):
                v, flag = self._solve_qp(r, band[r], f[i], hi[r], lo[r])
                if flag >= 1 and np.isfinite(v).all():
                    v_all[r] = v
                else:  # a failed solve's v is not used
                    failed.append(r)
                    self._set_active(r, False)
        u = v_all[:, :NU].copy()
        for r in failed:
            bi = band[r]
            self.n_fallbacks[r] += 1
            self._models.pop((r, bi), None)  # set up afresh next time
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
