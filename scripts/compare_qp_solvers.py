"""Time QP solvers on the constrained MPC's own problems (core/constrained_mpc.py).

The problems are those the controller solves in a closed loop on the linear model: a
300 m / 200 m sideways step at 80 m with a body-fixed camera (lean, rate and thrust
constraints active for seconds, then none), 300 steps. Each solver gets the same
sequence, warm started where it can be; the figures are the median per step and the
largest deviation of the first input from DAQP's.

Usage (the extra solvers are not dependencies of the project)::

    pip install osqp proxsuite piqp
    python scripts/compare_qp_solvers.py

Measured on the shared 2-core machine (load about 6), median us per step, and the largest
deviation of the first input from DAQP's: DAQP (daqp.Model, warm) 11; OSQP eps 1e-7
(polished, warm) 640, 7e-6; OSQP eps 1e-4 180, 5e-2; proxsuite dense (warm, eps 1e-8) 730,
1e-2; piqp dense (set up per step) 380, 5e-5. The soft altitude rows are hard constraints
for the other solvers (they are not active in this sequence).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from gcs_tracker.core.constrained_mpc import ConstrainedMpc
from gcs_tracker.core.mpc import apply_limits, build_mpc, vertical_thrust
from gcs_tracker.core.params import CameraParams, TrackerParams
from gcs_tracker.core.vehicle_model import NU, NX, PHI_C, THETA_C, Z, band_index

Problem = tuple[int, np.ndarray, np.ndarray, np.ndarray]  # band, f, lower, upper


def problems(n_steps: int = 300) -> tuple[ConstrainedMpc, list[Problem], list[np.ndarray]]:
    params = TrackerParams(camera=CameraParams(gimbaled=False))
    tables = build_mpc(params)
    mpc = ConstrainedMpc(tables, params.vehicle, params.altitude, 1)
    q = mpc.qp
    x = np.zeros(NX)
    x[Z] = 80.0
    y = np.tile([300.0, -200.0, 80.0, 0.0, 0.0, 300.0, -200.0], tables.n_steps)
    out: list[Problem] = []
    firsts = []
    for _ in range(n_steps):
        b = int(band_index(float(x[Z]), tables.edges))
        f = q.grad_x[b] @ x - q.grad_y[b] @ y
        shift = q.con_x[b] @ x
        lo = np.concatenate([q.v_lo, q.con_lo - shift])
        hi = np.concatenate([q.v_hi, q.con_hi - shift])
        out.append((b, f, lo, hi))
        u = mpc.solve(x[None], y[None], [x[Z]])[0]
        firsts.append(u)
        cmd = apply_limits(u, x[PHI_C], x[THETA_C], tables.dt_s, params.vehicle)
        u_eff = np.array(
            [
                (float(cmd.phi_rad) - x[PHI_C]) / tables.dt_s,
                (float(cmd.theta_rad) - x[THETA_C]) / tables.dt_s,
                float(vertical_thrust(cmd)),
            ]
        )
        x = tables.ad @ x + tables.bd @ u_eff
    return mpc, out, firsts


def timed(name: str, solve: Callable[[Problem], np.ndarray], seq: list[Problem], ref) -> None:  # type: ignore[no-untyped-def]
    times, dev = [], 0.0
    for p, r in zip(seq, ref, strict=True):
        t0 = time.perf_counter()
        v = solve(p)
        times.append(time.perf_counter() - t0)
        dev = max(dev, float(np.abs(v[:NU] - r).max()))
    print(f"{name:28s} median {statistics.median(times) * 1e6:8.1f} us, max |du0| {dev:.2e}")


def main() -> None:
    mpc, seq, ref = problems()
    q = mpc.qp
    nv = q.hess.shape[1]
    import daqp

    models: dict[int, object] = {}

    def daqp_solve(p: Problem) -> np.ndarray:
        b, f, lo, hi = p
        m = models.get(b)
        if m is None:
            m = daqp.Model()
            m.setup(q.hess[b], f, q.a_con[b], hi, lo, mpc._sense)  # type: ignore[attr-defined]
            models[b] = m
        else:
            m.update(f=f, bupper=hi, blower=lo)  # type: ignore[attr-defined]
        return np.asarray(m.solve()[0])  # type: ignore[attr-defined]

    timed("daqp (Model, warm)", daqp_solve, seq, ref)
    try:
        import osqp
        import scipy.sparse as sp
    except ImportError:
        print("osqp not installed")
    else:
        for eps in (1e-7, 1e-4):
            solvers: dict[int, object] = {}

            def osqp_solve(p: Problem, eps: float = eps, solvers: dict = solvers) -> np.ndarray:  # type: ignore[type-arg]
                b, f, lo, hi = p
                s = solvers.get(b)
                if s is None:
                    s = osqp.OSQP()
                    a = sp.csc_matrix(np.vstack([np.eye(nv), q.a_con[b]]))
                    s.setup(sp.triu(sp.csc_matrix(q.hess[b]), format="csc"), f, a, lo, hi,
                            verbose=False, eps_abs=eps, eps_rel=eps, polishing=eps < 1e-5,
                            warm_starting=True, max_iter=20000)  # fmt: skip
                    solvers[b] = s
                else:
                    s.update(q=f, l=lo, u=hi)
                return np.asarray(s.solve().x)

            timed(f"osqp eps {eps:g}", osqp_solve, seq, ref)
    try:
        import proxsuite
    except ImportError:
        print("proxsuite not installed")
    else:
        qps: dict[int, object] = {}

        def prox_solve(p: Problem) -> np.ndarray:
            b, f, lo, hi = p
            s = qps.get(b)
            c = np.vstack([np.eye(nv), q.a_con[b]])
            if s is None:
                s = proxsuite.proxqp.dense.QP(nv, 0, c.shape[0])
                s.settings.eps_abs = 1e-8
                s.init(q.hess[b], f, None, None, c, lo, hi)
                qps[b] = s
            else:
                s.update(g=f, l=lo, u=hi)
            s.solve()
            return np.asarray(s.results.x).copy()

        timed("proxsuite dense (warm)", prox_solve, seq, ref)
    try:
        import piqp
    except ImportError:
        print("piqp not installed")
    else:

        def piqp_solve(p: Problem) -> np.ndarray:
            b, f, lo, hi = p
            s = piqp.DenseSolver()
            s.settings.verbose = False
            s.setup(q.hess[b], f, None, None, q.a_con[b], lo[nv:], hi[nv:], lo[:nv], hi[:nv])
            s.solve()
            return np.asarray(s.result.x).copy()

        timed("piqp dense (cold)", piqp_solve, seq, ref)


if __name__ == "__main__":
    main()
