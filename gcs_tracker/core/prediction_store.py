"""Stored particle predictions, made at a target's fix and sliced at the steps that follow.

Particles are regenerated (not resampled) with each new fix of a target (section 2.1),
not at every control step: a target's particles are drawn at the first step after its
fix and integrated once over ``H + E`` (``E``, the prediction cache, is the longest fix
interval expected). ``m`` steps later the horizon ``t + [0, dt, ..., H]`` is nodes
``m .. m + K`` of that prediction, so the plan slices it. A target whose stored
prediction does not reach ``t + H`` (no new fix within ``E``: a refused or lost fix) is
re-predicted from its latest estimate.

Only what the plan needs is kept (:func:`gcs_tracker.core.prediction_summary.predict_summary`):
per run and target the particle means over ``H + E`` and the per-axis extremes of the
particles at each ``t + H`` a later step can have; the particles themselves at those
instants only when asked (``keep_particles``, for the predicted in-frame share).

All targets to (re)predict at one step, over all runs, go through one predictor call.
Its standard normals come from each run's own generator, drawn per run in target order,
so a run's numbers do not depend on which other runs share the store.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.estimate_bank import EstimateBank
from gcs_tracker.core.params import HorizonParams
from gcs_tracker.core.particle_predictor import standard_draws
from gcs_tracker.core.prediction_summary import predict_summary
from gcs_tracker.errors import ConfigError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
F32 = npt.NDArray[np.float32]
G = TypeVar("G", bound=np.generic)

#: default length E of a stored prediction beyond the horizon: the longest fix interval
#: expected before a target is re-predicted from its latest estimate (1 Hz GPS, margin)
DEFAULT_PREDICTION_CACHE_S = 2.0


def prediction_offsets(cache_s: float, dt_s: float) -> int:
    """How many steps one prediction serves: offsets ``0 .. ceil(E / dt)``."""
    if not (cache_s > 0 and math.isfinite(cache_s)):
        raise ConfigError(f"prediction cache must be finite and > 0 s, got {cache_s!r}")
    return 1 + max(1, math.ceil(cache_s / dt_s - 1e-9))


def grow_targets(a: npt.NDArray[G], n_new: int, fill: float) -> npt.NDArray[G]:
    """``a`` (B, T, ...) with ``n_new`` more targets along axis 1, set to ``fill``."""
    pad = np.full((a.shape[0], n_new, *a.shape[2:]), fill, dtype=a.dtype)
    out: npt.NDArray[G] = np.concatenate([a, pad], axis=1)
    return out


class PredictionStore:
    """Predictions of ``B`` runs x ``T`` targets (module docstring).

    Parameters
    ----------
    n_runs, n_targets : int
    horizon : HorizonParams
    n_particles : int
    cache_s : float
        ``E``: how far beyond the horizon a prediction reaches.
    keep_particles : bool
        Also keep every particle at each later ``t + H`` (:meth:`particles_at_h`).
    """

    def __init__(
        self,
        n_runs: int,
        n_targets: int,
        horizon: HorizonParams,
        n_particles: int,
        cache_s: float,
        keep_particles: bool = False,
    ) -> None:
        self._horizon = horizon
        self._n_p = n_particles
        self.n_offsets = prediction_offsets(cache_s, horizon.dt_s)
        n_off, k = self.n_offsets, horizon.n_steps
        self._mean: FloatArray = np.zeros((n_runs, n_targets, k + n_off, 2))  # means over H + E
        self._lo: FloatArray = np.zeros((n_runs, n_targets, n_off, 2))  # extremes at later t + H
        self._hi: FloatArray = np.zeros((n_runs, n_targets, n_off, 2))
        self._t_pred: FloatArray = np.full((n_runs, n_targets), np.nan)  # NaN: no prediction
        self._ends: F32 | None = None
        if keep_particles:
            self._ends = np.zeros((n_runs, n_targets, n_off, n_particles, 2), np.float32)
        self._m: npt.NDArray[np.intp] = np.zeros((n_runs, n_targets), np.intp)

    def add_targets(self, n_new: int) -> None:
        """Room for ``n_new`` more targets (no prediction yet)."""
        self._mean = grow_targets(self._mean, n_new, 0.0)
        self._lo = grow_targets(self._lo, n_new, 0.0)
        self._hi = grow_targets(self._hi, n_new, 0.0)
        self._t_pred = grow_targets(self._t_pred, n_new, np.nan)
        self._m = grow_targets(self._m, n_new, 0)
        if self._ends is not None:
            self._ends = grow_targets(self._ends, n_new, 0.0)

    def forget(self, run: int | npt.NDArray[np.intp], target: int | npt.NDArray[np.intp]) -> None:
        """Drop targets' predictions: a new fix (section 2.1) or a dropped target.

        ``run`` and ``target`` are indices (or index arrays) into the (B, T) slots.
        """
        self._t_pred[run, target] = np.nan

    def summaries(
        self,
        t_s: float,
        runs: npt.NDArray[np.intp],
        active: BoolArray,
        estimates: EstimateBank,
        rngs: Sequence[np.random.Generator],
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """What the plans of ``runs`` at ``t_s`` need, predicting where the store has nothing.

        Parameters
        ----------
        t_s : float
        runs : ndarray of int, shape (R,)
            The runs that plan (each with an active target), increasing.
        active : ndarray of bool, shape (B, T)
            The targets planned for.
        estimates : EstimateBank
            The latest estimates.
        rngs : one Generator per run

        Returns
        -------
        means (R, T, S, 2), final_lo, final_hi (R, T, 2)
            The particle means over ``t + [0, H]`` and the per-axis extremes of the
            particles at ``t + H`` (zero for inactive targets: mask them).
        """
        dt, k, n_off = self._horizon.dt_s, self._horizon.n_steps, self.n_offsets
        planned = np.zeros(active.shape[0], dtype=np.bool_)
        planned[runs] = True
        offs = np.rint((t_s - self._t_pred) / dt)  # (B, T); NaN: nothing stored
        with np.errstate(invalid="ignore"):
            reach = (offs >= 0) & (offs < n_off)
        need = active & planned[:, None] & ~reach
        if np.any(need):
            self._predict(t_s, need, estimates, rngs)
            offs[need] = 0.0
        every = runs.size == active.shape[0]
        r_sel = slice(None) if every else runs
        act = active[r_sel]
        m = np.where(act, offs[r_sel], 0.0).astype(np.intp)  # (R, T)
        self._m = np.zeros_like(self._m)
        self._m[r_sel] = m
        m0 = int(m.flat[0])
        if np.all(m == m0):  # the common case: every target predicted at the same step
            return (
                self._mean[r_sel, :, m0 : m0 + k + 1],
                self._lo[r_sel, :, m0],
                self._hi[r_sel, :, m0],
            )
        rb = np.arange(active.shape[0])[r_sel][:, None]
        tj = np.arange(active.shape[1])[None, :]
        means = self._mean[rb[:, :, None], tj[:, :, None], m[:, :, None] + np.arange(k + 1)]
        return means, self._lo[rb, tj, m], self._hi[rb, tj, m]

    def at_h(self, run: int) -> FloatArray:
        """Each target's prediction at ``t + H`` of the last :meth:`summaries`, (T, 3, 2).

        Per target: the particle mean, then the per-axis minimum and maximum of its
        particles; meaningful for the targets that plan was made for (mask the others).
        """
        m = self._m[run]
        tj = np.arange(m.shape[0])
        mean = self._mean[run, tj, m + self._horizon.n_steps]
        out: FloatArray = np.stack([mean, self._lo[run, tj, m], self._hi[run, tj, m]], axis=1)
        return out

    def particles_at_h(self, runs: npt.NDArray[np.intp]) -> F32 | None:
        """Every particle at ``t + H`` of the last :meth:`summaries`, (R, T, P, 2).

        None unless the store keeps particles.
        """
        if self._ends is None:
            return None
        rb = runs[:, None]
        tj = np.arange(self._ends.shape[1])[None, :]
        out: F32 = self._ends[rb, tj, self._m[runs]]
        return out

    def _predict(
        self,
        t_s: float,
        need: BoolArray,
        estimates: EstimateBank,
        rngs: Sequence[np.random.Generator],
    ) -> None:
        """Predict the (run, target) pairs ``need`` (B, T) over ``H + E`` from ``t_s``.

        Row-major order (runs, then targets); each run's normals come from its own
        generator, one draw per run and step.
        """
        bi, ji = np.nonzero(need)  # row-major: the order of the draws
        if not np.all(estimates.known[bi, ji]):
            b, j = np.argwhere(need & ~estimates.known)[0].tolist()
            raise ConfigError(f"run {b} target {j} is active without an estimate")
        per_run = np.bincount(bi, minlength=need.shape[0])
        runs = np.flatnonzero(per_run).tolist()
        parts = [standard_draws(int(per_run[b]), self._n_p, rngs[b]) for b in runs]
        summary = predict_summary(
            estimates.particle_inputs(bi, ji),
            t_s,
            self._horizon,
            self._n_p,
            None,
            n_offsets=self.n_offsets,
            draws=np.concatenate(parts, axis=1),
        )
        ends = summary.endpoints_m  # (N, P, n_off, 2)
        planar = ends.transpose(0, 3, 2, 1)  # (N, 2, n_off, P): the particles contiguous
        self._mean[bi, ji] = summary.mean_m
        self._lo[bi, ji] = planar.min(axis=-1).transpose(0, 2, 1)
        self._hi[bi, ji] = planar.max(axis=-1).transpose(0, 2, 1)
        self._t_pred[bi, ji] = t_s
        if self._ends is not None:
            self._ends[bi, ji] = ends.swapaxes(1, 2)
