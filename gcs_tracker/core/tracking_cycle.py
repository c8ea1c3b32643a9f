"""The tracking cycle for ``B`` runs of ``T`` target slots at once (no clocks, no I/O).

The one implementation of the controller: the live service's
:class:`gcs_tracker.core.tracker.Tracker` is the case ``B = 1`` behind string ids, and
the offline Monte-Carlo closed loop (:mod:`gcs_tracker.sim.closed_loop`) drives ``B``
runs through it directly. Each run has its own ``numpy.random.Generator``, so a run's
result does not depend on which other runs share the batch.

One :meth:`TrackingCycle.step` per control period ``horizon.dt_s``, for every run:

1. the controller's state ``x_k`` (eq. 2.9): ``phi``, ``theta``, position and velocity
   from the observation; ``T`` from the model's first-order response
   (``Tdot = tau_T (T_d - T)``, eq. 2.11) to the thrust the controller commanded; the
   commanded angles ``phi_c``, ``theta_c`` from the controller's own memory;
2. the prediction of every active target (eq. 2.1-2.3), stored at its fix and sliced
   at later steps (:mod:`gcs_tracker.core.prediction_store`); the bounding-rectangle
   plan and its altitude (eq. 2.7, Fig. 2.2, :func:`trajectory.plan_trajectory`), shaped
   by :mod:`core.reference_shaping` (jumps blended in, the altitude ramped over the
   horizon, the lean the plan needs as the attitude reference and, for a body-fixed
   camera, as a lead); the stacked reference ``[Y~]`` (eq. 2.8);
3. the MPC (the constrained QP of :mod:`core.constrained_mpc`, or eq. 2.27's gain, both
   gain-scheduled on the altitude, by ``params.mpc_mode``) and
   :func:`gcs_tracker.core.mpc.apply_limits`; the limited command is the controller's
   memory (eq. 2.12 integrated after the limits: no wind-up);
4. rejection (section 2.5) with the edge flags of the camera model applied to the
   targets' latest positions at the current vehicle pose;
5. optionally (``keep_particles``) the predicted in-frame share: the fraction of the
   active targets' particles at ``t + H`` inside the frame the plan was made for (a
   level camera at the planned centre and altitude there, or a body-fixed camera's
   tilted frame aimed there: :func:`trajectory.predicted_share`), below 1 when the
   altitude is clamped at the ceiling.

A slot is *active* when it has an estimate and is neither stale nor rejected. A run with
no active target holds the position and altitude it had when its last target went away
(hover), and when they come back the plan's centre closes the gap at no more than the
plan's speed + 2 m/s (:mod:`core.approach`). Call ``step`` every ``horizon.dt_s`` (the rate
commands are integrated over that period); with link delays it predicts ``x_k`` over them first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.approach import resume_step
from gcs_tracker.core.camera import edge_or_out, image_coords
from gcs_tracker.core.constrained_mpc import ConstrainedMpc
from gcs_tracker.core.control_step import mpc_step, offset_free_state
from gcs_tracker.core.cycle_output import CycleOutput
from gcs_tracker.core.delay_compensation import DelayCompensator
from gcs_tracker.core.disturbance import DisturbanceObserver
from gcs_tracker.core.estimate_bank import ACCEPTED, BAD_POSITION, REFUSALS, EstimateBank
from gcs_tracker.core.mpc import (
    AttitudeCommand,
    apply_limits,
    build_mpc,
    vertical_thrust,
)
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.prediction_store import (
    DEFAULT_PREDICTION_CACHE_S,
    PredictionStore,
    grow_targets,
)
from gcs_tracker.core.reference_shaping import ReferenceShaper
from gcs_tracker.core.rejection import RunRejection, update_rejection_runs
from gcs_tracker.core.target_estimator import TargetEstimate
from gcs_tracker.core.trajectory import (
    hold_reference,
    plan_trajectory,
    predicted_share,
    reference_vector,
)
from gcs_tracker.core.vehicle_model import (
    NX,
    PHI,
    PHI_C,
    THETA,
    THETA_C,
    THRUST,
    band_index,
    thrust_response,
)
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _checked_observation(
    n_b: int,
    t_s: float,
    last_t_s: float | None,
    pos_m: npt.ArrayLike,
    vel_m_s: npt.ArrayLike,
    phi_rad: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The observations of ``n_b`` runs as float arrays; InputError if malformed or old."""
    pos, vel = np.asarray(pos_m, np.float64), np.asarray(vel_m_s, np.float64)
    phi, theta = np.asarray(phi_rad, np.float64), np.asarray(theta_rad, np.float64)
    if pos.shape != (n_b, 3) or vel.shape != (n_b, 3) or {phi.shape, theta.shape} != {(n_b,)}:
        raise InputError(f"vehicle observations must be (B, 3) and (B,) for B = {n_b}")
    if not (math.isfinite(t_s) and all(np.all(np.isfinite(a)) for a in (pos, vel, phi, theta))):
        raise InputError("vehicle observation has non-finite time, position or attitude")
    if last_t_s is not None and t_s < last_t_s:
        raise InputError(f"vehicle observation at t={t_s} s is older than the last ({last_t_s} s)")
    return pos, vel, phi, theta


class TrackingCycle:
    """Estimation, prediction, planning, MPC, limits and rejection for ``B`` runs.

    Parameters
    ----------
    params : TrackerParams
    n_targets : int
        ``T``, slots per run (more with :meth:`add_slots`).
    rngs : sequence of numpy.random.Generator
        One per run: the run's particles come from it alone.
    prediction_cache_s : float
        ``E``: a target's prediction is integrated over ``H + E`` at its fix and sliced
        for ``E`` seconds; set it to the longest fix interval expected.
    keep_particles : bool
        Keep the particles at ``t + H`` and report ``predicted_in_frame``.

    Attributes
    ----------
    n_bad_fixes : ndarray of int, shape (B,)
        Fixes refused with :class:`InputError` (the state was left unchanged).
    """

    def __init__(
        self,
        params: TrackerParams,
        n_targets: int,
        rngs: Sequence[np.random.Generator],
        *,
        prediction_cache_s: float = DEFAULT_PREDICTION_CACHE_S,
        keep_particles: bool = False,
    ) -> None:
        self.params = params
        self._rngs = list(rngs)
        n_b = len(self._rngs)
        self.n_runs = n_b
        self.tables = build_mpc(params)
        n_p = params.estimator.n_particles
        self.store = PredictionStore(
            n_b, n_targets, params.horizon, n_p, prediction_cache_s, keep_particles
        )
        t, qp, fo = self.tables, params.mpc_mode == "qp", params.offset_free
        self._qp = ConstrainedMpc(t, params.vehicle, params.altitude, n_b) if qp else None
        self._dist = DisturbanceObserver(n_b, t.ad, t.bd, params.vehicle) if fo else None
        self.shaper = ReferenceShaper(params, n_b, self.store)
        self.estimates = EstimateBank(n_b, n_targets, params.estimator)
        self._stale: BoolArray = np.zeros((n_b, n_targets), dtype=np.bool_)
        self._rejected: BoolArray = np.zeros((n_b, n_targets), dtype=np.bool_)
        self._edge_counts: npt.NDArray[np.int64] = np.zeros((n_b, n_targets), dtype=np.int64)
        self._near_ceiling_s = np.zeros(n_b)
        self._phi_c = np.zeros(n_b)
        self._theta_c = np.zeros(n_b)
        self._thrust_est = np.zeros(n_b)  # model T at the last step
        self._thrust_cmd = np.zeros(n_b)  # model-frame T_d held since the last step
        self._last_t_s: float | None = None
        self._hold = np.full((n_b, 3), np.nan)
        self._delay = DelayCompensator(n_b, params.vehicle)
        self._centre = np.full((n_b, 2), np.nan)  # the centre resuming from a hold, or NaN
        self._had_plan = np.zeros(n_b, dtype=np.bool_)
        self.n_bad_fixes = np.zeros(n_b, dtype=np.int64)

    # ------------------------------------------------------------------ slots
    @property
    def n_targets(self) -> int:
        return int(self.estimates.known.shape[1])

    def add_slots(self, n_new: int) -> None:
        """``n_new`` more target slots in every run (empty: no estimate)."""
        self.estimates.add_slots(n_new)
        self._stale = grow_targets(self._stale, n_new, False)
        self._rejected = grow_targets(self._rejected, n_new, False)
        self._edge_counts = grow_targets(self._edge_counts, n_new, 0)
        self.store.add_targets(n_new)

    def add_fix(
        self,
        run: int,
        target: int,
        t_s: float,
        pos_m: npt.ArrayLike,
        speed_m_s: float | None = None,
        cog_rad: float | None = None,
    ) -> None:
        """One GPS fix (ENU metres) for a slot: :meth:`add_fixes` of one fix.

        Raises
        ------
        InputError
            For a malformed fix or one not newer than the slot's last; counted in
            ``n_bad_fixes[run]``; the state is unchanged.
        """
        p = np.asarray(pos_m, dtype=np.float64)
        if p.shape == (2,):
            v, c = (None if a is None else [a] for a in (speed_m_s, cog_rad))
            code = int(self.add_fixes([run], [target], [t_s], p[None], v, c)[0])
        else:
            code, self.n_bad_fixes[run] = BAD_POSITION, self.n_bad_fixes[run] + 1
        if code:  # unchanged: the slot's previous fix time is its t_s
            fix = f"t={t_s!r} s, pos_m={pos_m!r}, speed_m_s={speed_m_s!r}, cog_rad={cog_rad!r}"
            prev = f"the slot's previous fix: t={self.estimates.t_s[run, target]!r} s"
            raise InputError(f"{REFUSALS[code]}: fix at {fix} ({prev})")

    def add_fixes(
        self,
        runs: npt.ArrayLike,
        targets: npt.ArrayLike,
        t_s: npt.ArrayLike,
        pos_m: npt.ArrayLike,
        speed_m_s: npt.ArrayLike | None = None,
        cog_rad: npt.ArrayLike | None = None,
    ) -> npt.NDArray[np.int8]:
        """Fixes ``i`` for slots ``(runs[i], targets[i])`` (:meth:`EstimateBank.update`'s codes).

        A slot given a fix becomes active again; a refused fix is counted in its run's
        ``n_bad_fixes`` and changes nothing."""
        rows, cols = np.asarray(runs, np.intp).ravel(), np.asarray(targets, np.intp).ravel()
        codes = self.estimates.update(rows, cols, t_s, pos_m, speed_m_s, cog_rad)
        bad = codes != ACCEPTED
        np.add.at(self.n_bad_fixes, rows[bad], 1)
        self._stale[rows[~bad], cols[~bad]] = False
        self.store.forget(rows[~bad], cols[~bad])  # regenerated at the next step (section 2.1)
        return codes

    def set_stale(self, run: int, target: int) -> None:
        """Stop planning for a slot (no recent fixes) until its next fix."""
        self._stale[run, target] = True

    def clear(self, run: int, target: int) -> None:
        """Forget a slot's target (estimate, prediction, edge count); rejection stays."""
        self.estimates.clear(run, target)
        self._stale[run, target] = False
        self._edge_counts[run, target] = 0
        self.store.forget(run, target)

    def estimate(self, run: int, target: int) -> TargetEstimate | None:
        return self.estimates.estimate(run, target)

    @property
    def known(self) -> BoolArray:
        """(B, T): slots with an estimate."""
        return self.estimates.known.copy()

    @property
    def stale(self) -> BoolArray:
        return self._stale.copy()

    @property
    def rejected(self) -> BoolArray:
        """(B, T): slots rejected this session (section 2.5)."""
        return self._rejected.copy()

    @property
    def edge_counts(self) -> npt.NDArray[np.int64]:
        """(B, T): steps each slot has spent at (or beyond) the frame edge."""
        return self._edge_counts.copy()

    def active(self) -> BoolArray:
        """(B, T): has an estimate, not stale, not rejected."""
        return self.estimates.known & ~self._stale & ~self._rejected

    # ------------------------------------------------------------------- step
    def _state(
        self,
        t_s: float,
        pos_m: FloatArray,
        vel_m_s: FloatArray,
        phi_rad: FloatArray,
        theta_rad: FloatArray,
    ) -> FloatArray:
        """``x_k`` (eq. 2.9), (B, 11); raises InputError for a bad observation."""
        n_b = self.n_runs
        pos, vel, phi, theta = _checked_observation(
            n_b, t_s, self._last_t_s, pos_m, vel_m_s, phi_rad, theta_rad
        )
        p = self.params
        elapsed_s = p.horizon.dt_s if self._last_t_s is None else t_s - self._last_t_s
        # eq. 2.11 row 3 integrated over the elapsed time with the held command
        t_est = thrust_response(self._thrust_est, self._thrust_cmd, elapsed_s, p.vehicle)
        x = np.empty((n_b, NX))
        x[:, PHI], x[:, THETA], x[:, THRUST] = phi, theta, t_est
        x[:, 3:6], x[:, 6:9] = pos, vel
        x[:, PHI_C], x[:, THETA_C] = self._phi_c, self._theta_c
        return x

    def step(
        self,
        t_s: float,
        pos_m: FloatArray,
        vel_m_s: FloatArray,
        phi_rad: FloatArray,
        theta_rad: FloatArray,
        obs_age_s: float = 0.0,  # delay compensation: gcs_tracker.core.delay_compensation
        cmd_delay_s: float = 0.0,
    ) -> CycleOutput:
        """One control cycle of every run (module docstring).

        Parameters
        ----------
        t_s : float
        pos_m, vel_m_s : ndarray, shape (B, 3)
            Observed ENU position (z = altitude) and velocity.
        phi_rad, theta_rad : ndarray, shape (B,)
            Observed roll and paper-pitch.
        obs_age_s, cmd_delay_s : float
            Link delays: the MPC starts from the state at ``t_s + cmd_delay_s``.

        Raises
        ------
        InputError
            For a malformed or out-of-order observation (the state is unchanged).
        """
        x_obs = self._state(t_s, pos_m, vel_m_s, phi_rad, theta_rad)
        x = self._delay.state_at_action(x_obs, t_s, obs_age_s, cmd_delay_s)
        p = self.params
        hz = p.horizon
        n_b = self.n_runs
        active = self.active()
        has: BoolArray = np.asarray(active.any(axis=1), dtype=np.bool_)
        runs = np.flatnonzero(has)
        y_ref = np.empty((n_b, hz.n_steps * self.tables.ny))
        z_plan = np.empty(n_b)
        z_need = np.full(n_b, np.nan)
        xy = np.full((n_b, hz.n_points, 2), np.nan)
        share = np.full(n_b, np.nan)
        if runs.size:  # after a hold the plan's centre approaches from the hold point
            prev = self._centre[runs]  # NaN unless resuming from a hold: nothing to limit
            self._had_plan[runs] = True
            self._hold[runs] = np.nan
            means, lo, hi = self.shaper.summaries(t_s, runs, active, self.estimates, self._rngs)
            plan = plan_trajectory(means, lo, hi, active[runs], p.camera, p.altitude)
            dt_s = hz.dt_s if self._last_t_s is None else max(t_s - self._last_t_s, 1e-3)
            xy_lim, self._centre[runs] = resume_step(plan.xy_m, prev, dt_s, hz.dt_s)
            plan = replace(plan, xy_m=xy_lim)  # then blend, altitude ramp, lean:
            boxes = (lo, hi, active[runs])
            plan, lean = self.shaper.shape(runs, t_s, plan, x[runs, 5], boxes, x[runs, 3:5])
            y_ref[runs] = reference_vector(plan, p.camera, hz, lean)  # eq. 2.8
            z_plan[runs] = plan.z_m
            z_need[runs] = plan.z_unclamped_m
            xy[runs] = plan.xy_m
            ends = self.store.particles_at_h(runs)  # (R, T, P, 2), or None
            if ends is not None:
                share[runs] = predicted_share(ends, active[runs], plan, p.camera)
        idle: BoolArray = ~has
        if np.any(idle):
            start = idle & np.isnan(self._hold[:, 0])  # hover where the last target went
            self._hold[start] = x_obs[start, 3:6]
            had = self._had_plan[idle, None]  # a run that had a plan resumes from its hold point
            self._centre[idle] = np.where(had, self._hold[idle, :2], np.nan)
            y_ref[idle] = hold_reference(self._hold[idle], p.camera, hz)
            self.shaper.reset(np.flatnonzero(idle))
            z_plan[idle] = self._hold[idle, 2]
        z_now = x[:, 5]
        d, g, delayed = self._dist, p.vehicle.g_m_s2, obs_age_s + cmd_delay_s > 0.5 * hz.dt_s
        x_mpc = offset_free_state(d, x, x_obs[:, 6:9], t_s, self._last_t_s, delayed, hz.dt_s, g)
        u = mpc_step(self.tables, self._qp, x_mpc, y_ref, z_now, d, g)  # offset-free if d
        lim = apply_limits(u, self._phi_c, self._theta_c, hz.dt_s, p.vehicle)
        limited = (lim.phi_rad, lim.theta_rad, lim.thrust)
        cmd = AttitudeCommand(*(np.asarray(a, dtype=np.float64) for a in limited))
        # controller memory (eq. 2.12 integrated, after the limits: no wind-up)
        if d is not None:
            d.record(x_mpc, self._phi_c, self._theta_c, cmd, hz.dt_s)
        self._phi_c, self._theta_c = cmd.phi_rad.copy(), cmd.theta_rad.copy()
        self._thrust_est = x[:, THRUST].copy()
        self._thrust_cmd = vertical_thrust(cmd)
        self._delay.history.record(t_s, self._phi_c, self._theta_c, self._thrust_cmd)
        self._last_t_s = t_s
        rejections = self._update_rejection(t_s, x_obs, z_plan, has)
        return CycleOutput(
            t_s=t_s,
            x_k=x,
            u_raw=np.asarray(u, dtype=np.float64),
            command=cmd,
            reference=y_ref,
            hovering=idle,
            plan_xy_m=xy,
            z_plan_m=z_plan,
            z_unclamped_m=z_need,
            band=band_index(z_now, self.tables.edges),
            rejections=rejections,
            predicted_in_frame=share,
        )

    def _update_rejection(
        self, t_s: float, x: FloatArray, z_plan: FloatArray, planned: BoolArray
    ) -> tuple[RunRejection, ...]:
        """Section 2.5 for the runs with a plan; the others restart their dwell."""
        p = self.params
        est = self.estimates
        coords = image_coords(est.pos_m, x[:, 3:6], x[:, PHI], x[:, THETA], p.camera)
        edge = edge_or_out(coords, p.rejection.edge_fraction)
        cand = est.known & ~self._rejected & planned[:, None]
        self._near_ceiling_s, self._edge_counts, decisions = update_rejection_runs(
            self._near_ceiling_s, self._edge_counts, cand, cand & ~self._stale, t_s,
            p.horizon.dt_s, x[:, 5], z_plan, p.altitude.z_max_m, edge, est.pos_m,
            est.cog_rad, p.rejection,
        )  # fmt: skip
        for d in decisions:
            self._rejected[d.run, d.target] = True
        return decisions
