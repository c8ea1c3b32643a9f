"""Synthetic tracks: reproducible, and with the speed / stop / turn statistics of real ones."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_tracker.errors import TraceError
from gcs_tracker.sim.generator import generate_trace
from gcs_tracker.sim.traces import Trace, load_catalogue

SEEDS = range(6)
DURATION_S = 1200.0


@pytest.fixture(scope="module")
def tracks() -> dict[str, list[Trace]]:
    return {
        kind: [generate_trace(kind, DURATION_S, np.random.default_rng(s)) for s in SEEDS]
        for kind in ("walk", "bike", "car")
    }


def _course_rate_p90_deg_s(traces: list[Trace]) -> float:
    rates = [
        np.abs(np.diff(np.unwrap(tr.cog_rad)))[tr.speed_m_s[1:] > 0.5] / tr.dt_s for tr in traces
    ]
    return float(np.degrees(np.percentile(np.concatenate(rates), 90)))


def test_reproducible_from_seed() -> None:
    a = generate_trace("car", 300.0, np.random.default_rng(7))
    b = generate_trace("car", 300.0, np.random.default_rng(7))
    c = generate_trace("car", 300.0, np.random.default_rng(8))
    assert np.array_equal(a.pos_m, b.pos_m) and np.array_equal(a.speed_m_s, b.speed_m_s)
    assert not np.allclose(a.pos_m, c.pos_m)


def test_grid_and_shape() -> None:
    tr = generate_trace("walk", 100.0, np.random.default_rng(0), dt_s=0.5)
    assert tr.t_s.shape == (201,) and tr.pos_m.shape == (201, 2)
    assert np.allclose(np.diff(tr.t_s), 0.5)
    assert np.allclose(tr.pos_m[0], 0.0)
    # speeds are the finite differences of the positions (independent recomputation)
    step = np.hypot(*np.diff(tr.pos_m, axis=0).T) / 0.5
    assert np.median(step) == pytest.approx(np.median(tr.speed_m_s), rel=0.05)


@pytest.mark.parametrize(
    ("kind", "median_lo", "median_hi", "max_hi"),
    [("walk", 1.3, 2.0, 2.6), ("bike", 5.0, 9.0, 13.5), ("car", 8.0, 15.0, 18.0)],
)
def test_speed_statistics(
    tracks: dict[str, list[Trace]], kind: str, median_lo: float, median_hi: float, max_hi: float
) -> None:
    speeds = np.concatenate([tr.speed_m_s for tr in tracks[kind]])
    assert median_lo <= np.median(speeds) <= median_hi
    assert speeds.max() < max_hi
    assert speeds.min() >= 0.0


@pytest.mark.parametrize(("kind", "min_stopped"), [("walk", 0.01), ("car", 0.03)])
def test_pauses_and_stops(tracks: dict[str, list[Trace]], kind: str, min_stopped: float) -> None:
    stopped = np.concatenate([tr.speed_m_s < 0.2 for tr in tracks[kind]])
    assert min_stopped <= stopped.mean() <= 0.4
    # every track is moving most of the time
    assert all(np.mean(tr.speed_m_s > 0.2) > 0.6 for tr in tracks[kind])


def test_cars_make_sharp_turns(tracks: dict[str, list[Trace]]) -> None:
    n_turns = 0
    for tr in tracks["car"]:
        psi = np.unwrap(tr.cog_rad)
        change = np.abs(psi[20:] - psi[:-20])  # course change over 20 s
        n_turns += int(np.count_nonzero(np.diff((change > np.radians(60)).astype(int)) == 1))
    assert n_turns >= len(SEEDS)  # at least one junction turn per 20 min on average


@pytest.mark.parametrize("kind", ["walk", "car"])
def test_turn_rates_resemble_real_traces(tracks: dict[str, list[Trace]], kind: str) -> None:
    real = load_catalogue(kind)
    gen = _course_rate_p90_deg_s(tracks[kind])
    ref = _course_rate_p90_deg_s(real)
    assert ref / 3.0 <= gen <= ref * 3.0


def test_position_noise_option() -> None:
    clean = generate_trace("bike", 300.0, np.random.default_rng(3))
    noisy = generate_trace("bike", 300.0, np.random.default_rng(3), pos_noise_m=3.0)
    resid = noisy.pos_m - clean.pos_m
    assert np.std(resid) == pytest.approx(3.0, rel=0.15)


def test_bad_arguments_raise() -> None:
    with pytest.raises(TraceError):
        generate_trace("boat", 100.0, np.random.default_rng(0))
    with pytest.raises(TraceError):
        generate_trace("walk", 0.5, np.random.default_rng(0))
