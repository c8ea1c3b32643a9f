"""Each target's nominal path: eq. 2.1-2.3 integrated at the estimator's mean inputs. (batch)

The plan's centre (eq. 2.7) is the bounding-rectangle centre of the targets' expected
positions. The mean of a target's particles is not where the target is expected to be
going: its course ``psi0`` is drawn with the standard deviation of the course over the
last ``N`` fixes (eq. 2.6), which on a winding road is mostly the turns the target has
already made, and a cloud whose courses spread by ``sigma`` has a mean displacement
shrunk by ``E[cos(delta psi)] = exp(-sigma^2 / 2)``. On the bike runs of the hard study
the particle mean runs 0.6 m behind the truth after 1 s and 3.3 m after 5 s (along the
truth's direction of travel); the nominal path, the same equations at the mean inputs,
0.05 m and 0.8 m (the rest is the turn the mean ``a_lat`` does not foresee).

:func:`nominal_paths` integrates the guarded eq. 2.1-2.3 of
:mod:`core.particle_predictor` (``v0 >= 0``, speed clamped at 0, the turn-rate floor, as
:func:`core.particle_predictor.course_rad`) in float64 by the trapezoid rule, from each
target's fix over ``t_now + [0, dt, ..., H]`` with nodes at most ``dt`` apart. A target
whose course is not known yet (its particles' courses are spread over the circle) stays
at its fix. The tracking cycle plans its centre over these paths and its altitude over
the particles (``TrackerParams.nominal_centre``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.estimate_bank import EstimateBank
from gcs_tracker.core.params import HorizonParams
from gcs_tracker.core.particle_predictor import course_rad
from gcs_tracker.core.prediction_store import grow_targets

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntpArray = npt.NDArray[np.intp]


def nominal_paths(
    pos_m: npt.ArrayLike,
    t_fix_s: npt.ArrayLike,
    mean: npt.ArrayLike,
    t_now_s: float,
    horizon: HorizonParams,
    min_speed_m_s: float,
) -> FloatArray:
    """Positions of the nominal paths at ``t_now + [0, dt, ..., H]``. (batch)

    Parameters
    ----------
    pos_m : array_like, shape (..., 2)
        Positions (east, north) at the fixes.
    t_fix_s : array_like, shape (...)
        Fix times; a fix newer than ``t_now_s`` counts as taken at ``t_now_s``.
    mean : array_like, shape (..., 4)
        ``(a_lat, a_lon, v0, psi0)``, as ``ParticleInputs.mean``.
    t_now_s : float
    horizon : HorizonParams
    min_speed_m_s : float
        The turn-rate floor of eq. 2.3's guard (``EstimatorParams.min_speed_m_s``).

    Returns
    -------
    ndarray, shape (..., S, 2)

    Examples
    --------
    A target at 10 m/s due east, fixed 0.5 s ago, with no acceleration:

    >>> hz = HorizonParams()
    >>> p = nominal_paths([0.0, 0.0], 0.0, [0.0, 0.0, 10.0, math.pi / 2], 0.5, hz, 0.05)
    >>> p[[0, -1]].round(6).tolist()
    [[5.0, 0.0], [55.0, 0.0]]
    """
    pos = np.asarray(pos_m, dtype=np.float64)
    mu = np.asarray(mean, dtype=np.float64)
    age = np.maximum(t_now_s - np.asarray(t_fix_s, dtype=np.float64), 0.0)  # (...)
    dt, n_k = horizon.dt_s, horizon.n_steps
    n_pre = max(1, math.ceil(float(np.max(age, initial=0.0)) / dt - 1e-9))
    frac = np.linspace(0.0, 1.0, n_pre + 1)
    s = np.arange(1, n_k + 1) * dt
    # nodes from the fix: n_pre steps up to now (at most dt apart), then the horizon's points
    nodes = np.concatenate(
        [age[..., None] * frac, age[..., None] + s], axis=-1
    )  # (..., n_pre + 1 + K)
    a_lat, a_lon, v0, psi0 = (mu[..., i, None] for i in range(4))
    v0 = np.maximum(v0, 0.0)
    speed = np.maximum(v0 + a_lon * nodes, 0.0)
    psi = course_rad(a_lat, a_lon, v0, psi0, nodes, min_speed_m_s)
    vel = np.stack([speed * np.sin(psi), speed * np.cos(psi)], axis=-1)  # eq. 2.1-2.2
    h = np.diff(nodes, axis=-1)[..., None]
    steps = 0.5 * (vel[..., 1:, :] + vel[..., :-1, :]) * h
    walked = np.concatenate([np.zeros_like(vel[..., :1, :]), np.cumsum(steps, axis=-2)], axis=-2)
    out: FloatArray = pos[..., None, :] + walked[..., n_pre:, :]
    return out


def _mean_inputs(estimates: EstimateBank, rows: IntpArray, cols: IntpArray) -> FloatArray:
    """``(a_lat, a_lon, v0, psi0)`` of the nominal paths; all zero (stay) if the course is unknown.

    A target whose course is not known yet has particles whose courses span the circle:
    their mean stays at the fix.
    """
    mean = estimates.mean_inputs(rows, cols)
    mean[~estimates.course_known[rows, cols]] = 0.0
    return mean


class NominalPaths:
    """The nominal paths of ``B`` runs' targets, made at a fix and sliced after it.

    As :class:`core.prediction_store.PredictionStore` does with the particles, a target's
    path is integrated at the first step after its fix (an estimate whose fix time or
    position differs from the stored path's) over ``H + E``, and the horizon of a step ``m`` steps
    later is its nodes ``m .. m + K``; a path that does not reach ``t + H`` is made again
    from the latest estimate. Slots added to the runs get room on first use.

    Parameters
    ----------
    n_runs : int
    horizon : HorizonParams
    n_offsets : int
        Steps one path serves (``PredictionStore.n_offsets``: ``E``, how far beyond the
        horizon a path reaches, is ``n_offsets - 1`` steps).
    min_speed_m_s : float
        The turn-rate floor (``EstimatorParams.min_speed_m_s``).
    """

    def __init__(
        self, n_runs: int, horizon: HorizonParams, n_offsets: int, min_speed_m_s: float
    ) -> None:
        self._horizon, self._min_speed = horizon, min_speed_m_s
        self.n_offsets = n_offsets
        span_s = (horizon.n_steps + self.n_offsets - 1) * horizon.dt_s
        self._long = HorizonParams(horizon_s=span_s, dt_s=horizon.dt_s)
        self._path: FloatArray = np.zeros((n_runs, 0, horizon.n_steps + self.n_offsets, 2))
        self._t0: FloatArray = np.full((n_runs, 0), np.nan)  # when made; NaN: no path
        self._t_fix: FloatArray = np.full((n_runs, 0), np.nan)  # the fix it was made from
        self._pos: FloatArray = np.full((n_runs, 0, 2), np.nan)
        self._m: npt.NDArray[np.intp] = np.zeros((n_runs, 0), np.intp)  # the last offsets

    def _grow(self, n_targets: int) -> None:
        n_new = n_targets - self._t0.shape[1]
        if n_new > 0:
            self._path = grow_targets(self._path, n_new, 0.0)
            self._t0 = grow_targets(self._t0, n_new, np.nan)
            self._t_fix = grow_targets(self._t_fix, n_new, np.nan)
            self._pos = grow_targets(self._pos, n_new, np.nan)
            self._m = grow_targets(self._m, n_new, 0)

    def centres(
        self,
        t_s: float,
        runs: npt.NDArray[np.intp],
        active: BoolArray,
        estimates: EstimateBank,
    ) -> FloatArray:
        """The paths (R, T, S, 2) of ``runs`` over ``t_s + [0, H]`` (zero where not active).

        Parameters
        ----------
        t_s : float
        runs : ndarray of int, shape (R,)
        active : ndarray of bool, shape (B, T)
            The targets planned for (each has an estimate).
        estimates : EstimateBank
        """
        self._grow(active.shape[1])
        dt, n_k = self._horizon.dt_s, self._horizon.n_steps
        act = active[runs]
        rows, cols = np.nonzero(act)
        rows = runs[rows]
        t_fix = estimates.t_s[rows, cols]  # NaN where a slot has no estimate
        pos_fix = np.where(estimates.known[rows, cols, None], estimates.pos_m[rows, cols], np.nan)
        same = (t_fix == self._t_fix[rows, cols]) & np.all(pos_fix == self._pos[rows, cols], -1)
        offs = np.rint((t_s - self._t0[rows, cols]) / dt)  # NaN: nothing stored
        with np.errstate(invalid="ignore"):
            reach = (offs >= 0) & (offs < self.n_offsets) & same
        need = np.flatnonzero(~reach & np.isfinite(t_fix))
        if need.size:
            r_n, c_n, pos = rows[need], cols[need], pos_fix[need]
            mean = _mean_inputs(estimates, r_n, c_n)
            paths = nominal_paths(pos, t_fix[need], mean, t_s, self._long, self._min_speed)
            self._path[r_n, c_n], self._t0[r_n, c_n] = paths, t_s
            self._t_fix[r_n, c_n], self._pos[r_n, c_n] = t_fix[need], pos
            offs[need] = 0.0
        m_act = np.where(np.isnan(offs), 0.0, offs).astype(np.intp)  # NaN: no estimate
        self._m[runs] = 0
        self._m[rows, cols] = m_act
        m0 = int(m_act[0]) if m_act.size else 0
        if np.all(m_act == m0):  # the common case: every path made at the same step
            out: FloatArray = self._path[runs, :, m0 : m0 + n_k + 1]
        else:
            sel = self._m[runs][:, :, None] + np.arange(n_k + 1)
            tj = np.arange(act.shape[1])[None, :, None]
            out = self._path[runs[:, None, None], tj, sel]
        out[~act] = 0.0
        return out

    def at_h(self, run: int) -> FloatArray:
        """Each target's path at ``t + H`` of the last :meth:`centres`, (T, 2).

        Meaningful for the targets that plan was made for (mask the others).
        """
        m = self._m[run]
        out: FloatArray = self._path[run, np.arange(m.shape[0]), m + self._horizon.n_steps]
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the paths of ``runs`` (made again at their next plan)."""
        self._t0[np.asarray(runs, dtype=np.intp)] = np.nan
