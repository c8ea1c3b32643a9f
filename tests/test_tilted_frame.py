"""The body-fixed camera's tilted-frame plan: aim, least altitude, and its place in the cycle."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest

from gcs_tracker.core import reference_shaping
from gcs_tracker.core.camera import frame_centre_m, image_coords, required_altitude_m
from gcs_tracker.core.lead import LeanFeedForward
from gcs_tracker.core.params import CameraParams, HorizonParams, TrackerParams, VehicleParams
from gcs_tracker.core.reference_shaping import AimOffset, ReferenceShaper
from gcs_tracker.core.tilted_frame import lean_attitude_rad, tilted_altitude_m, tilted_framing
from gcs_tracker.core.tracking_cycle import TrackingCycle
from gcs_tracker.core.trajectory import Plan, predicted_share
from gcs_tracker.errors import InputError
from gcs_tracker.sim.flight_bound import tilted_frame_altitude_m

HZ = HorizonParams()
#: a non-square frame with a buffer: an axis swap or a dropped buffer shows
CAM = CameraParams(
    gimbaled=False, fov_h_rad=math.radians(70.0), fov_v_rad=math.radians(50.0), buffer=0.1
)


def _boxes(rng: np.random.Generator, n_t: int = 5) -> tuple[np.ndarray, np.ndarray]:
    centre = rng.normal(0.0, 60.0, (n_t, 2)) + np.array([1500.0, -400.0])
    half = rng.uniform(0.0, 20.0, (n_t, 2))
    return centre - half, centre + half


def _corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.concatenate([lo, hi, np.c_[lo[:, 0], hi[:, 1]], np.c_[hi[:, 0], lo[:, 1]]])


def _true_uv(points: np.ndarray, aim: np.ndarray, z: float, lean: np.ndarray) -> np.ndarray:
    """Image coordinates (core.camera, the exact projection) from the vehicle at aim + z lean."""
    phi, theta = lean_attitude_rad(lean)
    veh = np.concatenate([aim + z * lean, [z]])
    return image_coords(points, veh, phi, theta, CAM)


@pytest.mark.parametrize("seed", range(6))
def test_every_box_corner_is_inside_the_true_tilted_frame_with_the_buffer_and_one_on_its_edge(
    seed: int,
) -> None:
    rng = np.random.default_rng(seed)
    lo, hi = _boxes(rng)
    lean = rng.normal(0.0, 0.25, 2)
    aim, z = tilted_framing(lo, hi, np.ones(5, dtype=bool), lean, CAM)
    uv = _true_uv(_corners(lo, hi), aim, float(z), lean)
    usable = 1.0 - CAM.buffer
    assert np.all(np.abs(uv) <= usable + 1e-9)  # every corner framed, buffer kept
    assert np.abs(uv).max() == pytest.approx(usable, abs=1e-9)  # and no higher than needed
    # the frame's centre (optical axis on the ground) is the aim
    phi, theta = lean_attitude_rad(lean)
    veh = np.concatenate([aim + z * lean, [z]])
    np.testing.assert_allclose(frame_centre_m(veh, phi, theta, CAM), aim, atol=1e-9)


def test_equal_slack_per_pair_of_edges_so_the_aim_centres_the_group_between_them() -> None:
    rng = np.random.default_rng(11)
    lo, hi = _boxes(rng)
    lean = np.array([0.3, -0.1])
    aim, z = tilted_framing(lo, hi, np.ones(5, dtype=bool), lean, CAM)
    uv = _true_uv(_corners(lo, hi), aim, float(z), lean)
    # both edges of a pair have the same slack (3); on the axis that sets the altitude
    # both are zero: the group touches both of its edges
    reach = np.abs(uv).max(axis=0)
    binding = int(np.argmax(reach))
    assert uv[:, binding].max() == pytest.approx(-uv[:, binding].min(), abs=1e-9)


def test_zero_lean_is_the_nadir_footprint_about_the_boxes_rectangle() -> None:
    rng = np.random.default_rng(3)
    lo, hi = _boxes(rng)
    aim, z = tilted_framing(lo, hi, np.ones(5, dtype=bool), np.zeros(2), CAM)
    rect = 0.5 * (lo.min(axis=0) + hi.max(axis=0))
    np.testing.assert_allclose(aim, rect, atol=1e-9)
    assert z == pytest.approx(float(required_altitude_m(_corners(lo, hi) - rect, CAM)))


def test_no_lower_than_the_linear_programme_and_below_nadir_for_a_group_along_its_lean() -> None:
    # a group strung out along east, the vehicle leaning east (moving east at ~13 m/s)
    east = np.array([-120.0, -60.0, 0.0, 50.0, 110.0])
    centre = np.stack([east, 0.3 * east + np.array([5.0, -8.0, 0.0, 6.0, -4.0])], axis=-1)
    lo, hi = centre - 8.0, centre + 8.0
    lean = np.array([0.6, 0.0]) * 0.5
    aim, z = tilted_framing(lo, hi, np.ones(5, dtype=bool), lean, CAM)
    phi, theta = lean_attitude_rad(lean)
    z_lp, _ = tilted_frame_altitude_m(_corners(lo, hi), float(phi), float(theta), CAM, 0.0)
    assert z >= z_lp - 1e-6  # the least altitude with any placement is a bound
    nadir = float(required_altitude_m(_corners(lo, hi) - 0.5 * (lo.min(0) + hi.max(0)), CAM))
    assert z < 0.95 * nadir  # the tilted frame is longer along the track
    assert aim[0] > 0.5 * (lo[:, 0].min() + hi[:, 0].max())  # aimed ahead of the group


def test_the_altitude_for_another_aim_frames_every_corner_about_that_aim() -> None:
    rng = np.random.default_rng(5)
    lo, hi = _boxes(rng)
    lean = np.array([-0.2, 0.15])
    aim, _ = tilted_framing(lo, hi, np.ones(5, dtype=bool), lean, CAM)
    other = aim + np.array([12.0, -7.0])
    z = tilted_altitude_m(lo, hi, np.ones(5, dtype=bool), lean, other, CAM)
    uv = _true_uv(_corners(lo, hi), other, float(z), lean)
    assert np.abs(uv).max() == pytest.approx(1.0 - CAM.buffer, abs=1e-9)


def test_inactive_boxes_are_not_framed_and_shapes_are_checked() -> None:
    rng = np.random.default_rng(8)
    lo, hi = _boxes(rng)
    far_lo, far_hi = lo.copy(), hi.copy()
    far_lo[2] += 5000.0
    far_hi[2] += 5000.0
    active = np.array([True, True, False, True, True])
    a1, z1 = tilted_framing(lo, hi, active, np.array([0.2, 0.1]), CAM)
    a2, z2 = tilted_framing(far_lo, far_hi, active, np.array([0.2, 0.1]), CAM)
    np.testing.assert_array_equal(a1, a2)
    assert z1 == z2
    with pytest.raises(InputError):
        tilted_framing(lo, hi, np.zeros(5, dtype=bool), np.zeros(2), CAM)
    with pytest.raises(InputError):
        tilted_framing(lo, hi[:4], np.ones(5, dtype=bool), np.zeros(2), CAM)


def test_batch_equals_one_at_a_time() -> None:
    rng = np.random.default_rng(9)
    pairs = [_boxes(rng) for _ in range(3)]
    lo = np.stack([p[0] for p in pairs])
    hi = np.stack([p[1] for p in pairs])
    lean = rng.normal(0.0, 0.2, (3, 2))
    act = np.ones((3, 5), dtype=bool)
    aims, zs = tilted_framing(lo, hi, act, lean, CAM)
    for r in range(3):
        a, z = tilted_framing(lo[r], hi[r], act[r], lean[r], CAM)
        np.testing.assert_allclose(aims[r], a, rtol=0, atol=1e-9)
        assert zs[r] == pytest.approx(float(z), abs=1e-9)


# ------------------------------------------------------------- lean ahead
def test_the_lean_ahead_is_what_the_feed_forward_would_carry_after_the_horizon() -> None:
    veh = VehicleParams()
    ff = LeanFeedForward(2, HZ.n_points, HZ.dt_s, veh)
    s = np.arange(HZ.n_points) * HZ.dt_s
    xy = np.stack([np.stack([8.0 * s, -3.0 * s], -1), np.stack([0.0 * s, 12.0 * s], -1)])
    z = np.array([150.0, 60.0])
    ff.profile([0, 1], 0.0, xy, z)  # both lean out of the hover at the rate limit
    ff.profile([0, 1], 20.0, xy, z)
    ahead = ff.ahead([0, 1], HZ.horizon_s)
    twin = copy.deepcopy(ff)
    target = twin._target.copy()
    carried = twin.update([0, 1], 20.0 + HZ.horizon_s, target, twin._rate.copy())
    np.testing.assert_allclose(ahead, carried, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ff.ahead([0, 1], HZ.horizon_s), ahead)  # nothing changed
    fresh = LeanFeedForward(1, HZ.n_points, HZ.dt_s, veh)
    np.testing.assert_array_equal(fresh.ahead([0], HZ.horizon_s), np.zeros((1, 2)))


# ------------------------------------------------------- the shaped plan
def _plan_inputs() -> tuple[Plan, np.ndarray, np.ndarray, np.ndarray]:
    s = np.arange(HZ.n_points) * HZ.dt_s
    xy = np.stack([1000.0 + 9.0 * s, -200.0 + 2.0 * s], axis=-1)[None]  # moving east
    rng = np.random.default_rng(4)
    lo, hi = _boxes(rng)
    lo, hi = lo[None] - np.array([500.0, -200.0]), hi[None] - np.array([500.0, -200.0])
    z = np.array([float(required_altitude_m((_corners(lo[0], hi[0]) - xy[0, -1])[None], CAM)[0])])
    return Plan(xy_m=xy, z_m=z, z_unclamped_m=z), lo, hi, np.ones((1, 5), dtype=bool)


def _params(gimbaled: bool, tilted: bool) -> TrackerParams:
    return TrackerParams(camera=replace(CAM, gimbaled=gimbaled), tilted_frame_plan=tilted)


def test_the_fixed_cameras_plan_is_framed_in_the_tilted_frame_at_the_lean_ahead() -> None:
    plan, lo, hi, act = _plan_inputs()
    shaper = ReferenceShaper(_params(False, True), 1)
    z_now = np.array([40.0])
    shaped, lean = shaper.shape([0], 0.0, plan, z_now, (lo, hi, act))
    assert lean is not None and shaped.frame_lean is not None
    twin = ReferenceShaper(_params(False, True), 1)  # the lean ahead, from a twin
    twin_lead = twin._lead
    assert twin_lead is not None
    twin_lead.profile([0], 0.0, plan.xy_m, z_now)
    lean_h = twin_lead.ahead([0], HZ.horizon_s)
    np.testing.assert_array_equal(shaped.frame_lean, lean_h)
    aim, z_need = tilted_framing(lo, hi, act, lean_h, CAM)
    np.testing.assert_allclose(shaped.xy_m[:, -1], aim, atol=1e-9)  # first plan: the aim
    np.testing.assert_allclose(shaped.xy_m - shaped.xy_m[:, -1:], plan.xy_m - plan.xy_m[:, -1:])
    np.testing.assert_allclose(shaped.z_unclamped_m, z_need)
    assert shaped.z_profile_m is not None and shaped.z_profile_m[0, -1] == pytest.approx(
        float(np.clip(z_need[0], 10.0, 200.0))
    )  # the ramp's goal


def test_the_gimbaled_plan_and_the_flag_off_are_the_nadir_plan_unchanged() -> None:
    plan, lo, hi, act = _plan_inputs()
    for gimbaled, tilted in ((True, True), (False, False)):
        a = ReferenceShaper(_params(gimbaled, tilted), 1)
        b = ReferenceShaper(_params(gimbaled, tilted), 1)
        pa, la = a.shape([0], 0.0, plan, np.array([40.0]), (lo, hi, act))
        pb, lb = b.shape([0], 0.0, plan, np.array([40.0]))
        np.testing.assert_array_equal(pa.xy_m, pb.xy_m)
        np.testing.assert_array_equal(pa.z_m, plan.z_m)
        assert pa.frame_lean is None
        assert la is not None and lb is not None
        np.testing.assert_array_equal(la, lb)


def test_the_aim_offset_closes_a_gap_with_its_time_constant() -> None:
    aim = AimOffset(1)
    np.testing.assert_array_equal(aim.update([0], 0.0, np.array([[10.0, 0.0]])), [[10.0, 0.0]])
    out = aim.update([0], 1.0, np.array([[30.0, -4.0]]))
    k = -math.expm1(-1.0 / reference_shaping.AIM_TAU_S)
    np.testing.assert_allclose(out, [[10.0 + 20.0 * k, -4.0 * k]])
    aim.reset([0])
    np.testing.assert_array_equal(aim.update([0], 2.0, np.array([[1.0, 2.0]])), [[1.0, 2.0]])


def test_the_predicted_share_looks_through_the_tilted_frame() -> None:
    rng = np.random.default_rng(6)
    lo, hi = _boxes(rng)
    lean = np.array([0.25, 0.05])
    aim, z = tilted_framing(lo, hi, np.ones(5, dtype=bool), lean, CAM)
    pts = rng.uniform(lo[:, None, :], hi[:, None, :], (5, 40, 2))[None]  # (1, T, P, 2)
    xy = np.broadcast_to(aim, (1, HZ.n_points, 2))
    tilted = Plan(xy_m=xy, z_m=np.array([z]), frame_lean=lean[None])
    assert predicted_share(pts, np.ones((1, 5), dtype=bool), tilted, CAM)[0] == 1.0
    level = Plan(xy_m=xy, z_m=np.array([z]))
    assert predicted_share(pts, np.ones((1, 5), dtype=bool), level, CAM)[0] < 1.0


# ----------------------------------------------------------- in the cycle
def test_the_cycle_frames_every_particle_at_h_in_the_tilted_frame_below_the_nadir_altitude() -> (
    None
):
    """Five targets strung out along east, moving east at 10 m/s; open loop, the vehicle
    at the lean its speed needs. With the flag on, the fixed camera's plan frames
    every particle at t + H in its tilted frame (predicted share 1, below the ceiling) at
    an altitude below the nadir plan's; off, the plan is the nadir one."""
    z_plans, shares = {}, {}
    for tilted in (False, True):
        params = replace(
            _params(False, tilted), altitude=replace(TrackerParams().altitude, z_max_m=1000.0)
        )
        cyc = TrackingCycle(params, 5, [np.random.default_rng(7)], keep_particles=True)
        pos, vel = np.array([[40.0, 0.0, 120.0]]), np.array([[10.0, 0.0, 0.0]])
        for k in range(200):
            t = 0.1 * k
            if k % 10 == 0:
                for j in range(5):
                    cyc.add_fix(
                        0, j, t, np.array([10.0 * t + 40.0 * j, 3.0 * j]), 10.0, 0.5 * math.pi
                    )
            phi = math.atan(VehicleParams().c_d_per_s * 10.0 / VehicleParams().g_m_s2)
            out = cyc.step(t, pos, vel, np.array([phi]), np.array([0.0]))
            pos = pos + 0.1 * vel
        z_plans[tilted], shares[tilted] = float(out.z_plan_m[0]), float(out.predicted_in_frame[0])
    assert shares[True] == 1.0  # every particle at t + H in the tilted frame
    assert z_plans[True] < 0.95 * z_plans[False]
