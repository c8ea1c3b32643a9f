"""The tracking cycle of :class:`gcs_tracker.core.tracker.Tracker` for ``B`` runs at once.

:class:`BatchTracker` does what ``Tracker.step`` does, for a batch of Monte-Carlo runs of
``T`` targets each, with the core's batched functions (``mpc_gain_step``,
``apply_limits``, ``image_coords`` take leading batch dims); the per-target estimator and
the rejection decision are the core's own per-run functions. Each run has its own
``numpy.random.Generator``, so a run's result does not depend on which other runs share
its batch (a batch of one *is* the single run).

Prediction, two modes:

- ``prediction="fix"`` (default; ``Tracker``'s own behaviour, the paper's "particles
  are regenerated, not resampled, with each new GPS measurement", section 2.1): a
  target's particles are drawn at the first step after its fix, integrated once over
  ``H + E`` (``E = fix_interval_s``, the time to the next fix) and *sliced* at later
  steps: ``m`` steps after the prediction the horizon ``t + [0, dt, ..., H]`` is nodes
  ``m .. m + K`` of the stored trajectories. Only their particle means and the
  particles' per-axis extremes at each later ``t + H`` are kept
  (:func:`particle_predictor.predict_summary`), so a step costs the bounding rectangle
  and the altitude from ``2 T`` extreme points per run (:func:`plan_from_summaries`,
  equal to ``plan_trajectory``). A target with no fix when its stored prediction runs
  out (a refused or lost fix) is re-predicted from its latest estimate. All the
  targets to (re)predict at a step, over all runs, go through one predictor call whose
  standard normals come from each run's own generator (concatenated per run in target
  order: the numbers the run's ``Tracker`` draws). With the same ``E`` a run of the
  batch equals, number for number, the same run through ``Tracker``
  (``tests/test_closed_loop.py`` checks this).
- ``prediction="step"``: fresh particles for every active target at every control step
  (the every-step prediction the Tracker used to make), full particles and
  ``plan_trajectory``; kept to show that slicing flies like redrawing.

Targets are indexed ``0 .. T-1``; their ids for the Tracker path are ``target_id(j)``,
zero-padded so that the Tracker's sorted order is the index order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import edge_or_out, image_coords
from gcs_tracker.core.mpc import (
    AttitudeCommand,
    QpMpc,
    apply_limits,
    build_mpc,
    mpc_gain_step,
    vertical_thrust,
)
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.particle_predictor import predict_particles, predict_summary, standard_draws
from gcs_tracker.core.rejection import RejectionState, ceiling_dwell_s, update_rejection
from gcs_tracker.core.target_estimator import (
    TargetEstimate,
    new_estimate,
    stack_estimates,
    update_estimate,
)
from gcs_tracker.core.tracker import (
    DEFAULT_PREDICTION_CACHE_S,
    Tracker,
    VehicleObservation,
    prediction_offsets,
)
from gcs_tracker.core.tracker import plan_from_summaries as core_plan_from_summaries
from gcs_tracker.core.trajectory import Plan, hold_reference, plan_trajectory, reference_vector
from gcs_tracker.core.vehicle_model import NX, PHI, PHI_C, THETA, THETA_C, THRUST, thrust_response
from gcs_tracker.errors import ConfigError, InputError
from gcs_tracker.sim.closed_loop import StepCommand

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def target_id(j: int) -> str:
    """Id of target ``j`` on the Tracker path (sorted ids == index order)."""
    return f"target{j:03d}"


def plan_from_summaries(
    means: FloatArray,
    final_lo: FloatArray,
    final_hi: FloatArray,
    active: BoolArray,
    params: TrackerParams,
) -> tuple[FloatArray, FloatArray]:
    """(xy (G, S, 2), z (G,)) of :func:`gcs_tracker.core.tracker.plan_from_summaries`.

    Equal, bit for bit, to :func:`trajectory.plan_trajectory` on the particles the
    summaries were taken from (means (G, T, S, 2), extremes at ``t = H`` (G, T, 2)).
    """
    plan = core_plan_from_summaries(means, final_lo, final_hi, active, params)
    return plan.xy_m, np.asarray(plan.z_m, dtype=np.float64)


class TrackerBank:
    """One core :class:`Tracker` per run behind the batch interface (the reference path).

    Parameters
    ----------
    params : TrackerParams
    n_targets : int
    rngs : sequence of numpy.random.Generator
        One per run.
    prediction_cache_s : float
        ``Tracker``'s ``prediction_cache_s`` (:class:`BatchTracker`'s ``fix_interval_s``).
    """

    def __init__(
        self,
        params: TrackerParams,
        n_targets: int,
        rngs: Sequence[np.random.Generator],
        prediction_cache_s: float = DEFAULT_PREDICTION_CACHE_S,
    ) -> None:
        self.trackers = [
            Tracker(params, rng, prediction_cache_s=prediction_cache_s) for rng in rngs
        ]
        self._ids = [target_id(j) for j in range(n_targets)]
        self._index = {tid: j for j, tid in enumerate(self._ids)}
        self._n_t = n_targets

    def add_fix(
        self,
        run: int,
        target: int,
        t_s: float,
        pos_m: FloatArray,
        speed_m_s: float | None,
        cog_rad: float | None,
    ) -> None:
        self.trackers[run].add_fix(self._ids[target], t_s, pos_m, speed_m_s, cog_rad)

    def step(
        self,
        t_s: float,
        pos_m: FloatArray,
        vel_m_s: FloatArray,
        phi_rad: FloatArray,
        theta_rad: FloatArray,
    ) -> StepCommand:
        n_b = len(self.trackers)
        cmd = np.empty((n_b, 3))
        z_plan = np.empty(n_b)
        xy_plan = np.full((n_b, 2), np.nan)
        rejected = np.zeros((n_b, self._n_t), dtype=np.bool_)
        decisions: list[tuple[int, int, float, str]] = []
        for b, tr in enumerate(self.trackers):
            obs = VehicleObservation(
                t_s, pos_m[b], vel_m_s[b], float(phi_rad[b]), float(theta_rad[b])
            )
            out = tr.step(obs)
            c = out.command
            cmd[b] = (c.phi_rad, c.theta_rad, c.thrust)
            z_plan[b] = out.z_plan_m
            if out.plan is not None:
                xy_plan[b] = np.asarray(out.plan.xy_m)[0]
            for r in out.rejected:
                rejected[b, self._index[r.target_id]] = True
            for r in out.rejections:
                decisions.append((b, self._index[r.target_id], r.t_s, r.reason))
        return StepCommand(
            cmd[:, 0], cmd[:, 1], cmd[:, 2], z_plan, xy_plan, rejected, tuple(decisions)
        )


class BatchTracker:
    """``Tracker.step`` for ``B`` runs at once (see the module docstring).

    Parameters
    ----------
    params : TrackerParams
    n_targets : int
        ``T``, the same for every run.
    rngs : sequence of numpy.random.Generator
        One per run: the run's particles come from it alone.
    prediction : {"fix", "step"}
        When particles are drawn (module docstring).
    fix_interval_s : float
        ``E``: expected time between fixes; the stored predictions of ``"fix"`` mode
        extend this far beyond the horizon (``Tracker``'s ``prediction_cache_s``).
    """

    def __init__(
        self,
        params: TrackerParams,
        n_targets: int,
        rngs: Sequence[np.random.Generator],
        prediction: str = "fix",
        fix_interval_s: float = 1.0,
    ) -> None:
        if prediction not in ("fix", "step"):
            raise ConfigError(f"prediction must be 'fix' or 'step', got {prediction!r}")
        hz = params.horizon
        # stored predictions cover t_pred + [0, H + E]: E = the fix interval, in whole steps
        self._n_off = prediction_offsets(fix_interval_s, hz.dt_s)  # ConfigError unless E > 0
        self.params = params
        self._rngs = list(rngs)
        n_b = len(self._rngs)
        self._n_b, self._n_t = n_b, n_targets
        self._prediction = prediction
        self.tables = build_mpc(params)
        self._qp = (
            [QpMpc(self.tables, params) for _ in range(n_b)] if params.mpc_mode == "qp" else None
        )
        self._k = hz.n_steps
        self._est: list[list[TargetEstimate | None]] = [[None] * n_targets for _ in range(n_b)]
        self._new_fix = np.zeros((n_b, n_targets), dtype=np.bool_)
        self._known = np.zeros((n_b, n_targets), dtype=np.bool_)
        self._est_pos = np.zeros((n_b, n_targets, 2))  # latest fix positions
        self._est_cog = np.zeros((n_b, n_targets))  # latest courses (0 where unknown)
        self._phi_c = np.zeros(n_b)
        self._theta_c = np.zeros(n_b)
        self._thrust_est = np.zeros(n_b)
        self._thrust_cmd = np.zeros(n_b)
        self._last_t_s: float | None = None
        self._hold = np.full((n_b, 3), np.nan)
        self._rejected = np.zeros((n_b, n_targets), dtype=np.bool_)
        self._edge_counts = np.zeros((n_b, n_targets), dtype=np.int64)
        self._near_ceiling_s = np.zeros(n_b)
        # per run and target: particle means over H + E, and the per-axis extremes of
        # the particles at the nodes that can be t + H before the next fix
        self._final_lo = np.zeros((n_b, n_targets, self._n_off, 2))
        self._final_hi = np.zeros((n_b, n_targets, self._n_off, 2))
        self._mean = np.zeros((n_b, n_targets, self._k + self._n_off, 2))
        self._t_pred = np.full((n_b, n_targets), np.nan)
        self.n_bad_fixes = np.zeros(n_b, dtype=np.int64)

    # ----------------------------------------------------------------- targets
    def add_fix(
        self,
        run: int,
        target: int,
        t_s: float,
        pos_m: FloatArray,
        speed_m_s: float | None,
        cog_rad: float | None,
    ) -> None:
        """As ``Tracker.add_fix``; raises ``InputError`` (counted, state unchanged)."""
        est_p = self.params.estimator
        est = self._est[run][target]
        try:
            if est is None:
                new = new_estimate(t_s, pos_m, speed_m_s, cog_rad, est_p)
            else:
                new = update_estimate(est, t_s, pos_m, speed_m_s, cog_rad, est_p)
        except InputError:
            self.n_bad_fixes[run] += 1
            raise
        self._est[run][target] = new
        self._known[run, target] = True
        self._est_pos[run, target] = new.pos_m
        self._est_cog[run, target] = new.cog_rad  # 0 rad while unknown (as Tracker)
        self._new_fix[run, target] = True

    def _active(self) -> BoolArray:
        """(B, T): has an estimate and is not rejected (the Tracker's active_ids)."""
        return self._known & ~self._rejected

    # ------------------------------------------------------------- prediction
    def _draws(self, need: BoolArray) -> tuple[list[TargetEstimate], npt.NDArray[np.float32]]:
        """Estimates and standard normals of the (run, target) pairs ``need`` (B, T).

        Row-major order (runs, then targets by index); each run's normals come from its
        own generator, drawn as that run's ``Tracker`` draws them (one call per step).
        """
        n_p = self.params.estimator.n_particles
        ests: list[TargetEstimate] = []
        parts = []
        for b in np.flatnonzero(need.any(axis=1)).tolist():
            ii = np.flatnonzero(need[b])
            ests += [e for e in (self._est[b][j] for j in ii) if e is not None]
            parts.append(standard_draws(ii.size, n_p, self._rngs[b]))
        return ests, np.concatenate(parts, axis=1)

    def _plans_step_mode(self, t_s: float, runs: list[int], active: BoolArray) -> list[Plan]:
        """Fresh particles and plan per run at every step (full particles)."""
        p = self.params
        need = np.zeros_like(active)
        need[runs] = active[runs]
        ests, draws = self._draws(need)
        flat = predict_particles(
            stack_estimates(ests), t_s, p.horizon, p.estimator.n_particles, None, draws=draws
        )
        counts = need.sum(axis=1)[runs]
        bounds = np.cumsum([0, *counts.tolist()]).tolist()
        return [
            plan_trajectory(
                flat[bounds[i] : bounds[i + 1]], np.ones(int(n), dtype=bool), p.camera, p.altitude
            )
            for i, n in enumerate(counts.tolist())
        ]

    def _refresh_fix_mode(self, t_s: float, need: BoolArray) -> None:
        """Predict the (run, target) pairs ``need`` (B, T) over ``H + E`` from ``t_s``."""
        p = self.params
        ests, draws = self._draws(need)
        summary = predict_summary(
            stack_estimates(ests),
            t_s,
            p.horizon,
            p.estimator.n_particles,
            None,
            n_offsets=self._n_off,
            draws=draws,
        )
        bi, ji = np.nonzero(need)  # row-major: the order of the draws
        ends = summary.endpoints_m  # (N, P, n_off, 2)
        self._mean[bi, ji] = summary.mean_m
        self._final_lo[bi, ji] = ends.min(axis=1)
        self._final_hi[bi, ji] = ends.max(axis=1)
        self._t_pred[bi, ji] = t_s
        self._new_fix[bi, ji] = False

    def _plans_fix_mode(
        self, t_s: float, runs: list[int], active: BoolArray
    ) -> tuple[FloatArray, FloatArray]:
        """Plan (xy (R, S, 2), z (R,)) for ``runs`` from the stored predictions.

        Re-predicts an active target whose fix is new or whose stored prediction does not
        reach ``t + H`` (as ``Tracker._plan``).
        """
        dt, k = self.params.horizon.dt_s, self._k
        planned = np.zeros(self._n_b, dtype=np.bool_)
        planned[runs] = True
        offs = np.rint((t_s - self._t_pred) / dt)  # (B, T); NaN: never predicted
        with np.errstate(invalid="ignore"):
            reach = (offs >= 0) & (offs < self._n_off)
        need = active & planned[:, None] & (self._new_fix | ~reach)
        if np.any(need):
            self._refresh_fix_mode(t_s, need)
            offs[need] = 0.0
        every = len(runs) == self._n_b
        r_arr = slice(None) if every else np.asarray(runs, dtype=np.intp)
        act = active[r_arr]
        m = np.where(act, offs[r_arr], 0.0).astype(np.intp)  # (R, T)
        m0 = int(m.flat[0])
        if np.all(m == m0):  # the common case: every target predicted at the same step
            means = self._mean[r_arr, :, m0 : m0 + k + 1]
            f_lo = self._final_lo[r_arr, :, m0]  # the particles' extremes at t + H
            f_hi = self._final_hi[r_arr, :, m0]
        else:
            rb = np.arange(self._n_b)[r_arr][:, None]
            tj = np.arange(self._n_t)[None, :]
            means = self._mean[rb[:, :, None], tj[:, :, None], m[:, :, None] + np.arange(k + 1)]
            f_lo = self._final_lo[rb, tj, m]
            f_hi = self._final_hi[rb, tj, m]
        return plan_from_summaries(means, f_lo, f_hi, act, self.params)

    # -------------------------------------------------------------------- step
    def step(
        self,
        t_s: float,
        pos_m: FloatArray,
        vel_m_s: FloatArray,
        phi_rad: FloatArray,
        theta_rad: FloatArray,
    ) -> StepCommand:
        """One control step for every run (``Tracker.step``, batched).

        Parameters
        ----------
        t_s : float
        pos_m, vel_m_s : ndarray, shape (B, 3)
            Observed ENU position and velocity.
        phi_rad, theta_rad : ndarray, shape (B,)
            Observed attitude (paper frame).
        """
        p = self.params
        hz = p.horizon
        n_b = self._n_b
        # x_k (eq. 2.9); T from the model's lag (eq. 2.11 row 3) to the held command
        elapsed_s = hz.dt_s if self._last_t_s is None else t_s - self._last_t_s
        t_est = thrust_response(self._thrust_est, self._thrust_cmd, elapsed_s, p.vehicle)
        x = np.empty((n_b, NX))
        x[:, PHI], x[:, THETA], x[:, THRUST] = phi_rad, theta_rad, t_est
        x[:, 3:6], x[:, 6:9] = pos_m, vel_m_s
        x[:, PHI_C], x[:, THETA_C] = self._phi_c, self._theta_c

        active = self._active()
        has = active.any(axis=1)
        runs = np.flatnonzero(has).tolist()
        y_ref = np.empty((n_b, self._k * self.tables.ny))
        z_plan = np.empty(n_b)
        xy_now = np.full((n_b, 2), np.nan)
        if runs:
            self._hold[runs] = np.nan
            if self._prediction == "step":
                for b, plan in zip(runs, self._plans_step_mode(t_s, runs, active), strict=True):
                    y_ref[b] = reference_vector(plan, p.camera, hz)
                    z_plan[b] = float(np.asarray(plan.z_m))
                    xy_now[b] = np.asarray(plan.xy_m)[0]
            else:
                xy, z = self._plans_fix_mode(t_s, runs, active)
                y_ref[runs] = reference_vector(Plan(xy_m=xy, z_m=z), p.camera, hz)  # eq. 2.8
                z_plan[runs] = z
                xy_now[runs] = xy[:, 0]
        self._near_ceiling_s[~has] = 0.0  # no plan, no rejection dwell (as Tracker)
        idle = ~has
        if np.any(idle):
            start = idle & np.isnan(self._hold[:, 0])  # hover where the last target went
            self._hold[start] = x[start, 3:6]
            y_ref[idle] = hold_reference(self._hold[idle], p.camera, hz)
            z_plan[idle] = self._hold[idle, 2]

        z_now = x[:, 5]
        if self._qp is not None:
            u = np.stack([self._qp[b].solve(x[b], y_ref[b], float(z_now[b])) for b in range(n_b)])
        else:
            u = mpc_gain_step(self.tables, x, y_ref, z_now)  # eq. 2.27, gain-scheduled on z
        lim = apply_limits(u, self._phi_c, self._theta_c, hz.dt_s, p.vehicle)
        phi_c = np.asarray(lim.phi_rad, dtype=np.float64)
        theta_c = np.asarray(lim.theta_rad, dtype=np.float64)
        thrust = np.asarray(lim.thrust, dtype=np.float64)
        self._phi_c, self._theta_c = phi_c, theta_c
        self._thrust_est = x[:, THRUST].copy()
        self._thrust_cmd = vertical_thrust(AttitudeCommand(phi_c, theta_c, thrust))
        self._last_t_s = t_s
        decisions: tuple[tuple[int, int, float, str], ...] = ()
        if p.rejection.enabled and runs:
            decisions = self._update_rejection(t_s, x, z_plan, runs)
        return StepCommand(
            phi_c.copy(), theta_c.copy(), thrust, z_plan, xy_now, self._rejected.copy(), decisions
        )

    def _update_rejection(
        self, t_s: float, x: FloatArray, z_plan: FloatArray, runs: list[int]
    ) -> tuple[tuple[int, int, float, str], ...]:
        """``Tracker._update_rejection`` for the runs that have a plan (section 2.5).

        The per-step bookkeeping of :func:`rejection.update_rejection` (edge counts, the
        dwell near the ceiling) is done for all runs at once with the same arithmetic;
        the core function itself is called only for a run whose dwell has run out, i.e.
        where it may decide, from that run's state before this step.
        """
        p = self.params
        rp = p.rejection
        dt = p.horizon.dt_s
        coords = image_coords(self._est_pos, x[:, 3:6], x[:, PHI], x[:, THETA], p.camera)
        edge = edge_or_out(coords, rp.edge_fraction)  # section 2.5, as Tracker
        planned = np.zeros(self._n_b, dtype=np.bool_)
        planned[runs] = True
        cand = self._known & ~self._rejected & planned[:, None]
        dwell = ceiling_dwell_s(self._near_ceiling_s, x[:, 5], z_plan, p.altitude.z_max_m, dt, rp)
        # conservative: the core function decides wherever a decision is at all possible
        may_fire = planned & (dwell >= rp.dwell_s - 0.5 * dt) & (cand.sum(axis=1) >= rp.min_active)
        quiet = planned & ~may_fire
        self._edge_counts[quiet] += (edge & cand)[quiet]
        self._near_ceiling_s[quiet] = dwell[quiet]
        out = []
        for b in np.flatnonzero(may_fire).tolist():
            ii = np.flatnonzero(cand[b])
            state = RejectionState(
                float(self._near_ceiling_s[b]),
                self._edge_counts[b, ii].copy(),
                np.zeros(ii.size, dtype=np.bool_),
            )
            state, decision = update_rejection(
                state,
                t_s,
                dt,
                float(x[b, 5]),
                float(z_plan[b]),
                p.altitude.z_max_m,
                edge[b, ii],
                self._est_pos[b, ii],
                self._est_cog[b, ii],
                rp,
                np.ones(ii.size, dtype=np.bool_),
            )
            self._near_ceiling_s[b] = state.near_ceiling_s
            self._edge_counts[b, ii] = state.edge_counts
            if decision is not None:
                j = int(ii[decision.target_index])
                self._rejected[b, j] = True
                out.append((b, j, float(t_s), decision.reason_for(target_id(j))))
        return tuple(out)
