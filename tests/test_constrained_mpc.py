"""The constrained MPC (core/constrained_mpc.py): blocking, the lean octagon, stability of
every band, equality with the blocked least squares, and every constraint on big steps."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_mpc import _closed_loop, _params, _ref, _tables

from gcs_tracker.core.constrained_mpc import (
    ConstrainedMpc,
    block_lengths,
    build_constrained,
    expansion_matrix,
    lean_octagon,
)
from gcs_tracker.core.mpc import MpcTables, lean_rad, mpc_gain_step
from gcs_tracker.core.params import AltitudeParams, VehicleParams
from gcs_tracker.core.vehicle_model import NU, NX, PHI_C, THETA_C, VZ, X, Y, Z

VEH = VehicleParams()
LEAN = VEH.lean_qp_rad


def _mpc(gimbaled: bool, z_max_m: float = 200.0, n_runs: int = 1) -> ConstrainedMpc:
    p = _params(gimbaled, z_max_m)
    return ConstrainedMpc(_tables(gimbaled, z_max_m), p.vehicle, p.altitude, n_runs)


def test_blocks_cover_the_horizon_first_block_one_step() -> None:
    assert block_lengths(50) == (1, 1, 2, 2, 4, 5, 5, 10, 10, 10)
    for k in (1, 3, 10, 17, 80):
        lengths = block_lengths(k)
        assert sum(lengths) == k and lengths[0] == 1
    t = expansion_matrix((1, 2))
    v = np.arange(6.0)
    np.testing.assert_array_equal(t @ v, [0, 1, 2, 3, 4, 5, 3, 4, 5])
    with pytest.raises(ValueError):
        block_lengths(0)


@settings(max_examples=300, deadline=None)
@given(phi=st.floats(-1.0, 1.0), theta=st.floats(-1.0, 1.0))
def test_octagon_is_inside_the_lean_limit_and_touches_it(phi: float, theta: float) -> None:
    normals, h = lean_octagon(LEAN)
    inside = bool(np.all(np.abs(normals @ [phi, theta]) <= h))
    if inside:
        assert float(lean_rad(phi, theta)) <= LEAN + 1e-9
        assert abs(phi) <= LEAN + 1e-9 and abs(theta) <= LEAN + 1e-9
    # the vertices: on the axes and the diagonals, on the boundary
    for a in np.arange(8) * math.pi / 4:
        d = np.array([math.cos(a), math.sin(a)])
        r = h / np.max(np.abs(normals @ d))
        assert float(lean_rad(*(r * d))) == pytest.approx(LEAN, abs=1e-9)


@pytest.mark.parametrize("gimbaled", [True, False])
@pytest.mark.parametrize("z_max_m", [100.0, 200.0, 500.0, 1000.0])
def test_every_band_is_stable_and_close_to_the_gain(gimbaled: bool, z_max_m: float) -> None:
    t = _tables(gimbaled, z_max_m)
    q = build_constrained(t, VEH, AltitudeParams(z_max_m=z_max_m))
    for b in range(t.n_bands):
        rho = max(abs(np.linalg.eigvals(t.ad - t.bd @ q.first_gain_x[b])))
        rho_gain = max(abs(np.linalg.eigvals(t.ad - t.bd @ t.k_min_kca[b])))
        assert rho < 0.995, (gimbaled, z_max_m, b, rho)
        assert rho == pytest.approx(rho_gain, abs=2e-3)


@pytest.mark.parametrize("gimbaled", [True, False])
def test_equals_the_blocked_least_squares_when_no_constraint_is_active(gimbaled: bool) -> None:
    t = _tables(gimbaled)
    mpc = _mpc(gimbaled)
    x = np.zeros(NX)
    x[Z], x[X], x[PHI_C] = 60.0, 1.0, 0.01
    y = _ref(t, 3.0, -2.0, 62.0)
    u = mpc.solve(x[None], y[None], [60.0])[0]
    b = int(np.searchsorted(t.edges, 60.0, side="right") - 1)
    t_exp = expansion_matrix(block_lengths(t.n_steps))
    sq, sr = np.sqrt(t.q_diag), np.sqrt(t.r_diag)
    lhs = np.vstack([sq[:, None] * (t.kcab[b] @ t_exp), sr[:, None] * t_exp])
    rhs = np.concatenate([sq * (y - t.kca[b] @ x), np.zeros(len(sr))])
    v_star, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    np.testing.assert_allclose(u, v_star[:NU], rtol=1e-6, atol=1e-9)
    assert np.allclose(u, mpc_gain_step(t, x, y, 60.0), rtol=0.05, atol=1e-3)
    assert mpc.n_fallbacks[0] == 0


def _check_sequence(t: MpcTables, mpc: ConstrainedMpc, x: np.ndarray, tol: float = 1e-6) -> None:
    """Every constraint along the run's optimal block sequence."""
    q = mpc.qp
    v = mpc.last_v[0].reshape(-1, NU)
    assert np.all(np.abs(v[:, :2]) <= VEH.rate_max_rad_s + tol)
    assert np.all(v[:, 2] >= VEH.thrust_min - tol)
    assert np.all(v[:, 2] <= (1 + VEH.thrust_max) * math.cos(LEAN) - 1 + tol)
    dur = np.asarray(q.lengths) * t.dt_s
    phi = x[PHI_C] + np.cumsum(v[:, 0] * dur)
    theta = x[THETA_C] + np.cumsum(v[:, 1] * dur)
    assert np.all(lean_rad(phi, theta) <= LEAN + tol)


def test_big_step_respects_rates_thrust_and_lean_where_the_gain_does_not() -> None:
    t = _tables(False)
    mpc = _mpc(False)
    x0 = np.zeros(NX)
    x0[Z] = 60.0
    y = _ref(t, 400.0, 300.0, 150.0)
    u = mpc.solve(x0[None], y[None], [60.0])[0]
    u_gain = mpc_gain_step(t, x0, y, 60.0)
    assert np.any(np.abs(u_gain[:2]) > VEH.rate_max_rad_s)  # the unconstrained one violates
    assert np.all(np.abs(u[:2]) <= VEH.rate_max_rad_s + 1e-9)
    _check_sequence(t, mpc, x0)
    v = mpc.last_v[0].reshape(-1, NU)
    dur = np.asarray(mpc.qp.lengths) * t.dt_s
    lean = lean_rad(np.cumsum(v[:, 0] * dur), np.cumsum(v[:, 1] * dur))
    assert lean.max() > 0.9 * LEAN  # it does use its authority


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(1.0, 300.0))
def test_every_solution_is_feasible(seed: int, scale: float) -> None:
    t = _tables(True)
    mpc = _shared()  # one solver across examples: warm starts from unrelated problems too
    rng = np.random.default_rng(seed)
    x = rng.normal(scale=[0.2, 0.2, 0.2, 20, 20, 5, 3, 3, 1, 0.2, 0.2])
    x[Z] += 60.0
    x[[PHI_C, THETA_C]] = np.clip(x[[PHI_C, THETA_C]], -0.45, 0.45)  # inside the octagon
    y = _ref(t, *rng.normal(scale=scale, size=2), 60.0 + rng.normal(scale=scale / 3))
    mpc.solve(x[None], y[None], x[None, Z])
    assert mpc.n_fallbacks[0] == 0
    _check_sequence(t, mpc, x)


@cache
def _shared() -> ConstrainedMpc:
    return _mpc(True)


@pytest.mark.parametrize("gimbaled", [True, False])
def test_the_ceiling_holds_where_the_gain_overshoots(gimbaled: bool) -> None:
    """Climbing at 6 m/s towards a plan at the 200 m ceiling."""
    t = _tables(gimbaled)
    x0 = np.zeros(NX)
    x0[Z], x0[VZ] = 150.0, 6.0
    mpc = _mpc(gimbaled)
    traj = _closed_loop(t, x0, (0.0, 0.0, 200.0), 300, qp=mpc)
    gain = _closed_loop(t, x0, (0.0, 0.0, 200.0), 300)
    assert gain[:, Z].max() > 200.5  # the paper's gain overshoots the ceiling
    assert traj[:, Z].max() <= 200.0 + 0.05
    assert abs(traj[-1, Z] - 200.0) < 0.5


def test_closed_loop_reaches_a_step_within_the_lean_limit() -> None:
    t = _tables(False)
    mpc = _mpc(False)
    x0 = np.zeros(NX)
    x0[Z] = 80.0
    traj = _closed_loop(t, x0, (300.0, -200.0, 80.0), 600, qp=mpc)
    assert abs(traj[-1, X] - 300.0) < 0.5 and abs(traj[-1, Y] + 200.0) < 0.5
    assert np.max(lean_rad(traj[:, PHI_C], traj[:, THETA_C])) <= LEAN + 1e-6
    assert mpc.n_fallbacks[0] == 0


def test_a_batch_equals_its_runs_alone() -> None:
    t = _tables(False)
    rng = np.random.default_rng(3)
    x = np.zeros((3, NX))
    x[:, Z] = [30.0, 90.0, 170.0]
    x[:, X:Z] = rng.normal(scale=80.0, size=(3, 2))
    y = np.stack([_ref(t, 0.0, 0.0, z) for z in (40.0, 100.0, 180.0)])
    batch = _mpc(False, n_runs=3).solve(x, y, x[:, Z])
    for r in range(3):
        alone = _mpc(False).solve(x[r : r + 1], y[r : r + 1], x[r : r + 1, Z])
        np.testing.assert_allclose(batch[r], alone[0], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="x_k"):
        _mpc(False, n_runs=2).solve(x, y, x[:, Z])


def test_runs_sharing_a_band_solve_as_they_would_alone() -> None:
    """The stacked products of runs in one band are each run's own: bit for bit, for runs
    that DAQP solves and for those whose unconstrained optimum is the answer."""
    t = _tables(False, 1000.0)
    rng = np.random.default_rng(11)
    z = np.array([95.0, 96.0, 300.0, 97.0, 310.0, 98.0])  # two bands shared, in any order
    x = np.zeros((z.size, NX))
    x[:, Z] = z
    x[:, X:Z] = rng.normal(scale=60.0, size=(z.size, 2))
    x[:, PHI_C], x[:, THETA_C] = rng.normal(scale=0.1, size=(2, z.size))
    y = np.stack([_ref(t, *rng.normal(scale=40.0, size=2), zz) for zz in z])
    shift = rng.normal(scale=0.05, size=(z.size, 2))
    for r in (1, 4):  # near their references: no limit reached, no solver
        x[r, X:Z], x[r, PHI_C], x[r, THETA_C] = 0.0, shift[r, 0], shift[r, 1]
        y[r] = _ref(t, 0.5, -0.5, z[r])
    batch_mpc = _mpc(False, 1000.0, n_runs=z.size)
    alone_mpcs = [_mpc(False, 1000.0) for _ in z]
    for k in range(3):  # warm starts too: each run keeps its own workspace
        yk = y + 5.0 * k
        batch = batch_mpc.solve(x, yk, z, shift)
        if k == 0:
            solves = batch_mpc.n_solves.copy()
        for r, alone_mpc in enumerate(alone_mpcs):
            alone = alone_mpc.solve(x[r : r + 1], yk[r : r + 1], z[r : r + 1], shift[r : r + 1])
            np.testing.assert_array_equal(batch[r], alone[0])
    assert solves[[1, 4]].tolist() == [0, 0] and np.all(np.delete(solves, [1, 4]) > 0), solves


def test_lean_limit_applies_to_the_true_angles_of_a_shifted_state() -> None:
    """With the offset-free state (attitude shifted by d/g), the true lean stays bounded."""
    t = _tables(True)
    mpc = _mpc(True)
    shift = np.array([[0.2, -0.1]])  # effective minus true angles
    x = np.zeros(NX)
    x[Z] = 60.0
    x[PHI_C], x[THETA_C] = shift[0]  # true commanded angles zero
    y = _ref(t, -500.0, 400.0, 60.0)  # a big step against the shift
    mpc.solve(x[None], y[None], [60.0], shift)
    v = mpc.last_v[0].reshape(-1, NU)
    dur = np.asarray(mpc.qp.lengths) * t.dt_s
    phi = np.cumsum(v[:, 0] * dur)  # true angles: the shift removed
    theta = np.cumsum(v[:, 1] * dur)
    assert np.all(lean_rad(phi, theta) <= LEAN + 1e-6)
    assert lean_rad(phi, theta).max() > 0.9 * LEAN


def test_a_failed_solve_falls_back_to_the_gain_for_that_run_alone() -> None:
    """A lean far outside the octagon cannot be brought back within a block at the rate
    limit: DAQP finds the hard lean rows infeasible, that run takes the gain step (counted,
    ``last_v`` zero, its workspace set up afresh); the other run is solved as alone."""
    gimbaled = False
    t = _tables(gimbaled)
    mpc, solo = _mpc(gimbaled, n_runs=2), _mpc(gimbaled)
    x = np.zeros((2, NX))
    x[:, Z] = 60.0
    x[0, PHI_C] = 1.4  # rad: beyond the 38 deg octagon by far more than a step's rate
    x[1, X] = 3.0
    y = np.stack([_ref(t, 3.0, -2.0, 62.0), _ref(t, -1.0, 2.0, 58.0)])
    for _ in range(2):  # the second solve sets the failed run's workspace up afresh
        u = mpc.solve(x, y, [60.0, 60.0])
        u1 = solo.solve(x[1:], y[1:], [60.0])
        b = int(np.searchsorted(t.edges, 60.0, side="right") - 1)
        np.testing.assert_array_equal(u[0], mpc_gain_step(t, x[0], y[0], float(t.z_rep[b])))
        np.testing.assert_array_equal(u[1], u1[0])
        np.testing.assert_array_equal(mpc.last_v[0], 0.0)
        np.testing.assert_array_equal(mpc.last_v[1], solo.last_v[0])
    assert mpc.n_fallbacks.tolist() == [2, 0] and solo.n_fallbacks.tolist() == [0]


def _broken_limits(t: MpcTables, x: np.ndarray, v: np.ndarray, z_max_m: float) -> set[str]:
    """The limits a block sequence ``v`` breaks, from the plant simulated over the horizon."""
    vb = v.reshape(-1, NU)
    lengths = block_lengths(t.n_steps)
    out = set()
    if np.any(np.abs(vb[:, :2]) > VEH.rate_max_rad_s):
        out.add("rate")
    top = (1 + VEH.thrust_max) * math.cos(LEAN) - 1
    if np.any(vb[:, 2] < VEH.thrust_min) or np.any(vb[:, 2] > top):
        out.add("thrust")
    dur = np.asarray(lengths) * t.dt_s
    angles = x[[PHI_C, THETA_C], None] + np.cumsum(vb[:, :2] * dur[:, None], axis=0).T
    normals, h = lean_octagon(LEAN)
    if np.any(np.abs(normals @ angles) > h):
        out.add("lean")
    u = (expansion_matrix(lengths) @ v).reshape(-1, NU)
    xs, z_m = x.copy(), []
    for u_k in u:
        xs = t.ad @ xs + t.bd @ u_k
        z_m.append(xs[Z])
    z_ends = np.asarray(z_m)[np.cumsum(lengths) - 1]
    if np.any(z_ends > z_max_m) or np.any(z_ends < AltitudeParams().z_min_m):
        out.add("altitude")
    return out


def test_the_solver_runs_exactly_when_the_unconstrained_optimum_breaks_a_limit() -> None:
    """Where the blocked least squares keeps every limit it is the answer and DAQP is not
    called; where it breaks any one limit (each family alone at least once), DAQP solves.
    Every case is a run of one batch at its first step (no limit active before)."""
    t = _tables(True)
    rng = np.random.default_rng(1)
    cases = []
    for _ in range(200):
        x = np.zeros(NX)
        x[Z], x[VZ] = rng.uniform(20.0, 199.0), rng.normal(scale=2.0)
        x[PHI_C], x[THETA_C] = rng.uniform(-0.55, 0.55, size=2)
        x[6:8] = rng.normal(scale=3.0, size=2)
        dx, dy = rng.normal(scale=rng.choice([1.0, 5.0, 20.0]), size=2)
        cases.append((x, _ref(t, dx, dy, x[Z] + rng.normal(scale=rng.choice([1.0, 10.0])))))
    for z, vz in [(195.0, 1.0), (198.0, 3.0)]:  # climbing into the ceiling
        x = np.zeros(NX)
        x[Z], x[VZ] = z, vz
        cases.append((x, _ref(t, 0.0, 0.0, 200.0)))
    t_exp = expansion_matrix(block_lengths(t.n_steps))
    sq, sr = np.sqrt(t.q_diag), np.sqrt(t.r_diag)
    xs, ys = np.stack([c[0] for c in cases]), np.stack([c[1] for c in cases])
    mpc = _mpc(True, n_runs=len(cases))
    mpc.solve(xs, ys, xs[:, Z])
    alone: set[str] = set()
    n_free = 0
    for r, (x, y) in enumerate(cases):
        b = int(np.searchsorted(t.edges, x[Z], side="right") - 1)
        lhs = np.vstack([sq[:, None] * (t.kcab[b] @ t_exp), sr[:, None] * t_exp])
        rhs = np.concatenate([sq * (y - t.kca[b] @ x), np.zeros(len(sr))])
        v_star, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
        broken = _broken_limits(t, x, v_star, 200.0)
        assert mpc.n_solves[r] == (1 if broken else 0), (r, broken)
        if not broken:
            n_free += 1
            np.testing.assert_allclose(mpc.last_v[r], v_star, rtol=1e-7, atol=1e-9)
        elif len(broken) == 1:
            alone |= broken
    assert alone == {"rate", "thrust", "lean", "altitude"} and n_free >= 10
    assert not mpc.n_fallbacks.any()


def test_every_row_takes_part_in_the_check() -> None:
    """Any one bound or constraint row narrowed to a sliver at its upper or its lower end
    sends the run to DAQP; untouched, the case needs no solve. After a solve with an active
    limit the next step goes to DAQP unchecked, and once DAQP's answer has no active limit
    the check applies again."""
    t = _tables(True)
    x = np.zeros(NX)
    x[Z], x[X] = 60.0, 1.0
    y = _ref(t, 1.5, -0.5, 60.5)
    mpc = _mpc(True)
    mpc.solve(x[None], y[None], [60.0])
    assert mpc.n_solves[0] == 0
    n_rows = mpc.qp.v_hi.size + mpc.qp.a_con.shape[1]
    hi0, lo0 = mpc._hi0, mpc._lo0
    for j in range(n_rows):
        for upper in (True, False):
            n_before, fb_before = int(mpc.n_solves[0]), int(mpc.n_fallbacks[0])
            mpc._hi0, mpc._lo0 = hi0.copy(), lo0.copy()
            if upper:
                mpc._hi0[j] = lo0[j] + 1e-9
            else:
                mpc._lo0[j] = hi0[j] - 1e-9
            mpc.solve(x[None], y[None], [60.0])
            assert mpc.n_solves[0] == n_before + 1, (j, upper)
            mpc._hi0, mpc._lo0 = hi0, lo0
            active = int(mpc.n_fallbacks[0] == fb_before)  # solved: the sliver is active
            mpc.solve(x[None], y[None], [60.0])  # unchecked if so; no limit active after
            assert mpc.n_solves[0] == n_before + 1 + active, (j, upper)
            mpc.solve(x[None], y[None], [60.0])  # checked again: no solve
            assert mpc.n_solves[0] == n_before + 1 + active, (j, upper)
