"""The offline closed loop: it frames walking targets; batch path == Tracker path; batching
is invisible to a run."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker import frames
from gcs_tracker.core.params import (
    AltitudeParams,
    CameraParams,
    EstimatorParams,
    HorizonParams,
    TrackerParams,
)
from gcs_tracker.core.particle_predictor import expected_positions, predict_particles
from gcs_tracker.core.target_estimator import new_estimate, stack_estimates, update_estimate
from gcs_tracker.core.trajectory import plan_trajectory
from gcs_tracker.errors import ConfigError, InputError
from gcs_tracker.sim.batch_tracker import BatchTracker, TrackerBank, plan_from_summaries
from gcs_tracker.sim.closed_loop import SimConfig, simulate, simulate_batch
from gcs_tracker.sim.scenarios import make_scenario


def _params(gimbaled: bool, z_max_m: float = 200.0, n_particles: int = 40) -> TrackerParams:
    return TrackerParams(
        camera=CameraParams(gimbaled=gimbaled),
        altitude=replace(AltitudeParams(), z_max_m=z_max_m),
        estimator=replace(EstimatorParams(), n_particles=n_particles),
    )


def _walk(seed: int, duration_s: float, rogue: bool = False):  # type: ignore[no-untyped-def]
    # synthetic walk: deterministic and independent of the shared data folder
    return make_scenario(
        "walk", np.random.default_rng(seed), duration_s=duration_s, rogue=rogue, traces=None
    )


finite = st.floats(-1.5, 1.5, allow_nan=False)


@given(st.lists(st.tuples(finite, finite, st.floats(-0.8, 1.0)), min_size=1, max_size=8))
@settings(max_examples=50, deadline=None)
def test_array_attitude_conversions_match_the_scalar_ones(vals: list[tuple[float, ...]]) -> None:
    a = np.array(vals)
    r, p, t01 = frames.paper_to_mavlink_attitude_array(a[:, 0], a[:, 1], a[:, 2])
    phi, theta, thr = frames.mavlink_to_paper_attitude_array(r, p, t01)
    for i, (x, y, z) in enumerate(vals):
        assert (r[i], p[i], t01[i]) == frames.paper_to_mavlink_attitude(x, y, z)
        assert (phi[i], theta[i], thr[i]) == frames.mavlink_to_paper_attitude(r[i], p[i], t01[i])
    np.testing.assert_allclose(thr, a[:, 2], atol=1e-12)  # thrust in range round-trips


def _independent_in_frame_nadir(rec, fov_rad: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Gimbaled (nadir) square frame, by hand: |dx|, |dy| <= z tan(fov / 2)."""
    half = rec.vehicle_pos_m[:, 2] * math.tan(fov_rad / 2)
    d = rec.target_pos_m - rec.vehicle_pos_m[:, None, :2]
    return np.all(np.abs(d) <= half[:, None, None], axis=-1)


def test_closed_loop_reaches_and_frames_walking_targets() -> None:
    sc = _walk(3, 150.0)
    sim = SimConfig(params=_params(True), duration_s=150.0, start_offset_m=(-60.0, 40.0))
    rec = simulate(sc, sim, np.random.default_rng(1))
    inside = _independent_in_frame_nadir(rec, sim.params.camera.fov_h_rad)
    # the truth-side mask of the simulator agrees with the hand projection
    assert np.mean(inside == rec.in_frame) > 0.999
    late = rec.t_s >= 40.0
    assert np.mean(inside[late]) > 0.95  # every target framed nearly all the time
    centroid = rec.target_pos_m[late].mean(axis=1)
    dist = np.hypot(*(rec.vehicle_pos_m[late, :2] - centroid).T)
    assert np.median(dist) < 15.0  # over the group
    z = rec.vehicle_pos_m[late, 2]
    assert np.all((z > 5.0) & (z < sim.params.altitude.z_max_m * 1.05))
    m = rec.metrics
    assert m["normalized_flight_time_pct"] > 90.0
    assert m["mean_tilt_deg"] < 10.0
    assert rec.bad_fixes == 0


@pytest.mark.parametrize("gimbaled", [True, False])
def test_batch_path_equals_the_tracker_path(gimbaled: bool) -> None:
    # a rogue and a low ceiling so that rejection fires inside the short session
    sc = _walk(11, 90.0, rogue=True)
    params = replace(_params(gimbaled, z_max_m=60.0, n_particles=30))
    sim = SimConfig(params=params, duration_s=90.0, gps_noise_m=1.0)
    # the default modes: both regenerate particles at fixes and slice them in between
    ref = simulate(sc, sim, np.random.default_rng(7), engine="tracker")
    got = simulate(sc, sim, np.random.default_rng(7), engine="batch")
    assert ref.rejections, "the scenario should trigger a rejection"
    assert got.rejections == ref.rejections
    assert got.reasons == ref.reasons
    np.testing.assert_allclose(got.vehicle_pos_m, ref.vehicle_pos_m, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.cmd_thrust, ref.cmd_thrust, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.planned_z_m, ref.planned_z_m, rtol=1e-9)
    assert np.array_equal(got.in_frame, ref.in_frame)
    for k, v in ref.metrics.items():
        np.testing.assert_allclose(got.metrics[k], v, rtol=1e-9, err_msg=k)


def test_a_run_does_not_depend_on_its_batch() -> None:
    scs = [_walk(s, 60.0, rogue=s == 21) for s in (20, 21, 22)]
    sim = SimConfig(params=_params(False, z_max_m=80.0), duration_s=60.0, gps_latency_s=0.25)
    seeds = (5, 6, 7)
    batch = simulate_batch(scs, sim, [np.random.default_rng(s) for s in seeds])
    for sc, s, rec in zip(scs, seeds, batch, strict=True):
        alone = simulate(sc, sim, np.random.default_rng(s))
        np.testing.assert_allclose(rec.vehicle_pos_m, alone.vehicle_pos_m, rtol=0, atol=1e-9)
        assert rec.rejections == alone.rejections
        assert np.array_equal(rec.in_frame, alone.in_frame)


def test_sliced_trajectories_equal_a_fresh_integration() -> None:
    """The "fix" mode's slicing: nodes m..m+K of a long integration from the fix are the
    positions a fresh integration at t_fix + m dt makes from the same draws."""
    ep = EstimatorParams()
    est = new_estimate(0.0, (3.0, -2.0), 1.8, 0.7, ep)
    for i, (v, c) in enumerate([(1.9, 0.75), (2.1, 0.9), (1.7, 1.1)], start=1):
        est = update_estimate(est, float(i), (3.0 + i, -2.0 + 0.8 * i), v, c, ep)
    inputs = stack_estimates([est, est])
    hz = HorizonParams()
    ext = HorizonParams(horizon_s=hz.horizon_s + 1.2, dt_s=hz.dt_s)
    long = predict_particles(inputs, 3.0, ext, 64, np.random.default_rng(4))
    for m in (1, 5, 11):
        fresh = predict_particles(inputs, 3.0 + m * hz.dt_s, hz, 64, np.random.default_rng(4))
        np.testing.assert_allclose(long[:, :, m : m + hz.n_points], fresh, rtol=0, atol=2e-3)


def test_refused_fix_is_counted_and_changes_nothing() -> None:
    bt = BatchTracker(_params(True), 2, [np.random.default_rng(0)])
    bt.add_fix(0, 0, 1.0, np.array([0.0, 0.0]), 1.0, 0.0)
    before = bt._est[0][0]
    with pytest.raises(InputError):
        bt.add_fix(0, 0, 1.0, np.array([5.0, 5.0]), 1.0, 0.0)  # not newer
    with pytest.raises(InputError):
        bt.add_fix(0, 1, 2.0, np.array([math.nan, 0.0]), 1.0, 0.0)
    assert bt.n_bad_fixes.tolist() == [2]
    assert bt._est[0][0] is before and bt._est[0][1] is None


def test_bad_configuration_is_a_config_error() -> None:
    with pytest.raises(ConfigError):
        SimConfig(duration_s=-1.0)
    with pytest.raises(ConfigError):
        SimConfig(gps_latency_s=-0.1)
    sim = SimConfig(duration_s=5.0)
    with pytest.raises(ConfigError):
        simulate_batch([_walk(1, 5.0)], sim, [])
    with pytest.raises(ConfigError):
        simulate(_walk(1, 5.0), sim, np.random.default_rng(0), engine="nope")
    rngs = [np.random.default_rng(0)]
    for bad_e in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="prediction cache"):
            BatchTracker(_params(True, n_particles=10), 2, rngs, fix_interval_s=bad_e)
    with pytest.raises(ConfigError, match="prediction must be"):
        BatchTracker(_params(True, n_particles=10), 2, rngs, prediction="every")


@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 4),
    st.floats(0.0, 0.6),
    st.booleans(),
)
@settings(max_examples=40, deadline=None)
def test_plan_from_summaries_equals_plan_trajectory(
    seed: int, n_t: int, buffer: float, gimbaled: bool
) -> None:
    """The fast plan (means + extremes at t = H) is the core's plan_trajectory, exactly."""
    rng = np.random.default_rng(seed)
    g, p, s = 2, 17, 9
    parts = (rng.normal(0, 30, (g, n_t, p, s, 2)) + rng.normal(0, 200, (g, n_t, 1, 1, 2))).astype(
        np.float32
    )
    active = rng.random((g, n_t)) < 0.7
    active[:, 0] = True
    params = TrackerParams(camera=CameraParams(gimbaled=gimbaled, buffer=buffer))
    ref = plan_trajectory(parts, active, params.camera, params.altitude)
    means = expected_positions(parts)
    end = parts[:, :, :, -1]
    xy, z = plan_from_summaries(
        means, end.min(axis=2).astype(float), end.max(axis=2).astype(float), active, params
    )
    np.testing.assert_array_equal(xy, ref.xy_m)
    np.testing.assert_array_equal(z, ref.z_m)


def test_steady_wind_is_held_with_the_lean_drag_predicts() -> None:
    from sim_vehicle.wind import WindParams

    sc = _walk(3, 80.0)
    wind_e = 5.0
    sim = SimConfig(
        params=_params(True), duration_s=80.0, wind=WindParams(mean_ned_m_s=(0.0, wind_e, 0.0))
    )
    rec = simulate(sc, sim, np.random.default_rng(2))
    late = rec.t_s >= 40.0
    # hovering against a wind w takes a lean with g tan(phi) = c_d' (v - w), v ~ walking speed
    vx = rec.vehicle_vel_m_s[late, 0]
    c_d = sim.hex.c_d_per_s
    expected = np.degrees(np.arctan(c_d * (vx - wind_e) / sim.hex.g_m_s2))
    np.testing.assert_allclose(np.degrees(rec.phi_rad[late]).mean(), expected.mean(), atol=1.5)
    assert np.degrees(rec.phi_rad[late]).mean() < -8.0  # leaning west, into the wind
    assert np.mean(rec.in_frame[late]) > 0.95


def test_fix_mode_flies_like_the_trackers_every_step_prediction() -> None:
    """Particles drawn at fixes and sliced (the default, as the Tracker) vs redrawn every
    step (the Tracker's former behaviour, the batch path's "step" mode): the same
    scenario flies to nearly the same metrics (paired, fixed camera, a bike)."""
    sc = make_scenario("bike", np.random.default_rng(8), duration_s=120.0, traces=None)
    sim = SimConfig(params=_params(False, z_max_m=1000.0, n_particles=100), duration_s=120.0)
    fast = simulate(sc, sim, np.random.default_rng(3), prediction="fix").metrics
    step = simulate(sc, sim, np.random.default_rng(3), prediction="step").metrics
    assert fast["out_of_frame_pct"] == pytest.approx(step["out_of_frame_pct"], abs=1.5)
    assert fast["normalized_flight_time_pct"] == pytest.approx(
        step["normalized_flight_time_pct"], abs=1.0
    )
    assert fast["mean_altitude_m"] == pytest.approx(step["mean_altitude_m"], rel=0.05)
    assert fast["mean_tilt_deg"] == pytest.approx(step["mean_tilt_deg"], abs=1.0)


def test_batch_path_equals_the_tracker_path_with_the_qp_mpc() -> None:
    sc = _walk(4, 20.0)
    sim = SimConfig(params=replace(_params(False, n_particles=30), mpc_mode="qp"), duration_s=20.0)
    ref = simulate(sc, sim, np.random.default_rng(1), engine="tracker")
    got = simulate(sc, sim, np.random.default_rng(1), engine="batch")
    np.testing.assert_allclose(got.vehicle_pos_m, ref.vehicle_pos_m, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.cmd_phi_rad, ref.cmd_phi_rad, rtol=0, atol=1e-9)


def test_many_runs_batch_equals_one_tracker_per_run_with_latency() -> None:
    """Several runs at once with GPS latency (fix ages > 0: Simpson sub-steps up to t_now),
    simulated in closed loop: the batch path equals one Tracker per run exactly."""
    scs = [_walk(s, 40.0, rogue=s == 31) for s in (30, 31, 32)]
    sim = SimConfig(
        params=_params(False, z_max_m=70.0, n_particles=25),
        duration_s=40.0,
        gps_latency_s=0.35,
        gps_rate_hz=0.5,  # 2 s between fixes: E = 2 s
    )
    seeds = (3, 4, 5)
    ref = simulate_batch(scs, sim, [np.random.default_rng(s) for s in seeds], engine="tracker")
    got = simulate_batch(scs, sim, [np.random.default_rng(s) for s in seeds], engine="batch")
    for r, g in zip(ref, got, strict=True):
        np.testing.assert_array_equal(g.vehicle_pos_m, r.vehicle_pos_m)
        np.testing.assert_array_equal(g.planned_z_m, r.planned_z_m)
        np.testing.assert_array_equal(g.planned_xy_m, r.planned_xy_m)
        assert g.rejections == r.rejections


def test_batch_equals_tracker_bank_when_predictions_run_out() -> None:
    """Fixes every 2 s with E = 1 s: predictions run out between fixes and are re-made
    from the latest estimates; targets get fixes at different steps. Open loop (the
    same vehicle states to both), so only the controllers are compared: exactly equal."""
    params = _params(True, z_max_m=90.0, n_particles=20)
    n_b, n_t = 3, 3
    bank = TrackerBank(params, n_t, [np.random.default_rng(s) for s in range(n_b)], 1.0)
    batch = BatchTracker(params, n_t, [np.random.default_rng(s) for s in range(n_b)], "fix", 1.0)
    rng = np.random.default_rng(99)
    pos = np.column_stack([rng.normal(0, 10, (n_b, 2)), np.full(n_b, 40.0)])
    vel = rng.normal(0, 1, (n_b, 3))
    att = rng.normal(0, 0.05, (2, n_b))
    for k in range(120):
        t = 0.1 * k
        for b in range(n_b):
            for j in range(n_t):
                if (k + 3 * j + b) % 20 == 0:  # each target's own 2 s fix cycle
                    p_fix = np.array([2.0 * t + 10.0 * j, 1.0 * t - 5.0 * b])
                    args = (b, j, t - 0.05, p_fix, 2.2, 1.1)
                    bank.add_fix(*args)
                    batch.add_fix(*args)
        ra = bank.step(t, pos, vel, att[0], att[1])
        rb = batch.step(t, pos, vel, att[0], att[1])
        for name in ("phi_rad", "theta_rad", "thrust", "planned_z_m", "planned_xy_m"):
            np.testing.assert_array_equal(getattr(rb, name), getattr(ra, name), err_msg=name)


def test_predictions_are_made_at_fixes_and_when_they_run_out() -> None:
    """The batch path draws only at a target's first step after a fix, or when its stored
    prediction no longer reaches t + H (E = 1 s: 11 offsets)."""
    rng = np.random.default_rng(0)
    bt = BatchTracker(_params(True, n_particles=10), 2, [rng], fix_interval_s=1.0)
    pos = np.array([[0.0, 0.0, 30.0]])
    vel = np.zeros((1, 3))
    zero = np.zeros(1)

    def state() -> object:
        return rng.bit_generator.state["state"]["state"]

    bt.add_fix(0, 0, 0.0, np.array([0.0, 0.0]), 1.0, 0.3)
    bt.add_fix(0, 1, 0.0, np.array([5.0, 0.0]), 1.0, 0.3)
    s0 = state()
    bt.step(0.0, pos, vel, zero, zero)
    s1 = state()
    assert s1 != s0  # drew at the fix
    for k in range(1, 11):  # offsets 1 .. 10: sliced, no draw
        bt.step(0.1 * k, pos, vel, zero, zero)
        assert state() == s1
    bt.add_fix(0, 1, 0.95, np.array([6.0, 0.0]), 1.0, 0.3)  # target 1 only
    bt.step(1.0, pos, vel, zero, zero)  # target 0 at offset 10: still sliced
    s2 = state()
    assert s2 != s1
    assert bt._t_pred[0].tolist() == [0.0, 1.0]
    bt.step(1.1, pos, vel, zero, zero)  # target 0 has run out (offset 11 > 10)
    assert state() != s2 and bt._t_pred[0].tolist() == [1.1, 1.0]


def test_session_starts_hovering_at_the_offset_from_the_targets_centroid() -> None:
    sc = _walk(4, 5.0)
    sim = SimConfig(
        params=_params(True, n_particles=10),
        duration_s=1.0,
        start_offset_m=(-60.0, 40.0),
        start_alt_m=35.0,
    )
    rec = simulate(sc, sim, np.random.default_rng(0))
    east0, north0 = sc.sample(0.0).mean(axis=0)
    np.testing.assert_allclose(rec.vehicle_pos_m[0], [east0 - 60.0, north0 + 40.0, 35.0])
    np.testing.assert_allclose(rec.vehicle_vel_m_s[0], 0.0)
    assert rec.phi_rad[0] == rec.theta_rad[0] == 0.0
