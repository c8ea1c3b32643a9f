"""The approach limit: a plan centre closes a gap no faster than the targets move + a margin.

After a hold (every target stale, say while the broker was lost) the targets' plan can
be far from the vehicle; flown as is, the controller sprints to it. The reference centre
``c`` instead moves each step with the plan's own velocity (the targets' motion) and
closes the remaining gap to the plan's centre at no more than ``margin_m_s``::

    c_k = c_{k-1} + v_plan dt + clip(xy_k - (c_{k-1} + v_plan dt), margin_m_s dt)

and the whole plan is shifted by ``c_k - xy_k`` (its shape, hence the targets' framing
over the horizon, is kept). Where there is no previous centre the plan is taken as is.
The limit applies only while a run resumes from a hold (:func:`resume_step`): once the
centre has caught up with the plan it is released, so a jump of the plan while tracking
(after a rejection, say) is flown as the paper's controller flies it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: how much faster than the plan itself (the targets) its centre may close a gap, m/s
APPROACH_MARGIN_M_S = 2.0


def limit_approach(
    xy_m: FloatArray, prev_centre_m: FloatArray, dt_s: float, horizon_dt_s: float,
    margin_m_s: float = APPROACH_MARGIN_M_S,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """The plan shifted so its centre obeys the approach limit, and that centre.

    Parameters
    ----------
    xy_m : ndarray, shape (R, S, 2)
        The plans' centres over the horizon (``S >= 2`` points ``horizon_dt_s`` apart).
    prev_centre_m : ndarray, shape (R, 2)
        The reference centre of the previous step; NaN rows take the plan as is.
    dt_s : float
        Time since the previous step (s, > 0).
    horizon_dt_s : float
        The spacing of the plan's points (s, > 0).
    margin_m_s : float
        The closing speed allowed on top of the plan's own speed.

    Returns
    -------
    xy_m : ndarray, shape (R, S, 2)
    centre_m : ndarray, shape (R, 2)
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    prev = np.asarray(prev_centre_m, dtype=np.float64)
    fresh = np.isnan(prev).any(axis=1)
    centre = xy[:, 0, :].copy()
    lim = np.flatnonzero(~fresh)
    if lim.size:  # the limit, row by row, for the runs with a previous centre
        v_plan = (xy[lim, 1, :] - xy[lim, 0, :]) / horizon_dt_s
        carried = prev[lim] + v_plan * dt_s
        gap = xy[lim, 0, :] - carried
        dist = np.linalg.norm(gap, axis=1, keepdims=True)
        step_max = margin_m_s * dt_s
        scale = np.where(dist > step_max, step_max / np.maximum(dist, 1e-12), 1.0)
        centre[lim] = carried + gap * scale
    shifted: FloatArray = xy + (centre - xy[:, 0, :])[:, None, :]
    return shifted, centre


def resume_step(
    xy_m: FloatArray, resuming_centre_m: FloatArray, dt_s: float, horizon_dt_s: float,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """:func:`limit_approach` for runs resuming from a hold (NaN rows: not resuming).

    Returns the plans (shifted where limited) and the centres still resuming: NaN where a
    run's centre has caught up with its plan (the limit is then released).
    """
    shifted, centre = limit_approach(xy_m, resuming_centre_m, dt_s, horizon_dt_s)
    caught_up = np.linalg.norm(centre - np.asarray(xy_m)[:, 0, :], axis=1) < 1e-6
    centre[caught_up] = np.nan
    return shifted, centre
