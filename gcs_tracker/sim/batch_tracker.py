"""The tracking cycle of :class:`gcs_tracker.core.tracker.Tracker` for ``B`` runs at once.

:class:`BatchTracker` does what ``Tracker.step`` does, for a batch of Monte-Carlo runs of
``T`` targets each, with the core's batched functions (``mpc_gain_step``,
``apply_limits``, ``image_coords`` take leading batch dims); the per-target estimator and
the rejection decision are the core's own per-run functions. Each run has its own
``numpy.random.Generator``, so a run's result does not depend on which other runs share
its batch (a batch of one *is* the single run).

Prediction, two modes:

- ``prediction="step"`` (the Tracker's own behaviour): fresh particles for every active
  target at every control step. With it a run of the batch equals, number for number,
  the same run through ``Tracker`` (``tests/test_closed_loop.py`` checks this).
- ``prediction="fix"`` (default, the paper's "particles are regenerated, not resampled,
  with each new GPS measurement", section 2.1): particles are drawn only when a fix
  arrives, integrated once over an extended horizon ``H + E`` (``E`` covering the time
  to the next fix) and *sliced* at later steps: at ``m`` steps after the prediction the
  horizon ``t + [0, dt, ..., H]`` is nodes ``m .. m + K`` of the stored trajectories:
  the positions a fresh integration from the same draws gives, to integration accuracy
  (the predictor integrates the fix-to-now stretch by Simpson, the stored nodes by
  trapezoid; the test bounds the difference at 2 mm).
  Their particle means (the expected positions of Fig. 2.2) and the per-axis extremes of
  the particles at the nodes that can be ``t + H`` are kept (not the particles): a step
  then costs the bounding rectangle and the altitude from ``2 T`` extreme points per run
  (:func:`plan_from_summaries`, equal to ``plan_trajectory``). If no fix has come when
  the stored trajectories run out (a refused or lost fix), the run is re-predicted from
  its latest estimates.

Targets are indexed ``0 .. T-1``; their ids for the Tracker path are ``target_id(j)``,
zero-padded so that the Tracker's sorted order is the index order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import at_edge, image_coords, in_frame, required_altitude_m
from gcs_tracker.core.mpc import (
    AttitudeCommand,
    QpMpc,
    apply_limits,
    build_mpc,
    mpc_gain_step,
    vertical_thrust,
)
from gcs_tracker.core.params import HorizonParams, TrackerParams
from gcs_tracker.core.particle_predictor import expected_positions, predict_particles
from gcs_tracker.core.rejection import RejectionState, update_rejection
from gcs_tracker.core.target_estimator import (
    TargetEstimate,
    new_estimate,
    stack_estimates,
    update_estimate,
)
from gcs_tracker.core.tracker import Tracker, VehicleObservation
from gcs_tracker.core.trajectory import Plan, plan_trajectory, reference_vector
from gcs_tracker.core.vehicle_model import NX, PHI, PHI_C, THETA, THETA_C, THRUST
from gcs_tracker.errors import ConfigError, InputError
from gcs_tracker.sim.closed_loop import StepCommand

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def target_id(j: int) -> str:
    """Id of target ``j`` on the Tracker path (sorted ids == index order)."""
    return f"target{j:03d}"


class _LayoutError(Exception):
    """The predictor drew normals in a layout :class:`_PerRunNormals` cannot split."""


class _PerRunNormals:
    """Stands in for a Generator in one flattened predictor call over several runs.

    ``standard_normal(size)`` is answered by drawing, from each run's own generator, the
    array that run's own call would draw (``size`` with the targets axis set to the run's
    target count) and concatenating them along that axis. The targets axis is the one
    whose length is the total target count; if that is ambiguous, :class:`_LayoutError`
    makes the caller fall back to one call per run (the same numbers).
    ``tests/test_closed_loop.py`` checks that a run's result does not depend on its batch.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], counts: Sequence[int]) -> None:
        self._rngs = list(rngs)
        self._counts = list(counts)
        self._total = sum(counts)

    def standard_normal(
        self, size: tuple[int, ...], dtype: type[np.floating] = np.float64
    ) -> npt.NDArray[np.floating]:
        axes = [i for i, n in enumerate(size) if n == self._total]
        if len(axes) != 1:
            raise _LayoutError(f"cannot find the targets axis of a draw of shape {size}")
        ax = axes[0]
        parts = []
        for rng, n in zip(self._rngs, self._counts, strict=True):
            shape = list(size)
            shape[ax] = n
            parts.append(rng.standard_normal(tuple(shape), dtype=dtype))
        return np.concatenate(parts, axis=ax)


def _check_rngs(rngs: Sequence[np.random.Generator], n_runs: int) -> list[np.random.Generator]:
    out = list(rngs)
    if len(out) != n_runs:
        raise ConfigError(f"need one numpy.random.Generator per run: {len(out)} for {n_runs}")
    return out


def plan_from_summaries(
    means: FloatArray,
    final_lo: FloatArray,
    final_hi: FloatArray,
    active: BoolArray,
    params: TrackerParams,
) -> tuple[FloatArray, FloatArray]:
    """The plan of :func:`trajectory.plan_trajectory` from per-prediction summaries.

    ``plan_trajectory`` frames every particle at ``t = H`` about the centre there; the
    largest ``|particle - centre|`` per axis is attained at the particles' minimum or
    maximum, and rounding is monotonic, so handing :func:`camera.required_altitude_m`
    just those extremes gives the same altitude, bit for bit, at a fraction of the cost.

    Parameters
    ----------
    means : ndarray, shape (G, T, S, 2)
        Expected positions (particle means) over the horizon (Fig. 2.2).
    final_lo, final_hi : ndarray, shape (G, T, 2)
        Per-axis minimum and maximum of each target's particles at ``t = H``.
    active : ndarray of bool, shape (G, T)
    params : TrackerParams

    Returns
    -------
    xy : ndarray, shape (G, S, 2)
        Bounding-rectangle centres of the active targets' expected positions (eq. 2.7).
    z : ndarray, shape (G,)
        Lowest altitude framing every active particle at ``t = H`` around the centre
        there, with the buffer, clamped to ``[z_min, z_max]``.
    """
    act = active[:, :, None, None]
    lo = np.where(act, means, np.inf).min(axis=1)
    hi = np.where(act, means, -np.inf).max(axis=1)
    xy = 0.5 * (lo + hi)  # bounding-rectangle centre per horizon point
    centre_h = xy[:, None, -1, :]  # (G, 1, 2)
    ext = np.concatenate([final_lo - centre_h, final_hi - centre_h], axis=1)  # (G, 2T, 2)
    ext = np.where(np.concatenate([active, active], axis=1)[:, :, None], ext, 0.0)
    z = required_altitude_m(ext, params.camera)
    alt = params.altitude
    return xy, np.clip(np.asarray(z, dtype=np.float64), alt.z_min_m, alt.z_max_m)


class TrackerBank:
    """One core :class:`Tracker` per run behind the batch interface (the reference path).

    Parameters
    ----------
    params : TrackerParams
    n_targets : int
    rngs : sequence of numpy.random.Generator
        One per run.
    """

    def __init__(
        self, params: TrackerParams, n_targets: int, rngs: Sequence[np.random.Generator]
    ) -> None:
        self.trackers = [Tracker(params, rng) for rng in rngs]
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
        Expected time between fixes; the stored trajectories of ``"fix"`` mode extend
        this far beyond the horizon.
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
        if not fix_interval_s > 0:
            raise ConfigError(f"fix_interval_s must be > 0, got {fix_interval_s!r}")
        self.params = params
        self._rngs = _check_rngs(rngs, len(rngs))
        n_b = len(self._rngs)
        self._n_b, self._n_t = n_b, n_targets
        self._prediction = prediction
        self.tables = build_mpc(params)
        self._qp = (
            [QpMpc(self.tables, params) for _ in range(n_b)] if params.mpc_mode == "qp" else None
        )
        hz = params.horizon
        self._k = hz.n_steps
        # stored trajectories cover t_pred + [0, H + E]: E = the fix interval, in whole steps
        extra = max(1, math.ceil(fix_interval_s / hz.dt_s - 1e-9))
        self._ext = HorizonParams(horizon_s=hz.dt_s * (self._k + extra), dt_s=hz.dt_s)
        self._est: list[list[TargetEstimate | None]] = [[None] * n_targets for _ in range(n_b)]
        self._new_fix = np.zeros(n_b, dtype=np.bool_)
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
        s_ext = self._ext.n_points
        # per run and target: particle means over the extended horizon, and the per-axis
        # extremes of the particles at the nodes that can be t + H before the next fix
        self._final_lo = np.zeros((n_b, n_targets, extra + 1, 2))
        self._final_hi = np.zeros((n_b, n_targets, extra + 1, 2))
        self._mean = np.zeros((n_b, n_targets, s_ext, 2))
        self._t_pred = np.full(n_b, np.nan)
        self._pred_active = np.zeros((n_b, n_targets), dtype=np.bool_)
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
        self._est_cog[run, target] = new.cog_rad if math.isfinite(new.cog_rad) else 0.0
        self._new_fix[run] = True

    def _active(self) -> BoolArray:
        """(B, T): has an estimate and is not rejected (the Tracker's active_ids)."""
        return self._known & ~self._rejected

    # ------------------------------------------------------------- prediction
    def _predict_runs(
        self, t_s: float, runs: list[int], active: BoolArray, horizon: HorizonParams
    ) -> tuple[npt.NDArray[np.float32], list[int]]:
        """Particles of the runs' active targets, flattened (sum T_b, P, S, 2), and T_b.

        The runs are flattened into one predictor call (runs x targets) whose draws come
        from :class:`_PerRunNormals`, i.e. exactly the numbers each run's own call would
        draw, so each run's particles come from its own generator alone; a single run, or
        draws of an unexpected layout, use one call per run (the same numbers).
        """
        idx = [np.flatnonzero(active[b]) for b in runs]
        known = [self._est[b][j] for b, ii in zip(runs, idx, strict=True) for j in ii]
        ests = [e for e in known if e is not None]
        counts = [len(ii) for ii in idx]
        n_p = self.params.estimator.n_particles
        if len(runs) > 1:
            draws = _PerRunNormals([self._rngs[b] for b in runs], counts)
            try:
                flat = predict_particles(stack_estimates(ests), t_s, horizon, n_p, draws)  # type: ignore[arg-type]
            except _LayoutError:
                pass
            else:
                return flat, counts
        parts = []
        start = 0
        for b, n in zip(runs, counts, strict=True):
            sub = stack_estimates(ests[start : start + n])
            parts.append(predict_particles(sub, t_s, horizon, n_p, self._rngs[b]))
            start += n
        return (parts[0] if len(parts) == 1 else np.concatenate(parts)), counts

    def _split(
        self, flat: npt.NDArray[np.float32], counts: list[int]
    ) -> list[npt.NDArray[np.float32]]:
        bounds = np.cumsum([0, *counts]).tolist()
        return [flat[bounds[i] : bounds[i + 1]] for i in range(len(counts))]

    def _plans_step_mode(self, t_s: float, runs: list[int], active: BoolArray) -> list[Plan]:
        """Fresh particles and plan per run, exactly as ``Tracker.step`` makes them."""
        p = self.params
        parts = self._split(*self._predict_runs(t_s, runs, active, p.horizon))
        return [
            plan_trajectory(part, np.ones(part.shape[0], dtype=bool), p.camera, p.altitude)
            for part in parts
        ]

    def _refresh_fix_mode(self, t_s: float, runs: list[int], active: BoolArray) -> None:
        """Draw and integrate new trajectories over the extended horizon for ``runs``."""
        flat, counts = self._predict_runs(t_s, runs, active, self._ext)
        if len(runs) == self._n_b and all(n == self._n_t for n in counts):
            # the common case, every run and every target: a view of the predictor's array
            part = flat.reshape(self._n_b, self._n_t, *flat.shape[1:])
            self._mean = expected_positions(part)
            tail = part[:, :, :, self._k :]  # the nodes that can be t + H before the next fix
            self._final_lo = tail.min(axis=2).astype(np.float64)
            self._final_hi = tail.max(axis=2).astype(np.float64)
        else:
            for b, part in zip(runs, self._split(flat, counts), strict=True):
                ii = np.flatnonzero(active[b])
                self._mean[b, ii] = expected_positions(part)
                tail = part[:, :, self._k :]
                self._final_lo[b, ii] = tail.min(axis=1)
                self._final_hi[b, ii] = tail.max(axis=1)
        self._t_pred[runs] = t_s
        self._pred_active[runs] = active[runs]
        self._new_fix[runs] = False

    def _plans_fix_mode(
        self, t_s: float, runs: list[int], active: BoolArray
    ) -> tuple[FloatArray, FloatArray]:
        """Plan (xy (R, S, 2), z (R,)) for ``runs`` from the stored trajectories.

        Re-predicts a run whose fix is new, whose active set changed (a rejection) or whose
        stored trajectories do not reach ``t + H``.
        """
        dt, k = self.params.horizon.dt_s, self._k
        r_arr = np.asarray(runs, dtype=np.intp)
        offs = np.rint((t_s - self._t_pred[r_arr]) / dt)
        stale = (
            self._new_fix[r_arr]
            | ~np.isfinite(offs)
            | (offs + k >= self._ext.n_points)
            | np.any(self._pred_active[r_arr] != active[r_arr], axis=1)
        )
        if np.any(stale):
            self._refresh_fix_mode(t_s, r_arr[stale].tolist(), active)
            offs[stale] = 0.0
        xy = np.empty((len(runs), k + 1, 2))
        z = np.empty(len(runs))
        m_runs = offs.astype(np.intp)
        for m in np.unique(m_runs).tolist():
            sel = np.flatnonzero(m_runs == m)
            if sel.size == self._n_b:  # every run at the same offset: views, no copies
                means = self._mean[:, :, m : m + k + 1]  # (B, T, S, 2)
                f_lo, f_hi = self._final_lo[:, :, m], self._final_hi[:, :, m]  # at t + H
                act = active
            else:
                rb = r_arr[sel]
                means = self._mean[rb, :, m : m + k + 1]
                f_lo, f_hi = self._final_lo[rb, :, m], self._final_hi[rb, :, m]
                act = active[rb]
            xy[sel], z[sel] = plan_from_summaries(means, f_lo, f_hi, act, self.params)
        return xy, z

    # -------------------------------------------------------------------- step
    def _hold_reference(self, hold_m: FloatArray) -> FloatArray:
        """``Tracker._hold_reference``: hover at ``hold_m`` (no active target)."""
        block = [hold_m[0], hold_m[1], hold_m[2], 0.0, 0.0]
        if not self.params.camera.gimbaled:
            block += [hold_m[0], hold_m[1]]
        return np.tile(np.asarray(block, dtype=np.float64), self._k)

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
        tau_t = p.vehicle.thrust_rate_per_s
        t_est = self._thrust_cmd + (self._thrust_est - self._thrust_cmd) * math.exp(
            -tau_t * elapsed_s
        )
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
        for b in np.flatnonzero(~has).tolist():
            if np.isnan(self._hold[b, 0]):
                self._hold[b] = x[b, 3:6]
            y_ref[b] = self._hold_reference(self._hold[b])
            z_plan[b] = self._hold[b, 2]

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
        # at the edge, or already beyond it: both count as "at the edge" (as Tracker)
        edge = np.asarray(at_edge(coords, rp.edge_fraction), dtype=np.bool_) | ~np.asarray(
            in_frame(coords), dtype=np.bool_
        )
        planned = np.zeros(self._n_b, dtype=np.bool_)
        planned[runs] = True
        cand = self._known & ~self._rejected & planned[:, None]
        threshold_m = (1.0 - rp.ceiling_fraction) * p.altitude.z_max_m
        near = (x[:, 5] >= threshold_m) & (z_plan >= threshold_m)
        dwell = np.where(near, self._near_ceiling_s + dt, 0.0)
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
                reason = decision.reason.replace(
                    f"target {decision.target_index} ", f"target {target_id(j)} ", 1
                )
                out.append((b, j, float(t_s), reason))
        return tuple(out)
