"""The lean the plan asks for, as a feed-forward: attitude reference and camera lead. (batch)

Following the plan's centre ``c(t)`` at a steady velocity ``v`` takes, in the linear
model of eq. 2.11 (``xddot = g phi - c_d' xdot``, likewise ``y`` with ``theta``), the lean

    lean = c_d' v / g       (phi along x, theta along y)

and in the nonlinear vehicle at constant altitude the same ratio is the tangent of the
roll (times ``cos theta``) and of the pitch, so the body-fixed camera's frame centre,
``x - z tan(phi) / cos(theta), y - z tan(theta)`` (:func:`core.camera.frame_centre_m`),
lies ``z lean`` behind the vehicle. :func:`steady_lean` takes ``v`` from the plan's first
``FIRST_S`` seconds and holds it over the horizon: further out the plan is less sure
(the targets' turns its mean inputs do not foresee), and a lean taken from later in
the plan flies worse (measured, bikes, fixed camera, buffer 0, 35 runs: the plan's
2-2.5 s gave 10.50 % and 10.39 % out of frame on seeds 1 and 2, against 10.28 % and
10.19 % for its first 0.5 s). :class:`LeanFeedForward` carries the lean from one control
step to the next: the previous lean moves towards the new one by
``1 - exp(-dt / TAU_S)`` of the gap and at most ``LEAD_RATE_M_S / z`` per second, so
the lead ``z lean`` moves no faster than ``LEAD_RATE_M_S``; a run with nothing carried
(its first plan, or after a hover) starts level and leans out of the hover at the rate
limit alone until it first reaches the steady lean. The lean depends
on the plan alone, never on the vehicle's attitude: a feed-forward, with no loop through
the attitude (a lead computed from the measured tilt feeds back on itself and swings).

Why the lead is slow (``TAU_S`` 8 s: on the bike runs, against 4 s, 0.3-0.4 points
fewer frames lost and a little more flight time): the frame centre is a
non-minimum-phase output. Speeding up points the camera back before the vehicle moves,
and keeping the frame on the group through a change of lean takes the lead's own
acceleration, ``(z / g) d^2 lean / dt^2``, on top of the lean; at 250 m its unstable
mode has a 13 s time constant, longer than the 5 s horizon. A lead that follows each
new prediction at once makes the vehicle swing (on the bike runs: lean-only flight
time down 2 points, more frames lost, not fewer).

The tracking cycle uses the profile as the reference roll and pitch of eq. 2.8 (instead
of zero) for both cameras, and for the body-fixed camera it also moves the vehicle's
reference ``z lean`` ahead of the plan's centre (:func:`core.trajectory.reference_vector`),
so that the tilted frame lands on the group while the camera rows keep ``(x~, y~)``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import VehicleParams

FloatArray = npt.NDArray[np.float64]

#: the span (s) at the start of the plan whose mean velocity sets the lean
FIRST_S = 0.5
#: time constant (s) with which the carried profile follows a new one
TAU_S = 8.0
#: largest speed (m/s) at which the camera lead ``z lean`` may change
LEAD_RATE_M_S = 3.0
#: largest lean the feed-forward asks for (tan of the angle): tan(30 deg)
LEAN_MAX = math.tan(math.radians(30.0))


def steady_lean(xy_m: npt.ArrayLike, dt_s: float, c_d_per_s: float, g_m_s2: float) -> FloatArray:
    """``c_d' v / g`` with ``v`` the plan's velocity over its first ``FIRST_S`` s. (batch)

    Parameters
    ----------
    xy_m : array_like, shape (..., S, 2)
        The plan's centres at ``t_now + [0, dt, ..., H]`` (``S >= 2``).
    dt_s : float
        Spacing of the points (s).
    c_d_per_s, g_m_s2 : float
        Horizontal drag of the linear model (1/s) and gravity.

    Returns
    -------
    ndarray, shape (..., S, 2)
        Roll (along east) and pitch (along north), as tangents, the same at every
        point; magnitude capped at :data:`LEAN_MAX`.

    Examples
    --------
    A centre moving east at a steady 22 m/s with ``c_d' = g / 22`` needs a lean of 1
    (45 deg), capped at ``tan(30 deg)``:

    >>> xy = np.stack([np.arange(51) * 2.2, np.zeros(51)], axis=-1)
    >>> steady_lean(xy, 0.1, 9.8 / 22, 9.8)[25].round(4).tolist()
    [0.5774, 0.0]
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    out: FloatArray = np.broadcast_to(
        _steady_lean(xy, dt_s, c_d_per_s, g_m_s2)[..., None, :], xy.shape
    ).copy()
    return out


def _steady_lean(xy: FloatArray, dt_s: float, c_d_per_s: float, g_m_s2: float) -> FloatArray:
    """:func:`steady_lean`'s one vector per plan, (..., 2)."""
    if xy.ndim < 2 or xy.shape[-1] != 2 or xy.shape[-2] < 2:
        raise ValueError(f"xy_m must have shape (..., S >= 2, 2), got {xy.shape}")
    n_pts = min(max(round(FIRST_S / dt_s), 1), xy.shape[-2] - 1)
    vel = (xy[..., n_pts, :] - xy[..., 0, :]) / (n_pts * dt_s)
    lean = c_d_per_s * vel / g_m_s2  # eq. 2.11 rows 7-8 at steady velocity
    return cap_magnitude(lean, LEAN_MAX)


def cap_magnitude(vectors: FloatArray, max_norm: float | FloatArray) -> FloatArray:
    """``vectors`` (..., 2) scaled down where their norm exceeds ``max_norm``.

    ``max_norm`` is a number or an array that broadcasts against ``vectors[..., :1]``.
    """
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    scale = np.where(norm > max_norm, max_norm / np.maximum(norm, 1e-12), 1.0)
    out: FloatArray = vectors * scale
    return out


class LeanFeedForward:
    """The lean of ``B`` runs, carried from step to step (module docstring).

    The lean is the same at every point of a profile (:func:`steady_lean`), so one
    vector per run is carried.

    Parameters
    ----------
    n_runs : int
    n_points : int
        ``S``, points per profile (``K + 1``).
    dt_s : float
        The control period (and the spacing of the points).
    vehicle : VehicleParams
        Drag and gravity of the linear model.
    """

    def __init__(self, n_runs: int, n_points: int, dt_s: float, vehicle: VehicleParams) -> None:
        self._dt_s, self._n_points = dt_s, n_points
        self._c_d, self._g = vehicle.c_d_per_s, vehicle.g_m_s2
        self._lean = np.full((n_runs, 2), np.nan)  # NaN: none carried
        self._t_s = np.full(n_runs, np.nan)
        self._starting = np.ones(n_runs, dtype=np.bool_)  # leaning out of a hover
        self._target = np.zeros((n_runs, 2))  # the steady lean of the last plan
        self._rate = np.zeros(n_runs)  # and its rate limit (1/s)

    def profile(
        self, runs: npt.ArrayLike, t_s: float, xy_m: FloatArray, z_m: npt.ArrayLike
    ) -> FloatArray:
        """The lean profile (R, S, 2) of ``runs`` for their plans ``xy_m`` (R, S, 2), ``z_m`` (R,).

        :func:`steady_lean` of the plans, carried by :meth:`update` with the lean's rate
        limited to ``LEAD_RATE_M_S / z`` (so the lead ``z lean`` moves at most that fast).
        """
        target = _steady_lean(np.asarray(xy_m, np.float64), self._dt_s, self._c_d, self._g)
        rate = LEAD_RATE_M_S / np.maximum(np.asarray(z_m, dtype=np.float64), 1.0)
        lean = self.update(runs, t_s, target, rate)
        out: FloatArray = np.repeat(lean[:, None, :], self._n_points, axis=1)
        return out

    def update(
        self, runs: npt.ArrayLike, t_s: float, target: FloatArray, rate_per_s: npt.ArrayLike
    ) -> FloatArray:
        """Move the carried lean of ``runs`` towards ``target`` (R, 2); the result (R, 2).

        It moves by ``1 - exp(-elapsed / TAU_S)`` of the gap, at most ``rate_per_s`` (R,)
        times the elapsed time. A run with no carried lean (first step, or after
        :meth:`reset`) starts level, the hover it comes from, and leans from there at
        the rate limit alone until it first reaches the target (the time constant
        filters successive predictions, not the climb out of a hover): the lead
        ``z lean`` grows from zero instead of jumping.
        """
        idx = np.asarray(runs, dtype=np.intp)
        carried = self._lean[idx]
        prev = np.where(np.isnan(carried), 0.0, carried)  # nothing carried: level
        elapsed_s = t_s - self._t_s[idx]
        e_s = np.where(np.isnan(elapsed_s), 0.0, elapsed_s)[:, None]
        rate = np.asarray(rate_per_s, dtype=np.float64)[:, None]
        starting = self._starting[idx, None]
        blend = np.where(starting, 1.0, -np.expm1(-e_s / TAU_S))
        step = cap_magnitude((target - prev) * blend, rate * e_s)
        out: FloatArray = prev + step
        self._starting[idx] &= np.any(out != target, axis=1)  # reached: filtered from now
        self._lean[idx] = out
        self._t_s[idx] = t_s
        self._target[idx], self._rate[idx] = target, rate[:, 0]
        return out

    def ahead(self, runs: npt.ArrayLike, lead_s: float) -> FloatArray:
        """The lean (R, 2) that :meth:`update` would carry ``lead_s`` after the last one.

        The prediction of the lean held at ``t + lead_s`` if the plans keep asking for
        the last target: the same law (time constant, rate limit, the climb out of a
        hover at the rate limit alone), nothing carried changed. Runs never updated
        (or reset) are level.
        """
        idx = np.asarray(runs, dtype=np.intp)
        prev = self._lean[idx]
        known = ~np.isnan(prev[:, :1])
        prev = np.nan_to_num(prev)
        target = np.where(known, self._target[idx], 0.0)
        blend = np.where(self._starting[idx, None], 1.0, -math.expm1(-lead_s / TAU_S))
        step = cap_magnitude((target - prev) * blend, self._rate[idx, None] * lead_s)
        out: FloatArray = prev + step
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the carried lean of ``runs`` (a hover: the next plan starts afresh)."""
        idx = np.asarray(runs, dtype=np.intp)
        self._lean[idx] = np.nan
        self._t_s[idx] = np.nan
        self._starting[idx] = True
