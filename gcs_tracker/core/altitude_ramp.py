"""The altitude over the horizon: a ramp to the framing altitude at ``t + H``. (batch)

The plan's framing altitude ``z~`` (:func:`core.trajectory.plan_trajectory`) is what the
targets need at ``t + H``: every particle there inside the frame. It changes at every
fix (a new prediction), and flown as a constant over the horizon the vehicle would climb
and sink at each one. :class:`AltitudeRamp` instead carries an altitude profile from one
control step to the next. At each step the profile starts where the previous one says
the vehicle should be now (``z_0``, the previous profile shifted by the elapsed time) and
runs in a straight line to the goal at ``t + H``:

    z(t + s) = z_0 + (z_goal - z_0) s / H,     s in [0, H]
    z_goal = clip(max(z~, z_0 - DESCENT_M_S H), z_min, z_max)

so a new fix changes the slope of the ramp, never the altitude the vehicle is asked to
hold now, and the framing altitude is still reached at ``t + H`` whenever the targets
need more height (``z_goal >= z~`` below the ceiling: the framing guarantee). The goal
comes down by at most ``DESCENT_M_S`` per second: descending is optional (a higher frame
still holds every target), so a need that drops for one fix and comes back at the next
does not make the vehicle sink and climb again. A run without a carried profile (the
first step, or after a hover) starts from its current altitude.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import AltitudeParams, HorizonParams

FloatArray = npt.NDArray[np.float64]

#: how fast (m/s) the ramp's goal may come down when the targets need less height
DESCENT_M_S = 2.0


class AltitudeRamp:
    """The altitude profiles of ``B`` runs, carried from step to step (module docstring).

    Parameters
    ----------
    n_runs : int
    horizon : HorizonParams
    altitude : AltitudeParams
    """

    def __init__(self, n_runs: int, horizon: HorizonParams, altitude: AltitudeParams) -> None:
        self._horizon_s = horizon.horizon_s
        self._frac = np.arange(horizon.n_points) / horizon.n_steps  # s / H at each point
        self._lo, self._hi = altitude.z_min_m, altitude.z_max_m
        self._start_m = np.full(n_runs, np.nan)  # z_0 of the carried profile, NaN: none
        self._goal_m = np.full(n_runs, np.nan)
        self._t_s = np.full(n_runs, np.nan)

    def now_m(self, runs: npt.ArrayLike, t_s: float) -> FloatArray:
        """The carried profiles of ``runs`` at ``t_s`` (NaN where none is carried)."""
        idx = np.asarray(runs, dtype=np.intp)
        s = np.minimum(np.maximum((t_s - self._t_s[idx]) / self._horizon_s, 0.0), 1.0)
        out: FloatArray = self._start_m[idx] + (self._goal_m[idx] - self._start_m[idx]) * s
        return out

    def profile(
        self, runs: npt.ArrayLike, t_s: float, z_need_m: npt.ArrayLike, z_now_m: npt.ArrayLike
    ) -> FloatArray:
        """The altitude at ``t_s + [0, dt, ..., H]`` for ``runs`` (R, S); carried to the next step.

        Parameters
        ----------
        runs : array_like of int, shape (R,)
        t_s : float
        z_need_m : array_like, shape (R,)
            The plan's framing altitude at ``t + H`` (clamped to the allowed range).
        z_now_m : array_like, shape (R,)
            The vehicles' altitudes: where a run without a carried profile starts.
        """
        idx = np.asarray(runs, dtype=np.intp)
        need = np.asarray(z_need_m, dtype=np.float64)
        carried = self.now_m(idx, t_s)
        start = np.where(np.isnan(carried), np.asarray(z_now_m, dtype=np.float64), carried)
        start = np.minimum(np.maximum(start, self._lo), self._hi)  # np.clip, at half the cost
        goal = np.maximum(need, start - DESCENT_M_S * self._horizon_s)
        goal = np.minimum(np.maximum(goal, self._lo), self._hi)
        self._start_m[idx], self._goal_m[idx], self._t_s[idx] = start, goal, t_s
        out: FloatArray = start[:, None] + (goal - start)[:, None] * self._frac[None, :]
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the carried profiles of ``runs`` (a hover)."""
        idx = np.asarray(runs, dtype=np.intp)
        self._start_m[idx] = np.nan
        self._goal_m[idx] = np.nan
        self._t_s[idx] = np.nan
