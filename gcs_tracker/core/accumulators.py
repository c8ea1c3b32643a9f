"""Online mean and standard deviation with a forgetting window (eq. 2.4-2.6).

The paper's accumulators are Welford-style running statistics that, once more than
``N`` samples have been seen, turn into exponentially weighted ones: the mean
forgets with weight ``1/N`` (eq. 2.4) and the sum of squares decays by
``1 - 1/(N+1)`` (eq. 2.5, read as in docs/MODEL.md, "Target estimator").

Departure from the printed text, and why
----------------------------------------
For ``n <= N`` the printed eq. 2.5 adds ``(X - mean_new)**2``, which is not the
sample variance (it under-counts every deviation by ``(1 - 1/n)**2``). We use
Welford's exact update ``M += (X - mean_old) * (X - mean_new)`` there, so that for
``n <= N`` the mean and ``std`` equal ``numpy.mean`` and ``numpy.std(ddof=1)`` of
the samples.  For ``n > N`` we follow the paper literally:
``M <- (1 - 1/(N+1)) * (M + (X - mean_new)**2)``.

``n`` counts every sample pushed (it is not capped at ``N``); ``n > N`` selects the
forgetting branch.

The array forms (:func:`push_arrays`, :func:`push_circular_arrays`, :func:`std_arrays`)
apply the same updates element by element to arrays of accumulators (the tracking
cycle's :class:`gcs_tracker.core.estimate_bank.EstimateBank`); they give the scalar
classes' numbers bit for bit (the forgetting branch squares with ``float_power``, the
``pow`` that Python's ``**`` calls, not ``x * x``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.errors import ConfigError, InputError

TWO_PI = 2.0 * math.pi
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to ``[-pi, pi)``."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def wrap_2pi(angle_rad: float) -> float:
    """Wrap an angle to ``[0, 2 pi)`` (guarding the float round-up to exactly 2 pi)."""
    w = angle_rad % TWO_PI
    return 0.0 if w >= TWO_PI else w


def _check_window(window_n: int) -> None:
    if window_n < 2:
        raise ConfigError(f"accumulator window_n must be >= 2, got {window_n}")


def _check_sample(x: float) -> float:
    xf = float(x)
    if not math.isfinite(xf):
        raise InputError(f"accumulator sample must be finite, got {x!r}")
    return xf


def _welford_forgetting(
    window_n: int, n: int, mean: float, m: float, x: float
) -> tuple[int, float, float]:
    """One step of eq. 2.4-2.5 on a linear (non-circular) quantity."""
    n_new = n + 1
    if n_new == 1:
        return 1, x, 0.0
    if n_new <= window_n:
        # eq. 2.4, n <= N: mean = ((n - 1) mean + X) / n
        mean_new = mean + (x - mean) / n_new
        # eq. 2.5, n <= N, exact Welford form (see module docstring)
        m_new = m + (x - mean) * (x - mean_new)
    else:
        # eq. 2.4, n > N: mean = ((N - 1) mean + X) / N
        mean_new = mean + (x - mean) / window_n
        # eq. 2.5, n > N: M = (1 - 1/(N + 1)) (M + (X - mean)^2)
        m_new = (1.0 - 1.0 / (window_n + 1)) * (m + (x - mean_new) ** 2)
    return n_new, mean_new, m_new


def _std(window_n: int, n: int, m: float) -> float:
    """eq. 2.6: sqrt(M / (n - 1)) for n <= N, sqrt(M / (N - 1)) after."""
    if n < 2:
        return 0.0
    denom = n - 1 if n <= window_n else window_n - 1
    return math.sqrt(max(m, 0.0) / denom)


@dataclass(frozen=True)
class Accumulator:
    """Running mean and standard deviation with forgetting window ``N`` (eq. 2.4-2.6).

    Parameters
    ----------
    window_n : int
        ``N``, the number of samples after which old samples start to be forgotten.
    n : int
        Number of samples pushed so far.
    mean : float
        Running mean.
    m : float
        ``M`` of eq. 2.5, the (decayed) sum of squared deviations.

    Examples
    --------
    >>> acc = Accumulator(10).push(1.0).push(2.0).push(3.0)
    >>> acc.mean, acc.std
    (2.0, 1.0)
    """

    window_n: int
    n: int = 0
    mean: float = 0.0
    m: float = 0.0

    def __post_init__(self) -> None:
        _check_window(self.window_n)

    def push(self, x: float) -> Accumulator:
        """Return the accumulator with sample ``x`` added; raises ``InputError`` if not finite."""
        xf = _check_sample(x)
        n, mean, m = _welford_forgetting(self.window_n, self.n, self.mean, self.m, xf)
        return Accumulator(self.window_n, n, mean, m)

    @property
    def std(self) -> float:
        """Standard deviation of eq. 2.6 (0.0 while fewer than two samples)."""
        return _std(self.window_n, self.n, self.m)


@dataclass(frozen=True)
class CircularAccumulator:
    """Accumulator for an angle (course over ground), correct across the 0/2 pi wrap.

    Each new sample is unwrapped against the previous sample (the shortest angular
    difference, as ``numpy.unwrap`` does) and then accumulated like a linear quantity,
    so a course alternating between 359 deg and 1 deg has mean 0 deg and a standard
    deviation of about 1 deg, never 180 deg.

    Parameters
    ----------
    window_n : int
        ``N`` of eq. 2.4-2.6.
    n : int
        Number of samples pushed so far.
    mean : float
        Running mean in radians, wrapped to ``[0, 2 pi)``.
    m : float
        ``M`` of eq. 2.5 in rad^2.
    last_offset_rad : float
        The previous (unwrapped) sample minus the unwrapped mean; keeps the stored
        numbers bounded while preserving the branch of the unwrapping.
    """

    window_n: int
    n: int = 0
    mean: float = 0.0
    m: float = 0.0
    last_offset_rad: float = 0.0

    def __post_init__(self) -> None:
        _check_window(self.window_n)

    def push(self, x: float) -> CircularAccumulator:
        """Return the accumulator with angle ``x`` (rad) added; ``InputError`` if not finite."""
        xf = _check_sample(x)
        if self.n == 0:
            return CircularAccumulator(self.window_n, 1, wrap_2pi(xf), 0.0, 0.0)
        last_unwrapped = self.mean + self.last_offset_rad
        # unwrap the difference against the previous value (course is circular, docs/MODEL.md)
        x_unwrapped = last_unwrapped + wrap_pi(xf - last_unwrapped)
        n, mean, m = _welford_forgetting(self.window_n, self.n, self.mean, self.m, x_unwrapped)
        return CircularAccumulator(self.window_n, n, wrap_2pi(mean), m, x_unwrapped - mean)

    @property
    def std(self) -> float:
        """Standard deviation of eq. 2.6 in radians (0.0 while fewer than two samples)."""
        return _std(self.window_n, self.n, self.m)


def wrap_pi_array(angle_rad: FloatArray) -> FloatArray:
    """:func:`wrap_pi` of every element."""
    out: FloatArray = np.remainder(angle_rad + math.pi, TWO_PI) - math.pi
    return out


def wrap_2pi_array(angle_rad: FloatArray) -> FloatArray:
    """:func:`wrap_2pi` of every element."""
    w = np.remainder(angle_rad, TWO_PI)
    out: FloatArray = np.where(w >= TWO_PI, 0.0, w)
    return out


def push_arrays(
    window_n: int, n: IntArray, mean: FloatArray, m: FloatArray, x: FloatArray
) -> tuple[IntArray, FloatArray, FloatArray]:
    """:meth:`Accumulator.push` of sample ``x[i]`` into accumulator ``i`` (all of window ``N``).

    Returns the new ``(n, mean, m)``; the samples must be finite (not checked here).
    """
    n_new = n + 1
    short = n_new <= window_n  # eq. 2.4-2.5, n <= N: Welford; else the forgetting form
    d = x - mean
    mean_new = mean + d / np.where(short, n_new, window_n)
    m_short = m + d * (x - mean_new)
    m_long = (1.0 - 1.0 / (window_n + 1)) * (m + np.float_power(x - mean_new, 2.0))
    first = n_new == 1
    m_out: FloatArray = np.where(first, 0.0, np.where(short, m_short, m_long))
    mean_out: FloatArray = np.where(first, x, mean_new)
    return n_new, mean_out, m_out


def push_circular_arrays(
    window_n: int,
    n: IntArray,
    mean: FloatArray,
    m: FloatArray,
    last_offset_rad: FloatArray,
    x: FloatArray,
) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """:meth:`CircularAccumulator.push` of angle ``x[i]`` into accumulator ``i``.

    Returns the new ``(n, mean, m, last_offset_rad)``; the angles must be finite.
    """
    x_unwrapped = unwrap_arrays(n, mean, last_offset_rad, x)
    n_new, mean_w, m_new = push_arrays(window_n, n, mean, m, x_unwrapped)
    return n_new, wrap_2pi_array(mean_w), m_new, x_unwrapped - mean_w


def unwrap_arrays(
    n: IntArray, mean: FloatArray, last_offset_rad: FloatArray, x: FloatArray
) -> FloatArray:
    """Angles ``x`` unwrapped against each circular accumulator's previous sample.

    What :meth:`CircularAccumulator.push` accumulates: :func:`push_arrays` of these, the
    mean then wrapped to ``[0, 2 pi)`` and ``last_offset_rad = x_unwrapped - mean``
    (before the wrap). An empty accumulator (``n == 0``) takes ``x`` as it is.
    """
    last = mean + last_offset_rad
    out: FloatArray = np.where(n == 0, x, last + wrap_pi_array(x - last))
    return out


def std_arrays(window_n: int, n: IntArray, m: FloatArray) -> FloatArray:
    """The ``std`` (eq. 2.6) of every accumulator of window ``N``."""
    denom = np.maximum(np.where(n <= window_n, n - 1, window_n - 1), 1)
    out: FloatArray = np.where(n < 2, 0.0, np.sqrt(np.maximum(m, 0.0) / denom))
    return out
