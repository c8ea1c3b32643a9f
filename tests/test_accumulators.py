"""Accumulators (eq. 2.4-2.6) against independent numpy computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.accumulators import Accumulator, CircularAccumulator, wrap_2pi, wrap_pi
from gcs_tracker.errors import ConfigError, InputError

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def _reference_forgetting(samples: list[float], window_n: int) -> tuple[float, float]:
    """Plain transcription of eq. 2.4-2.6 (notes' reading), written independently.

    For the first N samples: exact sample mean and ddof=1 std from numpy; after that
    the forgetting recursions of eq. 2.4 and 2.5 applied one sample at a time.
    """
    head = np.asarray(samples[:window_n])
    mean = float(np.mean(head))
    big_m = float(np.sum((head - mean) ** 2))
    for x in samples[window_n:]:
        mean = ((window_n - 1) * mean + x) / window_n
        big_m = (1.0 - 1.0 / (window_n + 1)) * (big_m + (x - mean) ** 2)
    if len(samples) < 2:
        return mean, 0.0
    if len(samples) <= window_n:
        return mean, math.sqrt(big_m / (len(samples) - 1))
    return mean, math.sqrt(big_m / (window_n - 1))


def test_doc_example() -> None:
    acc = Accumulator(10).push(1.0).push(2.0).push(3.0)
    assert acc.mean == pytest.approx(2.0)
    assert acc.std == pytest.approx(1.0)
    assert acc.n == 3


@given(st.lists(finite, min_size=1, max_size=12), st.integers(12, 20))
def test_equals_numpy_while_n_le_window(samples: list[float], window_n: int) -> None:
    acc = Accumulator(window_n)
    for x in samples:
        acc = acc.push(x)
    assert acc.n == len(samples)
    assert acc.mean == pytest.approx(np.mean(samples), rel=1e-9, abs=1e-9)
    expected_std = np.std(samples, ddof=1) if len(samples) > 1 else 0.0
    assert acc.std == pytest.approx(expected_std, rel=1e-7, abs=1e-7)


@given(st.lists(finite, min_size=1, max_size=40), st.integers(2, 8))
def test_forgetting_rule_after_window(samples: list[float], window_n: int) -> None:
    acc = Accumulator(window_n)
    for x in samples:
        acc = acc.push(x)
    mean, std = _reference_forgetting(samples, window_n)
    assert acc.mean == pytest.approx(mean, rel=1e-9, abs=1e-9)
    assert acc.std == pytest.approx(std, rel=1e-7, abs=1e-7)


def test_forgetting_tracks_a_level_change() -> None:
    acc = Accumulator(5)
    for _ in range(5):
        acc = acc.push(0.0)
    for _ in range(60):
        acc = acc.push(10.0)
    # mean forgets geometrically with factor (1 - 1/N); M decays, so std -> 0
    assert acc.mean == pytest.approx(10.0 * (1 - 0.8**60))
    assert acc.std < 0.05  # M decays as (N/(N+1))**k: 0.035 after 60 samples


def test_stationary_iid_variance_is_close_to_true() -> None:
    rng = np.random.default_rng(3)
    acc = Accumulator(10)
    stds = []
    for x in rng.normal(5.0, 2.0, 20000):
        acc = acc.push(float(x))
        stds.append(acc.std)
    # the forgetting estimator of the notes' reading is within ~10 % of the true sigma
    assert np.mean(np.asarray(stds[100:]) ** 2) == pytest.approx(4.0, rel=0.1)


def test_bad_input_raises_and_leaves_state() -> None:
    acc = Accumulator(4).push(1.0)
    with pytest.raises(InputError):
        acc.push(math.nan)
    with pytest.raises(InputError):
        acc.push(math.inf)
    assert acc.n == 1 and acc.mean == 1.0
    with pytest.raises(ConfigError):
        Accumulator(1)
    with pytest.raises(ConfigError):
        CircularAccumulator(0)


def test_circular_wrap_across_north() -> None:
    deg = [359.0, 1.0, 358.0, 2.0, 0.5, 359.5]
    acc = CircularAccumulator(10)
    for d in deg:
        acc = acc.push(math.radians(d))
    unwrapped = np.unwrap(np.radians(deg))
    assert abs(wrap_pi(acc.mean - float(np.mean(unwrapped)))) < 1e-12
    assert 0.0 <= acc.mean < 2 * math.pi
    assert acc.std == pytest.approx(np.std(unwrapped, ddof=1), rel=1e-9)
    assert math.degrees(acc.std) < 2.0  # never the 180 deg of naive averaging


@given(
    st.floats(0.0, 2 * math.pi, exclude_max=True),
    st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=10),
    st.integers(11, 15),
    st.integers(-3, 3),
)
def test_circular_equals_numpy_unwrap(
    start: float, steps: list[float], window_n: int, turns: int
) -> None:
    # samples given in arbitrary branches (added multiples of 2 pi) must not matter
    unwrapped = start + np.concatenate([[0.0], np.cumsum(steps)])
    given_samples = unwrapped + 2 * np.pi * turns * (np.arange(unwrapped.size) % 3)
    acc = CircularAccumulator(window_n)
    for x in given_samples:
        acc = acc.push(float(x))
    ref = np.unwrap(given_samples)
    expect_mean = float(np.mean(ref)) % (2 * np.pi)
    assert abs(wrap_pi(acc.mean - expect_mean)) < 1e-9
    assert acc.std == pytest.approx(np.std(ref, ddof=1), rel=1e-7, abs=1e-9)


@settings(max_examples=50)
@given(st.lists(st.floats(0.0, 2 * math.pi), min_size=12, max_size=40), st.integers(2, 6))
def test_circular_forgetting_matches_linear_on_unwrapped(samples: list[float], n: int) -> None:
    ref = np.unwrap(np.asarray(samples))
    mean, std = _reference_forgetting(list(ref), n)
    acc = CircularAccumulator(n)
    for x in samples:
        acc = acc.push(x)
    assert abs(wrap_pi(acc.mean - mean)) < 1e-8
    assert acc.std == pytest.approx(std, rel=1e-7, abs=1e-9)
    assert 0.0 <= acc.mean < 2 * math.pi


def test_steady_turn_keeps_mean_on_track() -> None:
    # a target circling at 30 deg per fix for many turns: mean lags by a bounded amount
    acc = CircularAccumulator(4)
    for k in range(200):
        acc = acc.push(math.radians(30.0 * k) % (2 * math.pi))
    last = math.radians(30.0 * 199)
    # EWMA lag of a ramp with weight 1/N: (N - 1) steps
    assert abs(wrap_pi(acc.mean - (last - math.radians(30.0 * 3)))) < 1e-6
    assert abs(acc.last_offset_rad) < 2 * math.pi


def test_wrap_helpers() -> None:
    assert wrap_2pi(-1e-18) == 0.0
    assert wrap_2pi(2 * math.pi) == 0.0
    assert wrap_pi(math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
