"""The altitude over the horizon: a ramp to the framing altitude at ``t + H``. (batch)

The plan's framing altitude ``z~`` (:func:`core.trajectory.plan_trajectory`; section 2.2,
the z of eq. 2.8's reference) is what the targets need at ``t + H``: every particle there
inside the frame. It changes at every fix (a new prediction), and flown as a constant over
the horizon the vehicle would climb and sink at each one. :class:`AltitudeRamp` instead
carries an altitude profile from one control step to the next. At each step the profile
starts where the previous one says the vehicle should be now (``z_0``, the previous
profile shifted by the elapsed time) and runs in a straight line to the goal at ``t + H``:

    z(t + s) = z_0 + (z_goal - z_0) s / H,     s in [0, H]
    z_goal = clip(max(z_f, z_0 - r(z_0 - z_f) H), z_min, z_max),   z_f = max(z~, min(z_0, z_hold))

so a new fix changes the slope of the ramp, never the altitude the vehicle is asked to
hold now, and the framing altitude is still reached at ``t + H`` whenever the targets
need more height (``z_goal >= z~`` below the ceiling: the framing guarantee). Descending
is optional (a higher frame still holds every target), so the goal comes down by at most
``r`` per second, scheduled on the gap ``g = z_0 - z_f`` between where the vehicle is asked
to be and what the targets need (:func:`descent_rate_m_s`; ``z_f = z~`` without a hold):

    r(g) = max(DESCENT_MIN_M_S, DESCENT_MAX_M_S min(1, (g / DESCENT_GAP_M)^2))

A small gap is mostly a need that dips for a few fixes and comes back (a car that stops,
a particle cloud that collapses and spreads again): the vehicle drifts down slowly and
does not sink and climb again. A large gap is a group that has come together, or a
rejected target: the vehicle comes down quickly instead of flying far above the need for
minutes (100 m at 1 m/s is 100 s). A hold (``z_hold_m``: the need seen from where the
vehicle is, :meth:`core.reference_shaping.ReferenceShaper.shape`) raises the floor, and so
shrinks the gap, never above ``z_0``: after a rejection the plan's centre jumps and the
vehicle, still far from it, comes down only as its distance to the plan allows (with
the schedule alone, bikes with a rogue at z_max 1000 m, seed 1, 10 runs: 35 -> 59 % out
of frame; with the hold 34 %). A body-fixed camera keeps a constant limit,
``DESCENT_FIXED_M_S``: its frame is not centred under the vehicle (the lean and the lead's
stand-off), and the height above the need is its margin while the vehicle moves to a new
plan; coming down quickly after a rejection loses the remaining targets (walk, rejection
on, z_max 200 m, seed 1, 35 runs: 16.9 -> 17.9 % out of frame with the schedule). A run
without a carried profile (the first step, or after a hover) starts from its current
altitude.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import AltitudeParams, HorizonParams

FloatArray = npt.NDArray[np.float64]

#: how fast (m/s) the ramp's goal may come down when the targets need a little less height
DESCENT_MIN_M_S = 1.0
#: how fast (m/s) it may come down when they need much less
DESCENT_MAX_M_S = 6.0
#: the gap (m) above the need from which the goal comes down at ``DESCENT_MAX_M_S``
DESCENT_GAP_M = 100.0
#: how fast (m/s) the goal may come down with a body-fixed camera, whatever the gap
DESCENT_FIXED_M_S = 2.0


def descent_rate_m_s(gap_m: npt.ArrayLike, gimbaled: bool = True) -> FloatArray:
    """How fast (m/s) the ramp's goal may come down when the vehicle is ``gap_m`` above the need.

    Gimbaled: ``max(DESCENT_MIN_M_S, DESCENT_MAX_M_S min(1, (gap / DESCENT_GAP_M)^2))``; a
    gap at or below zero (the targets need more height) gives ``DESCENT_MIN_M_S``, which the
    goal never uses then (it climbs to the need). Body-fixed: ``DESCENT_FIXED_M_S``.
    """
    gap = np.maximum(np.asarray(gap_m, dtype=np.float64), 0.0)
    if not gimbaled:
        fixed: FloatArray = np.full(gap.shape, DESCENT_FIXED_M_S)
        return fixed
    fast = DESCENT_MAX_M_S * np.minimum(1.0, (gap / DESCENT_GAP_M) ** 2)
    out: FloatArray = np.maximum(DESCENT_MIN_M_S, fast)
    return out


class AltitudeRamp:
    """The altitude profiles of ``B`` runs, carried from step to step (module docstring).

    Parameters
    ----------
    n_runs : int
    horizon : HorizonParams
    altitude : AltitudeParams
    gimbaled : bool
        The camera: gimbaled (the gap-scheduled descent) or body-fixed (a constant limit).
    """

    def __init__(
        self, n_runs: int, horizon: HorizonParams, altitude: AltitudeParams, gimbaled: bool = True
    ) -> None:
        self._gimbaled = gimbaled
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

    def start_m(self, runs: npt.ArrayLike, t_s: float, z_now_m: npt.ArrayLike) -> FloatArray:
        """``z_0`` of the profile :meth:`profile` would start at ``t_s`` (R,); nothing changes.

        The carried profile now, or the vehicle's altitude where none is carried; within
        the allowed range. It does not depend on the goal.
        """
        carried = self.now_m(runs, t_s)
        start = np.where(np.isnan(carried), np.asarray(z_now_m, dtype=np.float64), carried)
        out: FloatArray = np.clip(start, self._lo, self._hi)
        return out

    def profile(
        self,
        runs: npt.ArrayLike,
        t_s: float,
        z_need_m: npt.ArrayLike,
        z_now_m: npt.ArrayLike,
        z_hold_m: npt.ArrayLike | None = None,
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
        z_hold_m : array_like, shape (R,), optional
            An altitude the ramp does not descend below (it never climbs for it): the
            need seen from where the vehicle is (``ReferenceShaper.shape``).
        """
        idx = np.asarray(runs, dtype=np.intp)
        need = np.asarray(z_need_m, dtype=np.float64)
        start = self.start_m(idx, t_s, z_now_m)
        floor = need
        if z_hold_m is not None:  # descend no lower than the hold, never climb for it
            hold = np.minimum(start, np.asarray(z_hold_m, dtype=np.float64))
            floor = np.maximum(need, hold)
        drop_m = descent_rate_m_s(start - floor, self._gimbaled) * self._horizon_s
        goal = np.clip(np.maximum(floor, start - drop_m), self._lo, self._hi)
        self._start_m[idx], self._goal_m[idx], self._t_s[idx] = start, goal, t_s
        out: FloatArray = start[:, None] + (goal - start)[:, None] * self._frac[None, :]
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the carried profiles of ``runs`` (a hover)."""
        idx = np.asarray(runs, dtype=np.intp)
        self._start_m[idx] = np.nan
        self._goal_m[idx] = np.nan
        self._t_s[idx] = np.nan
