"""Target rejection (section 2.5, eq. 2.28-2.29).

Trigger: the vehicle has been within ``ceiling_fraction`` (10 %) of ``z_max`` for
``dwell_s`` (2 s). The dwell is counted only while the altitude *planned* for the
remaining targets is also within 10 % of the ceiling (docs/MODEL.md, "Target
rejection"): once a target has been rejected the plan drops and the dwell stops, so the
vehicle is not made to reject a second target while it is still descending.

Score of each active target ``j``, the weighted sum of three metrics, each divided by
its maximum over the active targets (so each lies in [0, 1]) before weighting:

* distance from the centroid of the *other* active targets (eq. 2.28, leave-one-out so
  a rogue does not pull the centroid towards itself);
* course difference from the circular mean course of the other active targets
  (eq. 2.29 with the mean taken on the circle and the difference wrapped to [0, pi]);
* how often the target has been at the edge of the frame: the number of control steps
  at which it was beyond ``edge_fraction`` of the half-frame (or outside it).

The highest score is rejected, never below ``min_active`` remaining targets. A rejected
target stays rejected (counts as outside the frame) for the rest of the session.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import RejectionParams

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class RejectionState:
    """Rejection bookkeeping for ``T`` targets (index order fixed by the caller).

    Attributes
    ----------
    near_ceiling_s : float
        Time the trigger condition has held continuously.
    edge_counts : ndarray of int, shape (T,)
    rejected : ndarray of bool, shape (T,)
    """

    near_ceiling_s: float
    edge_counts: IntArray
    rejected: BoolArray

    @staticmethod
    def initial(n_targets: int) -> RejectionState:
        """No dwell, no edge hits, nothing rejected."""
        return RejectionState(
            0.0, np.zeros(n_targets, dtype=np.int64), np.zeros(n_targets, dtype=np.bool_)
        )


@dataclass(frozen=True)
class RejectionDecision:
    """Which target was rejected, when and why.

    Attributes
    ----------
    target_index : int
    t_s : float
    scores : ndarray, shape (T,)
        Weighted normalised scores (-inf for inactive targets).
    distance : ndarray, shape (T,)
        Raw metric 1 in metres (eq. 2.28).
    course : ndarray, shape (T,)
        Raw metric 2 in radians, in [0, pi] (eq. 2.29).
    edge : ndarray, shape (T,)
        Raw metric 3 (edge counts).
    reason : str
        Human-readable summary with the three numbers of the rejected target.
    """

    target_index: int
    t_s: float
    scores: FloatArray
    distance: FloatArray
    course: FloatArray
    edge: FloatArray
    reason: str

    def reason_for(self, label: str) -> str:
        """:attr:`reason` naming the rejected target ``label`` instead of its index."""
        return self.reason.replace(f"target {self.target_index} ", f"target {label} ", 1)


def target_metrics(
    pos_m: npt.ArrayLike, cog_rad: npt.ArrayLike, active: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Leave-one-out distance (eq. 2.28) and course difference (eq. 2.29).

    Parameters
    ----------
    pos_m : array_like, shape (T, 2)
    cog_rad : array_like, shape (T,)
    active : array_like of bool, shape (T,)

    Returns
    -------
    distance_m, course_rad : ndarray, shape (T,)
        0 for inactive targets and when fewer than two targets are active; the course
        difference is 0 where the others' mean course is undefined (resultant ~ 0).
    """
    p = np.asarray(pos_m, dtype=np.float64)
    psi = np.asarray(cog_rad, dtype=np.float64)
    act = np.asarray(active, dtype=np.bool_)
    n = int(act.sum())
    dist = np.zeros(len(act))
    course = np.zeros(len(act))
    if n < 2:
        return dist, course
    # eq. 2.28: centroid of the others = (sum - own) / (n - 1)
    total = p[act].sum(axis=0)
    others = (total[None, :] - p) / (n - 1)
    dist[act] = np.hypot(*(p[act] - others[act]).T)
    # eq. 2.29 on the circle: mean course of the others from their unit vectors
    s_sum, c_sum = np.sin(psi[act]).sum(), np.cos(psi[act]).sum()
    s_o = s_sum - np.sin(psi)
    c_o = c_sum - np.cos(psi)
    mean_o = np.arctan2(s_o, c_o)
    diff = np.abs(np.angle(np.exp(1j * (psi - mean_o))))
    defined = np.hypot(s_o, c_o) > 1e-9 * (n - 1)
    course[act] = np.where(defined[act], diff[act], 0.0)
    return dist, course


def _normalise(v: FloatArray, active: BoolArray) -> FloatArray:
    m = float(v[active].max()) if np.any(active) else 0.0
    return v / m if m > 0.0 else np.zeros_like(v)


def score_targets(
    pos_m: npt.ArrayLike,
    cog_rad: npt.ArrayLike,
    edge_counts: npt.ArrayLike,
    active: npt.ArrayLike,
    params: RejectionParams,
) -> FloatArray:
    """Weighted sum of the three normalised metrics; ``-inf`` for inactive targets.

    Returns
    -------
    scores : ndarray, shape (T,)
    """
    act = np.asarray(active, dtype=np.bool_)
    dist, course = target_metrics(pos_m, cog_rad, act)
    edge = np.asarray(edge_counts, dtype=np.float64)
    if not (dist.shape == course.shape == edge.shape == act.shape):
        raise ValueError("score_targets: pos_m, cog_rad, edge_counts and active disagree in T")
    scores = (
        params.w_distance * _normalise(dist, act)
        + params.w_course * _normalise(course, act)
        + params.w_edge * _normalise(edge, act)
    )
    return np.where(act, scores, -np.inf)


def ceiling_dwell_s(
    near_ceiling_s: npt.ArrayLike,
    z_vehicle_m: npt.ArrayLike,
    z_planned_m: npt.ArrayLike,
    z_max_m: float,
    dt_s: float,
    params: RejectionParams,
) -> FloatArray:
    """The time spent near the ceiling after one more step (section 2.5). (batch)

    It grows by ``dt_s`` while the vehicle *and* the altitude planned for the active
    targets are within ``ceiling_fraction`` of ``z_max_m``, and restarts from 0
    otherwise (docs/MODEL.md, "Target rejection": the plan condition keeps a second
    rejection from firing while the vehicle still descends after the first).

    Parameters
    ----------
    near_ceiling_s, z_vehicle_m, z_planned_m : array_like, shape (...)
    z_max_m, dt_s : float
    params : RejectionParams

    Returns
    -------
    ndarray, shape (...)
    """
    threshold_m = (1.0 - params.ceiling_fraction) * z_max_m
    near = (np.asarray(z_vehicle_m) >= threshold_m) & (np.asarray(z_planned_m) >= threshold_m)
    out: FloatArray = np.where(near, np.asarray(near_ceiling_s, dtype=np.float64) + dt_s, 0.0)
    return out


def update_rejection(
    state: RejectionState,
    t_s: float,
    dt_s: float,
    z_vehicle_m: float,
    z_planned_m: float,
    z_max_m: float,
    at_edge: npt.ArrayLike,
    pos_m: npt.ArrayLike,
    cog_rad: npt.ArrayLike,
    params: RejectionParams,
    active: npt.ArrayLike | None = None,
) -> tuple[RejectionState, RejectionDecision | None]:
    """Advance the rejection logic by one control step.

    Parameters
    ----------
    state : RejectionState
    t_s, dt_s : float
        Time now and the step length.
    z_vehicle_m, z_planned_m, z_max_m : float
        Current altitude, the altitude planned for the active targets, the ceiling.
    at_edge : array_like of bool, shape (T,)
        Targets at (or beyond) the edge of the frame this step.
    pos_m : array_like, shape (T, 2)
        Latest positions.
    cog_rad : array_like, shape (T,)
        Latest courses over ground.
    params : RejectionParams
    active : array_like of bool, shape (T,), optional
        Targets the caller currently tracks (e.g. not stale); default all. Rejected
        targets are never active.

    Returns
    -------
    (new_state, decision or None)
    """
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    edge_flags = np.asarray(at_edge, dtype=np.bool_)
    n_t = state.rejected.shape[0]
    act = np.ones(n_t, dtype=np.bool_) if active is None else np.asarray(active, dtype=np.bool_)
    if edge_flags.shape != (n_t,) or act.shape != (n_t,):
        raise ValueError(f"update_rejection: expected {n_t} targets in at_edge/active")
    act = act & ~state.rejected
    edge_counts = state.edge_counts + (edge_flags & act).astype(np.int64)
    dwell = float(
        ceiling_dwell_s(state.near_ceiling_s, z_vehicle_m, z_planned_m, z_max_m, dt_s, params)
    )
    new_state = replace(state, near_ceiling_s=dwell, edge_counts=edge_counts)
    n_active = int(act.sum())
    if not params.enabled or dwell < params.dwell_s - 1e-9 or n_active <= params.min_active:
        return new_state, None
    scores = score_targets(pos_m, cog_rad, edge_counts, act, params)
    j = int(np.argmax(scores))
    dist, course = target_metrics(pos_m, cog_rad, act)
    rejected = state.rejected.copy()
    rejected[j] = True
    rest = np.delete(scores, j)
    runner_up = float(rest.max()) if rest.size else -math.inf
    reason = (
        f"target {j} rejected at t={t_s:.1f} s after {dwell:.1f} s near the {z_max_m:.0f} m "
        f"ceiling: distance from the others' centroid {dist[j]:.0f} m, course "
        f"difference {math.degrees(course[j]):.0f} deg, at the frame edge "
        f"{int(edge_counts[j])} times; score {scores[j]:.2f} (next {runner_up:.2f})"
    )
    decision = RejectionDecision(
        target_index=j,
        t_s=float(t_s),
        scores=scores,
        distance=dist,
        course=course,
        edge=edge_counts.astype(np.float64),
        reason=reason,
    )
    return RejectionState(0.0, edge_counts, rejected), decision


@dataclass(frozen=True)
class RunRejection:
    """A decision of :func:`update_rejection_runs`: run ``run`` rejected target ``target``.

    ``decision.target_index`` indexes ``candidates``, the targets it chose from.
    """

    run: int
    target: int
    candidates: tuple[int, ...]
    decision: RejectionDecision


def update_rejection_runs(
    near_ceiling_s: FloatArray,
    edge_counts: IntArray,
    candidate: BoolArray,
    active: BoolArray,
    t_s: float,
    dt_s: float,
    z_vehicle_m: FloatArray,
    z_planned_m: FloatArray,
    z_max_m: float,
    at_edge: BoolArray,
    pos_m: FloatArray,
    cog_rad: FloatArray,
    params: RejectionParams,
) -> tuple[FloatArray, IntArray, tuple[RunRejection, ...]]:
    """:func:`update_rejection` for ``B`` runs of ``T`` targets, one step. (batch)

    The per-step bookkeeping (edge counts, the dwell near the ceiling) is done for all
    runs at once with the same arithmetic; :func:`update_rejection` itself runs only for
    a run where a decision is possible (dwell nearly run out, enough active targets),
    from that run's state before this step, so the result is that of calling it per run.

    Parameters
    ----------
    near_ceiling_s : ndarray, shape (B,)
    edge_counts : ndarray of int, shape (B, T)
    candidate : ndarray of bool, shape (B, T)
        Per run the targets that may be rejected (tracked, not yet rejected); all False
        for a run without a plan this step, whose dwell restarts from 0.
    active : ndarray of bool, shape (B, T)
        The candidates currently planned for (not stale): only these are counted at the
        edge and scored.
    t_s, dt_s : float
    z_vehicle_m, z_planned_m : ndarray, shape (B,)
    z_max_m : float
    at_edge : ndarray of bool, shape (B, T)
    pos_m : ndarray, shape (B, T, 2)
    cog_rad : ndarray, shape (B, T)
    params : RejectionParams

    Returns
    -------
    (near_ceiling_s (B,), edge_counts (B, T), decisions)
        New arrays (the inputs are not modified).
    """
    planned = candidate.any(axis=1)
    act = active & candidate
    near = np.where(planned, near_ceiling_s, 0.0)
    counts = edge_counts.copy()
    dwell = ceiling_dwell_s(near, z_vehicle_m, z_planned_m, z_max_m, dt_s, params)
    # conservative: the per-run function decides wherever a decision is at all possible
    may_fire = (
        planned
        & params.enabled
        & (dwell >= params.dwell_s - 0.5 * dt_s)
        & (act.sum(axis=1) >= params.min_active)
    )
    quiet = planned & ~may_fire
    counts[quiet] += (at_edge & act)[quiet]
    near[quiet] = dwell[quiet]
    out = []
    for b in np.flatnonzero(may_fire).tolist():
        ii = np.flatnonzero(candidate[b])
        state = RejectionState(float(near[b]), counts[b, ii], np.zeros(ii.size, dtype=np.bool_))
        state, decision = update_rejection(
            state,
            t_s,
            dt_s,
            float(z_vehicle_m[b]),
            float(z_planned_m[b]),
            z_max_m,
            at_edge[b, ii],
            pos_m[b, ii],
            cog_rad[b, ii],
            params,
            active[b, ii],
        )
        near[b] = state.near_ceiling_s
        counts[b, ii] = state.edge_counts
        if decision is not None:
            cands = tuple(ii.tolist())
            out.append(RunRejection(b, cands[decision.target_index], cands, decision))
    return near, counts, tuple(out)
