"""The offline closed loop and the batched tracking cycle it drives: it frames walking
targets, rejects the rogue, batching is invisible to a run, and the live Tracker is the
cycle's one-run case."""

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
from gcs_tracker.core.particle_predictor import predict_particles
from gcs_tracker.core.target_estimator import new_estimate, stack_estimates, update_estimate
from gcs_tracker.core.tracker import Tracker, VehicleObservation
from gcs_tracker.core.tracking_cycle import TrackingCycle
from gcs_tracker.errors import ConfigError, InputError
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
    # the tilt and frame-error metrics are those of the record (the camera is gimbaled:
    # its frame centre is the vehicle's ground point)
    tilt_deg = np.degrees(np.arccos(np.cos(rec.phi_rad) * np.cos(rec.theta_rad)))
    assert m["p95_tilt_deg"] == pytest.approx(np.percentile(tilt_deg, 95), abs=1e-6)
    assert m["tilt_over_40_s"] == pytest.approx(0.1 * np.sum(tilt_deg[:-1] >= 40.0))
    err = np.hypot(*(rec.vehicle_pos_m[:, :2] - rec.planned_xy_m).T)
    assert m["mean_frame_error_m"] == pytest.approx(np.mean(err), rel=0.02)
    assert np.mean(err[late]) < 1.0  # small once over the group


@pytest.mark.parametrize("gimbaled", [True, False])
def test_the_rogue_is_rejected_near_a_low_ceiling(gimbaled: bool) -> None:
    """A rogue walking away drives the plan to a low ceiling; after the dwell the cycle
    rejects it (section 2.5), the reason names it, and it counts as out of frame."""
    sc = _walk(11, 90.0, rogue=True)
    params = _params(gimbaled, z_max_m=60.0, n_particles=30)
    sim = SimConfig(params=params, duration_s=90.0, gps_noise_m=1.0)
    rec = simulate(sc, sim, np.random.default_rng(7))
    assert sc.rogue is not None and rec.rogue_indices == (int(sc.rogue),)
    assert [j for _, j in rec.rejections] == [int(sc.rogue)]
    t_rej = rec.rejections[0][0]
    assert f"target{int(sc.rogue):03d} rejected" in rec.reasons[0]
    after = rec.t_s >= t_rej
    assert np.all(rec.rejected[after, int(sc.rogue)]) and not np.any(rec.rejected[~after])
    assert not np.any(rec.in_frame[after, int(sc.rogue)])
    # the dwell: the vehicle was near the ceiling for dwell_s before the decision
    near = rec.t_s[(rec.t_s < t_rej) & (rec.t_s >= t_rej - params.rejection.dwell_s + 0.05)]
    z_near = rec.vehicle_pos_m[np.isin(rec.t_s, near), 2]
    assert np.all(z_near >= (1.0 - params.rejection.ceiling_fraction) * 60.0 - 1e-9)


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
    positions a fresh integration at t_fix + m dt makes from the same draws, to the
    quadrature's accuracy (the two place their Lobatto panels differently: a particle
    whose speed or course has a kink inside a panel is off by millimetres, measured up
    to 8.3 mm on 1.5 s panels, see tests/test_panel_quadrature.py; the particle means
    by a third of a millimetre)."""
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
        sliced = long[:, :, m : m + hz.n_points].astype(np.float64)
        diff = np.abs(sliced - fresh)
        assert diff.max() <= 1.2e-2 and np.percentile(diff, 99) <= 4e-3
        np.testing.assert_allclose(sliced.mean(axis=1), fresh.mean(axis=1), rtol=0, atol=5e-4)


def test_refused_fix_is_counted_and_changes_nothing() -> None:
    cyc = TrackingCycle(_params(True), 2, [np.random.default_rng(0)])
    cyc.add_fix(0, 0, 1.0, np.array([0.0, 0.0]), 1.0, 0.0)
    before = cyc.estimate(0, 0)
    with pytest.raises(InputError):
        cyc.add_fix(0, 0, 1.0, np.array([5.0, 5.0]), 1.0, 0.0)  # not newer
    with pytest.raises(InputError):
        cyc.add_fix(0, 1, 2.0, np.array([math.nan, 0.0]), 1.0, 0.0)
    assert cyc.n_bad_fixes.tolist() == [2]
    after = cyc.estimate(0, 0)  # the same numbers (a fresh copy each time)
    assert after is not None and before is not None and cyc.estimate(0, 1) is None
    assert after.pos_m.tolist() == before.pos_m.tolist()
    assert replace(after, pos_m=None) == replace(before, pos_m=None)
    assert cyc.known.tolist() == [[True, False]]


def test_bad_configuration_is_a_config_error() -> None:
    with pytest.raises(ConfigError):
        SimConfig(duration_s=-1.0)
    with pytest.raises(ConfigError):
        SimConfig(gps_latency_s=-0.1)
    sim = SimConfig(duration_s=5.0)
    with pytest.raises(ConfigError):
        simulate_batch([_walk(1, 5.0)], sim, [])
    rngs = [np.random.default_rng(0)]
    for bad_e in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="prediction cache"):
            TrackingCycle(_params(True, n_particles=10), 2, rngs, prediction_cache_s=bad_e)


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


def test_qp_runs_do_not_depend_on_their_batch() -> None:
    """With the QP MPC each run keeps its own warm-started solver: a run of a batch flies
    as it does alone."""
    scs = [_walk(s, 20.0) for s in (4, 5)]
    sim = SimConfig(params=replace(_params(False, n_particles=30), mpc_mode="qp"), duration_s=20.0)
    batch = simulate_batch(scs, sim, [np.random.default_rng(s) for s in (1, 2)])
    for sc, s, rec in zip(scs, (1, 2), batch, strict=True):
        alone = simulate(sc, sim, np.random.default_rng(s))
        np.testing.assert_array_equal(rec.vehicle_pos_m, alone.vehicle_pos_m)
        np.testing.assert_array_equal(rec.cmd_phi_rad, alone.cmd_phi_rad)
    tilt = np.radians(45.0) + 1e-9
    assert np.all(np.abs(batch[0].cmd_phi_rad) <= tilt)


def test_the_tracker_is_the_cycle_for_one_run() -> None:
    """The live Tracker (string ids, given out of order, one dropped and its slot reused)
    flies the numbers of the cycle it wraps, fed the same fixes in slot order. Fixes
    every 2 s with E = 1 s: predictions run out between fixes and are re-made from the
    latest estimates. Open loop: the same vehicle states to both."""
    params = _params(True, z_max_m=90.0, n_particles=20)
    tracker = Tracker(params, np.random.default_rng(3), prediction_cache_s=1.0)
    cyc = TrackingCycle(params, 3, [np.random.default_rng(3)], prediction_cache_s=1.0)
    ids = ["zulu", "alpha", "mike"]  # slots 0, 1, 2 in the order of their first fixes
    rng = np.random.default_rng(99)
    pos = np.array([0.0, 5.0, 40.0])
    vel = rng.normal(0, 1, 3)
    for k in range(120):
        t = 0.1 * k
        if k == 60:  # "alpha" leaves and "bravo" takes its slot
            tracker.drop("alpha")
            cyc.clear(0, 1)
            ids[1] = "bravo"
        for j in range(3):
            if (k + 3 * j) % 20 == 0:
                p_fix = np.array([2.0 * t + 10.0 * j, 1.0 * t - 5.0])
                tracker.add_fix(ids[j], t - 0.05, p_fix, 2.2, 1.1)
                cyc.add_fix(0, j, t - 0.05, p_fix, 2.2, 1.1)
        out = tracker.step(VehicleObservation(t, pos, vel, 0.01, -0.02))
        ref = cyc.step(t, pos[None], vel[None], np.array([0.01]), np.array([-0.02]))
        assert out.command.phi_rad == ref.command.phi_rad[0]
        assert out.command.thrust == ref.command.thrust[0]
        assert out.z_plan_m == ref.z_plan_m[0]
        if k > 0:
            assert out.plan is not None
            np.testing.assert_array_equal(out.plan.xy_m, ref.plan_xy_m[0])
    assert tracker.active_ids() == ("bravo", "mike", "zulu")


def test_predictions_are_made_at_fixes_and_when_they_run_out() -> None:
    """The cycle draws only at a target's first step after a fix, or when its stored
    prediction no longer reaches t + H (E = 1 s: 11 offsets)."""
    rng = np.random.default_rng(0)
    cyc = TrackingCycle(_params(True, n_particles=10), 2, [rng], prediction_cache_s=1.0)
    pos = np.array([[0.0, 0.0, 30.0]])
    vel = np.zeros((1, 3))
    zero = np.zeros(1)

    def state() -> object:
        return rng.bit_generator.state["state"]["state"]

    cyc.add_fix(0, 0, 0.0, np.array([0.0, 0.0]), 1.0, 0.3)
    cyc.add_fix(0, 1, 0.0, np.array([5.0, 0.0]), 1.0, 0.3)
    s0 = state()
    cyc.step(0.0, pos, vel, zero, zero)
    s1 = state()
    assert s1 != s0  # drew at the fix
    for k in range(1, 11):  # offsets 1 .. 10: sliced, no draw
        cyc.step(0.1 * k, pos, vel, zero, zero)
        assert state() == s1
    cyc.add_fix(0, 1, 0.95, np.array([6.0, 0.0]), 1.0, 0.3)  # target 1 only
    probe = np.random.default_rng()
    probe.bit_generator.state = rng.bit_generator.state
    probe.standard_normal((4, 1, 10), dtype=np.float32)  # one target's draws
    cyc.step(1.0, pos, vel, zero, zero)  # target 0 at offset 10: still sliced
    s2 = state()
    assert s2 == probe.bit_generator.state["state"]["state"]
    probe.standard_normal((4, 1, 10), dtype=np.float32)
    cyc.step(1.1, pos, vel, zero, zero)  # target 0 has run out (offset 11 > 10)
    assert state() == probe.bit_generator.state["state"]["state"]


def test_hovering_runs_hold_where_their_last_target_went() -> None:
    """A run without targets holds its position and altitude; a run with targets plans."""
    params = _params(True, n_particles=10)
    cyc = TrackingCycle(params, 1, [np.random.default_rng(s) for s in (0, 1)])
    cyc.add_fix(1, 0, 0.0, np.array([30.0, -10.0]), 1.0, 0.3)
    pos = np.array([[5.0, 6.0, 22.0], [0.0, 0.0, 30.0]])
    zero = np.zeros(2)
    out = cyc.step(0.0, pos, np.zeros((2, 3)), zero, zero)
    assert out.hovering.tolist() == [True, False]
    ref = out.reference.reshape(2, params.horizon.n_steps, -1)
    np.testing.assert_array_equal(ref[0, :, :3], np.broadcast_to(pos[0], (ref.shape[1], 3)))
    assert out.z_plan_m[0] == 22.0 and np.all(np.isnan(out.plan_xy_m[0]))
    assert np.all(np.isfinite(out.plan_xy_m[1])) and np.isnan(out.predicted_in_frame[1])
    moved = pos + 3.0  # still held at the first hover point
    out = cyc.step(0.1, moved, np.zeros((2, 3)), zero, zero)
    assert out.reference[0, :3].tolist() == pos[0].tolist()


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
