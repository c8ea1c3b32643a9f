"""The live tracker: the tracking cycle of one vehicle, with targets named by string ids.

:class:`Tracker` is :class:`gcs_tracker.core.tracking_cycle.TrackingCycle` for one run
(``B = 1``), the same code the offline studies fly. It adds what a live session needs
and a Monte-Carlo run does not: targets that appear, go stale and are dropped by id (each
id is mapped to a slot of the cycle; a dropped id's slot is reused, a rejected id keeps
its slot and stays rejected for the session), input checks on single fixes and
observations (counted, the state left unchanged), and one :class:`TrackerOutput` per
step with the plan, the rejections by id and the predicted in-frame share (the cycle
keeps the particles at ``t + H`` for it).

No clocks, no I/O: time enters as arguments. ``step`` must be called every
``horizon.dt_s`` (the rate commands are integrated over that period).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.mpc import AttitudeCommand
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.prediction_store import DEFAULT_PREDICTION_CACHE_S, prediction_offsets
from gcs_tracker.core.rejection import RejectionDecision
from gcs_tracker.core.target_estimator import TargetEstimate
from gcs_tracker.core.tracking_cycle import TrackingCycle
from gcs_tracker.core.trajectory import Plan
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DEFAULT_PREDICTION_CACHE_S",
    "TargetPrediction",
    "Tracker",
    "TrackerOutput",
    "TrackerRejection",
    "VehicleObservation",
    "prediction_offsets",
]


@dataclass(frozen=True)
class VehicleObservation:
    """The vehicle as observed (paper frame: ENU, z = altitude above ground).

    Attributes
    ----------
    t_s : float
    pos_m : ndarray, shape (3,)
        East, north, up.
    vel_m_s : ndarray, shape (3,)
    phi_rad, theta_rad : float
        Roll and paper-pitch (theta > 0 accelerates north).
    obs_age_s, cmd_delay_s : float
        The link's delays: how old the observation is at ``t_s``, and how long a command
        sent at ``t_s`` takes to act; the step predicts its state over them.
    """

    t_s: float
    pos_m: FloatArray
    vel_m_s: FloatArray
    phi_rad: float
    theta_rad: float
    obs_age_s: float = 0.0
    cmd_delay_s: float = 0.0


@dataclass(frozen=True)
class TrackerRejection:
    """A rejected target, by id (``decision.target_index`` indexes ``candidate_ids``)."""

    target_id: str
    t_s: float
    reason: str
    candidate_ids: tuple[str, ...]
    decision: RejectionDecision


@dataclass(frozen=True)
class TargetPrediction:
    """One active target's prediction at ``t + H`` (east, north in metres).

    ``mean_m`` is where the plan's centre expects it (its nominal path, or the particle
    mean with ``nominal_centre`` off); ``lo_m`` and ``hi_m`` the per-axis minimum and
    maximum of its particles: the box the plan frames.
    """

    target_id: str
    mean_m: tuple[float, float]
    lo_m: tuple[float, float]
    hi_m: tuple[float, float]


@dataclass(frozen=True)
class TrackerOutput:
    """Everything one step produced (the command and what a status message needs).

    Attributes
    ----------
    t_s : float
    command : AttitudeCommand
        Limited command (floats), paper frame, thrust with the 1/cos feed-forward.
    u_raw : ndarray, shape (3,)
        The MPC's unlimited ``[phidot_c, thetadot_c, T_d]``.
    x_k : ndarray, shape (11,)
        The state the MPC used.
    plan : Plan or None
        None while hovering without targets.
    reference : ndarray, shape (K*ny,)
    z_plan_m : float
        Planned altitude (the hold altitude while hovering).
    band : int
        Gain-scheduling band in use.
    hovering : bool
    active_ids, stale_ids : tuple of str
    rejected : tuple of TrackerRejection
        Every rejection of the session so far.
    rejections : tuple of TrackerRejection
        The rejections made at this step.
    predicted_in_frame : float
        Predicted share of the active targets' particles in frame (NaN when hovering).
    predictions : tuple of TargetPrediction
        The active targets' predictions at ``t + H`` (empty when hovering), by id.
    """

    t_s: float
    command: AttitudeCommand
    u_raw: FloatArray
    x_k: FloatArray
    plan: Plan | None
    reference: FloatArray
    z_plan_m: float
    band: int
    hovering: bool
    active_ids: tuple[str, ...]
    stale_ids: tuple[str, ...]
    rejected: tuple[TrackerRejection, ...]
    rejections: tuple[TrackerRejection, ...]
    predicted_in_frame: float
    predictions: tuple[TargetPrediction, ...] = ()


def _finite_vec(v: npt.ArrayLike, n: int, what: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be {n} finite numbers, got {v!r}")
    return a


class Tracker:
    """Estimation, prediction, planning, MPC, limits and rejection for one vehicle.

    Parameters
    ----------
    params : TrackerParams
    rng : numpy.random.Generator
        The only source of randomness (particles).
    prediction_cache_s : float
        ``E``: a target's prediction is integrated over ``H + E`` at its fix and sliced
        for ``E`` seconds; set it to the longest fix interval expected.

    Attributes
    ----------
    n_bad_fixes, n_bad_observations : int
        Inputs refused with :class:`InputError` (the state was left unchanged).
    """

    def __init__(
        self,
        params: TrackerParams,
        rng: np.random.Generator,
        *,
        prediction_cache_s: float = DEFAULT_PREDICTION_CACHE_S,
    ) -> None:
        self.params = params
        self._cycle = TrackingCycle(
            params, 0, [rng], prediction_cache_s=prediction_cache_s, keep_particles=True
        )
        self.tables = self._cycle.tables
        self._slots: dict[str, int] = {}  # id -> slot, for tracked and rejected ids
        self._ids: list[str | None] = []  # slot -> id
        self._rejected: dict[str, TrackerRejection] = {}
        self.n_bad_observations = 0

    @property
    def n_bad_fixes(self) -> int:
        return int(self._cycle.n_bad_fixes[0])

    # ----------------------------------------------------------------- targets
    def _slot_for(self, target_id: str) -> int:
        slot = self._slots.get(target_id)
        if slot is not None:
            return slot
        free = [j for j, i in enumerate(self._ids) if i is None]
        if free:
            slot = free[0]
        else:
            slot = len(self._ids)
            self._cycle.add_slots(max(4, len(self._ids)))  # doubling: amortised growth
            self._ids.extend([None] * (self._cycle.n_targets - len(self._ids)))
        return slot

    def add_fix(
        self,
        target_id: str,
        t_s: float,
        pos_m: npt.ArrayLike,
        speed_m_s: float | None = None,
        cog_rad: float | None = None,
    ) -> None:
        """Deliver one GPS fix (ENU metres); a fix for a stale target makes it active again.

        Raises
        ------
        InputError
            For a malformed fix or one not newer than the target's last; counted in
            ``n_bad_fixes``; the tracker is unchanged.
        """
        if not isinstance(target_id, str) or not target_id:
            self._cycle.n_bad_fixes[0] += 1
            raise InputError(f"target_id must be a non-empty string, got {target_id!r}")
        slot = self._slot_for(target_id)
        try:
            self._cycle.add_fix(0, slot, t_s, pos_m, speed_m_s, cog_rad)
        except InputError as exc:
            raise InputError(f"fix of {target_id}: {exc}") from exc
        self._slots[target_id] = slot
        self._ids[slot] = target_id

    def _known(self, target_id: str) -> int:
        slot = self._slots.get(target_id)
        if slot is None or self._cycle.estimate(0, slot) is None:
            raise InputError(f"unknown target {target_id!r}")
        return slot

    def mark_stale(self, target_id: str) -> None:
        """Stop planning for a target (no recent fixes); a new fix reactivates it."""
        self._cycle.set_stale(0, self._known(target_id))

    def drop(self, target_id: str) -> None:
        """Forget a target entirely (a rejected id stays rejected for the session)."""
        slot = self._known(target_id)
        self._cycle.clear(0, slot)
        if target_id not in self._rejected:  # a rejected id keeps its (rejected) slot
            del self._slots[target_id]
            self._ids[slot] = None

    def _tracked(self) -> list[tuple[str, int]]:
        """(id, slot) of the ids with an estimate, sorted by id."""
        known = self._cycle.known[0]
        return sorted((i, j) for i, j in self._slots.items() if known[j])

    @property
    def estimates(self) -> dict[str, TargetEstimate]:
        """A copy of the current estimates by id."""
        out = {}
        for i, j in self._tracked():
            est = self._cycle.estimate(0, j)
            if est is not None:
                out[i] = est
        return out

    @property
    def edge_counts(self) -> dict[str, int]:
        """Steps each tracked target has spent at (or beyond) the frame edge (section 2.5)."""
        counts = self._cycle.edge_counts[0]
        return {i: int(counts[j]) for i, j in self._tracked()}

    def active_ids(self) -> tuple[str, ...]:
        """Tracked, not stale, not rejected, sorted."""
        act = self._cycle.active()[0]
        return tuple(i for i, j in self._tracked() if act[j])

    def _stale_ids(self) -> tuple[str, ...]:
        stale = self._cycle.stale[0]
        return tuple(i for i, j in self._tracked() if stale[j])

    # -------------------------------------------------------------------- step
    def step(self, obs: VehicleObservation) -> TrackerOutput:
        """One control cycle; raises :class:`InputError` for a bad observation (state unchanged)."""
        try:
            pos = _finite_vec(obs.pos_m, 3, "vehicle position")
            vel = _finite_vec(obs.vel_m_s, 3, "vehicle velocity")
            out = self._cycle.step(
                obs.t_s,
                pos[None],
                vel[None],
                np.array([obs.phi_rad], dtype=np.float64),
                np.array([obs.theta_rad], dtype=np.float64),
                obs_age_s=obs.obs_age_s,
                cmd_delay_s=obs.cmd_delay_s,
            )
        except InputError:
            self.n_bad_observations += 1
            raise
        new = []
        for r in out.rejections:
            tid = self._ids[r.target]
            if tid is None:  # a decision names a tracked slot
                raise InputError(f"rejection of empty slot {r.target}")
            cands = tuple(self._ids[j] or "" for j in r.candidates)
            rej = TrackerRejection(tid, out.t_s, r.decision.reason_for(tid), cands, r.decision)
            self._rejected[tid] = rej
            new.append(rej)
        plan = None
        if not out.hovering[0]:
            plan = Plan(
                xy_m=out.plan_xy_m[0],
                z_m=np.asarray(out.z_plan_m[0]),
                z_unclamped_m=np.asarray(out.z_unclamped_m[0]),
            )
        c = out.command
        return TrackerOutput(
            t_s=obs.t_s,
            command=AttitudeCommand(float(c.phi_rad[0]), float(c.theta_rad[0]), float(c.thrust[0])),
            u_raw=out.u_raw[0],
            x_k=out.x_k[0],
            plan=plan,
            reference=out.reference[0],
            z_plan_m=float(out.z_plan_m[0]),
            band=int(out.band[0]),
            hovering=plan is None,
            active_ids=self.active_ids(),
            stale_ids=self._stale_ids(),
            rejected=tuple(self._rejected.values()),
            rejections=tuple(new),
            predicted_in_frame=float(out.predicted_in_frame[0]),
            predictions=() if plan is None else self._predictions(),
        )

    def _predictions(self) -> tuple[TargetPrediction, ...]:
        """The predictions at ``t + H`` the step's plan framed, of the targets still active."""
        rows = self._cycle.shaper.expected_at_h(0)  # (T, 3, 2)
        out = []
        for tid in self.active_ids():
            mean, lo, hi = ((float(r[0]), float(r[1])) for r in rows[self._slots[tid]])
            out.append(TargetPrediction(tid, mean, lo, hi))
        return tuple(out)
