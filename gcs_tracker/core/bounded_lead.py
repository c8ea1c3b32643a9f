"""The body-fixed camera's lead as a motion of bounded speed and acceleration.

:class:`core.lead.LeanFeedForward` carries the lean itself, first-order: the lead
``L = z lean`` (the vehicle's stand-off ahead of the plan's centre, :mod:`core.lead`)
closes its gap to the goal ``z c_d' v / g`` with time constant ``TAU_S`` at a speed of at
most ``LEAD_RATE_M_S``, a speed that jumps as the gap opens and closes. The vehicle flies
the plan's centre plus the lead, so a jump of the lead's speed ``W`` is a jump of the
vehicle's speed relative to the group: a step of the lean it holds (``c_d' W / g``) and
an impulse of acceleration.

:class:`BoundedLead` carries the lead in metres, with its own velocity, as a second-order
motion: every step the lead's velocity moves towards the wanted velocity along the gap
``e``, of speed ``min(SPEED_MAX_M_S, |e| / FILTER_TAU_S, brake(|e|))``, by at most
``ACCEL_MAX_M_S2`` times the step. ``brake`` is the speed from which braking at the bound
stops on the goal (``sqrt(2 ACCEL_MAX_M_S2 |e|)`` in continuous time; its discrete-time
form), so the lead does not overshoot a goal that holds still. Its speed and time
constant are the first-order law's; what changes is that the lead's speed, and so the
lean the vehicle holds for it, changes continuously: a lead that starts moving
accelerates into it (from 0 to ``SPEED_MAX_M_S`` in 30 s) instead of jumping.

The profile over the horizon is the same law flown forward from the carried lead and
velocity towards the goal of the latest plan, ``lean_k = L_k / z`` at every point, so
the controller sees the stand-off that is coming rather than a constant one. The goal
depends on the plan alone (:func:`core.lead.steady_lean`), never on the vehicle's
attitude: a feed-forward. A run with nothing carried (its first plan, or after a hover)
starts level and at rest.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.lead import LEAD_RATE_M_S, LEAN_MAX, TAU_S, cap_magnitude, steady_lean
from gcs_tracker.core.params import VehicleParams

FloatArray = npt.NDArray[np.float64]

#: largest speed (m/s) of the lead ``z lean`` relative to the plan's centre
SPEED_MAX_M_S = LEAD_RATE_M_S
#: largest acceleration (m/s^2) of the lead
ACCEL_MAX_M_S2 = 0.1
#: time constant (s) of the approach to a small gap: the lead's speed is at most the gap
#: over it (``inf``: the bounds alone)
FILTER_TAU_S = TAU_S


def advance(
    lead_m: FloatArray, rate_m_s: FloatArray, goal_m: FloatArray, h_s: float | FloatArray
) -> tuple[FloatArray, FloatArray]:
    """One step ``h_s`` of the bounded lead law (module docstring); lead and rate (R, 2).

    ``h_s`` is a number or an array (R, 1) of steps (s); a zero step changes nothing.

    Examples
    --------
    From rest, 100 m short of the goal, the lead first accelerates at the bound:

    >>> lead, rate = advance(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[100.0, 0.0]]), 1.0)
    >>> rate.round(3).tolist(), lead.round(3).tolist()
    ([[0.1, 0.0]], [[0.1, 0.0]])
    """
    gap = goal_m - lead_m
    dist = np.linalg.norm(gap, axis=-1, keepdims=True)
    a_h = ACCEL_MAX_M_S2 * np.asarray(h_s, dtype=np.float64)
    # the speed from which braking at the bound, a_h less every step, stops on the goal:
    # d = h (s + (s - a_h) + ...) = s (s + a_h) / (2 a)
    brake = 0.5 * (np.sqrt(a_h * a_h + 8.0 * ACCEL_MAX_M_S2 * dist) - a_h)
    speed = np.minimum(SPEED_MAX_M_S, brake)
    if math.isfinite(FILTER_TAU_S):
        speed = np.minimum(speed, dist / FILTER_TAU_S)
    speed = np.minimum(speed, dist / np.maximum(h_s, 1e-9))  # never past the goal in a step
    wanted = gap * np.where(dist > 0.0, speed / np.maximum(dist, 1e-12), 0.0)
    rate = rate_m_s + cap_magnitude(wanted - rate_m_s, ACCEL_MAX_M_S2 * h_s)
    out: FloatArray = lead_m + rate * h_s
    return out, rate


class BoundedLead:
    """The lead of ``B`` runs, carried from step to step (module docstring).

    The same interface as :class:`core.lead.LeanFeedForward`: :meth:`profile`,
    :meth:`ahead` and :meth:`reset`.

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
        self._lead = np.zeros((n_runs, 2))  # m, ahead of the plan's centre
        self._rate = np.zeros((n_runs, 2))  # m/s
        self._goal = np.zeros((n_runs, 2))  # m, of the last plan
        self._z = np.ones(n_runs)  # m, the altitude the last lean was taken at
        self._t_s = np.full(n_runs, np.nan)  # NaN: nothing carried

    def profile(
        self, runs: npt.ArrayLike, t_s: float, xy_m: FloatArray, z_m: npt.ArrayLike
    ) -> FloatArray:
        """The lean profile (R, S, 2) of ``runs`` for their plans ``xy_m`` (R, S, 2), ``z_m`` (R,).

        The carried lead moves by the time elapsed since the last plan towards ``z`` times
        :func:`core.lead.steady_lean` of the plans; the profile flies the same law on over
        the horizon. Leans are tangents, capped at :data:`core.lead.LEAN_MAX`.
        """
        idx = np.asarray(runs, dtype=np.intp)
        z = np.maximum(np.asarray(z_m, dtype=np.float64), 1.0)[:, None]
        goal = steady_lean(xy_m, self._dt_s, self._c_d, self._g)[:, 0, :] * z
        elapsed = np.nan_to_num(t_s - self._t_s[idx])[:, None]  # nothing carried: 0
        lead, rate = self._lead[idx], self._rate[idx]
        e_max = float(elapsed.max(initial=0.0))
        n_sub = max(1, math.ceil(e_max / self._dt_s - 1e-9))
        for _ in range(n_sub if e_max > 0.0 else 0):
            lead, rate = advance(lead, rate, goal, elapsed / n_sub)
        self._lead[idx], self._rate[idx] = lead, rate
        self._goal[idx], self._z[idx], self._t_s[idx] = goal, z[:, 0], t_s
        points = [lead]
        for _ in range(self._n_points - 1):
            lead, rate = advance(lead, rate, goal, self._dt_s)
            points.append(lead)
        out: FloatArray = cap_magnitude(np.stack(points, axis=1) / z[:, None, :], LEAN_MAX)
        return out

    def ahead(self, runs: npt.ArrayLike, lead_s: float) -> FloatArray:
        """The lean (R, 2) the law carries ``lead_s`` after the last plan, towards its goal.

        Nothing carried changes; runs never updated (or reset) are level.
        """
        idx = np.asarray(runs, dtype=np.intp)
        lead, rate, goal = self._lead[idx], self._rate[idx], self._goal[idx]
        n_sub = max(1, math.ceil(lead_s / self._dt_s - 1e-9))
        for _ in range(n_sub):
            lead, rate = advance(lead, rate, goal, lead_s / n_sub)
        out: FloatArray = cap_magnitude(lead / self._z[idx, None], LEAN_MAX)
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the carried lead of ``runs`` (a hover: the next plan starts level, at rest)."""
        idx = np.asarray(runs, dtype=np.intp)
        self._lead[idx] = 0.0
        self._rate[idx] = 0.0
        self._goal[idx] = 0.0
        self._t_s[idx] = np.nan
