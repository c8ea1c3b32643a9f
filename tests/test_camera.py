"""Camera projection: nadir, small-angle limit (eq. 2.14-2.15), independent footprint."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gcs_tracker.core.camera import (
    at_edge,
    camera_axes,
    edge_or_out,
    footprint_corners,
    image_coords,
    in_frame,
    inside_buffer,
    required_altitude_m,
)
from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import InputError

FIXED = CameraParams(gimbaled=False, fov_h_rad=math.radians(70), fov_v_rad=math.radians(50))
GIMBAL = CameraParams(gimbaled=True, fov_h_rad=math.radians(70), fov_v_rad=math.radians(50))


def _independent_corners(pos, phi, theta, cam):
    """Corner rays from scipy's aerospace ZYX rotation in NED, intersected with z = 0.

    MAVLink: roll = phi, pitch = -theta, yaw 0. Body axes FRD: image u along body y
    (right), image v along body x (forward), optical axis body z (down).
    """
    rot = Rotation.from_euler("ZYX", [0.0, -theta, phi])  # body -> NED
    th, tv = math.tan(cam.fov_h_rad / 2), math.tan(cam.fov_v_rad / 2)
    out = []
    for su, sv in [(1, 1), (-1, 1), (-1, -1), (1, -1)]:
        n, e, d = rot.apply([sv * tv, su * th, 1.0])
        ray_enu = np.array([e, n, -d])
        if ray_enu[2] >= 0.0:  # the corner ray points at or above the horizon: no ground hit
            out.append(np.array([np.nan, np.nan]))
            continue
        s = -pos[2] / ray_enu[2]
        out.append(np.asarray(pos[:2]) + s * ray_enu[:2])
    return np.array(out)


def test_nadir_projection() -> None:
    pts = np.array([[10.0, 0.0], [0.0, -20.0], [40.0, 30.0]])
    c = image_coords(np.add(pts, [100.0, 200.0]), [100.0, 200.0, 50.0], 0.3, -0.2, GIMBAL)
    expect = pts / (50.0 * np.tan(np.array([GIMBAL.fov_h_rad, GIMBAL.fov_v_rad]) / 2))
    np.testing.assert_allclose(c, expect, rtol=1e-12)


@settings(max_examples=50)
@given(st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.floats(10.0, 300.0))
def test_small_angle_limit_is_eq_2_14(phi, theta, z) -> None:
    # the point x - z phi, y - z theta is the frame centre to first order
    x, y = 5.0, -7.0
    c = image_coords([[x - z * phi, y - z * theta]], [x, y, z], phi, theta, FIXED)
    # residual is third order: z (phi^3 / 3 + phi theta^2 / 2) over z tan(fov / 2)
    assert np.max(np.abs(c)) <= 2.0 * (abs(phi) + abs(theta)) ** 3 + 1e-12
    # and the exact centre is x - z tan(phi)/cos(theta), y - z tan(theta)
    exact = [[x - z * math.tan(phi) / math.cos(theta), y - z * math.tan(theta)]]
    np.testing.assert_allclose(image_coords(exact, [x, y, z], phi, theta, FIXED), 0.0, atol=1e-9)


def test_positive_phi_theta_tilt_thrust_toward_plus_x_plus_y() -> None:
    # thrust tilted to +x / +y means the body-fixed camera looks toward -x / -y
    centre = footprint_corners([0.0, 0.0, 100.0], 0.2, 0.0, FIXED).mean(axis=0)
    assert centre[0] < -15.0 and abs(centre[1]) < 1e-9
    centre = footprint_corners([0.0, 0.0, 100.0], 0.0, 0.2, FIXED).mean(axis=0)
    assert centre[1] < -15.0 and abs(centre[0]) < 1e-9


@settings(max_examples=60)
@given(
    st.floats(-0.7, 0.7),
    st.floats(-0.7, 0.7),
    st.floats(5.0, 500.0),
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
)
def test_footprint_matches_independent_ray_plane_intersection(phi, theta, z, x, y) -> None:
    pos = np.array([x, y, z])
    ref = _independent_corners(pos, phi, theta, FIXED)
    np.testing.assert_allclose(footprint_corners(pos, phi, theta, FIXED), ref, rtol=1e-9, atol=1e-6)
    if not np.all(np.isfinite(ref)):
        return  # a corner ray misses the ground (large combined tilt): no quadrilateral to test
    # the independent corners project to the frame corners
    c = image_coords(ref, pos, phi, theta, FIXED)
    np.testing.assert_allclose(c, [[1, 1], [-1, 1], [-1, -1], [1, -1]], atol=1e-8)
    # points inside the quadrilateral (convex combinations) are in frame; pushed out, not
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(4), size=30)
    inside = w @ ref
    assert np.all(in_frame(image_coords(inside, pos, phi, theta, FIXED)))
    mid = ref.mean(axis=0)
    outside = mid + 1.05 * (0.5 * (ref + np.roll(ref, -1, axis=0)) - mid)  # beyond edge midpoints
    assert not np.any(in_frame(image_coords(outside, pos, phi, theta, FIXED)))


def test_gimbaled_ignores_attitude() -> None:
    a = footprint_corners([1.0, 2.0, 80.0], 0.5, -0.4, GIMBAL)
    b = footprint_corners([1.0, 2.0, 80.0], 0.0, 0.0, FIXED)
    np.testing.assert_allclose(a, b)


def test_points_behind_the_camera_are_inf() -> None:
    # rolled 80 deg: the camera looks almost horizontally toward -x; +x is behind
    c = image_coords([[500.0, 0.0], [-50.0, 0.0]], [0.0, 0.0, 10.0], math.radians(80), 0.0, FIXED)
    assert np.all(np.isinf(c[0])) and np.all(np.isfinite(c[1]))
    assert not in_frame(c)[0]
    # a corner ray above the horizon misses the ground
    assert np.isnan(footprint_corners([0.0, 0.0, 10.0], math.radians(80), 0.0, FIXED)).any()


def test_batch_dims_equal_loop() -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 50, (4, 6, 2))
    veh = np.column_stack([rng.normal(0, 10, (4, 2)), rng.uniform(20, 100, 4)])
    phi, theta = rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.5, 0.5, 4)
    batch = image_coords(pts, veh, phi, theta, FIXED)
    corners = footprint_corners(veh, phi, theta, FIXED)
    for r in range(4):
        np.testing.assert_allclose(batch[r], image_coords(pts[r], veh[r], phi[r], theta[r], FIXED))
        np.testing.assert_allclose(corners[r], footprint_corners(veh[r], phi[r], theta[r], FIXED))
    assert in_frame(batch).shape == (4, 6)


def test_image_coords_are_exactly_the_projection_on_camera_axes() -> None:
    """Bit for bit the dot products with camera_axes (the numbers the sessions are pinned
    to): the component-wise form must sum in the same order."""
    rng = np.random.default_rng(11)
    pts = rng.normal(0, 300, (7, 9, 5, 2))
    veh = np.concatenate([rng.normal(0, 50, (7, 9, 2)), rng.uniform(-5, 300, (7, 9, 1))], -1)
    phi, theta = rng.normal(0, 0.5, (7, 9)), rng.normal(0, 0.5, (7, 9))
    phi[0], theta[0] = 0.0, -0.0
    pts[1, :, :, 0] = veh[1, :, None, 0]  # zero offsets: signed zeros must match too
    for cam in (FIXED, CameraParams(gimbaled=True)):
        a_phi, a_theta = (phi, theta) if not cam.gimbaled else (0.0 * phi, 0.0 * theta)
        right, forward, down = camera_axes(a_phi[..., None], a_theta[..., None])
        r = np.concatenate(
            [pts - veh[..., None, :2], np.broadcast_to(-veh[..., None, 2:3], (7, 9, 5, 1))], -1
        )
        depth = np.sum(r * down, axis=-1)
        front = depth > 1e-9
        safe = np.where(front, depth, 1.0)
        want = np.stack(
            [
                np.where(
                    front, np.sum(r * right, -1) / (safe * math.tan(cam.fov_h_rad / 2)), np.inf
                ),
                np.where(
                    front, np.sum(r * forward, -1) / (safe * math.tan(cam.fov_v_rad / 2)), np.inf
                ),
            ],
            axis=-1,
        )
        got = image_coords(pts, veh, phi, theta, cam)
        assert got.shape == want.shape
        assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_edge_and_buffer_predicates() -> None:
    c = np.array([[0.0, 0.0], [0.95, 0.1], [0.5, -0.92], [1.2, 0.0], [np.inf, np.inf]])
    np.testing.assert_array_equal(in_frame(c), [True, True, True, False, False])
    np.testing.assert_array_equal(at_edge(c, 0.9), [False, True, True, False, False])
    np.testing.assert_array_equal(inside_buffer(c, 0.2), [True, False, False, False, False])
    c_nan = np.vstack([c, [[np.nan, 0.0]]])
    np.testing.assert_array_equal(edge_or_out(c_nan, 0.9), [False, True, True, True, True, True])


coord = st.floats(-500, 500).filter(lambda v: v == 0.0 or abs(v) > 1e-6)


@settings(max_examples=60)
@given(
    st.lists(st.tuples(coord, coord), min_size=1, max_size=20),
    st.floats(0.0, 0.5),
)
def test_required_altitude_is_the_lowest_framing_altitude(pts, buffer) -> None:
    cam = CameraParams(
        gimbaled=True, fov_h_rad=math.radians(70), fov_v_rad=math.radians(50), buffer=buffer
    )
    off = np.array(pts)
    z = float(required_altitude_m(off, cam))
    if z == 0.0:
        assert np.all(off == 0.0)
        return
    # independent: nadir projection from the centre at z frames all points with the buffer,
    # and 0.1 % lower does not
    assert np.all(inside_buffer(image_coords(off * (1 - 1e-12), [0, 0, z], 0, 0, cam), buffer))
    assert not np.all(inside_buffer(image_coords(off, [0, 0, z * 0.999], 0, 0, cam), buffer))


def test_required_altitude_shapes_and_errors() -> None:
    assert required_altitude_m(np.zeros((3, 0, 2)), GIMBAL).shape == (3,)
    assert np.all(required_altitude_m(np.zeros((3, 0, 2)), GIMBAL) == 0.0)
    z = required_altitude_m(np.array([[[10.0, 0.0]], [[0.0, 10.0]]]), GIMBAL)
    np.testing.assert_allclose(
        z, [10 / math.tan(math.radians(35)), 10 / math.tan(math.radians(25))]
    )
    with pytest.raises(InputError):
        required_altitude_m(np.zeros(3), GIMBAL)
    with pytest.raises(InputError):
        image_coords(np.zeros((2, 3)), [0, 0, 1], 0, 0, GIMBAL)
