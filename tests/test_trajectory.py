"""Trajectory generation (eq. 2.7-2.8): bounding-rectangle centre, minimal framing altitude."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plan_reference import particle_plan, summary_plan

from gcs_tracker.core.camera import image_coords, inside_buffer
from gcs_tracker.core.params import AltitudeParams, CameraParams, HorizonParams
from gcs_tracker.core.trajectory import (
    NY_FIXED,
    NY_GIMBALED,
    Plan,
    hold_reference,
    plan_trajectory,
    predicted_share,
    reference_vector,
)
from gcs_tracker.errors import InputError

HZ = HorizonParams(horizon_s=1.0, dt_s=0.1)  # S = 11
WIDE = AltitudeParams(z_min_m=1e-3, z_max_m=1e6)


def _cam(buffer: float = 0.0, gimbaled: bool = True) -> CameraParams:
    return CameraParams(
        gimbaled=gimbaled, fov_h_rad=math.radians(70), fov_v_rad=math.radians(50), buffer=buffer
    )


def _brute_force_altitude(points: np.ndarray, centre: np.ndarray, cam: CameraParams) -> float:
    """Bisection on z with the camera's own projection: lowest z framing all points."""

    def frames(z: float) -> bool:
        c = image_coords(points, [centre[0], centre[1], z], 0.0, 0.0, cam)
        return bool(np.all(inside_buffer(c, cam.buffer)))

    lo, hi = 0.0, 1.0
    while not frames(hi):
        hi *= 2.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if frames(mid) else (mid, hi)
    return hi


def _particles(rng: np.random.Generator, n_t: int, n_p: int, spread: float) -> np.ndarray:
    base = rng.uniform(-200, 200, (n_t, 1, 1, 2))
    vel = rng.uniform(-10, 10, (n_t, 1, 1, 2))
    t = HZ.dt_s * np.arange(HZ.n_points)[None, None, :, None]
    noise = rng.normal(0, spread, (n_t, n_p, 1, 2)) * t
    return (base + vel * t + noise).astype(np.float32)


def test_centre_is_bounding_rectangle_of_expected_positions() -> None:
    rng = np.random.default_rng(0)
    p = _particles(rng, 4, 50, 3.0)
    active = np.array([True, True, False, True])
    plan = summary_plan(p, active, _cam(), WIDE)
    assert plan.xy_m.shape == (HZ.n_points, 2)
    for s in range(HZ.n_points):
        pts = [p[i, :, s].astype(np.float64).mean(axis=0) for i in range(4) if active[i]]
        xs, ys = [q[0] for q in pts], [q[1] for q in pts]
        expect = [(min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2]
        np.testing.assert_allclose(plan.xy_m[s], expect, rtol=1e-9, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(1, 5),
    st.integers(1, 40),
    st.floats(0.0, 0.6),
    st.integers(0, 2**31 - 1),
    st.booleans(),
)
def test_altitude_is_minimum_framing_all_active_particles(n_t, n_p, buffer, seed, gimbaled) -> None:
    rng = np.random.default_rng(seed)
    p = _particles(rng, n_t, n_p, 5.0)
    active = rng.random(n_t) < 0.7
    active[rng.integers(n_t)] = True
    cam = _cam(buffer, gimbaled)
    plan = summary_plan(p, active, cam, WIDE)
    end = p[active, :, -1].reshape(-1, 2).astype(np.float64)
    z_ref = _brute_force_altitude(end, plan.xy_m[-1], cam)
    assert float(plan.z_unclamped_m) == pytest.approx(z_ref, rel=1e-6, abs=1e-6)
    assert float(plan.z_m) == pytest.approx(np.clip(z_ref, WIDE.z_min_m, WIDE.z_max_m), rel=1e-6)
    # inactive targets do not raise the altitude
    plan_all = summary_plan(p, np.ones(n_t, bool), cam, WIDE)
    if np.array_equal(plan_all.xy_m[-1], plan.xy_m[-1]):
        assert float(plan_all.z_m) >= float(plan.z_m) - 1e-9
    # a wider buffer never lowers the altitude
    if buffer < 0.5:
        assert float(summary_plan(p, active, _cam(buffer + 0.1), WIDE).z_m) >= float(plan.z_m)


def test_altitude_clamped_to_allowed_range() -> None:
    rng = np.random.default_rng(1)
    close = np.zeros((2, 5, HZ.n_points, 2), np.float32)  # targets on one spot
    alt = AltitudeParams(z_min_m=10.0, z_max_m=200.0)
    plan = summary_plan(close, np.ones(2, bool), _cam(), alt)
    assert float(plan.z_m) == 10.0 and float(plan.z_unclamped_m) == 0.0
    far = _particles(rng, 2, 5, 0.0)
    far[1] += 5000.0
    plan = summary_plan(far, np.ones(2, bool), _cam(), alt)
    assert float(plan.z_m) == 200.0 and float(plan.z_unclamped_m) > 200.0


def test_batch_dims_equal_loop() -> None:
    rng = np.random.default_rng(2)
    p = np.stack([_particles(rng, 3, 20, 4.0) for _ in range(4)])  # (R, T, P, S, 2)
    active = np.array([[1, 1, 1], [1, 0, 1], [0, 1, 0], [1, 1, 0]], bool)
    plan = summary_plan(p, active, _cam(0.2), WIDE)
    assert plan.xy_m.shape == (4, HZ.n_points, 2) and plan.z_m.shape == (4,)
    ref = reference_vector(plan, _cam(0.2), HZ)
    assert ref.shape == (4, HZ.n_steps * NY_GIMBALED)
    for r in range(4):
        one = summary_plan(p[r], active[r], _cam(0.2), WIDE)
        np.testing.assert_allclose(plan.xy_m[r], one.xy_m)
        assert float(plan.z_m[r]) == pytest.approx(float(one.z_m))
        np.testing.assert_allclose(ref[r], reference_vector(one, _cam(0.2), HZ))


def test_reference_vector_layout_eq_2_8() -> None:
    xy = np.column_stack([np.arange(HZ.n_points), 100 + np.arange(HZ.n_points)]).astype(float)
    plan = Plan(xy_m=xy, z_m=np.float64(42.0))
    g = reference_vector(plan, _cam(gimbaled=True), HZ).reshape(HZ.n_steps, NY_GIMBALED)
    f = reference_vector(plan, _cam(gimbaled=False), HZ).reshape(HZ.n_steps, NY_FIXED)
    for k in range(HZ.n_steps):  # step k + 1 of the horizon
        x, y = float(k + 1), 101.0 + k
        np.testing.assert_array_equal(g[k], [x, y, 42.0, 0.0, 0.0])
        np.testing.assert_array_equal(f[k], [x, y, 42.0, 0.0, 0.0, x, y])
    with pytest.raises(InputError):
        reference_vector(Plan(xy_m=xy[:5], z_m=np.float64(1.0)), _cam(), HZ)


def test_hold_reference_hovers_in_place_eq_2_8() -> None:
    hold = np.array([[3.0, -4.0, 25.0], [-7.5, 2.0, 60.0]])
    g = hold_reference(hold, _cam(gimbaled=True), HZ).reshape(2, HZ.n_steps, NY_GIMBALED)
    f = hold_reference(hold, _cam(gimbaled=False), HZ).reshape(2, HZ.n_steps, NY_FIXED)
    for b, (x, y, z) in enumerate(hold.tolist()):
        for k in range(HZ.n_steps):
            np.testing.assert_array_equal(g[b, k], [x, y, z, 0.0, 0.0])
            np.testing.assert_array_equal(f[b, k], [x, y, z, 0.0, 0.0, x, y])
    np.testing.assert_array_equal(hold_reference(hold[1], _cam(), HZ), g[1].ravel())
    with pytest.raises(InputError):
        hold_reference(np.zeros(2), _cam(), HZ)


def test_bad_inputs() -> None:
    means = np.zeros((2, HZ.n_points, 2))
    ext = np.zeros((2, 2))
    with pytest.raises(InputError):  # no active target
        plan_trajectory(means, ext, ext, np.zeros(2, bool), _cam(), WIDE)
    with pytest.raises(InputError):  # active disagrees with the targets
        plan_trajectory(means, ext, ext, np.ones(3, bool), _cam(), WIDE)
    with pytest.raises(InputError):  # extremes of the wrong shape
        plan_trajectory(means, np.zeros((3, 2)), ext, np.ones(2, bool), _cam(), WIDE)
    with pytest.raises(InputError):  # no horizon axis
        plan_trajectory(np.zeros((3, 2)), ext, ext, np.ones(3, bool), _cam(), WIDE)


@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 4),
    st.floats(0.0, 0.6),
    st.booleans(),
)
@settings(max_examples=40, deadline=None)
def test_summary_plan_equals_the_plan_from_every_particle(
    seed: int, n_t: int, buffer: float, gimbaled: bool
) -> None:
    """Means + per-axis extremes at t = H give the plan of every particle, bit for bit."""
    rng = np.random.default_rng(seed)
    g, p, s = 2, 17, 9
    parts = (rng.normal(0, 30, (g, n_t, p, s, 2)) + rng.normal(0, 200, (g, n_t, 1, 1, 2))).astype(
        np.float32
    )
    active = rng.random((g, n_t)) < 0.7
    active[:, 0] = True
    cam = CameraParams(gimbaled=gimbaled, buffer=buffer)
    alt = AltitudeParams()
    ref = particle_plan(parts, active, cam, alt)
    got = summary_plan(parts, active, cam, alt)
    np.testing.assert_array_equal(got.xy_m, ref.xy_m)
    np.testing.assert_array_equal(got.z_m, ref.z_m)
    np.testing.assert_array_equal(got.z_unclamped_m, ref.z_unclamped_m)


def test_predicted_share_frames_the_particles_at_h_on_the_centre_there() -> None:
    """By hand: a level nadir frame of half-width z tan(fov / 2) on the plan's centre at
    t + H (not now); inactive targets' particles are left out."""
    rng = np.random.default_rng(5)
    cam = _cam()
    ends = rng.uniform(-40.0, 40.0, (2, 3, 50, 2))  # (R, T, P, 2) particles at t + H
    active = np.array([[True, True, False], [False, True, True]])
    xy = np.zeros((2, HZ.n_points, 2))
    xy[:, -1] = [[10.0, -5.0], [-15.0, 20.0]]  # the centre at H; at t it is (0, 0)
    z = np.array([25.0, 40.0])
    got = predicted_share(ends, active, Plan(xy_m=xy, z_m=z), cam)
    for r in range(2):
        half = z[r] * np.tan([cam.fov_h_rad / 2, cam.fov_v_rad / 2])
        pts = ends[r, active[r]].reshape(-1, 2)
        inside = np.all(np.abs(pts - xy[r, -1]) <= half, axis=1)
        assert got[r] == pytest.approx(float(np.mean(inside)), abs=1e-12)
    assert got.min() > 0.0 and got.max() < 1.0


def test_the_approach_limit_closes_a_gap_at_the_plan_speed_plus_the_margin() -> None:
    from gcs_tracker.core.approach import limit_approach

    # a plan 40 m east of the previous centre, moving north at 1.5 m/s (0.1 s apart)
    n_pts, dt = 11, 0.1
    north = 1.5 * dt * np.arange(n_pts)
    xy = np.stack([np.full(n_pts, 40.0), north], axis=-1)[None]
    prev = np.zeros((1, 2))
    shifted, centre = limit_approach(xy, prev, dt, dt, margin_m_s=2.0)
    # carried north with the plan, and 0.2 m (2 m/s x 0.1 s) closer to the plan's centre
    carried = np.array([0.0, 0.15])
    assert np.linalg.norm(centre[0] - carried) == pytest.approx(0.2)
    np.testing.assert_allclose(centre[0], [0.2, 0.15], atol=1e-3)
    np.testing.assert_allclose(np.diff(shifted[0], axis=0), np.diff(xy[0], axis=0))  # shape kept
    # a plan at the previous centre (normal tracking) is unchanged; no previous: as is
    on_track, _ = limit_approach(xy, np.array([[40.0, -0.15]]), dt, dt)
    np.testing.assert_allclose(on_track, xy, atol=1e-9)
    fresh, c = limit_approach(xy, np.full((1, 2), np.nan), dt, dt)
    np.testing.assert_allclose(fresh, xy)
    np.testing.assert_allclose(c[0], xy[0, 0])
    # repeated on a plan standing still: the gap closes at the margin, never faster
    still = np.repeat(xy[:, :1, :], n_pts, axis=1)
    c = prev
    for _ in range(50):
        _, c = limit_approach(still, c, dt, dt, margin_m_s=2.0)
    np.testing.assert_allclose(c[0], [10.0, 0.0], atol=1e-9)


def test_the_approach_limit_is_released_once_caught_up_so_a_plan_jump_is_flown() -> None:
    from gcs_tracker.core.approach import resume_step

    dt = 0.1
    xy = np.stack([np.array([[100.0 + 0.15 * k, 0.0] for k in range(51)])])
    shifted, centre = resume_step(xy, np.array([[0.0, 0.0]]), dt, dt)  # resuming: limited
    assert shifted[0, 0, 0] == pytest.approx(0.15 + 0.2) and np.all(np.isfinite(centre))
    free, released = resume_step(xy, np.full((1, 2), np.nan), dt, dt)  # tracking: as is
    assert np.array_equal(free, xy) and np.all(np.isnan(released))
    near = xy[:, 0, :] - np.array([[0.15 + 0.1, 0.0]])  # closes this step: released
    _, after = resume_step(xy, near, dt, dt)
    assert np.all(np.isnan(after))
