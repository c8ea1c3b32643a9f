"""Truth model (sim_vehicle.dynamics) against analytic cases and an independent ODE solve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from sim_vehicle.dynamics import HexParams, HexState, hover_state, limit_attitude_command, step
from sim_vehicle.errors import ParamError, StateError
from sim_vehicle.wind import WindParams, advance_wind, initial_wind, wind_ned_m_s

G = 9.80665
P = HexParams()


def _state(
    pos=(0.0, 0.0, -100.0), vel=(0.0, 0.0, 0.0), roll=0.0, pitch=0.0, yaw=0.0, thrust=0.5
) -> HexState:
    return HexState(
        pos_ned_m=np.array([pos], dtype=float),
        vel_ned_m_s=np.array([vel], dtype=float),
        roll_rad=np.array([roll]),
        pitch_rad=np.array([pitch]),
        yaw_rad=np.array([yaw]),
        thrust01=np.array([thrust]),
    )


def _run(state: HexState, n: int, dt: float, roll=0.0, pitch=0.0, thrust=0.5, params=P, wind=None):
    for _ in range(n):
        state = step(state, roll, pitch, thrust, dt, params, wind)
    return state


def test_default_drag_matches_table_3_1_in_physical_units() -> None:
    # eq. 3.2 with accelerations in m/s^2: c_d = g tan(45 deg) / 22.
    assert P.c_d_per_s == pytest.approx(G / 22.0)
    assert P.c_dz_per_s == pytest.approx(0.06 * G)
    assert P.hover_thrust01 == 0.5


def test_terminal_speed_is_22_m_s_at_45_deg_roll_holding_altitude() -> None:
    thrust = 0.5 / math.cos(math.radians(45.0))  # vertical component balances weight
    s = _run(_state(), 600, 0.1, roll=math.radians(45.0), thrust=thrust)
    assert s.vel_ned_m_s[0, 1] == pytest.approx(22.0, abs=1e-3)
    assert abs(s.vel_ned_m_s[0, 0]) < 1e-9
    assert abs(s.vel_ned_m_s[0, 2]) < 1e-3


def test_positive_roll_accelerates_east_positive_pitch_south() -> None:
    s = _run(_state(), 10, 0.1, roll=math.radians(10.0))
    assert s.vel_ned_m_s[0, 1] > 0.5 and abs(s.vel_ned_m_s[0, 0]) < 1e-12
    s = _run(_state(), 10, 0.1, pitch=math.radians(10.0))
    assert s.vel_ned_m_s[0, 0] < -0.5 and abs(s.vel_ned_m_s[0, 1]) < 1e-12
    # Facing east (yaw 90 deg), nose-up pitch accelerates west.
    s = _run(_state(yaw=math.pi / 2), 10, 0.1, pitch=math.radians(10.0))
    assert s.vel_ned_m_s[0, 1] < -0.5 and abs(s.vel_ned_m_s[0, 0]) < 1e-9


def test_attitude_lag_is_the_exact_exponential_below_the_rate_limit() -> None:
    cmd = math.radians(10.0)  # error 10 deg < knee 90/5 = 18 deg: never rate-limited
    s = _state()
    for k in range(1, 21):
        s = step(s, cmd, -cmd, 0.5, 0.05)
        expected = cmd * (1.0 - math.exp(-5.0 * 0.05 * k))
        assert s.roll_rad[0] == pytest.approx(expected, abs=1e-14)
        assert s.pitch_rad[0] == pytest.approx(-expected, abs=1e-14)


def test_large_attitude_step_slews_at_90_deg_s_then_decays_exponentially() -> None:
    cmd = math.radians(40.0)
    knee = math.radians(18.0)
    t_knee = (cmd - knee) / math.radians(90.0)
    for t in (0.1, 0.2, 0.3, 0.5):
        s = step(_state(), cmd, 0.0, 0.5, t)
        if t <= t_knee:
            expected = math.radians(90.0) * t
        else:
            expected = cmd - knee * math.exp(-5.0 * (t - t_knee))
        assert s.roll_rad[0] == pytest.approx(expected, abs=1e-12)
    # The step is a semigroup: two half steps equal one full step.
    a = step(step(_state(), cmd, 0.0, 0.5, 0.15), cmd, 0.0, 0.5, 0.15)
    b = step(_state(), cmd, 0.0, 0.5, 0.3)
    assert a.roll_rad[0] == pytest.approx(b.roll_rad[0], abs=1e-14)


def test_angle_command_is_limited_to_45_deg() -> None:
    s = _run(_state(), 50, 0.1, roll=math.radians(80.0))
    assert s.roll_rad[0] == pytest.approx(math.radians(45.0), abs=1e-9)


@given(
    st.floats(-1.5, 1.5, allow_nan=False),
    st.floats(-1.5, 1.5, allow_nan=False),
)
def test_total_lean_is_capped_and_keeps_the_direction(roll: float, pitch: float) -> None:
    r, p = limit_attitude_command(np.array([roll]), np.array([pitch]), P)
    lean = math.acos(math.cos(r[0]) * math.cos(p[0]))
    assert lean <= math.radians(45.0) + 1e-12
    rc, pc = np.clip([roll, pitch], -math.radians(45.0), math.radians(45.0))
    before = (math.sin(pc) * math.cos(rc), -math.sin(rc))
    after = (math.sin(p[0]) * math.cos(r[0]), -math.sin(r[0]))
    if math.acos(math.cos(rc) * math.cos(pc)) <= math.radians(45.0):
        assert (r[0], p[0]) == pytest.approx((rc, pc), abs=1e-12)
    else:
        cross = before[0] * after[1] - before[1] * after[0]
        assert abs(cross) < 1e-12 and before[0] * after[0] + before[1] * after[1] > 0


def test_hover_is_an_equilibrium() -> None:
    s0 = hover_state(3, [5.0, 50.0, 500.0])
    s = _run(s0, 100, 0.1)
    np.testing.assert_allclose(s.pos_ned_m, s0.pos_ned_m, atol=1e-9)
    np.testing.assert_allclose(s.vel_ned_m_s, 0.0, atol=1e-12)


@pytest.mark.parametrize("dt", [0.1, 2.0])  # both branches of the ETD weights (c dt < 1, > 1)
def test_free_fall_matches_the_analytic_drag_solution(dt: float) -> None:
    params = HexParams(thrust01_min=0.0)
    c = params.c_dz_per_s
    s = _state(pos=(0.0, 0.0, -1000.0), thrust=0.0)
    for k in range(1, round(5.0 / dt) + 1):
        s = step(s, 0.0, 0.0, 0.0, dt, params)
        t = dt * k
        v = G / c * (1.0 - math.exp(-c * t))
        d = G / c * t - G / c**2 * (1.0 - math.exp(-c * t))
        assert s.vel_ned_m_s[0, 2] == pytest.approx(v, rel=1e-12)
        assert s.pos_ned_m[0, 2] == pytest.approx(-1000.0 + d, rel=1e-12)


def test_full_thrust_climbs_at_the_terminal_vertical_speed() -> None:
    s = _run(_state(pos=(0.0, 0.0, -10.0)), 300, 0.1, thrust=1.0)
    # (2 g - g) / (0.06 g) = 16.67 m/s upwards.
    assert s.vel_ned_m_s[0, 2] == pytest.approx(-1.0 / 0.06, rel=1e-6)


def test_on_the_ground_below_weight_it_stays_put_and_lifts_off_above() -> None:
    ground = _state(pos=(3.0, 4.0, 0.0), vel=(1.0, 0.0, 0.0), thrust=0.1)
    s = _run(ground, 20, 0.1, roll=0.2, thrust=0.3)
    np.testing.assert_array_equal(s.pos_ned_m, [[3.0, 4.0, 0.0]])
    np.testing.assert_array_equal(s.vel_ned_m_s, 0.0)
    s = _run(ground, 20, 0.1, thrust=0.8)
    assert s.alt_m[0] > 1.0


def test_a_descent_stops_on_the_ground() -> None:
    s = _run(_state(pos=(0.0, 0.0, -2.0), vel=(0.0, 0.0, 5.0)), 30, 0.1, thrust=0.3)
    assert s.pos_ned_m[0, 2] == 0.0
    assert s.vel_ned_m_s[0, 2] == 0.0


def _reference_rhs(params: HexParams, cmd: tuple[float, float, float], wind: np.ndarray):
    """The model written out independently: clipped lags, scipy rotation, linear drag."""
    roll_c, pitch_c, thrust_c = cmd
    drag = np.array([params.c_d_per_s, params.c_d_per_s, params.c_dz_per_s])

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        roll, pitch, yaw, thrust = y[6:10]
        rot = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()  # body -> NED
        force = rot @ np.array([0.0, 0.0, -thrust * 2.0 * G]) + np.array([0.0, 0.0, G])
        acc = force - drag * (y[3:6] - wind)
        rmax = math.radians(90.0)
        return np.concatenate(
            [
                y[3:6],
                acc,
                [
                    np.clip(5.0 * (roll_c - roll), -rmax, rmax),
                    np.clip(5.0 * (pitch_c - pitch), -rmax, rmax),
                    0.0,
                    2.0 * (thrust_c - thrust),
                ],
            ]
        )

    return rhs


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_step_at_0_1_s_matches_a_tight_ode_solve(seed: int) -> None:
    rng = np.random.default_rng(seed)
    wind = rng.normal(0.0, 3.0, 3)
    s = _state(yaw=float(rng.uniform(-math.pi, math.pi)))
    y = np.concatenate([s.pos_ned_m[0], s.vel_ned_m_s[0], [0.0, 0.0, s.yaw_rad[0], 0.5]])
    for _ in range(4):  # four 1 s segments of random, partly rate-limited commands
        # Keep the command inside the total-lean cone so the reference needs no lean logic.
        roll_c, pitch_c = rng.uniform(-0.5, 0.5, 2)
        thrust_c = float(rng.uniform(0.3, 0.9))
        sol = solve_ivp(
            _reference_rhs(P, (roll_c, pitch_c, thrust_c), wind),
            (0.0, 1.0),
            y,
            method="DOP853",
            rtol=1e-11,
            atol=1e-11,
        )
        y = sol.y[:, -1]
        for _ in range(10):
            s = step(s, roll_c, pitch_c, thrust_c, 0.1, P, wind)
    np.testing.assert_allclose(s.roll_rad[0], y[6], atol=1e-9)
    np.testing.assert_allclose(s.thrust01[0], y[9], atol=1e-12)
    np.testing.assert_allclose(s.vel_ned_m_s[0], y[3:6], atol=5e-3)
    np.testing.assert_allclose(s.pos_ned_m[0], y[0:3], atol=5e-3)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_a_batch_steps_like_its_runs_one_by_one(seed: int, batch: int) -> None:
    rng = np.random.default_rng(seed)
    s = HexState(
        pos_ned_m=rng.normal(0.0, 50.0, (batch, 3)) - [0.0, 0.0, 60.0],
        vel_ned_m_s=rng.normal(0.0, 5.0, (batch, 3)),
        roll_rad=rng.uniform(-0.7, 0.7, batch),
        pitch_rad=rng.uniform(-0.7, 0.7, batch),
        yaw_rad=rng.uniform(-3.0, 3.0, batch),
        thrust01=rng.uniform(0.1, 1.0, batch),
    )
    roll_c, pitch_c = rng.uniform(-1.0, 1.0, (2, batch))
    thrust_c = rng.uniform(0.0, 1.0, batch)
    wind = rng.normal(0.0, 4.0, (batch, 3))
    out = step(s, roll_c, pitch_c, thrust_c, 0.1, P, wind)
    for i in range(batch):
        one = HexState(
            s.pos_ned_m[i : i + 1],
            s.vel_ned_m_s[i : i + 1],
            s.roll_rad[i : i + 1],
            s.pitch_rad[i : i + 1],
            s.yaw_rad[i : i + 1],
            s.thrust01[i : i + 1],
        )
        o = step(one, roll_c[i], pitch_c[i], thrust_c[i], 0.1, P, wind[i])
        np.testing.assert_allclose(o.pos_ned_m[0], out.pos_ned_m[i], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(o.vel_ned_m_s[0], out.vel_ned_m_s[i], rtol=1e-13, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_limits_hold_under_random_commands(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = hover_state(4, rng.uniform(0.0, 5.0, 4))
    for _ in range(30):
        s = step(s, rng.uniform(-2, 2, 4), rng.uniform(-2, 2, 4), rng.uniform(-1, 2, 4), 0.1)
        assert np.all(s.alt_m >= 0.0)
        assert np.all(np.abs(s.roll_rad) <= math.radians(45.0) + 1e-12)
        assert np.all(np.abs(s.pitch_rad) <= math.radians(45.0) + 1e-12)
        assert np.all((s.thrust01 >= 0.1 - 1e-12) & (s.thrust01 <= 1.0 + 1e-12))


@pytest.mark.parametrize("dt", [0.1, 3.0])
def test_terminal_speed_is_reached_exactly_at_any_step(dt: float) -> None:
    # Roll held at 45 deg from the start: the ETD step is exact for constant forcing.
    thrust = 0.5 / math.cos(math.radians(45.0))
    s = _state(roll=math.radians(45.0), thrust=thrust)
    t = 0.0
    while t < 12.0:
        s = step(s, math.radians(45.0), 0.0, thrust, dt)
        t += dt
    c = P.c_d_per_s
    assert s.vel_ned_m_s[0, 1] == pytest.approx(22.0 * (1.0 - math.exp(-c * t)), rel=1e-12)
    assert s.pos_ned_m[0, 1] == pytest.approx(22.0 * (t - (1.0 - math.exp(-c * t)) / c), rel=1e-12)
    assert abs(s.vel_ned_m_s[0, 2]) < 1e-12


def test_steady_wind_carries_a_level_hovering_vehicle_at_wind_speed() -> None:
    s = _run(_state(), 300, 0.1, wind=np.array([0.0, 5.0, 0.0]))
    np.testing.assert_allclose(s.vel_ned_m_s[0], [0.0, 5.0, 0.0], atol=1e-5)


def test_gusts_have_the_stationary_sigma_and_correlation_time() -> None:
    params = WindParams(
        mean_ned_m_s=(1.0, 2.0, 0.0), gust_sigma_m_s=(2.0, 1.0, 0.5), gust_tau_s=2.0
    )
    rng = np.random.default_rng(7)
    w = initial_wind(4000, params, rng)
    first = w.gust_ned_m_s.copy()
    for _ in range(10):  # 1 s
        w = advance_wind(w, 0.1, params, rng)
    np.testing.assert_allclose(w.gust_ned_m_s.std(axis=0), [2.0, 1.0, 0.5], rtol=0.05)
    corr = np.mean(first[:, 0] * w.gust_ned_m_s[:, 0]) / 4.0
    assert corr == pytest.approx(math.exp(-1.0 / 2.0), abs=0.04)
    np.testing.assert_allclose(wind_ned_m_s(w, params).mean(axis=0), [1.0, 2.0, 0.0], atol=0.1)


def test_same_seed_same_gusts() -> None:
    params = WindParams(gust_sigma_m_s=(1.0, 1.0, 1.0))
    a = advance_wind(
        initial_wind(3, params, np.random.default_rng(1)), 0.1, params, np.random.default_rng(2)
    )
    b = advance_wind(
        initial_wind(3, params, np.random.default_rng(1)), 0.1, params, np.random.default_rng(2)
    )
    np.testing.assert_array_equal(a.gust_ned_m_s, b.gust_ned_m_s)


def test_bad_input_is_refused_with_a_specific_error() -> None:
    s = hover_state(2, 10.0)
    with pytest.raises(StateError, match="roll_cmd_rad"):
        step(s, [0.0, 0.0, 0.0], 0.0, 0.5, 0.1)
    with pytest.raises(StateError, match="thrust01_cmd must be finite"):
        step(s, 0.0, 0.0, math.nan, 0.1)
    with pytest.raises(StateError, match="dt_s"):
        step(s, 0.0, 0.0, 0.5, 0.0)
    with pytest.raises(StateError, match="wind_ned_m_s"):
        step(s, 0.0, 0.0, 0.5, 0.1, P, np.zeros(2))
    with pytest.raises(StateError, match="vel_ned_m_s"):
        HexState(np.zeros((2, 3)), np.zeros((3, 3)), *(np.zeros(2) for _ in range(4)))
    with pytest.raises(ParamError, match="thrust limits"):
        HexParams(thrust01_min=0.9, thrust01_max=0.5)
    with pytest.raises(StateError, match="alt_m"):
        hover_state(2, -1.0)
    np.testing.assert_array_equal(s.pos_ned_m[:, 2], -10.0)  # the input state is untouched
