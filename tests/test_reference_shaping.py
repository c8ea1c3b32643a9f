"""The reference shaping of the tracking cycle: lean feed-forward, altitude ramp, plan blend."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tracker.core import altitude_ramp, lead, reference_shaping
from gcs_tracker.core.altitude_ramp import AltitudeRamp
from gcs_tracker.core.camera import frame_centre_m
from gcs_tracker.core.lead import LeanFeedForward, steady_lean
from gcs_tracker.core.params import (
    AltitudeParams,
    CameraParams,
    HorizonParams,
    TrackerParams,
    VehicleParams,
)
from gcs_tracker.core.reference_shaping import PlanBlend
from gcs_tracker.core.trajectory import NY_FIXED, NY_GIMBALED, Plan, reference_vector

HZ = HorizonParams()
VEH = VehicleParams()
ALT = AltitudeParams(z_min_m=10.0, z_max_m=200.0)


def _line(v_m_s: tuple[float, float], n_runs: int = 1) -> np.ndarray:
    s = np.arange(HZ.n_points) * HZ.dt_s
    xy = np.stack([v_m_s[0] * s, v_m_s[1] * s], axis=-1)
    return np.broadcast_to(xy, (n_runs, *xy.shape)).copy()


# ---------------------------------------------------------------- steady lean
def test_steady_lean_is_drag_times_velocity_over_g_per_axis() -> None:
    lean_v = steady_lean(_line((4.0, -6.0)), HZ.dt_s, VEH.c_d_per_s, VEH.g_m_s2)
    assert lean_v.shape == (1, HZ.n_points, 2)
    expected = np.array([4.0, -6.0]) * VEH.c_d_per_s / VEH.g_m_s2  # eq. 2.11 rows 7-8
    np.testing.assert_allclose(lean_v[0], np.broadcast_to(expected, (HZ.n_points, 2)))


def test_steady_lean_takes_the_velocity_at_the_start_of_the_plan() -> None:
    # a plan that runs at 6 m/s for its first second and slows to 2 m/s after
    s = np.arange(HZ.n_points) * HZ.dt_s
    x = np.where(s <= 1.0, 6.0 * s, 6.0 + 2.0 * (s - 1.0))
    xy = np.stack([x, np.zeros_like(x)], axis=-1)[None]
    lean_v = steady_lean(xy, HZ.dt_s, VEH.c_d_per_s, VEH.g_m_s2)
    assert lean_v[0, -1, 0] == pytest.approx(6.0 * VEH.c_d_per_s / VEH.g_m_s2)


def test_steady_lean_is_capped() -> None:
    lean_v = steady_lean(_line((60.0, 60.0)), HZ.dt_s, VEH.c_d_per_s, VEH.g_m_s2)
    assert np.linalg.norm(lean_v[0, 0]) == pytest.approx(lead.LEAN_MAX)
    assert lean_v[0, 0, 0] == pytest.approx(lean_v[0, 0, 1])  # direction kept


# ------------------------------------------------------------ lean carried
def test_lean_feed_forward_moves_towards_a_new_lean_at_the_lead_rate() -> None:
    ff = LeanFeedForward(2, HZ.n_points, HZ.dt_s, VEH)
    z_m = np.array([100.0, 100.0])
    first = ff.profile([0, 1], 0.0, _line((10.0, 0.0), 2), z_m)
    np.testing.assert_array_equal(first, 0.0)  # nothing carried: level, not the lean
    target = steady_lean(_line((10.0, 0.0), 2), HZ.dt_s, VEH.c_d_per_s, VEH.g_m_s2)[0, 0, 0]
    out = ff.profile([0, 1], 0.1, _line((10.0, 0.0), 2), z_m)
    # the step is the smaller of the blend (1 - exp(-dt / tau)) and the rate limit
    step = min(target * -math.expm1(-0.1 / lead.TAU_S), lead.LEAD_RATE_M_S / 100.0 * 0.1)
    np.testing.assert_allclose(out[:, :, 0], step)
    # many steps later it has arrived
    for k in range(2, 2000):
        out = ff.profile([0, 1], 0.1 * k, _line((10.0, 0.0), 2), z_m)
    np.testing.assert_allclose(out[:, :, 0], target, rtol=1e-6)


def test_lean_feed_forward_rate_scales_with_altitude_and_reset_restarts() -> None:
    ff = LeanFeedForward(2, HZ.n_points, HZ.dt_s, VEH)
    ff.profile([0, 1], 0.0, np.zeros((2, HZ.n_points, 2)), np.array([50.0, 200.0]))
    out = ff.profile([0, 1], 1.0, _line((20.0, 0.0), 2), np.array([50.0, 200.0]))
    # the lead z lean moved by at most LEAD_RATE_M_S in 1 s at either altitude
    assert 50.0 * out[0, 0, 0] <= lead.LEAD_RATE_M_S + 1e-9
    assert 200.0 * out[1, 0, 0] == pytest.approx(lead.LEAD_RATE_M_S)
    ff.reset([1])  # a hover: the lead starts level again and grows at the lead rate
    again = ff.profile([1], 2.0, _line((20.0, 0.0)), np.array([200.0]))
    np.testing.assert_array_equal(again, 0.0)
    again = ff.profile([1], 2.5, _line((20.0, 0.0)), np.array([200.0]))
    assert 200.0 * again[0, 0, 0] == pytest.approx(0.5 * lead.LEAD_RATE_M_S)
    np.testing.assert_array_equal(again[0, :, 1], 0.0)
    kept = ff.profile([0], 2.5, _line((20.0, 0.0)), np.array([50.0]))  # run 0 carried on
    assert kept[0, 0, 0] > out[0, 0, 0]


def test_lean_out_of_a_hover_is_rate_limited_then_filtered() -> None:
    # from level, the lean rises at the rate limit alone (no time constant) until it
    # first reaches the steady lean; a later change of plan is filtered again
    ff = LeanFeedForward(1, HZ.n_points, HZ.dt_s, VEH)
    z_m = np.array([100.0])
    v_m_s = 0.01 * VEH.g_m_s2 / VEH.c_d_per_s  # a steady lean of 0.01
    rate_step = lead.LEAD_RATE_M_S / 100.0 * 0.1  # 0.003 per step
    got = [ff.profile([0], 0.1 * k, _line((v_m_s, 0.0)), z_m)[0, 0, 0] for k in range(6)]
    np.testing.assert_allclose(got, [0.0, rate_step, 2 * rate_step, 3 * rate_step, 0.01, 0.01])
    out = ff.profile([0], 0.6, _line((2.0 * v_m_s, 0.0)), z_m)  # the plan speeds up
    assert out[0, 0, 0] == pytest.approx(0.01 + 0.01 * -math.expm1(-0.1 / lead.TAU_S))
    ff.reset([0])  # a hover: out of it at the rate limit again
    out = ff.profile([0], 1.0, _line((v_m_s, 0.0)), z_m)
    out = ff.profile([0], 1.1, _line((v_m_s, 0.0)), z_m)
    assert out[0, 0, 0] == pytest.approx(rate_step)


# ------------------------------------------------------------ reference rows
def test_reference_with_lean_puts_the_fixed_cameras_frame_on_the_plan() -> None:
    xy = _line((5.0, 3.0))
    z = np.array([150.0])
    lean_v = np.broadcast_to(np.array([0.2, -0.1]), xy.shape)
    plan = Plan(xy_m=xy, z_m=z)
    fixed = CameraParams(gimbaled=False)
    ref = reference_vector(plan, fixed, HZ, lean_v).reshape(HZ.n_steps, NY_FIXED)
    np.testing.assert_allclose(ref[:, 3:5], lean_v[0, 1:])  # desired roll and pitch
    np.testing.assert_allclose(ref[:, 5:7], xy[0, 1:])  # camera rows keep the centre
    np.testing.assert_allclose(ref[:, :2], xy[0, 1:] + 150.0 * lean_v[0, 1:])  # the lead
    # the exact tilted frame centre at that pose and lean lands on the plan's centre
    phi, theta = np.arctan(0.2 * np.cos(np.arctan(-0.1))), np.arctan(-0.1)
    veh = np.concatenate([ref[0, :2], [150.0]])
    np.testing.assert_allclose(frame_centre_m(veh, phi, theta, fixed), xy[0, 1], atol=1e-9)
    gimb = reference_vector(plan, CameraParams(), HZ, lean_v).reshape(HZ.n_steps, NY_GIMBALED)
    np.testing.assert_allclose(gimb[:, :2], xy[0, 1:])  # no lead for a gimbaled camera
    np.testing.assert_allclose(gimb[:, 3:5], lean_v[0, 1:])


def test_reference_takes_the_altitude_profile() -> None:
    xy = _line((1.0, 0.0))
    prof = np.linspace(50.0, 60.0, HZ.n_points)[None]
    plan = Plan(xy_m=xy, z_m=np.array([60.0]), z_profile_m=prof)
    ref = reference_vector(plan, CameraParams(), HZ).reshape(HZ.n_steps, NY_GIMBALED)
    np.testing.assert_allclose(ref[:, 2], prof[0, 1:])


# ------------------------------------------------------------ altitude ramp
def test_ramp_starts_at_the_vehicle_and_reaches_the_need_at_h() -> None:
    ramp = AltitudeRamp(1, HZ, ALT)
    prof = ramp.profile([0], 0.0, np.array([80.0]), np.array([30.0]))
    assert prof.shape == (1, HZ.n_points)
    assert prof[0, 0] == 30.0 and prof[0, -1] == 80.0
    np.testing.assert_allclose(np.diff(prof[0]), 50.0 / HZ.n_steps)  # a straight line


def test_ramp_is_continuous_when_the_need_jumps() -> None:
    ramp = AltitudeRamp(1, HZ, ALT)
    ramp.profile([0], 0.0, np.array([80.0]), np.array([30.0]))
    # a new fix 1 s later says 120 m: the ramp starts where the old one is now
    prof = ramp.profile([0], 1.0, np.array([120.0]), np.array([0.0]))
    assert prof[0, 0] == pytest.approx(30.0 + 50.0 / 5.0)
    assert prof[0, -1] == 120.0


def test_descent_rate_is_slow_for_a_small_gap_and_fast_for_a_large_one() -> None:
    lo, hi = altitude_ramp.DESCENT_MIN_M_S, altitude_ramp.DESCENT_MAX_M_S
    g_m = altitude_ramp.DESCENT_GAP_M
    assert 0.0 < lo < hi
    gaps = np.array([-50.0, 0.0, 10.0, 0.5 * g_m, 0.8 * g_m, g_m, 3.0 * g_m])
    want = [lo, lo, lo, max(lo, hi / 4.0), max(lo, 0.64 * hi), hi, hi]
    np.testing.assert_allclose(altitude_ramp.descent_rate_m_s(gaps), want)


def test_ramp_descends_at_the_scheduled_rate_and_respects_the_range() -> None:
    ramp = AltitudeRamp(4, HZ, ALT)
    start = np.array([100.0, 150.0, 190.0, 150.0])
    ramp.profile(range(4), 0.0, start, start)
    z0 = ramp.now_m(range(4), 0.1)
    # the need falls a little (run 0), far (run 2), rises past the ceiling (run 1),
    # and falls by less than the scheduled drop (run 3)
    need = np.array([z0[0] - 20.0, 500.0, 40.0, z0[3] - 3.0])
    prof = ramp.profile(range(4), 0.1, need, np.zeros(4))
    np.testing.assert_allclose(prof[:, 0], z0)  # the vehicle is asked to stay where it is
    slow = altitude_ramp.DESCENT_MIN_M_S * HZ.horizon_s
    fast = altitude_ramp.DESCENT_MAX_M_S * HZ.horizon_s
    assert prof[0, -1] == pytest.approx(z0[0] - slow)  # a small dip: a gentle descent
    assert prof[1, -1] == ALT.z_max_m  # clamped at the ceiling
    assert prof[2, -1] == pytest.approx(z0[2] - fast)  # far above the need: quickly down
    assert prof[3, -1] == pytest.approx(need[3])  # never below the need
    assert np.all(np.diff(prof[[0, 2, 3]], axis=1) < 0.0)  # every descent goes down
    ramp.reset([0])
    again = ramp.profile([0], 0.2, np.array([20.0]), np.array([5.0]))
    assert again[0, 0] == ALT.z_min_m  # restarted from the vehicle, within the range


def test_a_body_fixed_camera_descends_at_its_constant_limit() -> None:
    rate = altitude_ramp.DESCENT_FIXED_M_S
    gaps = np.array([-5.0, 0.0, 30.0, 150.0, 400.0])
    np.testing.assert_allclose(altitude_ramp.descent_rate_m_s(gaps, gimbaled=False), rate)
    # the shaper gives each camera its ramp: the same large drop, two descents
    drops = {}
    for gimbaled in (True, False):
        params = TrackerParams(camera=CameraParams(gimbaled=gimbaled), altitude=ALT)
        shaper = reference_shaping.ReferenceShaper(params, 1)
        for t_s, need in ((0.0, 190.0), (0.1, 30.0)):
            plan = Plan(xy_m=_line((0.0, 0.0)), z_m=np.array([need]))
            shaped, _ = shaper.shape(
                [0], t_s, plan, np.array([190.0]), xy_now_m=np.array([[0.0, 0.0]])
            )
        assert shaped.z_profile_m is not None
        drops[gimbaled] = shaped.z_profile_m[0, 0] - shaped.z_profile_m[0, -1]
        if not gimbaled:  # no hold for the fixed camera: far off the plan it still descends
            far = reference_shaping.ReferenceShaper(params, 1)
            for t_s, need in ((0.0, 190.0), (0.1, 30.0)):
                plan = Plan(xy_m=_line((0.0, 0.0)), z_m=np.array([need]))
                off, _ = far.shape([0], t_s, plan, np.array([190.0]), np.array([[150.0, 0.0]]))
            assert off.z_profile_m is not None
            np.testing.assert_allclose(off.z_profile_m, shaped.z_profile_m)
    assert drops[False] == pytest.approx(rate * HZ.horizon_s)
    assert drops[True] == pytest.approx(altitude_ramp.DESCENT_MAX_M_S * HZ.horizon_s)


def test_ramp_descends_no_lower_than_the_hold_and_never_climbs_for_it() -> None:
    ramp = AltitudeRamp(4, HZ, ALT)
    start = np.full(4, 190.0)
    ramp.profile(range(4), 0.0, start, start)
    need = np.array([30.0, 30.0, 30.0, 195.0])
    hold = np.array([150.0, 189.0, 250.0, 100.0])
    prof = ramp.profile(range(4), 0.1, need, np.zeros(4), hold)
    rate = altitude_ramp.descent_rate_m_s(190.0 - 150.0)  # scheduled on the gap to the hold
    assert prof[0, -1] == pytest.approx(max(150.0, 190.0 - float(rate) * HZ.horizon_s))
    assert prof[1, -1] == pytest.approx(189.0)  # the hold is reached at t + H, not passed
    assert prof[2, -1] == pytest.approx(190.0)  # a hold above the vehicle: it stays
    assert prof[3, -1] == pytest.approx(195.0)  # the need above the hold: it climbs to it


def test_gimbaled_shaper_holds_the_height_while_the_vehicle_is_off_the_plan() -> None:
    params = TrackerParams(camera=CameraParams(), altitude=ALT)
    half = math.tan(params.camera.fov_v_rad / 2.0)
    ends = {}
    for offset_m in (0.0, 70.0, -70.0):
        shaper = reference_shaping.ReferenceShaper(params, 1)
        for t_s, need in ((0.0, 190.0), (0.1, 30.0)):  # a plan moving north at 8 m/s
            north_m = 8.0 * t_s  # where the plan's centre is now (40 m further at t + H)
            plan = Plan(xy_m=_line((0.0, 8.0)) + np.array([0.0, north_m]), z_m=np.array([need]))
            now_m = np.array([[0.0, north_m + offset_m]])  # off the plan's centre now
            shaped, _ = shaper.shape([0], t_s, plan, np.array([190.0]), xy_now_m=now_m)
        assert shaped.z_profile_m is not None
        ends[offset_m] = shaped.z_profile_m[0, -1]
    fast = altitude_ramp.DESCENT_MAX_M_S * HZ.horizon_s
    assert ends[0.0] == pytest.approx(190.0 - fast)  # over the plan: down at the schedule
    hold_m = 30.0 + 70.0 / half  # the frame from 70 m off holds what the plan's frame holds
    rate = float(altitude_ramp.descent_rate_m_s(190.0 - hold_m))
    for off in (70.0, -70.0):
        assert ends[off] == pytest.approx(190.0 - rate * HZ.horizon_s)
        assert ends[off] > hold_m


def test_ramp_keeps_the_framing_guarantee_whatever_the_need_does() -> None:
    # the framing guarantee: at t + H the ramp is at or above the need (below the ceiling)
    rng = np.random.default_rng(3)
    ramp = AltitudeRamp(8, HZ, ALT)
    z_now = np.full(8, 30.0)
    for k in range(300):
        need = np.clip(rng.uniform(0.0, 260.0, 8), ALT.z_min_m, ALT.z_max_m)
        prof = ramp.profile(range(8), 0.1 * k, need, z_now)
        assert np.all(prof[:, -1] >= need - 1e-9)
        assert np.all((prof >= ALT.z_min_m - 1e-9) & (prof <= ALT.z_max_m + 1e-9))
        rate = altitude_ramp.descent_rate_m_s(prof[:, 0] - need)
        assert np.all(prof[:, -1] >= prof[:, 0] - rate * HZ.horizon_s - 1e-9)


# --------------------------------------------------------------- plan blend
def test_plan_blend_closes_a_jump_with_the_time_constant() -> None:
    blend = PlanBlend(1, HZ.n_points, HZ.dt_s)
    xy = _line((2.0, 0.0))
    np.testing.assert_array_equal(blend.update([0], 0.0, xy), xy)  # nothing carried
    jumped = xy + np.array([0.1 * 2.0 + 10.0, 0.0])  # a new plan 10 m further at t = 0.1
    out = blend.update([0], 0.1, jumped)
    tau = reference_shaping.BLEND_TAU_S
    gap = -10.0 * math.exp(-0.1 / tau)  # the old plan at t = 0.1 minus the new, decayed
    decay = np.exp(-np.arange(HZ.n_points) * HZ.dt_s / tau)
    np.testing.assert_allclose(out[0, :, 0], jumped[0, :, 0] + gap * decay)
    np.testing.assert_allclose(out[0, :, 1], 0.0)
