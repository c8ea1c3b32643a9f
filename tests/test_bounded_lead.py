"""The body-fixed camera's lead of bounded speed and acceleration (core/bounded_lead.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tracker.core import bounded_lead
from gcs_tracker.core.bounded_lead import BoundedLead, advance
from gcs_tracker.core.lead import LEAN_MAX, LeanFeedForward, steady_lean
from gcs_tracker.core.params import CameraParams, HorizonParams, TrackerParams, VehicleParams
from gcs_tracker.core.reference_shaping import ReferenceShaper
from gcs_tracker.core.trajectory import Plan

HZ = HorizonParams()
VEH = VehicleParams()
A_MAX = bounded_lead.ACCEL_MAX_M_S2
V_MAX = bounded_lead.SPEED_MAX_M_S


@pytest.fixture
def bounds_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """The law without its time constant: the bounds' own shape (accelerate, cruise, brake)."""
    monkeypatch.setattr(bounded_lead, "FILTER_TAU_S", math.inf)


def _line(v_m_s: tuple[float, float], n_runs: int = 1) -> np.ndarray:
    s = np.arange(HZ.n_points) * HZ.dt_s
    xy = np.stack([v_m_s[0] * s, v_m_s[1] * s], axis=-1)
    return np.broadcast_to(xy, (n_runs, *xy.shape)).copy()


def _fly(v_m_s: tuple[float, float], z_m: float, n_steps: int) -> tuple[np.ndarray, BoundedLead]:
    """The carried lead (m) at every control step of a plan at a steady velocity."""
    b = BoundedLead(1, HZ.n_points, HZ.dt_s, VEH)
    leads = [
        b.profile([0], k * HZ.dt_s, _line(v_m_s), np.array([z_m]))[0, 0] * z_m
        for k in range(n_steps)
    ]
    return np.array(leads), b


@pytest.mark.usefixtures("bounds_alone")
def test_the_lead_accelerates_cruises_and_brakes_within_its_bounds_onto_the_goal() -> None:
    v_m_s, z_m = (12.0, 0.0), 250.0  # a steady lean of 0.55: a lead of 136 m
    goal_m = steady_lean(_line(v_m_s), HZ.dt_s, VEH.c_d_per_s, VEH.g_m_s2)[0, 0, 0] * z_m
    leads, _ = _fly(v_m_s, z_m, 1500)
    np.testing.assert_array_equal(leads[:, 1], 0.0)  # along the velocity only
    rate = np.diff(leads[:, 0]) / HZ.dt_s
    accel = np.diff(rate) / HZ.dt_s
    assert rate.max() == pytest.approx(V_MAX)  # it reaches its top speed on 136 m
    # it brakes onto the goal: past it by under a millimetre (the last step's phase), and
    # back by less than one step's change of speed, no swing
    assert rate.min() >= -A_MAX * HZ.dt_s
    assert np.abs(accel).max() <= A_MAX + 1e-9
    assert leads[:, 0].max() <= goal_m + 1e-3
    # the time-optimal approach: accelerate, cruise, brake; there within a few seconds of
    # V/A + goal/V
    t_arrive_s = HZ.dt_s * int(np.argmax(leads[:, 0] >= goal_m - 1e-3))
    assert t_arrive_s <= V_MAX / A_MAX + goal_m / V_MAX + 3.0
    assert leads[-1, 0] == pytest.approx(goal_m)


def test_the_leads_speed_changes_continuously_where_the_rate_limited_leans_jumps() -> None:
    # a car at 12 m/s at 250 m, out of a hover: the rate-limited lean's lead speed jumps to
    # its limit at once, the bounded lead's changes by the acceleration bound per step
    v_m_s, z_m = (12.0, 0.0), 250.0
    leads, _ = _fly(v_m_s, z_m, 600)
    ff = LeanFeedForward(1, HZ.n_points, HZ.dt_s, VEH)
    xy, z = _line(v_m_s), np.array([z_m])
    old = np.array([ff.profile([0], k * HZ.dt_s, xy, z)[0, 0, 0] for k in range(600)]) * z_m
    old_speed, new_speed = np.diff(old) / HZ.dt_s, np.diff(leads[:, 0]) / HZ.dt_s
    assert old_speed[0] == pytest.approx(3.0)  # LEAD_RATE_M_S from the first step
    assert np.abs(np.diff(new_speed)).max() <= A_MAX * HZ.dt_s + 1e-9
    assert new_speed.max() == pytest.approx(V_MAX)  # the same top speed, reached in 30 s
    first_top = int(np.argmax(new_speed >= V_MAX - 1e-9))
    assert first_top == pytest.approx(V_MAX / A_MAX / HZ.dt_s, abs=2)


def test_a_small_gap_closes_with_the_time_constant() -> None:
    # 0.8 m short of a goal that holds still, at rest: the lead's speed never exceeds
    # gap / FILTER_TAU_S, so it closes the gap no faster than the first-order law
    lead, rate = np.zeros((1, 2)), np.zeros((1, 2))
    goal = np.array([[0.8, 0.0]])
    for _ in range(300):
        gap_m = goal[0, 0] - lead[0, 0]
        lead, rate = advance(lead, rate, goal, HZ.dt_s)
        assert rate[0, 0] <= gap_m / bounded_lead.FILTER_TAU_S + 1e-12
    assert lead[0, 0] == pytest.approx(0.8 * (1.0 - math.exp(-30.0 / 8.0)), abs=0.05)


def test_the_profile_is_the_law_flown_on_and_ahead_agrees() -> None:
    b = BoundedLead(1, HZ.n_points, HZ.dt_s, VEH)
    z = np.array([200.0])
    for k in range(30):
        prof = b.profile([0], k * HZ.dt_s, _line((10.0, 4.0)), z)
    # the profile's points are the carried lead of the next steps, for an unchanged plan
    nxt = b.profile([0], 30 * HZ.dt_s, _line((10.0, 4.0)), z)
    np.testing.assert_allclose(nxt[0, 0], prof[0, 1], atol=1e-12)
    assert np.linalg.norm(prof[0, -1]) > np.linalg.norm(prof[0, 0])  # still growing at t + H
    np.testing.assert_allclose(b.ahead([0], HZ.horizon_s)[0], nxt[0, -1], atol=1e-12)
    # one 0.5 s step carries as five 0.1 s steps
    c = BoundedLead(1, HZ.n_points, HZ.dt_s, VEH)
    for k in range(31):
        c.profile([0], k * HZ.dt_s, _line((10.0, 4.0)), z)
    late_b = b.profile([0], 3.5, _line((10.0, 4.0)), z)
    for k in range(31, 36):
        late_c = c.profile([0], k * HZ.dt_s, _line((10.0, 4.0)), z)
    np.testing.assert_allclose(late_b[0, 0], late_c[0, 0], atol=1e-9)


def test_reset_starts_level_at_rest_and_leans_are_capped() -> None:
    b = BoundedLead(2, HZ.n_points, HZ.dt_s, VEH)
    z = np.array([100.0, 100.0])
    first = b.profile([0, 1], 0.0, _line((40.0, 0.0), 2), z)
    np.testing.assert_array_equal(first[:, 0], 0.0)  # nothing carried: level
    for k in range(1, 50):  # 5 s on, the lead still accelerating
        b.profile([0, 1], k * HZ.dt_s, _line((40.0, 0.0), 2), z)
    b.reset([1])  # a hover: level again, and at rest
    again = b.profile([0, 1], 5.0, _line((40.0, 0.0), 2), z)
    np.testing.assert_array_equal(again[1, 0], 0.0)
    np.testing.assert_allclose(again[1, 1, 0] * 100.0, A_MAX * HZ.dt_s**2, atol=1e-12)
    assert again[0, 1, 0] > again[0, 0, 0] + 0.1 * A_MAX * 4.9 * HZ.dt_s / 100.0  # run 0 moves on
    for k in range(51, 3000):
        out = b.profile([0, 1], k * HZ.dt_s, _line((40.0, 0.0), 2), z)
    np.testing.assert_allclose(out[:, :, 0], LEAN_MAX)  # 40 m/s asks more than the cap


@pytest.mark.usefixtures("bounds_alone")
def test_a_goal_that_jumps_back_is_met_by_braking_at_the_bound() -> None:
    # the lead runs at 5 m/s towards a goal that jumps back behind it: its speed changes
    # by the acceleration bound per step, never at once
    lead, rate = np.array([[9.9, 0.0]]), np.array([[5.0, 0.0]])
    goal = np.array([[0.0, 0.0]])
    speeds = []
    for _ in range(2500):
        lead, rate = advance(lead, rate, goal, 0.1)
        speeds.append(rate[0, 0])
    assert np.abs(np.diff([5.0, *speeds])).max() <= A_MAX * 0.1 + 1e-12
    assert lead[0, 0] == pytest.approx(0.0, abs=1e-3)  # then comes back onto the goal
    lead, rate = advance(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[0.0, 50.0]]), 0.0)
    np.testing.assert_array_equal(lead, 0.0)  # a zero step changes nothing
    np.testing.assert_array_equal(rate, 0.0)


def test_the_shaper_uses_the_bounded_lead_for_a_fixed_camera_only() -> None:
    for gimbaled, expect in ((False, BoundedLead), (True, LeanFeedForward)):
        params = TrackerParams(camera=CameraParams(gimbaled=gimbaled), bounded_lead=True)
        assert isinstance(ReferenceShaper(params, 1)._lead, expect)
    shaper = ReferenceShaper(
        TrackerParams(camera=CameraParams(gimbaled=False), bounded_lead=True), 1
    )
    z = np.array([150.0])
    for k in range(20):
        plan = Plan(xy_m=_line((8.0, 0.0)), z_m=z)
        _, lean = shaper.shape([0], k * HZ.dt_s, plan, z)
    assert lean is not None
    assert np.all(np.diff(lean[0, :, 0]) > 0.0)  # the stand-off grows over the horizon
