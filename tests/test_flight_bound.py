"""The flight-time bound: the truth model's thrust along a path, and the oracle's frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tracker import frames
from gcs_tracker.core.altitude_ramp import descent_rate_m_s
from gcs_tracker.core.camera import image_coords, in_frame, required_altitude_m
from gcs_tracker.core.params import AltitudeParams, CameraParams, HorizonParams
from gcs_tracker.errors import InputError
from gcs_tracker.sim.flight_bound import (
    fixed_camera_oracle_path,
    flight_time_pct,
    oracle_path,
    path_thrust01,
    ramped_altitude_m,
    steady_attitude_rad,
    thrust_budget,
    tilted_frame_altitude_m,
)
from sim_vehicle import dynamics
from sim_vehicle.dynamics import HexParams


def _fly(n: int, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A truth-model flight with smoothly varying lean and thrust: (t, ENU path, thrust01)."""
    hexp = HexParams()
    state = dynamics.hover_state(1, 50.0, hexp)
    t = dt_s * np.arange(n)
    pos = np.empty((n, 3))
    thrust = np.empty(n)
    for k, tk in enumerate(t):
        pos[k] = frames.ned_to_enu(state.pos_ned_m)[0]
        thrust[k] = state.thrust01[0]
        roll = np.array([0.3 * math.sin(0.2 * tk)])
        pitch = np.array([-0.2 + 0.1 * math.cos(0.15 * tk)])
        thr = np.array([0.56 + 0.05 * math.sin(0.1 * tk)])
        state = dynamics.step(state, roll, pitch, thr, dt_s, hexp)
    return t, pos, thrust


def test_path_thrust_is_the_truth_models_thrust_along_its_own_flight() -> None:
    t, pos, thrust = _fly(400, 0.1)
    got = path_thrust01(t, pos, HexParams())
    # central differences of a smooth path: the ends (one-sided) are left out
    np.testing.assert_allclose(got[5:-5], thrust[5:-5], rtol=5e-3)
    assert flight_time_pct(t[5:-5], got[5:-5], HexParams()) == pytest.approx(
        flight_time_pct(t[5:-5], thrust[5:-5], HexParams()), rel=1e-3
    )


def test_steady_climb_and_lean_cost_the_drag_balance() -> None:
    hexp = HexParams()
    t = 0.1 * np.arange(100)
    vel = np.array([6.0, 8.0, 1.5])  # 10 m/s over ground, climbing 1.5 m/s
    pos = vel * t[:, None]
    got = path_thrust01(t, pos, hexp, smooth_s=1.0)
    side = hexp.c_d_per_s * 10.0 / hexp.g_m_s2
    want = 0.5 * math.hypot(1.0 + 0.06 * 1.5, side)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # the steady form (no acceleration) is the same on a straight line
    np.testing.assert_allclose(path_thrust01(t, pos, hexp, with_acceleration=False), want)


def test_path_thrust_rejects_a_non_uniform_grid() -> None:
    t = np.array([0.0, 0.1, 0.3, 0.4])
    with pytest.raises(InputError, match="uniform"):
        path_thrust01(t, np.zeros((4, 3)), HexParams())


@pytest.mark.parametrize("fov_h_deg, fov_v_deg", [(70.0, 70.0), (60.0, 90.0)])
def test_oracle_altitude_is_the_least_that_frames_every_true_target(
    fov_h_deg: float, fov_v_deg: float
) -> None:
    rng = np.random.default_rng(3)
    cam = CameraParams(fov_h_rad=math.radians(fov_h_deg), fov_v_rad=math.radians(fov_v_deg))
    alt = AltitudeParams(z_min_m=1.0, z_max_m=5000.0)
    t = np.arange(20.0)
    truth = rng.normal(0.0, 80.0, (2, t.size, 5, 2)) + np.array([300.0, -200.0])
    pos, need = oracle_path(t, truth, cam, alt, start_alt_m=1000.0)
    np.testing.assert_allclose(pos[..., 2], need)
    half_extent = 0.5 * (truth.max(axis=-2) - truth.min(axis=-2))  # (2, n, 2)
    tan_half = np.tan(np.radians([fov_h_deg, fov_v_deg]) / 2.0)
    np.testing.assert_allclose(need, (half_extent / tan_half).max(axis=-1))
    zero = np.zeros(pos.shape[:-1])
    # the extreme targets sit on the frame's edge: a hair higher holds them all
    above = pos.copy()
    above[..., 2] *= 1.0 + 1e-9
    assert in_frame(image_coords(truth, above, zero, zero, cam)).all()  # the true projection
    lower = pos.copy()
    lower[..., 2] *= 0.99
    assert (~in_frame(image_coords(truth, lower, zero, zero, cam))).any(axis=-1).all()


def test_oracle_climbs_from_the_start_and_leads_along_the_truth() -> None:
    cam = CameraParams()
    alt = AltitudeParams(z_min_m=10.0, z_max_m=1000.0)
    t = np.arange(0.0, 30.0, 0.5)
    # two targets at +-d east of a centre moving north at 4 m/s, d growing 1 m/s
    d = 50.0 + t
    truth = np.stack(
        [np.stack([-d, 4.0 * t], -1), np.stack([d, 4.0 * t], -1)], axis=-2
    )  # (n, 2, 2)
    pos, need = oracle_path(t, truth, cam, alt, start_alt_m=20.0, climb_m_s=5.0)
    np.testing.assert_allclose(need, d / math.tan(math.radians(35.0)))
    np.testing.assert_allclose(pos[..., 2], np.minimum(need, 20.0 + 5.0 * t))
    ahead, need_h = oracle_path(t, truth, cam, alt, start_alt_m=20.0, lead_s=5.0)
    # the truth 5 s later, extrapolated at its last velocity past the end
    np.testing.assert_allclose(need_h, (d + 5.0) / math.tan(math.radians(35.0)))
    np.testing.assert_allclose(ahead[..., 1], 4.0 * (t + 5.0))


def test_thrust_budget_of_a_steady_leaning_climb() -> None:
    hexp = HexParams()
    n = 50
    t = 0.1 * np.arange(n)
    vel = np.tile([0.0, 12.0, 1.0], (n, 1))
    side = hexp.c_d_per_s * 12.0 / hexp.g_m_s2
    climb = 1.0 + hexp.c_dz_per_s * 1.0 / hexp.g_m_s2
    tilt = np.full(n, math.atan2(side, climb))  # the tilt that balances drag and climb
    thrust = np.full(n, 0.5 * math.hypot(climb, side))
    out = thrust_budget(t, vel, tilt, thrust, hexp)
    for key in ("measured", "tilt_climb", "steady"):
        assert float(out[key]) == pytest.approx(100.0 / math.hypot(climb, side), rel=1e-9)
    assert float(out["speed_lean"]) == pytest.approx(100.0 / math.hypot(1.0, side), rel=1e-9)
    assert float(out["lean_alone"]) == pytest.approx(100.0 * math.cos(tilt[0]), rel=1e-9)


def test_ramp_replay_asks_the_ramps_altitude_now() -> None:
    hz = HorizonParams()
    alt = AltitudeParams(z_min_m=10.0, z_max_m=1000.0)
    t = hz.dt_s * np.arange(200)
    need = np.where(t < 10.0, 100.0, 40.0)[None, :]  # a step up from 20 m, then a drop
    got = ramped_altitude_m(t, need, hz, alt, start_alt_m=20.0)[0]
    assert got[0] == pytest.approx(20.0)  # the first profile starts where the vehicle is
    # the ramp restarts every step: a first-order approach to the goal with time constant H
    assert 20.0 < got[10] < got[40] < 100.0
    assert got[99] == pytest.approx(100.0 - 80.0 * (1.0 - hz.dt_s / hz.horizon_s) ** 99, abs=1e-6)
    # after the need drops to 40 m the goal comes down at the ramp's descent limit at most,
    # scheduled on the gap to the need
    fall = -np.diff(got[100:])
    assert np.all(fall > 0.0)
    assert np.all(fall <= descent_rate_m_s(got[100:-1] - 40.0) * hz.dt_s + 1e-9)
    assert got[-1] > 40.0


def test_steady_attitude_leans_into_the_velocity_by_the_drag_balance() -> None:
    hexp = HexParams()
    lean = math.atan(hexp.c_d_per_s * 10.0 / hexp.g_m_s2)
    phi, theta = steady_attitude_rad(np.array([[10.0, 0.0], [0.0, 10.0]]), hexp)
    np.testing.assert_allclose(phi, [lean, 0.0], atol=1e-12)
    np.testing.assert_allclose(theta, [0.0, lean], atol=1e-12)


def test_tilted_frame_altitude_is_the_nadir_one_when_level_and_frames_when_tilted() -> None:
    rng = np.random.default_rng(5)
    cam = CameraParams(gimbaled=False, fov_h_rad=math.radians(60.0), fov_v_rad=math.radians(80.0))
    pts = rng.normal(0.0, 60.0, (5, 2)) + np.array([100.0, 50.0])
    z_level, _ = tilted_frame_altitude_m(pts, 0.0, 0.0, cam, z_min_m=1.0)
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    assert z_level == pytest.approx(float(required_altitude_m(pts - centre, cam)), rel=1e-7)
    for phi, theta in ((0.3, 0.0), (0.0, -0.25), (0.2, 0.15)):
        z, xy = tilted_frame_altitude_m(pts, phi, theta, cam, z_min_m=1.0)
        veh = np.array([xy[0], xy[1], z * (1.0 + 1e-9)])
        coords = image_coords(pts, veh, phi, theta, cam)  # the true tilted projection
        assert in_frame(coords).all()
        assert np.max(np.abs(coords)) == pytest.approx(1.0, abs=1e-6)  # a point on the edge


def test_fixed_camera_oracle_is_the_nadir_one_for_a_standing_group_and_lower_when_moving() -> None:
    cam = CameraParams(gimbaled=False)
    alt = AltitudeParams(z_min_m=10.0, z_max_m=1000.0)
    t = np.arange(0.0, 10.0, 1.0)
    # two targets 100 m apart along their track, both moving (or not) north
    for speed, lower in ((0.0, False), (10.0, True)):
        north = speed * t
        truth = np.stack(
            [np.stack([0 * t, north - 50.0], -1), np.stack([0 * t, north + 50.0], -1)], 1
        )
        pos, need = fixed_camera_oracle_path(t, truth[None], cam, alt, 1000.0, HexParams())
        _, nadir = oracle_path(t, truth[None], cam, alt, 1000.0)
        np.testing.assert_allclose(pos[0, :, 1], north)  # the group's centre
        if lower:  # the tilted frame is longer along the lean
            assert np.all(need < 0.95 * nadir)
        else:
            np.testing.assert_allclose(need, nadir, rtol=1e-7)
