"""The targets' nominal paths (eq. 2.1-2.3 at the mean inputs) that the plan's centre follows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tracker.core.estimate_bank import EstimateBank
from gcs_tracker.core.nominal_path import NominalPaths, nominal_paths
from gcs_tracker.core.params import EstimatorParams, HorizonParams, TrackerParams
from gcs_tracker.core.particle_predictor import predict_particles
from gcs_tracker.core.target_estimator import (
    ParticleInputs,
    TargetEstimate,
    new_estimate,
    stack_estimates,
    update_estimate,
)
from gcs_tracker.core.tracking_cycle import TrackingCycle

HZ = HorizonParams()
EST = EstimatorParams()
S = np.arange(HZ.n_points) * HZ.dt_s


def test_a_constant_turn_is_a_circle() -> None:
    # a_lat = v^2 / r, a_lon = 0: a circle of radius r at speed v, started heading north
    v, r, age = 8.0, 60.0, 0.7
    path = nominal_paths([0.0, 0.0], 10.0, [v * v / r, 0.0, v, 0.0], 10.0 + age, HZ, 0.05)
    ang = v * (age + S) / r  # angle turned (clockwise from north: towards east)
    exact = np.stack([r * (1.0 - np.cos(ang)), r * np.sin(ang)], axis=-1)
    np.testing.assert_allclose(path, exact, atol=0.01)


def test_a_decelerating_target_stops_and_does_not_reverse() -> None:
    # 4 m/s east, braking at 2 m/s^2: stops after 2 s and 4 m
    path = nominal_paths([1.0, 2.0], 0.0, [0.0, -2.0, 4.0, math.pi / 2], 0.0, HZ, 0.05)
    stopped = S > 2.0 + 1e-9
    np.testing.assert_allclose(path[stopped], [[5.0, 2.0]] * int(np.sum(stopped)), atol=0.02)
    assert np.all(np.diff(path[:, 0]) >= -1e-12)


@pytest.mark.parametrize("age_s", [0.0, 0.35, 1.0, 2.6])
def test_it_is_every_particle_when_the_inputs_have_no_spread(age_s: float) -> None:
    # turning, accelerating; the fix age_s before now: the particles all equal the path
    mean = np.array([[0.8, 0.3, 7.0, 1.0]])
    inp = ParticleInputs(np.array([[3.0, -4.0]]), np.array([5.0]), mean, np.zeros((1, 4)))
    parts = predict_particles(inp, 5.0 + age_s, HZ, 3, np.random.default_rng(0))
    path = nominal_paths(inp.pos_m, inp.t_fix_s, mean, 5.0 + age_s, HZ, EST.min_speed_m_s)
    np.testing.assert_allclose(path[0], parts[0, 0], atol=0.02)


def test_the_particle_mean_runs_behind_the_nominal_path_when_courses_spread() -> None:
    # straight at 8 m/s with a course std of 0.5 rad: the mean's displacement shrinks by
    # exp(-0.5^2 / 2) = 0.88; the nominal path does not
    mean = np.array([[0.0, 0.0, 8.0, 0.0]])
    std = np.array([[0.0, 0.0, 0.0, 0.5]])
    inp = ParticleInputs(np.zeros((1, 2)), np.zeros(1), mean, std)
    parts = predict_particles(inp, 0.0, HZ, 20000, np.random.default_rng(1))
    north_mean = parts[0, :, -1, 1].mean()
    assert north_mean == pytest.approx(40.0 * math.exp(-0.125), rel=0.01)
    path = nominal_paths(inp.pos_m, inp.t_fix_s, mean, 0.0, HZ, EST.min_speed_m_s)
    assert path[0, -1, 1] == pytest.approx(40.0, abs=1e-9)


def _bank(rows: list[list[TargetEstimate | None]]) -> EstimateBank:
    """The tracking cycle's estimates holding these (None: an empty slot)."""
    bank = EstimateBank(len(rows), len(rows[0]), EST)
    for b, row in enumerate(rows):
        for j, est in enumerate(row):
            if est is not None:
                bank.set_estimate(b, j, est)
    return bank


def _estimate(fixes: list[tuple[float, float, float, float, float | None]]) -> TargetEstimate:
    est = new_estimate(fixes[0][0], fixes[0][1:3], fixes[0][3], fixes[0][4], EST)
    for t, x, y, v, c in fixes[1:]:
        est = update_estimate(est, t, (x, y), v, c, EST)
    return est


def test_paths_take_each_runs_estimates_and_hold_a_target_of_unknown_course() -> None:
    moving = _estimate([(0.0, 0.0, 0.0, 5.0, 0.0), (1.0, 0.0, 5.0, 5.0, 0.0)])
    unknown = _estimate([(1.0, 20.0, 30.0, 3.0, None)])  # speed, no course yet
    assert not unknown.course_known
    estimates = [[None, None], [unknown, moving], [moving, moving]]
    active = np.array([[False, False], [True, True], [True, False]])
    store = NominalPaths(3, HZ, 21, EST.min_speed_m_s)
    out = store.centres(1.5, np.array([1, 2]), active, _bank(estimates))
    assert out.shape == (2, 2, HZ.n_points, 2)
    np.testing.assert_allclose(out[0, 0], np.broadcast_to([20.0, 30.0], (HZ.n_points, 2)))
    inp = stack_estimates([moving])
    want = nominal_paths(inp.pos_m[0], 1.0, inp.mean[0], 1.5, HZ, EST.min_speed_m_s)
    np.testing.assert_allclose(out[0, 1], want)
    np.testing.assert_allclose(out[1, 0], want)
    assert out[0, 1, 0, 1] == pytest.approx(7.5)  # 0.5 s on at 5 m/s north
    np.testing.assert_array_equal(out[1, 1], 0.0)  # inactive: left at zero
    np.testing.assert_allclose(store.at_h(1), [[20.0, 30.0], want[-1]])


def test_paths_are_sliced_after_the_fix_and_made_again_at_a_new_fix_or_when_run_out() -> None:
    turning = _estimate([(0.0, 0.0, 0.0, 6.0, 0.0), (1.0, 0.0, 6.0, 6.0, 0.2)])
    store = NominalPaths(1, HZ, 11, EST.min_speed_m_s)  # E = 1 s
    active, runs = np.array([[True]]), np.array([0])
    inp = stack_estimates([turning])
    for t_s in (1.0, 1.3, 2.0, 2.7):  # sliced within E = 1 s; made again at 2.7 s
        out = store.centres(t_s, runs, active, _bank([[turning]]))
        want = nominal_paths(inp.pos_m[0], 1.0, inp.mean[0], t_s, HZ, EST.min_speed_m_s)
        np.testing.assert_allclose(out[0, 0], want, atol=1e-6)
        np.testing.assert_allclose(store.at_h(0)[0], want[-1], atol=1e-6)
    moved = update_estimate(turning, 3.0, (5.0, 12.0), 6.0, 0.4, EST)
    out = store.centres(3.0, runs, active, _bank([[moved]]))  # a new fix: made from it
    np.testing.assert_allclose(out[0, 0, 0], [5.0, 12.0])
    # a slot given to another target whose fix has the same time: made again too
    other = new_estimate(3.0, (-40.0, 2.0), 0.0, None, EST)
    out = store.centres(3.1, runs, active, _bank([[other]]))
    np.testing.assert_allclose(out[0, 0, 0], [-40.0, 2.0])
    # slots added later get room on first use
    both = store.centres(3.2, runs, np.array([[True, True]]), _bank([[other, moved]]))
    assert both.shape == (1, 2, HZ.n_points, 2)
    mean = stack_estimates([moved]).mean[0]
    want = nominal_paths([5.0, 12.0], 3.0, mean, 3.2, HZ, EST.min_speed_m_s)
    np.testing.assert_allclose(both[0, 1], want)


@pytest.mark.parametrize("nominal", [True, False])
def test_the_tracking_cycle_plans_its_centre_over_the_nominal_paths(nominal: bool) -> None:
    # one target weaving north at 8 m/s (its course spread over the window is 0.3 rad):
    # the plan's centre is its nominal path; with nominal_centre off, the particle mean,
    # which falls behind it
    params = TrackerParams(nominal_centre=nominal)
    cycle = TrackingCycle(params, 1, [np.random.default_rng(4)])
    pos = np.zeros(2)
    for k in range(8):
        cog = 0.3 * (-1) ** k
        cycle.add_fix(0, 0, float(k), pos, 8.0, cog % (2 * math.pi))
        pos = pos + 8.0 * np.array([math.sin(cog), math.cos(cog)])
    zero = np.zeros(1)
    out = cycle.step(7.5, np.array([[0.0, 50.0, 30.0]]), np.zeros((1, 3)), zero, zero)
    est = cycle.estimate(0, 0)
    assert est is not None
    inp = stack_estimates([est])
    path = nominal_paths(inp.pos_m[0], est.t_s, inp.mean[0], 7.5, HZ, EST.min_speed_m_s)
    gap_m = np.linalg.norm(out.plan_xy_m[0, -1] - path[-1])
    if nominal:
        assert gap_m < 1e-9
        np.testing.assert_allclose(cycle.shaper.expected_at_h(0)[0, 0], path[-1])
    else:
        assert gap_m > 1.0  # 5.5 s of spread courses: the mean runs behind
        np.testing.assert_allclose(cycle.shaper.expected_at_h(0)[0, 0], cycle.store.at_h(0)[0, 0])
