"""Box-constrained condensed MPC (the cost of eq. 2.22 under the vehicle's limits), by OSQP.

An improvement over the paper's unconstrained gain (eq. 2.27,
:func:`gcs_tracker.core.mpc.mpc_gain_step`): the same condensed prediction (eq. 2.23-2.25)
and weights, with the rate, thrust and angle limits as box constraints over the horizon.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp

from gcs_tracker.core.mpc import MpcTables, mpc_gain_step
from gcs_tracker.core.params import TrackerParams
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


class QpMpc:
    """Box-constrained condensed MPC solved with OSQP (an improvement over eq. 2.27).

    Minimises the same cost as eq. 2.22 (``0.5 u' H u + q' u`` with
    ``H = kcab' Q kcab + R`` and ``q = -kcab' Q ([Y~] - kca x_k)``) subject to, at every
    horizon step: ``|phidot_c|, |thetadot_c| <= rate_max``,
    ``thrust_min <= T_d <= thrust_max`` and ``|phi_c|, |theta_c| <= tilt_max`` for the
    predicted commanded angles ``phi_c(k+i) = phi_c(k) + dt sum_{j<=i} phidot_c(k+j)``
    (eq. 2.12 integrated exactly). The total-lean limit is nonlinear and is left to
    :func:`apply_limits`.

    One OSQP problem per altitude band is set up lazily and kept: the Hessian and the
    constraint matrix never change, so the factorisation is reused; per step only ``q``
    and the angle bounds are updated and the solver is warm-started from the previous
    solution shifted by one step. If OSQP does not return a solution the unconstrained
    gain step is used instead and ``n_fallbacks`` is incremented.

    Parameters
    ----------
    tables : MpcTables
    params : TrackerParams
        Vehicle limits.
    eps : float
        OSQP absolute and relative tolerance.
    """

    def __init__(self, tables: MpcTables, params: TrackerParams, eps: float = 1e-7) -> None:
        self._tables = tables
        self._vehicle = params.vehicle
        self._eps = eps
        k = tables.n_steps
        nv = k * NU
        self._nv = nv
        dt = tables.dt_s
        tril = np.tril(np.ones((k, k))) * dt
        integ = np.zeros((2 * k, nv))
        integ[:k, U_PHI_RATE::NU] = tril  # phi_c(k+i) - phi_c(k)
        integ[k:, U_THETA_RATE::NU] = tril  # theta_c(k+i) - theta_c(k)
        self._a_con = sp.csc_matrix(np.vstack([np.eye(nv), integ]))
        v = params.vehicle
        self._u_lo = np.tile([-v.rate_max_rad_s, -v.rate_max_rad_s, v.thrust_min], k)
        self._u_hi = np.tile([v.rate_max_rad_s, v.rate_max_rad_s, v.thrust_max], k)
        self._solvers: dict[int, Any] = {}
        self._last_u: FloatArray | None = None
        self.n_fallbacks = 0

    def _solver(self, band: int) -> Any:
        solver = self._solvers.get(band)
        if solver is None:
            t = self._tables
            kq = t.kcab[band].T * t.q_diag
            hess = kq @ t.kcab[band] + np.diag(t.r_diag)
            solver = osqp.OSQP()
            solver.setup(
                sp.triu(sp.csc_matrix(hess), format="csc"),
                np.zeros(self._nv),
                self._a_con,
                np.concatenate([self._u_lo, np.full(2 * t.n_steps, -1.0)]),
                np.concatenate([self._u_hi, np.full(2 * t.n_steps, 1.0)]),
                verbose=False,
                eps_abs=self._eps,
                eps_rel=self._eps,
                polishing=False,
                max_iter=10000,
                warm_starting=True,
            )
            self._solvers[band] = solver
        return solver

    def solve(self, x_k: npt.ArrayLike, y_ref: npt.ArrayLike, z_m: float) -> FloatArray:
        """First control of the constrained optimum, shape (3,).

        Parameters
        ----------
        x_k : array_like, shape (11,)
        y_ref : array_like, shape (K*ny,)
        z_m : float
            Selects the altitude band.
        """
        t = self._tables
        x = np.asarray(x_k, dtype=np.float64)
        y = np.asarray(y_ref, dtype=np.float64)
        if x.shape != (NX,) or y.shape != (t.n_steps * t.ny,):
            raise ValueError(
                f"QpMpc.solve wants x_k (11,) and y_ref ({t.n_steps * t.ny},), "
                f"got {x.shape} and {y.shape}"
            )
        band = band_index(float(z_m), t.edges)
        solver = self._solver(band)
        amax = self._vehicle.tilt_max_rad
        k = t.n_steps
        phi0 = float(np.clip(x[PHI_C], -amax, amax))
        theta0 = float(np.clip(x[THETA_C], -amax, amax))
        q = -(t.kcab[band].T * t.q_diag) @ (y - t.kca[band] @ x)  # gradient of eq. 2.22 / 2
        lo = np.concatenate([self._u_lo, np.full(k, -amax - phi0), np.full(k, -amax - theta0)])
        hi = np.concatenate([self._u_hi, np.full(k, amax - phi0), np.full(k, amax - theta0)])
        solver.update(q=q, l=lo, u=hi)
        if self._last_u is not None:
            shifted = np.concatenate([self._last_u[NU:], self._last_u[-NU:]])
            solver.warm_start(x=shifted)
        res = solver.solve(raise_error=False)  # a failed solve falls back below, counted
        ok = res.info.status_val in (
            osqp.SolverStatus.OSQP_SOLVED,
            osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
        )
        if not ok or res.x is None or not np.all(np.isfinite(res.x)):
            self.n_fallbacks += 1
            self._last_u = None
            return mpc_gain_step(t, x, y, float(z_m))
        self._last_u = np.asarray(res.x, dtype=np.float64)
        return np.asarray(self._last_u[:NU], dtype=np.float64).copy()


__all__ = ["QpMpc"]
