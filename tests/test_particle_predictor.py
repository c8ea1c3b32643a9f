"""Particle prediction (eq. 2.1-2.3) against independent numerical integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from gcs_tracker.core.panel_quadrature import horizon_panels
from gcs_tracker.core.params import HorizonParams
from gcs_tracker.core.particle_predictor import (
    course_rad,
    expected_positions,
    log1p_into,
    predict_particles,
    standard_draws,
)
from gcs_tracker.core.prediction_summary import predict_summary
from gcs_tracker.core.target_estimator import ParticleInputs
from gcs_tracker.errors import InputError

HORIZON = HorizonParams(horizon_s=5.0, dt_s=0.1)


def _inputs(rows: list[tuple[float, float, float, float]], t_fix: list[float], pos=None, std=None):
    n = len(rows)
    return ParticleInputs(
        pos_m=np.zeros((n, 2)) if pos is None else np.asarray(pos, float),
        t_fix_s=np.asarray(t_fix, float),
        mean=np.asarray(rows, float).reshape(n, 4),
        std=np.zeros((n, 4)) if std is None else np.asarray(std, float),
    )


def _ode_track(a_lat, a_lon, v0, psi0, pos, t_eval):
    """Independent high-resolution integration of xdot, ydot and psidot = a_lat / v."""

    def rhs(t, s):
        v = v0 + a_lon * t
        return [v * math.sin(s[2]), v * math.cos(s[2]), a_lat / v]

    sol = solve_ivp(
        rhs,
        (0.0, float(t_eval[-1])),
        [pos[0], pos[1], psi0],
        rtol=1e-10,
        atol=1e-10,
        dense_output=True,
        method="DOP853",
    )
    return sol.sol(t_eval)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-3.0, 3.0),
    st.one_of(st.just(0.0), st.floats(-1.0, 1.0), st.floats(-1e-7, 1e-7)),
    st.floats(0.5, 25.0),
    st.floats(0.0, 2 * math.pi),
)
def test_closed_form_course_matches_integrated_turn_rate(a_lat, a_lon, v0, psi0) -> None:
    t_end = 6.0
    assume(v0 + a_lon * t_end > 0.3)  # guards inactive: speed stays well above the floor
    t = np.linspace(0.0, t_end, 13)
    ref = _ode_track(a_lat, a_lon, v0, psi0, (0.0, 0.0), t)[2]
    np.testing.assert_allclose(course_rad(a_lat, a_lon, v0, psi0, t), ref, atol=1e-7)


def test_course_small_a_lon_limit_and_freeze() -> None:
    t = np.linspace(0, 5, 11)
    np.testing.assert_allclose(course_rad(0.4, 0.0, 2.0, 1.0, t), 1.0 + 0.4 * t / 2.0, atol=1e-9)
    # decelerating to a stop at t = 2: the course freezes once v < v_floor, stays finite
    psi = course_rad(0.5, -1.0, 2.0, 0.0, np.linspace(0, 10, 101), min_speed_m_s=0.05)
    assert np.all(np.isfinite(psi))
    assert np.all(psi[np.linspace(0, 10, 101) >= 1.95] == psi[-1])
    # frozen value is the closed form at v = v_floor: (a_lat / a_lon) ln(v_floor / v0)
    assert psi[-1] == pytest.approx(0.5 / -1.0 * math.log(0.05 / 2.0))


def test_log1p_from_log_is_float32_accurate() -> None:
    """The kernel's log1p (eq. 2.3) against float64, from the clamp just above -1 to
    large k t, and exact below half an ulp of 1 (the a_lon ~ 0 limit)."""
    rng = np.random.default_rng(7)
    x = np.concatenate(
        [
            rng.uniform(-1.0, 1.0, 20000),
            10.0 ** rng.uniform(-12.0, 4.0, 20000),
            -(10.0 ** rng.uniform(-12.0, -1e-7, 20000)),
            [np.nextafter(np.float32(-1.0), np.float32(0.0)), 0.0, 1e-30],
        ]
    ).astype(np.float32)
    x = x[x > -1.0]
    got = x.copy()
    log1p_into(got, np.empty_like(x), np.empty_like(x))
    ref = np.log1p(x.astype(np.float64))
    tiny = np.abs(x) < 2.0**-25
    np.testing.assert_array_equal(got[tiny], x[tiny])
    np.testing.assert_allclose(got, ref, rtol=8 * 2.0**-24, atol=0.0)


def test_zero_variance_reproduces_deterministic_tracks() -> None:
    rows = [
        (0.5, -0.3, 6.0, 0.3),  # turning and slowing
        (0.0, 0.0, 12.0, 4.0),  # straight, constant speed
        (-1.5, 0.8, 3.0, 2.0),  # turning and speeding up
        (0.2, 0.0, 1.0, 6.0),  # a_lon exactly 0 with a turn
    ]
    t_fix = [100.0, 99.27, 100.0, 98.6]  # fixes up to 1.4 s before t_now
    pos = [(10.0, 20.0), (-300.0, 150.0), (0.0, 0.0), (1000.0, -2000.0)]
    t_now = 100.0
    p = predict_particles(_inputs(rows, t_fix, pos), t_now, HORIZON, 4, np.random.default_rng(0))
    assert p.shape == (4, 4, HORIZON.n_points, 2) and p.dtype == np.float32
    for i, (a_lat, a_lon, v0, psi0) in enumerate(rows):
        t_eval = (t_now - t_fix[i]) + HORIZON.dt_s * np.arange(HORIZON.n_points)
        ref = _ode_track(a_lat, a_lon, v0, psi0, pos[i], t_eval)[:2].T
        np.testing.assert_array_equal(p[i, 0], p[i, 3])  # zero variance: identical
        # Lobatto panels (no kink here) and float32 positions: millimetres over 5 s
        np.testing.assert_allclose(p[i, 0], ref, atol=5e-3)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-2.0, 2.0),
    st.floats(-1.0, 1.0),
    st.floats(1.0, 20.0),
    st.floats(0.0, 2 * math.pi),
    st.floats(0.0, 2.0),
)
def test_zero_variance_property(a_lat, a_lon, v0, psi0, offset) -> None:
    assume(v0 + a_lon * (offset + 5.0) > 0.5)
    p = predict_particles(
        _inputs([(a_lat, a_lon, v0, psi0)], [0.0], [(5.0, -5.0)]),
        offset,
        HORIZON,
        1,
        np.random.default_rng(0),
    )
    t_eval = offset + HORIZON.dt_s * np.arange(HORIZON.n_points)
    ref = _ode_track(a_lat, a_lon, v0, psi0, (5.0, -5.0), t_eval)[:2].T
    # the paper's trapezoid error bound at dt, which the panels must meet too:
    # ~ H dt^2 / 12 * max|f''|, f'' <= |a_lon| |psidot| * 2 + v psidot^2
    psidot = abs(a_lat) / (v0 + min(a_lon, 0.0) * (offset + 5.0))
    bound = (offset + 5.0) * 0.01 / 12 * (2 * abs(a_lon) * psidot + 25 * psidot**2 + 1.0)
    np.testing.assert_allclose(p[0, 0], ref, atol=2e-3 + bound)


def test_stopping_target_stops_and_never_reverses() -> None:
    # 4 m/s decelerating at 2 m/s^2 (stops at t = 2 s after 4 m), straight north
    rows = [(0.0, -2.0, 4.0, 0.0), (0.7, -2.0, 4.0, 0.0)]  # second one also turning
    p = predict_particles(_inputs(rows, [0.0, 0.0]), 0.0, HORIZON, 2, np.random.default_rng(0))
    # the speed stops at 0 wherever the stop falls in a panel (2 s, 1.82 s, 2.35 s, 1.29 s);
    # the position's only step back is the interpolant's overshoot at the kink (a panel
    # without a node at the stop: measured up to 4.7 mm, 2.8 mm on 0.5 s panels)
    for a_lon in (-2.0, -2.2, -1.7, -3.1):
        one = predict_particles(
            _inputs([(0.0, a_lon, 4.0, 0.0)], [0.0]), 0.0, HORIZON, 1, np.random.default_rng(0)
        )
        north = one[0, 0, :, 1].astype(float)
        assert np.all(np.diff(north) >= -0.01)
        assert north[-1] == pytest.approx(8.0 / -a_lon, abs=0.02)
    # at rest from the end of the panel holding the stop at 2 s (up to there the
    # interpolant through the kink moves by millimetres)
    t = HORIZON.dt_s * np.arange(HORIZON.n_points)
    h = HORIZON.horizon_s / horizon_panels(HORIZON.n_points, HORIZON.dt_s)
    for i in range(2):
        after = p[i, 0, t >= math.ceil(2.0 / h - 1e-9) * h - 1e-9]
        assert np.all(np.isfinite(after))
        np.testing.assert_allclose(after, np.broadcast_to(after[0], after.shape), atol=1e-5)
    # the turning one covers the same path length, 4 m, but ends closer to the start
    path = np.sum(np.hypot(*np.diff(p[1, 0].astype(float), axis=0).T))
    assert path == pytest.approx(4.0, abs=0.05)
    # negative sampled speeds are clamped: a target "at -1 m/s" stands still
    q = predict_particles(
        _inputs([(0.0, 0.0, -1.0, 0.0)], [0.0]), 0.0, HORIZON, 3, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(q, 0.0)


def test_particle_statistics_match_inputs() -> None:
    # tiny horizon: first segment gives (v0, psi0), second differences give (a_lon, a_lat)
    hz = HorizonParams(horizon_s=0.02, dt_s=0.01)
    dt = hz.dt_s
    mean = [(0.4, 0.3, 5.0, 1.0), (-0.2, -0.5, 12.0, 5.5)]
    std = [(0.3, 0.2, 0.5, 0.05), (0.6, 0.4, 1.5, 0.2)]
    n_p = 40000
    p = predict_particles(
        _inputs(mean, [7.0, 7.0], std=std), 7.0, hz, n_p, np.random.default_rng(42)
    ).astype(np.float64)
    seg = np.diff(p, axis=2)  # (T, P, 2, 2)
    length = np.hypot(seg[..., 0], seg[..., 1])
    heading = np.arctan2(seg[..., 0], seg[..., 1])
    v_hat = length[:, :, 0] / dt
    psi_hat = heading[:, :, 0]
    a_lon_hat = (length[:, :, 1] - length[:, :, 0]) / dt**2
    a_lat_hat = v_hat * np.angle(np.exp(1j * (heading[:, :, 1] - heading[:, :, 0]))) / dt
    for i in range(2):
        a_lat, a_lon, v0, psi0 = mean[i]
        s_lat, s_lon, s_v, s_psi = std[i]
        got = {
            "v0": (v_hat[i], v0 + a_lon * dt / 2, s_v),
            "psi0": (
                np.angle(np.exp(1j * (psi_hat[i] - psi0))) + psi0,
                psi0 + a_lat * dt / (2 * v0),
                s_psi,
            ),
            "a_lon": (a_lon_hat[i], a_lon, s_lon),
            "a_lat": (a_lat_hat[i], a_lat, s_lat),
        }
        for name, (sample, m, s) in got.items():
            se = s / math.sqrt(n_p)
            assert np.mean(sample) == pytest.approx(m, abs=5 * se + 0.01 * s), name
            assert np.std(sample) == pytest.approx(s, rel=0.04), name


def test_expected_positions_is_particle_mean() -> None:
    rng = np.random.default_rng(5)
    p = predict_particles(
        _inputs([(0.1, 0.1, 3.0, 1.0)] * 3, [0.0, 0.5, 1.0], std=[(0.1, 0.1, 0.3, 0.1)] * 3),
        1.0,
        HORIZON,
        500,
        rng,
    )
    e = expected_positions(p)
    assert e.shape == (3, HORIZON.n_points, 2) and e.dtype == np.float64
    np.testing.assert_allclose(e, np.asarray(p, np.float64).sum(axis=1) / 500, rtol=1e-9, atol=1e-9)
    batch = np.stack([p, p])
    assert expected_positions(batch).shape == (2, 3, HORIZON.n_points, 2)
    with pytest.raises(InputError):
        expected_positions(np.zeros((3, 2)))


def test_seeded_reproducible_and_shapes() -> None:
    inp = _inputs([(0.1, 0.2, 3.0, 1.0)] * 2, [0.0, 0.3], std=[(0.1, 0.1, 0.3, 0.1)] * 2)
    a = predict_particles(inp, 1.0, HORIZON, 50, np.random.default_rng(9))
    b = predict_particles(inp, 1.0, HORIZON, 50, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    c = predict_particles(inp, 1.0, HORIZON, 50, np.random.default_rng(10))
    assert not np.array_equal(a, c)
    assert predict_particles(_inputs([], []), 0.0, HORIZON, 7, np.random.default_rng(0)).shape == (
        0,
        7,
        HORIZON.n_points,
        2,
    )
    # per-target t_now, and a fix newer than t_now (clock skew) starts at the fix
    d = predict_particles(inp, np.array([1.0, 1.0]), HORIZON, 50, np.random.default_rng(9))
    np.testing.assert_array_equal(a, d)
    skew = predict_particles(inp, -5.0, HORIZON, 50, np.random.default_rng(9))
    at_fix = predict_particles(inp, np.array([0.0, 0.3]), HORIZON, 50, np.random.default_rng(9))
    np.testing.assert_array_equal(skew, at_fix)
    with pytest.raises(InputError):
        predict_particles(inp, math.nan, HORIZON, 50, np.random.default_rng(0))
    with pytest.raises(InputError):
        predict_particles(inp, 1.0, HORIZON, 0, np.random.default_rng(0))


def test_many_targets_block_path_matches_single_target_calls() -> None:
    # 50 targets go through several blocks; each must equal its own one-target run
    rows = [(0.05 * k, 0.02 * k - 0.5, 1.0 + k, 0.1 * k) for k in range(50)]
    t_fix = [10.0 - 0.02 * k for k in range(50)]
    inp = _inputs(rows, t_fix)
    p = predict_particles(inp, 10.0, HORIZON, 30, np.random.default_rng(0))
    for k in (0, 17, 49):
        single = _inputs([rows[k]], [t_fix[k]])
        # zero variance: only the lead's panel count (shared across targets) differs
        q = predict_particles(single, 10.0 + 0.0, HORIZON, 30, np.random.default_rng(0))
        t_eval = (10.0 - t_fix[k]) + HORIZON.dt_s * np.arange(HORIZON.n_points)
        ref = (
            _ode_track(*rows[k], (0.0, 0.0), t_eval)[:2].T
            if rows[k][1] * 6 + rows[k][2] > 0.5
            else None
        )
        if ref is not None:
            np.testing.assert_allclose(p[k, 0], ref, atol=1e-2)
        np.testing.assert_allclose(p[k, 0], q[0, 0], atol=1e-3)


# ---------------------------------------------------------------- predict_summary


def _extended(n_offsets: int) -> HorizonParams:
    k = HORIZON.n_steps + n_offsets - 1
    return HorizonParams(horizon_s=HORIZON.dt_s * k, dt_s=HORIZON.dt_s)


def _random_inputs(rng: np.random.Generator, n: int, ages: np.ndarray, t_now: float):
    speed = rng.uniform(0.5, 18.0, n)
    mean = np.column_stack(
        [rng.normal(0, 0.5, n), rng.normal(0, 0.3, n), speed, rng.uniform(0, 2 * math.pi, n)]
    )
    std = np.column_stack(
        [rng.uniform(0, 0.5, n), rng.uniform(0, 0.5, n), 0.1 * speed, rng.uniform(0, 0.2, n)]
    )
    return ParticleInputs(rng.uniform(-500, 500, (n, 2)), t_now - ages, mean, std)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 6),
    st.integers(1, 21),
    st.sampled_from([0.0, 0.25, 1.0, 3.7, 12.0]),
)
def test_summary_equals_the_full_particle_path(seed, n_t, n_offsets, age) -> None:
    """Means and t+H endpoints from predict_summary == the same draws integrated in full
    (predict_particles over H + (n_offsets - 1) dt, then particle means and tail nodes)."""
    rng = np.random.default_rng(seed)
    inp = _random_inputs(rng, n_t, np.full(n_t, age), 50.0)  # one fix age: the same nodes
    z = standard_draws(n_t, 40, rng)
    full = predict_particles(inp, 50.0, _extended(n_offsets), 40, None, draws=z)
    got = predict_summary(inp, 50.0, HORIZON, 40, None, n_offsets=n_offsets, draws=z)
    k = HORIZON.n_steps
    assert got.mean_m.shape == (n_t, k + n_offsets, 2) and got.mean_m.dtype == np.float64
    assert got.endpoints_m.shape == (n_t, 40, n_offsets, 2)
    assert got.endpoints_m.dtype == np.float32
    # float32 accuracy: a few ulps of the largest position (sums over up to ~100 nodes)
    scale = 1.0 + np.abs(full).max()
    np.testing.assert_allclose(got.mean_m, expected_positions(full), rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(got.endpoints_m, full[:, :, k:], rtol=0, atol=1e-6 * scale)


def test_summary_of_deterministic_targets_is_the_ode_track() -> None:
    rows = [(0.5, -0.3, 6.0, 0.3), (0.0, 0.0, 12.0, 4.0), (-1.5, 0.8, 3.0, 2.0)]
    t_fix = [100.0, 99.27, 98.6]
    pos = [(10.0, 20.0), (-300.0, 150.0), (1000.0, -2000.0)]
    got = predict_summary(
        _inputs(rows, t_fix, pos), 100.0, HORIZON, 3, np.random.default_rng(0), n_offsets=8
    )
    k = HORIZON.n_steps
    for i, row in enumerate(rows):
        t_eval = (100.0 - t_fix[i]) + HORIZON.dt_s * np.arange(k + 8)
        ref = _ode_track(*row, pos[i], t_eval)[:2].T
        np.testing.assert_allclose(got.mean_m[i], ref, atol=5e-3)
        for p in range(3):
            np.testing.assert_allclose(got.endpoints_m[i, p], ref[k:], atol=5e-3)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 9))
def test_a_targets_summary_does_not_depend_on_its_company(seed, n_t) -> None:
    """Each target alone gives, bit for bit, what it gets in a call with others of other
    fix ages (the batch simulator flattens runs; the live Tracker predicts per target)."""
    rng = np.random.default_rng(seed)
    ages = rng.choice([0.0, 0.0, 1e-15, 0.3, 1.0, 2.6], n_t)
    inp = _random_inputs(rng, n_t, ages, 20.0)
    z = standard_draws(n_t, 33, rng)
    together = predict_summary(inp, 20.0, HORIZON, 33, None, n_offsets=11, draws=z)
    for j in range(n_t):
        one = ParticleInputs(
            inp.pos_m[j : j + 1], inp.t_fix_s[j : j + 1], inp.mean[j : j + 1], inp.std[j : j + 1]
        )
        alone = predict_summary(one, 20.0, HORIZON, 33, None, n_offsets=11, draws=z[:, j : j + 1])
        np.testing.assert_array_equal(alone.mean_m[0], together.mean_m[j])
        np.testing.assert_array_equal(alone.endpoints_m[0], together.endpoints_m[j])


def test_draws_are_what_the_generator_would_draw() -> None:
    inp = _inputs([(0.1, 0.2, 3.0, 1.0)] * 3, [0.0, 0.3, 0.9], std=[(0.1, 0.1, 0.3, 0.1)] * 3)
    a = predict_particles(inp, 1.0, HORIZON, 50, np.random.default_rng(9))
    z = standard_draws(3, 50, np.random.default_rng(9))
    z_copy = z.copy()
    b = predict_particles(inp, 1.0, HORIZON, 50, None, draws=z)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(z, z_copy)  # the caller's draws are not modified
    s1 = predict_summary(inp, 1.0, HORIZON, 50, np.random.default_rng(9), n_offsets=3)
    s2 = predict_summary(inp, 1.0, HORIZON, 50, None, n_offsets=3, draws=z)
    np.testing.assert_array_equal(s1.mean_m, s2.mean_m)
    np.testing.assert_array_equal(s1.endpoints_m, s2.endpoints_m)
    # the draws of several generators, concatenated along the targets axis
    g1, g2 = np.random.default_rng(1), np.random.default_rng(2)
    both = np.concatenate([standard_draws(2, 50, g1), standard_draws(1, 50, g2)], axis=1)
    c = predict_particles(inp, 1.0, HORIZON, 50, None, draws=both)
    sub = _inputs([(0.1, 0.2, 3.0, 1.0)], [0.9], std=[(0.1, 0.1, 0.3, 0.1)])
    d = predict_particles(sub, 1.0, HORIZON, 50, np.random.default_rng(2))
    np.testing.assert_allclose(c[2], d[0], atol=1e-4)  # lead panel count differs: float32


def test_summary_bad_arguments_are_input_errors() -> None:
    inp = _inputs([(0.1, 0.2, 3.0, 1.0)], [0.0])
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="n_offsets"):
        predict_summary(inp, 1.0, HORIZON, 5, rng, n_offsets=0)
    with pytest.raises(InputError, match="n_particles"):
        predict_summary(inp, 1.0, HORIZON, 0, rng)
    with pytest.raises(InputError, match="draws"):
        predict_summary(inp, 1.0, HORIZON, 5, None, draws=np.zeros((4, 1, 5)))  # float64
    with pytest.raises(InputError, match="draws"):
        predict_particles(inp, 1.0, HORIZON, 5, None, draws=np.zeros((4, 2, 5), np.float32))
    with pytest.raises(InputError, match="rng or draws"):
        predict_summary(inp, 1.0, HORIZON, 5, None)
    with pytest.raises(InputError):
        predict_summary(inp, math.inf, HORIZON, 5, rng)
    empty = predict_summary(_inputs([], []), 0.0, HORIZON, 4, rng, n_offsets=2)
    assert empty.mean_m.shape == (0, HORIZON.n_points + 1, 2)
    assert empty.endpoints_m.shape == (0, 4, 2, 2)
