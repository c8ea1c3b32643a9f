"""Offset-free tracking (core/disturbance.py): the effective coordinates are exact for a
constant disturbance, the observer finds it, and a steady wind leaves no offset."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcs_tracker.core.disturbance import (
    DisturbanceObserver,
    effective_reference,
    effective_state,
    true_thrust,
)
from gcs_tracker.core.mpc import AttitudeCommand, build_mpc
from gcs_tracker.core.params import CameraParams, TrackerParams, VehicleParams
from gcs_tracker.core.vehicle_model import (
    NX,
    PHI,
    PHI_C,
    THETA,
    THETA_C,
    THRUST,
    VX,
    VY,
    VZ,
    continuous_model,
    discretize_zoh,
)
from gcs_tracker.sim.closed_loop import SimConfig, simulate
from gcs_tracker.sim.scenarios import make_scenario
from sim_vehicle.wind import WindParams

VEH = VehicleParams()
G = VEH.g_m_s2
D = np.array([[0.9, -0.5, 0.3]])  # m/s^2


def _disturbed_model(dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model with d as three more (constant) states, discretised by the same ZOH."""
    a, b = continuous_model(VEH)
    a_aug = np.zeros((NX + 3, NX + 3))
    a_aug[:NX, :NX] = a
    a_aug[VX, NX], a_aug[VY, NX + 1], a_aug[VZ, NX + 2] = 1.0, 1.0, 1.0
    b_aug = np.vstack([b, np.zeros((3, 3))])
    ad, bd = discretize_zoh(a_aug, b_aug, dt_s)
    return ad, bd, a_aug


def test_effective_coordinates_are_exact_for_a_constant_disturbance() -> None:
    dt = 0.1
    ad_aug, bd_aug, _ = _disturbed_model(dt)
    a, b = continuous_model(VEH)
    ad, bd = discretize_zoh(a, b, dt)
    rng = np.random.default_rng(2)
    x = rng.normal(scale=0.2, size=(1, NX))
    x_aug = np.concatenate([x[0], D[0]])
    x_eff = effective_state(x, D, G)[0]
    for _ in range(30):
        u_true = rng.normal(scale=0.3, size=3)
        u_eff = u_true + np.array([0.0, 0.0, D[0, 2] / G])  # T_d' = T_d + d_z / g
        x_aug = ad_aug @ x_aug + bd_aug @ u_true
        x_eff = ad @ x_eff + bd @ u_eff
    np.testing.assert_allclose(x_eff[VX : VZ + 1], x_aug[VX : VZ + 1], atol=1e-9)
    np.testing.assert_allclose(x_eff[3:6], x_aug[3:6], atol=1e-9)
    np.testing.assert_allclose(effective_state(x_aug[None, :NX], D, G)[0], x_eff, atol=1e-9)
    assert true_thrust(np.array([0.1]), D, G)[0] == pytest.approx(0.1 - 0.3 / G)


def test_effective_state_shifts_only_attitude_and_thrust() -> None:
    x = np.zeros((1, NX))
    e = effective_state(x, D, G)[0]
    assert e[PHI] == e[PHI_C] == pytest.approx(0.9 / G)
    assert e[THETA] == e[THETA_C] == pytest.approx(-0.5 / G)
    assert e[THRUST] == pytest.approx(0.3 / G)
    assert np.count_nonzero(e) == 5


def test_camera_rows_of_the_reference_move_by_z_d_over_g() -> None:
    y = np.tile([1.0, 2.0, 50.0, 0.0, 0.0, 1.0, 2.0], 3)[None]
    out = effective_reference(y, D, np.array([50.0]), 7, G).reshape(3, 7)
    np.testing.assert_allclose(out[:, 5], 1.0 - 50.0 * 0.9 / G)
    np.testing.assert_allclose(out[:, 6], 2.0 + 50.0 * 0.5 / G)
    np.testing.assert_array_equal(out[:, :5], y.reshape(3, 7)[:, :5])
    g = np.tile([1.0, 2.0, 50.0, 0.0, 0.0], 3)[None]
    assert effective_reference(g, D, np.array([50.0]), 5, G) is g


def test_the_observer_finds_a_constant_disturbance() -> None:
    tables = build_mpc(TrackerParams())
    dt = tables.dt_s
    ad_aug, bd_aug, _ = _disturbed_model(dt)
    obs = DisturbanceObserver(1, tables.ad, tables.bd, VEH)
    rng = np.random.default_rng(5)
    x_aug = np.concatenate([np.zeros(NX), D[0]])
    phi_c = theta_c = 0.0
    for _ in range(200):  # 20 s, random commands
        x_true = x_aug[None, :NX]
        obs.update(x_true[:, VX : VZ + 1], dt, dt)
        x_eff = effective_state(x_true, obs.d_m_s2, G)
        step = rng.normal(scale=0.02, size=2)
        t_vert = float(rng.normal(scale=0.05))
        phi, theta = np.array([phi_c + step[0]]), np.array([theta_c + step[1]])
        cmd = AttitudeCommand(phi, theta, (1 + t_vert) / (np.cos(phi) * np.cos(theta)) - 1)
        obs.record(x_eff, np.array([phi_c]), np.array([theta_c]), cmd, dt)
        phi_c, theta_c = phi_c + step[0], theta_c + step[1]
        x_aug = ad_aug @ x_aug + bd_aug @ np.array([step[0] / dt, step[1] / dt, t_vert])
    np.testing.assert_allclose(obs.d_m_s2[0], D[0], atol=0.02)
    stale = obs.d_m_s2.copy()
    obs.update(np.zeros((1, 3)), 0.5, dt)  # not one period after the last step: held
    np.testing.assert_array_equal(obs.d_m_s2, stale)


def _walk_frame_error(wind: WindParams | None, offset_free: bool) -> float:
    sc = make_scenario("walk", np.random.default_rng(4), duration_s=120.0, traces=None)
    params = replace(TrackerParams(camera=CameraParams(gimbaled=True)), offset_free=offset_free)
    params = replace(params, estimator=replace(params.estimator, n_particles=40))
    rec = simulate(
        sc, SimConfig(params=params, duration_s=120.0, wind=wind), np.random.default_rng(1)
    )
    err = np.hypot(*(rec.vehicle_pos_m[300:, :2] - rec.planned_xy_m[300:]).T)
    return float(np.mean(err))  # after 30 s


def test_a_steady_wind_leaves_no_offset() -> None:
    wind = WindParams(mean_ned_m_s=(0.0, 5.0, 0.0), gust_sigma_m_s=(0.0, 0.0, 0.0))
    calm = _walk_frame_error(None, True)
    assert _walk_frame_error(wind, True) < calm + 0.3
    assert _walk_frame_error(wind, False) > calm + 1.0  # without the estimate: ~1.7 m
