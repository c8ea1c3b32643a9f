"""The panel quadrature of the particle predictor against a dense float64 reference.

The predictors (float32, 6-node Lobatto panels of at most 1.5 s) are compared, per horizon
point, with eq. 2.1-2.3 integrated in float64 at 1 ms steps (Richardson-extrapolated
cumulative trapezoid), and with the paper's rule, the cumulative trapezoid at ``dt``,
over the parameter ranges the estimator produces for walking, cycling and driving
targets (recorded from the closed-loop sessions), the guards included (speed clamped at
0, the course frozen below ``v_floor``, ``a_lon ~ 0``, sharp turns) and old fixes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import polynomial as poly
from scipy.integrate import cumulative_trapezoid

from gcs_tracker.core import panel_quadrature as pq
from gcs_tracker.core.params import HorizonParams
from gcs_tracker.core.particle_predictor import (
    DEFAULT_MIN_SPEED_M_S,
    course_rad,
    predict_particles,
    sample_inputs,
    standard_draws,
)
from gcs_tracker.core.prediction_summary import predict_summary
from gcs_tracker.core.target_estimator import ParticleInputs

HORIZON = HorizonParams(horizon_s=5.0, dt_s=0.1)
N_OFFSETS = 21  # the prediction store's H + E with E = 2 s
N_P = 64
FINE = 100  # reference sub-steps per dt


def _velocity(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """East + i north velocity (float64) of particles ``p`` (N, 4) at times ``t`` (N, M)."""
    a_lat, a_lon, v0, psi0 = (p[:, i : i + 1] for i in range(4))
    speed = np.maximum(np.maximum(v0, 0.0) + a_lon * t, 0.0)
    psi = course_rad(a_lat, a_lon, v0, psi0, t, DEFAULT_MIN_SPEED_M_S)
    out: np.ndarray = speed * (np.sin(psi) + 1j * np.cos(psi))
    return out


def _cumulative(p: np.ndarray, offset: float, n_s: int, steps_per_dt: int) -> np.ndarray:
    """Displacement from the fix at ``offset + j dt`` by cumulative trapezoid, (N, n_s).

    Steps of ``dt / steps_per_dt`` at most (equal ones from the fix to ``offset``).
    """
    dt = HORIZON.dt_s
    n_lead = math.ceil(offset / dt - 1e-9) * steps_per_dt if offset > 0 else 0
    t_lead = offset * np.arange(n_lead) / max(n_lead, 1)
    hor = offset + dt / steps_per_dt * np.arange((n_s - 1) * steps_per_dt + 1)
    t = np.concatenate([t_lead, hor])
    out = np.empty((p.shape[0], n_s), complex)
    for lo in range(0, p.shape[0], 64):  # bounded memory
        f = _velocity(p[lo : lo + 64], np.broadcast_to(t, (p[lo : lo + 64].shape[0], t.size)))
        out[lo : lo + 64] = cumulative_trapezoid(f, t, axis=1, initial=0.0)[:, n_lead::steps_per_dt]
    return out


def _reference(p: np.ndarray, offset: float, n_s: int) -> np.ndarray:
    """Dense float64 reference: trapezoid at dt / 100 and dt / 50, Richardson-combined."""
    return (4 * _cumulative(p, offset, n_s, FINE) - _cumulative(p, offset, n_s, FINE // 2)) / 3


def _rows(kind: str, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std), each (n, 4), spanning what the estimator gave in recorded sessions."""
    u = rng.uniform
    if kind == "walk":
        mean = [rng.normal(0, 0.15, n), rng.normal(0, 0.05, n), u(1.1, 2.6, n), u(0, 6.3, n)]
        std = [u(0.1, 0.45, n), u(0.1, 0.5, n), u(0.1, 0.45, n), u(0.2, 0.7, n)]
    elif kind == "bike":
        mean = [rng.normal(0, 0.6, n), rng.normal(0, 0.15, n), u(4.5, 11.0, n), u(0, 6.3, n)]
        std = [u(0.3, 1.4, n), u(0.15, 0.5, n), u(0.3, 1.5, n), u(0.2, 0.9, n)]
    else:  # car, often stopped or starting: speeds from 0, wide accelerations
        mean = [rng.normal(0, 0.3, n), rng.normal(0, 0.7, n), u(0.0, 17.0, n), u(0, 6.3, n)]
        std = [u(0.15, 0.8, n), u(0.6, 1.7, n), u(1.0, 6.6, n), u(0.3, 3.1, n)]
    return np.column_stack(mean), np.column_stack(std)


#: the guards and the edges of eq. 2.3, (a_lat, a_lon, v0), small spreads
EDGES = [
    (0.3, -1.5, 3.0),  # stops at 2 s: speed clamp, course freeze
    (0.5, -0.5, 0.3),  # stops almost at once
    (1.0, 1.0, 0.0),  # starts from rest: turn rate near a_lat / v_floor
    (2.0, 0.0, 1.0),  # a_lon = 0, tight turn
    (3.0, 1e-8, 6.0),  # a_lon ~ 0, large a_lat
    (-2.5, -0.3, 12.0),  # hard turn while braking
    (0.2, 0.3, 25.0),  # fast
]


def _case(kind: str, rng: np.random.Generator) -> ParticleInputs:
    if kind == "edges":
        mean = np.array([(a, b, v, 1.0) for a, b, v in EDGES])
        std = np.array([(0.3 * abs(a) + 0.05, 0.3, 0.5, 0.2) for a, _, _ in EDGES])
    else:
        mean, std = _rows(kind, rng, 12)
    n = mean.shape[0]
    return ParticleInputs(np.zeros((n, 2)), np.zeros(n), mean, std)


def _errors(kind: str, offset: float, seed: int) -> dict[str, np.ndarray]:
    """Per target and horizon point: the summary's and the trapezoid's errors (metres)."""
    rng = np.random.default_rng(seed)
    inp = _case(kind, rng)
    n_t = inp.n_targets
    z = standard_draws(n_t, N_P, rng)
    got = predict_summary(inp, offset, HORIZON, N_P, None, n_offsets=N_OFFSETS, draws=z)
    n_s = HORIZON.n_steps + N_OFFSETS
    samples = np.stack(sample_inputs(inp, N_P, None, z), axis=-1).astype(np.float64)  # (T, P, 4)
    p = samples.reshape(-1, 4)
    ref = _reference(p, offset, n_s).reshape(n_t, N_P, n_s)
    trap = _cumulative(p, offset, n_s, 1).reshape(n_t, N_P, n_s)
    mean_got = got.mean_m[..., 0] + 1j * got.mean_m[..., 1]
    ends = got.endpoints_m.astype(np.float64)  # (T, P, n_off, 2)
    ends_got = ends[..., 0] + 1j * ends[..., 1]
    k = HORIZON.n_steps
    return {
        "mean": np.abs(mean_got - ref.mean(axis=1)),  # (T, S)
        "mean_trapezoid": np.abs(trap.mean(axis=1) - ref.mean(axis=1)),
        "particles": np.abs(ends_got - ref[:, :, k:]),  # (T, P, n_off)
        "particles_trapezoid": np.abs(trap[:, :, k:] - ref[:, :, k:]),
    }


CASES = [(kind, off) for kind in ("walk", "bike", "car", "edges") for off in (0.0, 0.25, 3.7)]


@pytest.mark.parametrize(("kind", "offset"), CASES)
def test_summary_means_beat_the_trapezoid_and_particles_stay_within_centimetres(
    kind: str, offset: float
) -> None:
    """Per horizon point, over the targets of a case:

    - the particle means (what the plan uses at every point) within 2.5 mm of the
      reference for the recorded ranges, 6 mm for the guard cases, and nowhere more
      than 1.2 mm further from it than the paper's trapezoid at dt (measured: up to
      0.93 mm further, at the particles that stop inside a 1.5 s panel);
    - every particle at each t + H within 7 cm (99 % within 4 cm) for the recorded
      ranges, 25 cm (12 cm) for the guard cases: a particle whose clamped speed or
      frozen course has a kink inside a panel has an error of order a h^2 there, the
      trapezoid's a dt^2 (measured: up to 4.7 cm and 17 cm, 6-20 times the trapezoid's
      at those particles; the smooth ones are within float32 rounding, next test).
    """
    e = _errors(kind, offset, seed=len(kind) * 100 + int(offset * 10))
    worst_mean = e["mean"].max(axis=0)  # per horizon point, over the targets
    worst_trap = e["mean_trapezoid"].max(axis=0)
    assert np.all(worst_mean <= (0.006 if kind == "edges" else 0.0025))
    assert np.all(worst_mean <= worst_trap + 1.2e-3)
    per_point = e["particles"].reshape(-1, N_OFFSETS)
    at_most, p99 = (0.25, 0.12) if kind == "edges" else (0.07, 0.04)
    assert np.all(per_point.max(axis=0) <= at_most)
    assert np.all(np.percentile(per_point, 99, axis=0) <= p99)


def test_smooth_particles_are_far_more_accurate_than_the_trapezoid() -> None:
    """Away from the guards' kinks (speed well above v_floor throughout), the panels'
    error is orders below the trapezoid's: a dense-reference check that a wrong weight
    or node cannot hide behind the kinks."""
    rng = np.random.default_rng(3)
    mean, std = _rows("bike", rng, 12)
    mean[:, 1] = np.clip(mean[:, 1], -0.2, 0.2)
    std[:, 1] = 0.0
    std[:, 2] = np.minimum(std[:, 2], 0.1 * mean[:, 2])
    inp = ParticleInputs(np.zeros((12, 2)), np.full(12, -0.4), mean, std)
    z = standard_draws(12, N_P, rng)
    full = predict_particles(inp, 0.0, HORIZON, N_P, None, draws=z).astype(np.float64)
    p = np.stack(sample_inputs(inp, N_P, None, z), axis=-1).astype(np.float64).reshape(-1, 4)
    assert np.all(np.maximum(p[:, 2], 0) - 0.2 * 5.5 > 1.0)  # no clamp, no freeze
    ref = _reference(p, 0.4, HORIZON.n_points)
    trap = _cumulative(p, 0.4, HORIZON.n_points, 1)
    got = (full[..., 0] + 1j * full[..., 1]).reshape(-1, HORIZON.n_points)
    err = np.abs(got - ref).max(axis=0)
    assert np.all(err <= 3e-4)  # float32 rounding dominates
    assert err[-1] < 0.1 * np.abs(trap - ref).max(axis=0)[-1]


@pytest.mark.parametrize("n_nodes", [4, pq.LOBATTO_N])
def test_lobatto_panel_integrates_polynomials_exactly(n_nodes: int) -> None:
    """Node i's antiderivative row is exact for every polynomial of degree < N, at any
    point of the panel; the nodes and weights are the tabulated Lobatto rules."""
    nodes, anti = pq.lobatto_unit(n_nodes)
    r7 = 7**0.5
    table = {  # on [-1, 1]: inner nodes and (end, inner..., end) weights
        4: ([-(5**-0.5), 5**-0.5], [1 / 6, 5 / 6, 5 / 6, 1 / 6]),
        5: ([-((3 / 7) ** 0.5), 0.0, (3 / 7) ** 0.5], [1 / 10, 49 / 90, 32 / 45, 49 / 90, 1 / 10]),
        6: (
            sorted(sg * (1 / 3 + pm * 2 * r7 / 21) ** 0.5 for sg in (-1, 1) for pm in (-1, 1)),
            [1 / 15, (14 - r7) / 30, (14 + r7) / 30, (14 + r7) / 30, (14 - r7) / 30, 1 / 15],
        ),
    }
    inner, weights = table[n_nodes]
    np.testing.assert_allclose(nodes, (np.array([-1.0, *inner, 1.0]) + 1) / 2, atol=1e-14)
    np.testing.assert_allclose(poly.polyval(1.0, anti.T), np.array(weights) / 2, atol=1e-14)
    s = np.linspace(0, 1, 7)
    for deg in range(n_nodes):
        got = poly.polyval(s, anti.T).T @ nodes**deg  # (7,)
        np.testing.assert_allclose(got, s ** (deg + 1) / (deg + 1), atol=1e-13)


def test_horizon_weights_integrate_the_interpolants_degree_at_every_point() -> None:
    """The cumulative weights of the horizon (panels not aligned with dt) integrate any
    polynomial of degree N - 1 exactly at every t_now + j dt, and the panels are of at
    most PANEL_S; a single node is the trivial horizon."""
    for n_points, dt in ((51, 0.1), (61, 0.1), (71, 0.1), (8, 0.3), (2, 0.05)):
        t, w = pq.horizon_weights(n_points, dt)
        assert t[0] == 0.0 and t[-1] == pytest.approx((n_points - 1) * dt)
        assert np.all(np.diff(t) > 0)
        n_pan = pq.horizon_panels(n_points, dt)
        assert t.size == n_pan * (pq.LOBATTO_N - 1) + 1
        assert (n_points - 1) * dt / n_pan <= pq.PANEL_S + 1e-12
        assert (n_points - 1) * dt / (n_pan - 1 or 1) > pq.PANEL_S or n_pan == 1
        c = np.array([0.3, -1.2, 0.7, 0.25, -0.06, 0.011])[: pq.LOBATTO_N]
        got = w @ poly.polyval(t, c)
        tj = dt * np.arange(n_points)
        np.testing.assert_allclose(got, poly.polyval(tj, poly.polyint(c)), atol=1e-10)
    t1, w1 = pq.horizon_weights(1, 0.1)
    assert t1.tolist() == [0.0] and w1.tolist() == [[0.0]]
    # what the tracker runs: H = 5 s and E = 1 s or 2 s at dt = 0.1 s
    assert pq.horizon_weights(61, 0.1)[0].size == 21
    assert pq.horizon_weights(71, 0.1)[0].size == 26


def test_lead_covers_the_fix_age_with_capped_panels() -> None:
    off = np.array([0.0, 0.2, 1.5, 1.51, 3.7, 40.0])
    assert pq.lead_panels(off, 14).tolist() == [0, 1, 1, 2, 3, 14]
    q = pq.LOBATTO_N - 1
    t, w = pq.lead_nodes(np.array([0.0, 3.7]), 3)
    assert t.shape == (2, 3 * q) and w.shape == (2, 3 * q + 1)
    np.testing.assert_array_equal(w[0], 0.0)  # a fix at t_now: weight 0 on its nodes
    assert w[1].sum() == pytest.approx(3.7)
    t_full = np.concatenate([t[1], [3.7]])
    np.testing.assert_allclose(w[1] @ np.cos(t_full), math.sin(3.7), atol=1e-6)
