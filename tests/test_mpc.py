"""MPC (eq. 2.21-2.27): condensed matrices, gain = least-squares argmin, stability, limits.

The constrained mode is tested in tests/test_constrained_mpc.py (with ``_closed_loop``)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.constrained_mpc import ConstrainedMpc
from gcs_tracker.core.mpc import (
    AttitudeCommand,
    MpcTables,
    apply_limits,
    build_mpc,
    lean_rad,
    mpc_gain_step,
    vertical_thrust,
)
from gcs_tracker.core.params import AltitudeParams, CameraParams, TrackerParams, VehicleParams
from gcs_tracker.core.vehicle_model import NX, PHI_C, THETA_C, X, Y, Z

VEH = VehicleParams()


def _params(gimbaled: bool, z_max_m: float = 200.0) -> TrackerParams:
    return TrackerParams(
        camera=CameraParams(gimbaled=gimbaled), altitude=AltitudeParams(z_max_m=z_max_m)
    )


@cache
def _tables(gimbaled: bool, z_max_m: float = 200.0) -> MpcTables:
    return build_mpc(_params(gimbaled, z_max_m))


def _ref(tables: MpcTables, x_m: float, y_m: float, z_m: float) -> np.ndarray:
    block = [x_m, y_m, z_m, 0.0, 0.0] + ([] if tables.ny == 5 else [x_m, y_m])
    return np.tile(block, tables.n_steps)


def test_condensed_matrices_match_a_simulation() -> None:
    t = _tables(False)
    rng = np.random.default_rng(4)
    b = 6
    x0 = rng.normal(size=NX)
    us = rng.normal(size=(t.n_steps, 3))
    x = x0.copy()
    ys = []
    for k in range(t.n_steps):  # eq. 2.19-2.20 stepped one at a time
        x = t.ad @ x + t.bd @ us[k]
        ys.append(t.c[b] @ x)
    np.testing.assert_allclose(
        t.kca[b] @ x0 + t.kcab[b] @ us.ravel(), np.concatenate(ys), rtol=1e-9, atol=1e-9
    )


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    gimbaled=st.booleans(),
    z=st.floats(10.0, 200.0),
)
def test_gain_equals_first_block_of_least_squares_argmin(
    seed: int, gimbaled: bool, z: float
) -> None:
    t = _tables(gimbaled)
    rng = np.random.default_rng(seed)
    x_k = rng.normal(scale=[0.2, 0.2, 0.3, 50, 50, 30, 5, 5, 2, 0.2, 0.2])
    y_ref = rng.normal(scale=40.0, size=t.n_steps * t.ny)
    b = int(np.searchsorted(t.edges, z, side="right") - 1)
    b = min(max(b, 0), t.n_bands - 1)
    # J = |sqrt(Q)(kcab u - (y - kca x))|^2 + |sqrt(R) u|^2 as one stacked least squares
    sq, sr = np.sqrt(t.q_diag), np.sqrt(t.r_diag)
    lhs = np.vstack([sq[:, None] * t.kcab[b], np.diag(sr)])
    rhs = np.concatenate([sq * (y_ref - t.kca[b] @ x_k), np.zeros(len(sr))])
    u_star, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    u = mpc_gain_step(t, x_k, y_ref, z)
    np.testing.assert_allclose(u, u_star[:3], rtol=1e-6, atol=1e-8 * (1 + np.abs(u_star).max()))


def test_gain_step_batches_over_bands() -> None:
    t = _tables(False)
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 4, NX))
    y = rng.normal(size=(3, 4, t.n_steps * t.ny))
    z = rng.uniform(5.0, 250.0, size=(3, 4))
    u = mpc_gain_step(t, x, y, z)
    assert u.shape == (3, 4, 3)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(u[i, j], mpc_gain_step(t, x[i, j], y[i, j], z[i, j]))
    with pytest.raises(ValueError, match="y_ref"):
        mpc_gain_step(t, x, y[..., :-1], z)


@pytest.mark.parametrize("gimbaled", [True, False])
@pytest.mark.parametrize("z_max_m", [100.0, 200.0, 500.0, 1000.0])
def test_every_band_is_stable(gimbaled: bool, z_max_m: float) -> None:
    t = _tables(gimbaled, z_max_m)
    for b in range(t.n_bands):
        a_cl = t.ad - t.bd @ t.k_min_kca[b]
        rho = max(abs(np.linalg.eigvals(a_cl)))
        assert rho < 0.995, (gimbaled, z_max_m, b, rho)


def _closed_loop(
    t: MpcTables,
    x0: np.ndarray,
    target: tuple[float, float, float],
    n: int,
    qp: ConstrainedMpc | None = None,
) -> np.ndarray:
    """Linear plant + MPC + apply_limits; the plant receives the *limited* command."""
    x = x0.copy()
    y_ref = _ref(t, *target)
    out = np.empty((n, NX))
    for k in range(n):
        if qp is not None:
            u = qp.solve(x[None], y_ref[None], x[None, Z])[0]
        else:
            u = mpc_gain_step(t, x, y_ref, x[Z])
        cmd = apply_limits(u, x[PHI_C], x[THETA_C], t.dt_s, VEH)
        u_eff = np.array(
            [
                (float(cmd.phi_rad) - x[PHI_C]) / t.dt_s,
                (float(cmd.theta_rad) - x[THETA_C]) / t.dt_s,
                float(vertical_thrust(cmd)),
            ]
        )
        x = t.ad @ x + t.bd @ u_eff
        out[k] = x
    return out


@pytest.mark.parametrize("gimbaled", [True, False])
@pytest.mark.parametrize("z0", [30.0, 150.0])
def test_closed_loop_position_step(gimbaled: bool, z0: float) -> None:
    t = _tables(gimbaled)
    x0 = np.zeros(NX)
    x0[Z] = z0
    traj = _closed_loop(t, x0, (50.0, 0.0, z0), 300)  # 30 s
    time_s = (np.arange(300) + 1) * t.dt_s
    reached = time_s[np.argmax(traj[:, X] >= 45.0)]
    assert traj[:, X].max() >= 45.0 and reached < 8.0
    assert traj[:, X].max() < 55.0  # overshoot under 10 %
    assert abs(traj[-1, X] - 50.0) < 0.5 and abs(traj[-1, Y]) < 1e-6
    assert np.max(np.abs(traj[-50:, X] - 50.0)) < 1.0  # settled
    assert np.max(np.abs(traj[:, Z] - z0)) < 1e-6


@pytest.mark.parametrize("gimbaled", [True, False])
def test_closed_loop_altitude_step(gimbaled: bool) -> None:
    t = _tables(gimbaled)
    x0 = np.zeros(NX)
    x0[Z] = 40.0
    traj = _closed_loop(t, x0, (0.0, 0.0, 120.0), 400)
    assert abs(traj[-1, Z] - 120.0) < 0.5
    assert np.max(np.abs(traj[-50:, Z] - 120.0)) < 1.0
    assert traj[:, Z].max() < 120.0 + 8.0


def test_apply_limits_passes_small_commands_through() -> None:
    cmd = apply_limits(np.array([0.2, -0.1, 0.05]), 0.1, 0.02, 0.1, VEH)
    assert float(cmd.phi_rad) == pytest.approx(0.12)
    assert float(cmd.theta_rad) == pytest.approx(0.01)
    # feed-forward: the vertical part of the thrust is what the model asked for
    vert = (1 + float(cmd.thrust)) * math.cos(0.12) * math.cos(0.01) - 1
    assert vert == pytest.approx(0.05)
    assert float(vertical_thrust(cmd)) == pytest.approx(0.05)


@settings(max_examples=200, deadline=None)
@given(
    rates=st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-5, 5)),
    phi_c=st.floats(-0.8, 0.8),
    theta_c=st.floats(-0.8, 0.8),
)
def test_apply_limits_respects_every_limit(
    rates: tuple[float, float, float], phi_c: float, theta_c: float
) -> None:
    dt = 0.1
    cmd = apply_limits(np.array(rates), phi_c, theta_c, dt, VEH)
    phi, theta, thrust = float(cmd.phi_rad), float(cmd.theta_rad), float(cmd.thrust)
    amax = VEH.tilt_max_rad
    assert abs(phi) <= amax + 1e-12 and abs(theta) <= amax + 1e-12
    assert float(lean_rad(phi, theta)) <= amax + 1e-9
    assert VEH.thrust_min <= thrust <= VEH.thrust_max
    # without the lean scaling, each angle moved by at most rate_max * dt towards the command
    rmax = VEH.rate_max_rad_s
    raw_phi = float(np.clip(phi_c + dt * np.clip(rates[0], -rmax, rmax), -amax, amax))
    raw_theta = float(np.clip(theta_c + dt * np.clip(rates[1], -rmax, rmax), -amax, amax))
    if float(lean_rad(raw_phi, raw_theta)) <= amax:
        assert phi == pytest.approx(raw_phi) and theta == pytest.approx(raw_theta)
    else:  # scaled together: same direction, smaller magnitude
        assert abs(phi) <= abs(raw_phi) + 1e-12 and abs(theta) <= abs(raw_theta) + 1e-12
        assert phi * raw_theta == pytest.approx(theta * raw_phi, abs=1e-12)


def test_apply_limits_total_lean_is_exact_and_batched() -> None:
    amax = VEH.tilt_max_rad
    cmd = apply_limits(np.zeros((2, 3)), np.array([amax, 0.1]), np.array([amax, 0.1]), 0.1, VEH)
    assert isinstance(cmd, AttitudeCommand)
    lean = lean_rad(cmd.phi_rad, cmd.theta_rad)
    assert lean[0] == pytest.approx(amax, abs=1e-9)
    assert cmd.phi_rad[0] == pytest.approx(cmd.theta_rad[0])
    assert cmd.phi_rad[1] == pytest.approx(0.1)


def _nonlinear_closed_loop(
    gimbaled: bool, z0: float, target: tuple[float, float, float], n: int
) -> np.ndarray:
    """Gain MPC + limits on the nonlinear hexcopter (sim_vehicle), through gcs_tracker.frames.

    The controller sees what a real one sees: NED position/velocity and aerospace attitude
    converted to the paper frame; T is its own model estimate, phi_c/theta_c its memory.
    """
    from gcs_tracker import frames
    from sim_vehicle import dynamics

    t = _tables(gimbaled)
    s = dynamics.hover_state(1, z0)
    phi_c = theta_c = t_est = t_cmd = 0.0
    y_ref = _ref(t, *target)
    out = np.empty((n, 4))
    for k in range(n):
        pos = frames.ned_to_enu(s.pos_ned_m[0])
        vel = frames.ned_to_enu(s.vel_ned_m_s[0])
        phi, theta, _ = frames.mavlink_to_paper_attitude(
            float(s.roll_rad[0]), float(s.pitch_rad[0]), float(s.thrust01[0])
        )
        t_est = t_cmd + (t_est - t_cmd) * math.exp(-VEH.thrust_rate_per_s * t.dt_s)
        x = np.r_[phi, theta, t_est, pos, vel, phi_c, theta_c]
        cmd = apply_limits(mpc_gain_step(t, x, y_ref, pos[2]), phi_c, theta_c, t.dt_s, VEH)
        phi_c, theta_c = float(cmd.phi_rad), float(cmd.theta_rad)
        t_cmd = float(vertical_thrust(cmd))
        roll, pitch, thrust01 = frames.paper_to_mavlink_attitude(phi_c, theta_c, float(cmd.thrust))
        s = dynamics.step(s, roll, pitch, thrust01, t.dt_s)
        out[k] = [*pos, float(lean_rad(phi, theta))]
    return out


@pytest.mark.parametrize("gimbaled", [True, False])
@pytest.mark.parametrize(
    ("z0", "target"),
    [
        (60.0, (0.0, 0.0, 60.0)),  # hover
        (50.0, (50.0, 0.0, 50.0)),  # 50 m east
        (50.0, (0.0, -50.0, 50.0)),  # 50 m south
        (150.0, (50.0, 30.0, 150.0)),  # diagonal, higher band
        (40.0, (0.0, 0.0, 120.0)),  # climb
    ],
)
def test_nonlinear_hexcopter_hovers_and_steps(
    gimbaled: bool, z0: float, target: tuple[float, float, float]
) -> None:
    traj = _nonlinear_closed_loop(gimbaled, z0, target, 300)
    err = traj[:, :3] - np.array(target)
    assert np.max(np.abs(err[-50:])) < 0.3  # settled on the target in the last 5 s
    for axis in (0, 1):
        if target[axis] != 0.0:  # overshoot past the target under 3 m (6 %)
            assert np.max(np.sign(target[axis]) * err[:, axis]) < 3.0
        else:  # no cross-coupling into the other axis
            assert np.max(np.abs(err[:, axis])) < 0.5
    if z0 == target[2]:  # the 1/cos feed-forward keeps the altitude during the manoeuvre
        assert np.max(np.abs(err[:, 2])) < 1.5
    assert np.max(traj[:, 3]) <= VEH.tilt_max_rad + 1e-6
