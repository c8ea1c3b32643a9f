"""The Tracker in closed loop: linear model and the nonlinear hexcopter, synthetic targets."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from gcs_tracker.core.altitude_ramp import descent_rate_m_s
from gcs_tracker.core.camera import frame_centre_m
from gcs_tracker.core.mpc import vertical_thrust
from gcs_tracker.core.params import (
    AltitudeParams,
    CameraParams,
    EstimatorParams,
    TrackerParams,
)
from gcs_tracker.core.tracker import Tracker, TrackerOutput, VehicleObservation
from gcs_tracker.core.vehicle_model import NX, PHI, PHI_C, THETA, THETA_C, Z
from gcs_tracker.errors import InputError

DT = 0.1


@dataclass(frozen=True)
class LineTarget:
    """Straight line at constant speed; course clockwise from north."""

    start_m: tuple[float, float]
    speed_m_s: float
    cog_rad: float

    def pos(self, t_s: float) -> np.ndarray:
        v = self.speed_m_s * np.array([math.sin(self.cog_rad), math.cos(self.cog_rad)])
        return np.asarray(self.start_m) + v * t_s


def _group(speed: float = 2.0, cog_deg: float = 90.0, half_m: float = 20.0) -> list[LineTarget]:
    cog = math.radians(cog_deg)
    corners = [(-half_m, -half_m), (half_m, -half_m), (-half_m, half_m), (half_m, half_m)]
    return [LineTarget(c, speed, cog) for c in corners]


class LinearPlant:
    """The controller's own linear model as the plant (receives the limited command)."""

    def __init__(self, tracker: Tracker, pos_m: tuple[float, float, float]) -> None:
        self.t = tracker.tables
        self.x = np.zeros(NX)
        self.x[3:6] = pos_m

    def observe(self, t_s: float) -> VehicleObservation:
        x = self.x
        return VehicleObservation(t_s, x[3:6].copy(), x[6:9].copy(), x[PHI], x[THETA])

    def apply(self, out: TrackerOutput) -> None:
        cmd = out.command
        u = np.array(
            [
                (cmd.phi_rad - self.x[PHI_C]) / DT,
                (cmd.theta_rad - self.x[THETA_C]) / DT,
                float(vertical_thrust(cmd)),
            ]
        )
        self.x = self.t.ad @ self.x + self.t.bd @ u


class HexPlant:
    """sim_vehicle's nonlinear hexcopter, seen and driven through gcs_tracker.frames."""

    def __init__(self, pos_m: tuple[float, float, float]) -> None:
        from sim_vehicle import dynamics

        self.dyn = dynamics
        s = dynamics.hover_state(1, pos_m[2])
        pos = s.pos_ned_m.copy()
        pos[0, :2] = [pos_m[1], pos_m[0]]  # north, east
        self.s = dynamics.HexState(
            pos, s.vel_ned_m_s, s.roll_rad, s.pitch_rad, s.yaw_rad, s.thrust01
        )

    def observe(self, t_s: float) -> VehicleObservation:
        from gcs_tracker import frames

        phi, theta, _ = frames.mavlink_to_paper_attitude(
            float(self.s.roll_rad[0]), float(self.s.pitch_rad[0]), float(self.s.thrust01[0])
        )
        return VehicleObservation(
            t_s,
            frames.ned_to_enu(self.s.pos_ned_m[0]),
            frames.ned_to_enu(self.s.vel_ned_m_s[0]),
            phi,
            theta,
        )

    def apply(self, out: TrackerOutput) -> None:
        from gcs_tracker import frames

        c = out.command
        roll, pitch, thrust01 = frames.paper_to_mavlink_attitude(c.phi_rad, c.theta_rad, c.thrust)
        self.s = self.dyn.step(self.s, roll, pitch, thrust01, DT)


def _params(gimbaled: bool = True, mode: str = "gain", **kw: object) -> TrackerParams:
    return TrackerParams(
        camera=CameraParams(gimbaled=gimbaled),
        estimator=EstimatorParams(n_particles=40),
        mpc_mode=mode,
        **kw,  # type: ignore[arg-type]
    )


def _run(
    tracker: Tracker,
    plant: LinearPlant | HexPlant,
    targets: list[LineTarget],
    duration_s: float,
    fix_period_s: float = 1.0,
) -> list[TrackerOutput]:
    outs = []
    n = round(duration_s / DT)
    every = round(fix_period_s / DT)
    for k in range(n):
        t = k * DT
        if k % every == 0:
            for i, tg in enumerate(targets):
                tracker.add_fix(f"t{i}", t, tg.pos(t), tg.speed_m_s, tg.cog_rad)
        out = tracker.step(plant.observe(t))
        plant.apply(out)
        outs.append(out)
    return outs


def _expected_altitude(half_m: float, camera: CameraParams) -> float:
    """A square group of half-width ``half_m`` framed with the buffer (docs/MODEL.md)."""
    return half_m / ((1 - camera.buffer) * math.tan(camera.fov_h_rad / 2))


@pytest.mark.parametrize(("gimbaled", "mode"), [(True, "gain"), (False, "gain"), (True, "qp")])
def test_converges_over_the_group_on_the_linear_model(gimbaled: bool, mode: str) -> None:
    p = _params(gimbaled, mode)
    tracker = Tracker(p, np.random.default_rng(1))
    plant = LinearPlant(tracker, (-60.0, 40.0, 15.0))
    targets = _group()
    outs = _run(tracker, plant, targets, 50.0)
    t_end = 50.0 - DT
    centre = np.mean([tg.pos(t_end) for tg in targets], axis=0)
    last = outs[-1]
    assert last.active_ids == ("t0", "t1", "t2", "t3") and not last.hovering
    assert np.linalg.norm(plant.x[3:5] - centre) < 3.0
    z_expected = _expected_altitude(20.0, p.camera)
    assert last.z_plan_m == pytest.approx(z_expected, rel=0.15)
    assert abs(plant.x[Z] - last.z_plan_m) < 1.5
    assert last.predicted_in_frame > 0.95
    assert 0 <= last.band < p.altitude.n_bands


@pytest.mark.parametrize(("gimbaled", "mode"), [(True, "gain"), (False, "gain"), (False, "qp")])
def test_tracks_the_group_on_the_nonlinear_hexcopter(gimbaled: bool, mode: str) -> None:
    p = _params(gimbaled, mode)
    tracker = Tracker(p, np.random.default_rng(2))
    plant = HexPlant((30.0, -30.0, 20.0))
    targets = _group(speed=5.0, cog_deg=45.0)
    outs = _run(tracker, plant, targets, 40.0)
    t_end = 40.0 - DT
    centre = np.mean([tg.pos(t_end) for tg in targets], axis=0)
    obs = plant.observe(t_end)
    # where the camera looks: the vehicle (gimbaled), or its tilted frame centre (fixed)
    look = frame_centre_m(obs.pos_m, obs.phi_rad, obs.theta_rad, p.camera)
    assert np.linalg.norm(look - centre) < 4.0
    assert abs(obs.pos_m[2] - outs[-1].z_plan_m) < 2.0
    # the group is followed, not just reached: the whole last 10 s stay close
    for o in outs[-100:]:
        c = np.mean([tg.pos(o.t_s) for tg in targets], axis=0)
        seen = frame_centre_m(o.x_k[3:6], o.x_k[PHI], o.x_k[THETA], p.camera)
        assert np.linalg.norm(seen - c) < 5.0
    if not gimbaled:  # core.lead: the vehicle stands z lean ahead (5 m/s: lean 5/22)
        ahead = (obs.pos_m[:2] - centre) @ np.array([math.sin(math.radians(45.0))] * 2)
        assert ahead == pytest.approx(obs.pos_m[2] * 5.0 / 22.0, rel=0.3)


def test_hovers_in_place_without_targets() -> None:
    tracker = Tracker(_params(), np.random.default_rng(3))
    plant = HexPlant((5.0, 7.0, 40.0))
    outs = [tracker.step(plant.observe(k * DT)) for k in range(1)]
    for k in range(1, 200):
        plant.apply(outs[-1])
        outs.append(tracker.step(plant.observe(k * DT)))
    obs = plant.observe(20.0)
    assert all(o.hovering and o.plan is None for o in outs)
    np.testing.assert_allclose(obs.pos_m, [5.0, 7.0, 40.0], atol=0.05)
    assert math.isnan(outs[-1].predicted_in_frame)


def test_hold_point_is_latched_when_the_last_target_goes() -> None:
    tracker = Tracker(_params(), np.random.default_rng(4))
    plant = LinearPlant(tracker, (0.0, 0.0, 20.0))
    targets = [LineTarget((0.0, 0.0), 3.0, math.radians(90.0))]
    _run(tracker, plant, targets, 10.0)
    tracker.mark_stale("t0")
    assert tracker.active_ids() == ()
    x_at_stale = plant.x[3:6].copy()
    for k in range(300):
        out = tracker.step(plant.observe(10.0 + k * DT))
        plant.apply(out)
    assert out.hovering and out.stale_ids == ("t0",)
    # it brakes and comes back to where it was when the target went stale
    assert np.linalg.norm(plant.x[3:5] - x_at_stale[:2]) < 1.0
    assert abs(plant.x[Z] - x_at_stale[2]) < 1.0
    tracker.add_fix("t0", 41.0, targets[0].pos(41.0), 3.0, math.radians(90.0))
    assert tracker.active_ids() == ("t0",)
    tracker.drop("t0")
    assert tracker.active_ids() == () and "t0" not in tracker.estimates


def test_bad_inputs_are_refused_counted_and_change_nothing() -> None:
    tracker = Tracker(_params(), np.random.default_rng(5))
    tracker.add_fix("a", 10.0, [1.0, 2.0], 1.0, 0.5)
    before = tracker.estimates["a"]
    for bad in (
        lambda: tracker.add_fix("a", 9.0, [1.0, 2.0]),  # older
        lambda: tracker.add_fix("a", 11.0, [math.nan, 2.0]),
        lambda: tracker.add_fix("a", 11.0, [1.0, 2.0, 3.0]),
        lambda: tracker.add_fix("", 11.0, [1.0, 2.0]),
        lambda: tracker.add_fix("b", math.inf, [1.0, 2.0]),
    ):
        with pytest.raises(InputError):
            bad()
    assert tracker.n_bad_fixes == 5
    after = tracker.estimates["a"]  # the same numbers (a fresh copy each time)
    assert after.pos_m.tolist() == before.pos_m.tolist() and set(tracker.estimates) == {"a"}
    assert replace(after, pos_m=None) == replace(before, pos_m=None)
    with pytest.raises(InputError, match="unknown target"):
        tracker.mark_stale("nope")
    with pytest.raises(InputError, match="unknown target"):
        tracker.drop("nope")
    ok = VehicleObservation(1.0, np.array([0.0, 0.0, 20.0]), np.zeros(3), 0.0, 0.0)
    tracker.step(ok)
    for obs in (
        VehicleObservation(2.0, np.array([0.0, math.nan, 20.0]), np.zeros(3), 0.0, 0.0),
        VehicleObservation(2.0, np.array([0.0, 20.0]), np.zeros(3), 0.0, 0.0),
        VehicleObservation(0.5, np.array([0.0, 0.0, 20.0]), np.zeros(3), 0.0, 0.0),  # older
        VehicleObservation(2.0, np.array([0.0, 0.0, 20.0]), np.zeros(3), math.inf, 0.0),
    ):
        with pytest.raises(InputError):
            tracker.step(obs)
    assert tracker.n_bad_observations == 4
    # the state was not touched: a good step at t = 1.1 still works
    assert isinstance(
        tracker.step(ok.__class__(1.1, ok.pos_m, ok.vel_m_s, 0.0, 0.0)), TrackerOutput
    )


def test_rejects_the_diverging_rogue_once() -> None:
    p = _params(altitude=AltitudeParams(z_max_m=200.0))
    tracker = Tracker(p, np.random.default_rng(6))
    plant = LinearPlant(tracker, (0.0, 0.0, 30.0))
    targets = [*_group(speed=4.0, cog_deg=0.0, half_m=10.0)]
    targets.append(LineTarget((0.0, 0.0), 8.0, math.radians(180.0)))  # the rogue, t4
    outs = _run(tracker, plant, targets, 70.0)
    rejections = [r for o in outs for r in o.rejections]
    assert [r.target_id for r in rejections] == ["t4"]
    r = rejections[0]
    assert "t4" in r.reason and r.candidate_ids[r.decision.target_index] == "t4"
    # the plan kept everyone inside the frame while it climbed: distance and course decide
    j = r.decision.target_index
    assert r.decision.distance[j] == r.decision.distance.max() > 150.0
    assert math.degrees(r.decision.course[j]) == pytest.approx(180.0, abs=1.0)
    last = outs[-1]
    assert last.active_ids == ("t0", "t1", "t2", "t3")
    assert [x.target_id for x in last.rejected] == ["t4"]
    # after the rejection the vehicle descends towards the plan for the four, at the
    # altitude ramp's descent rate
    assert last.z_plan_m < 0.9 * p.altitude.z_max_m
    assert plant.x[Z] > last.z_plan_m
    # scheduled on the gap between the vehicle and the plan (core.altitude_ramp)
    drop_m = outs[-100].x_k[Z] - outs[-1].x_k[Z]
    gaps_m = np.array([o.x_k[Z] - o.z_plan_m for o in outs[-100:-1]])
    assert drop_m == pytest.approx(float(np.sum(descent_rate_m_s(gaps_m))) * DT, rel=0.2)


def test_edge_counts_come_from_the_camera_at_the_current_pose() -> None:
    tracker = Tracker(_params(), np.random.default_rng(7))
    # 20 m up over the origin a 70 deg camera sees +-14 m: a target 12.9 m east is at the
    # edge (0.92 of the half-frame), one 40 m north is out, one 3 m west is well inside
    for tid, pos in (("edge", (12.9, 0.0)), ("out", (0.0, 40.0)), ("in", (-3.0, 0.0))):
        tracker.add_fix(tid, 0.0, pos, 0.0, 0.0)
    obs = VehicleObservation(0.0, np.array([0.0, 0.0, 20.0]), np.zeros(3), 0.0, 0.0)
    tracker.step(obs)
    tracker.step(VehicleObservation(0.1, obs.pos_m, obs.vel_m_s, 0.0, 0.0))
    assert tracker.edge_counts == {"edge": 2, "out": 2, "in": 0}
    tracker.mark_stale("out")  # stale targets are not counted
    tracker.step(VehicleObservation(0.2, obs.pos_m, obs.vel_m_s, 0.0, 0.0))
    assert tracker.edge_counts == {"edge": 3, "out": 2, "in": 0}


def _rng_state(rng: np.random.Generator) -> object:
    return rng.bit_generator.state["state"]


def test_particles_are_regenerated_only_at_fixes_or_when_the_prediction_runs_out() -> None:
    rng = np.random.default_rng(11)
    tracker = Tracker(_params(), rng, prediction_cache_s=1.0)  # offsets 0 .. 10
    plant = LinearPlant(tracker, (0.0, 0.0, 30.0))
    targets = _group(half_m=10.0)
    for i, tg in enumerate(targets):
        tracker.add_fix(f"t{i}", 0.0, tg.pos(0.0), tg.speed_m_s, tg.cog_rad)
    before = _rng_state(rng)
    tracker.step(plant.observe(0.0))
    drawn = _rng_state(rng)
    assert drawn != before
    for k in range(1, 11):  # sliced: no draw at all between fixes
        tracker.step(plant.observe(k * DT))
        assert _rng_state(rng) == drawn
    # a refused fix changes nothing, not even the stored prediction
    with pytest.raises(InputError):
        tracker.add_fix("t0", 0.0, targets[0].pos(0.0))
    tracker.step(plant.observe(10 * DT))
    assert _rng_state(rng) == drawn
    # one target's new fix regenerates that target only: 40 particles x 4 normals
    tracker.add_fix("t1", 1.0, targets[1].pos(1.0), 2.0, math.radians(90.0))
    probe = np.random.default_rng(11)
    probe.bit_generator.state = {**rng.bit_generator.state}
    probe.standard_normal((4, 1, 40), dtype=np.float32)
    tracker.step(plant.observe(1.0))  # offset 10 for the others: still sliced
    assert _rng_state(rng) == _rng_state(probe)
    # offset 11 for t0, t2, t3: their prediction no longer reaches t + H
    probe.standard_normal((4, 3, 40), dtype=np.float32)
    tracker.step(plant.observe(1.1))
    assert _rng_state(rng) == _rng_state(probe)


def test_plan_between_fixes_is_the_sliced_prediction_from_the_fix() -> None:
    """The plan m steps after a fix == the plan from every particle on nodes m..m+K of the particles
    integrated at the fix over H + E (predict_particles, the same draws)."""
    from plan_reference import particle_plan

    from gcs_tracker.core.params import HorizonParams
    from gcs_tracker.core.particle_predictor import predict_particles, standard_draws
    from gcs_tracker.core.target_estimator import stack_estimates

    params = _params(altitude=AltitudeParams(z_min_m=10.0, z_max_m=400.0))
    rng = np.random.default_rng(5)
    tracker = Tracker(params, rng, prediction_cache_s=2.0)
    plant = LinearPlant(tracker, (0.0, 0.0, 30.0))
    targets = [
        LineTarget((-30.0, 5.0), 2.0, math.radians(80.0)),
        LineTarget((25.0, -10.0), 6.0, math.radians(200.0)),
        LineTarget((0.0, 40.0), 1.2, math.radians(330.0)),
    ]
    for t_fix in (0.0, 1.0):  # two fixes: the accumulators have spreads
        for i, tg in enumerate(targets):
            tracker.add_fix(f"t{i}", t_fix, tg.pos(t_fix), tg.speed_m_s, tg.cog_rad)
    z = standard_draws(3, 40, _copy(rng))  # what the tracker will draw at 1.2 s
    ests = [tracker.estimates[f"t{i}"] for i in range(3)]
    hz = params.horizon
    ext = HorizonParams(horizon_s=hz.horizon_s + 2.0, dt_s=hz.dt_s)
    full = predict_particles(stack_estimates(ests), 1.2, ext, 40, None, draws=z)
    for m in (0, 1, 7, 20):
        out = tracker.step(plant.observe(1.2 + m * DT))
        assert out.plan is not None
        ref = particle_plan(
            full[:, :, m : m + hz.n_points], np.ones(3, bool), params.camera, params.altitude
        )
        np.testing.assert_allclose(out.plan.xy_m, ref.xy_m, rtol=0, atol=1e-4)
        np.testing.assert_allclose(float(out.plan.z_m), float(ref.z_m), rtol=1e-6)
        assert 0.0 < out.predicted_in_frame <= 1.0


def _copy(rng: np.random.Generator) -> np.random.Generator:
    twin = np.random.default_rng()
    twin.bit_generator.state = rng.bit_generator.state
    return twin


def test_predicted_share_counts_the_particles_at_t_plus_h_in_the_level_frame() -> None:
    """With the altitude clamped at a low ceiling the far targets' particles at t + H fall
    outside the frame; the share is the fraction a by-hand nadir frame holds."""
    params = _params(altitude=AltitudeParams(z_min_m=10.0, z_max_m=25.0))
    rng = np.random.default_rng(8)
    tracker = Tracker(params, rng)
    plant = LinearPlant(tracker, (0.0, 0.0, 25.0))
    # a 25 m ceiling frames +-17.5 m at a 70 deg FOV: the inner pair in, the outer out
    targets = [LineTarget((x, 0.0), 1.0, 0.0) for x in (-24.0, -12.0, 12.0, 24.0)]
    for t_fix in (0.0, 1.0):
        for i, tg in enumerate(targets):
            tracker.add_fix(f"t{i}", t_fix, tg.pos(t_fix), tg.speed_m_s, tg.cog_rad)
    from gcs_tracker.core.prediction_summary import predict_summary

    twin = _copy(rng)
    out = tracker.step(plant.observe(1.0))
    assert out.plan is not None and float(out.plan.z_m) == 25.0
    from gcs_tracker.core.target_estimator import stack_estimates

    ests = [tracker.estimates[f"t{i}"] for i in range(4)]
    s = predict_summary(stack_estimates(ests), 1.0, params.horizon, 40, twin, n_offsets=21)
    ends = s.endpoints_m[:, :, 0].reshape(-1, 2).astype(float)  # every particle at t + H
    half = 25.0 * math.tan(params.camera.fov_h_rad / 2)
    inside = np.all(np.abs(ends - np.asarray(out.plan.xy_m)[-1]) <= half, axis=1)
    assert 0.3 < out.predicted_in_frame < 0.7
    assert out.predicted_in_frame == pytest.approx(float(np.mean(inside)), abs=1e-9)
