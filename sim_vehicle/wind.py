"""Steady wind plus gusts for the truth model, batch-vectorised, seeded.

The gust is a first-order Gauss-Markov (Ornstein-Uhlenbeck) process per NED axis,
a common simplification of the Dryden model::

    d(gust) = -gust / tau dt + sigma sqrt(2 / tau) dW

discretised exactly: ``gust <- a gust + sigma sqrt(1 - a^2) n`` with ``a = exp(-dt / tau)``
and ``n ~ N(0, 1)`` from the caller's ``numpy.random.Generator``. Its stationary standard
deviation is ``sigma`` and its correlation time ``tau``, whatever the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.errors import ParamError, StateError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class WindParams:
    """Mean wind (NED m/s, where the air moves to) and gust intensity / correlation time."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_tau_s: float = 3.0

    def __post_init__(self) -> None:
        if len(self.mean_ned_m_s) != 3 or len(self.gust_sigma_m_s) != 3:
            raise ParamError(
                "WindParams mean_ned_m_s and gust_sigma_m_s need 3 components (N, E, D)"
            )
        if not all(math.isfinite(v) for v in self.mean_ned_m_s):
            raise ParamError(f"WindParams.mean_ned_m_s must be finite, got {self.mean_ned_m_s!r}")
        if not all(math.isfinite(v) and v >= 0.0 for v in self.gust_sigma_m_s):
            raise ParamError(f"WindParams.gust_sigma_m_s must be >= 0, got {self.gust_sigma_m_s!r}")
        if not (math.isfinite(self.gust_tau_s) and self.gust_tau_s > 0.0):
            raise ParamError(f"WindParams.gust_tau_s must be > 0, got {self.gust_tau_s!r}")


@dataclass(frozen=True)
class WindState:
    """Current gust of ``B`` runs, NED m/s, shape (B, 3)."""

    gust_ned_m_s: FloatArray

    def __post_init__(self) -> None:
        g = self.gust_ned_m_s
        if g.ndim != 2 or g.shape[1] != 3:
            raise StateError(f"gust_ned_m_s must have shape (B, 3), got {g.shape}")


def initial_wind(batch: int, params: WindParams, rng: np.random.Generator) -> WindState:
    """Gusts drawn from the stationary distribution N(0, sigma^2) per axis, shape (B, 3)."""
    if batch < 1:
        raise StateError(f"batch must be >= 1, got {batch}")
    sigma = np.asarray(params.gust_sigma_m_s)
    return WindState(gust_ned_m_s=rng.standard_normal((batch, 3)) * sigma)


def advance_wind(
    state: WindState, dt_s: float, params: WindParams, rng: np.random.Generator
) -> WindState:
    """Exact OU step of the gusts over ``dt_s``."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise StateError(f"dt_s must be finite and > 0, got {dt_s!r}")
    a = math.exp(-dt_s / params.gust_tau_s)
    sigma = np.asarray(params.gust_sigma_m_s)
    noise = rng.standard_normal(state.gust_ned_m_s.shape)
    return WindState(gust_ned_m_s=a * state.gust_ned_m_s + sigma * math.sqrt(1.0 - a * a) * noise)


def wind_ned_m_s(state: WindState, params: WindParams) -> FloatArray:
    """Total wind (mean plus gust), NED m/s, shape (B, 3), for ``dynamics.step``."""
    return np.asarray(params.mean_ned_m_s) + state.gust_ned_m_s
