"""The delay predictor against the model's own integration, and the delayed closed loop."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate

from gcs_tracker.core.delay_compensation import (
    CommandHistory,
    DelayCompensator,
    DelayPredictor,
    predict_state,
)
from gcs_tracker.core.params import VehicleParams
from gcs_tracker.core.vehicle_model import (
    NX,
    PHI,
    PHI_C,
    THETA,
    THETA_C,
    THRUST,
    X,
    continuous_model,
)
from gcs_tracker.sim.closed_loop import SimConfig, simulate
from gcs_tracker.sim.scenarios import make_scenarios

VEH = VehicleParams()


def _integrate(x0: np.ndarray, segments: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """Numerical integration of xdot = A x + B u with each segment's command held."""
    a, b = continuous_model(VEH)
    x = x0.copy()
    for h, cmd in segments:
        x[PHI_C], x[THETA_C] = cmd[0], cmd[1]
        u = np.array([0.0, 0.0, cmd[2]])
        sol = scipy.integrate.solve_ivp(
            lambda _t, s, u=u: a @ s + b @ u, (0.0, h), x, rtol=1e-10, atol=1e-12
        )
        x = sol.y[:, -1]
    return x


def _history(cmds: list[tuple[float, float, float, float]]) -> CommandHistory:
    h = CommandHistory(1)
    for t, phi, theta, thr in cmds:
        h.record(t, np.array([phi]), np.array([theta]), np.array([thr]))
    return h


def test_prediction_matches_the_models_integration_with_the_commands_in_flight() -> None:
    rng = np.random.default_rng(3)
    x0 = rng.normal(0.0, 0.2, NX)
    # commands sent every 0.1 s; with a 0.25 s uplink delay and a 0.15 s old observation
    # taken at t = 1.0 s, the window [0.85, 1.25] holds the commands sent at 0.5 (in force
    # from 0.75), 0.6 (from 0.85), 0.7, 0.8, 0.9 (from 1.15)
    sent = [(0.1 * i, *rng.normal(0.0, 0.3, 3)) for i in range(10)]
    hist = _history(sent)
    got = predict_state(x0[None], hist, 1.0, 0.15, 0.25, DelayPredictor(VEH))[0]
    segs = [(0.1, np.array(sent[i][1:])) for i in (6, 7, 8)] + [(0.1, np.array(sent[9][1:]))]
    want = _integrate(x0, segs)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)


def test_fractional_pieces_follow_arrival_times() -> None:
    hist = _history([(0.0, 0.1, 0.0, 0.0), (0.1, 0.2, 0.0, 0.0), (0.2, 0.3, 0.0, 0.0)])
    pieces = hist.pieces(0.12, 0.33, 0.05)
    durations = [h for h, _ in pieces]
    phis = [None if c is None else float(c[0, 0]) for _, c in pieces]
    np.testing.assert_allclose(durations, [0.03, 0.1, 0.08])
    assert phis == [0.1, 0.2, 0.3]


def test_before_any_command_arrives_the_states_own_command_holds() -> None:
    hist = _history([(0.9, 0.3, 0.0, 0.0)])  # in force from 1.2 s
    x0 = np.zeros(NX)
    x0[PHI_C] = 0.05
    got = predict_state(x0[None], hist, 1.0, 0.2, 0.3, DelayPredictor(VEH))[0]
    want = _integrate(x0, [(0.4, np.array([0.05, 0.0, 0.0])), (0.1, np.array([0.3, 0.0, 0.0]))])
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)


def test_no_delay_changes_nothing_and_kept_states_are_kept() -> None:
    comp = DelayCompensator(2, VEH)
    x = np.random.default_rng(1).normal(size=(2, NX))
    assert comp.state_at_action(x, 0.0, 0.0, 0.0) is x
    comp.history.record(0.0, np.array([0.2, -0.2]), np.array([0.1, 0.0]), np.array([0.3, 0.0]))
    out = comp.state_at_action(x, 0.1, 0.3, 0.3)
    np.testing.assert_array_equal(out[:, [THRUST, PHI_C, THETA_C]], x[:, [THRUST, PHI_C, THETA_C]])
    assert not np.allclose(out[:, [PHI, THETA, X]], x[:, [PHI, THETA, X]])


def test_history_refuses_time_going_back() -> None:
    hist = _history([(1.0, 0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match="older"):
        hist.record(0.5, np.zeros(1), np.zeros(1), np.zeros(1))


def _walk_session(delay_s: float, compensate: bool) -> dict[str, float]:
    sc = make_scenarios("walk", 1, seed=1, duration_s=60.0)[0]
    sim = SimConfig(duration_s=60.0, link_delay_s=delay_s, delay_compensation=compensate)
    return simulate(sc, sim, np.random.default_rng(100)).metrics


def test_a_300_ms_link_flies_like_no_delay_when_compensated_and_badly_when_blind() -> None:
    blind = _walk_session(0.3, False)
    fixed = _walk_session(0.3, True)
    assert blind["mean_tilt_deg"] > 20.0  # the finding: an oscillating vehicle
    assert fixed["mean_tilt_deg"] < 10.0
    assert fixed["out_of_frame_pct"] <= 1.0
    assert fixed["normalized_flight_time_pct"] > 90.0


def test_the_simulated_link_delays_observations_and_commands() -> None:
    sc = make_scenarios("walk", 1, seed=2, duration_s=10.0)[0]
    now = simulate(sc, SimConfig(duration_s=10.0), np.random.default_rng(5))
    late = simulate(sc, SimConfig(duration_s=10.0, link_delay_s=0.5), np.random.default_rng(5))
    # the vehicle holds level until the first command arrives 0.5 s (5 steps) late
    assert np.allclose(late.vehicle_pos_m[:6], late.vehicle_pos_m[0], atol=1e-6)
    assert not np.allclose(now.vehicle_pos_m[:6], now.vehicle_pos_m[0], atol=1e-6)
