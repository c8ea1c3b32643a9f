"""The whole tracking cycle as one pure object (no clocks, no I/O: time enters as arguments).

One :meth:`Tracker.step` per control period ``horizon.dt_s``:

1. the controller's state ``x_k`` (eq. 2.9): ``phi``, ``theta``, position and velocity
   from the observation; ``T`` estimated by the model's first-order response
   (``Tdot = tau_T (T_d - T)``, eq. 2.11) to the thrust the controller commanded; the
   commanded angles ``phi_c``, ``theta_c`` from the controller's own memory;
2. the prediction of every active target (eq. 2.1-2.3), the bounding-rectangle plan
   and its altitude (eq. 2.7, Fig. 2.2), the stacked reference ``[Y~]`` (eq. 2.8);
3. the MPC (eq. 2.27 gain, or the box-constrained QP, by ``params.mpc_mode``) and
   :func:`gcs_tracker.core.mpc.apply_limits`;
4. rejection (section 2.5) with the edge flags from the camera model applied to the
   targets' latest positions at the current vehicle pose (a target counts once per step
   while it is beyond ``edge_fraction`` of the half-frame, outside the frame included);
5. the predicted in-frame share: the fraction of the active targets' particles at
   ``t + H`` inside a level camera frame at the planned centre and altitude there (below
   1 when the altitude is clamped at the ceiling).

Particles are regenerated (not resampled) with each new fix of a target (section 2.1),
not at every step: a target's new particles are drawn at the first step after its fix
and integrated once over ``H + E`` (``E = prediction_cache_s``, the longest fix interval
expected); the steps that follow slice that prediction: ``m`` steps later the horizon
``t + [0, dt, ..., H]`` is nodes ``m .. m + K`` of it. Only what the plan needs is kept
(:func:`particle_predictor.predict_summary`): the particle means over ``H + E`` and the
particles at the ``t + H`` of each later step. A target whose fix is older than ``E``
when its prediction runs out is re-predicted from its latest estimate. The offline
batch path (:mod:`gcs_tracker.sim.batch_tracker`) does the same, number for number.

With no active target the vehicle holds the position and altitude it had when the last
target went away (hover). ``step`` must be called every ``horizon.dt_s``: the rate
commands are integrated over that period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import edge_or_out, image_coords, in_frame, required_altitude_m
from gcs_tracker.core.mpc import (
    AttitudeCommand,
    QpMpc,
    apply_limits,
    build_mpc,
    mpc_gain_step,
    vertical_thrust,
)
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.particle_predictor import predict_summary
from gcs_tracker.core.rejection import RejectionDecision, RejectionState, update_rejection
from gcs_tracker.core.target_estimator import (
    TargetEstimate,
    new_estimate,
    stack_estimates,
    update_estimate,
)
from gcs_tracker.core.trajectory import Plan, hold_reference, reference_vector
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
from gcs_tracker.errors import ConfigError, InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: default length E of a stored prediction beyond the horizon: the longest fix interval
#: expected before a target is re-predicted from its latest estimate (1 Hz GPS, margin)
DEFAULT_PREDICTION_CACHE_S = 2.0


def prediction_offsets(cache_s: float, dt_s: float) -> int:
    """How many steps one prediction serves: offsets ``0 .. ceil(E / dt)``."""
    if not (cache_s > 0 and math.isfinite(cache_s)):
        raise ConfigError(f"prediction cache must be finite and > 0 s, got {cache_s!r}")
    return 1 + max(1, math.ceil(cache_s / dt_s - 1e-9))


def plan_from_summaries(
    means: FloatArray,
    final_lo: FloatArray,
    final_hi: FloatArray,
    active: BoolArray,
    params: TrackerParams,
) -> Plan:
    """:func:`trajectory.plan_trajectory` from prediction summaries, not particles. (batch)

    ``plan_trajectory`` frames every particle at ``t = H`` about the centre there; the
    largest ``|particle - centre|`` per axis is attained at the particles' minimum or
    maximum, and rounding is monotonic, so handing :func:`camera.required_altitude_m`
    just those extremes gives the same altitude, bit for bit, at a fraction of the cost.

    Parameters
    ----------
    means : ndarray, shape (..., T, S, 2)
        Expected positions (particle means) over the horizon (Fig. 2.2).
    final_lo, final_hi : ndarray, shape (..., T, 2)
        Per-axis minimum and maximum of each target's particles at ``t = H``.
    active : ndarray of bool, shape (..., T)
    params : TrackerParams

    Returns
    -------
    Plan
        ``xy_m`` (..., S, 2): bounding-rectangle centres of the active targets' expected
        positions (eq. 2.7); ``z_m`` (...): the lowest altitude framing every active
        particle at ``t = H`` around the centre there, with the buffer, clamped to
        ``[z_min, z_max]``; ``z_unclamped_m`` before the clamp.
    """
    act = active[..., None, None]
    lo = np.where(act, means, np.inf).min(axis=-3)
    hi = np.where(act, means, -np.inf).max(axis=-3)
    xy = 0.5 * (lo + hi)  # bounding-rectangle centre per horizon point (eq. 2.7)
    centre_h = xy[..., None, -1, :]  # (..., 1, 2)
    ext = np.concatenate([final_lo - centre_h, final_hi - centre_h], axis=-2)  # (..., 2T, 2)
    ext = np.where(np.concatenate([active, active], axis=-1)[..., None], ext, 0.0)
    z_need = np.asarray(required_altitude_m(ext, params.camera), dtype=np.float64)
    alt = params.altitude
    return Plan(xy_m=xy, z_m=np.clip(z_need, alt.z_min_m, alt.z_max_m), z_unclamped_m=z_need)


@dataclass(frozen=True)
class _Prediction:
    """One target's stored prediction (made at ``t_s``), what later plans slice."""

    t_s: float
    mean_m: FloatArray  # (K + n_offsets, 2) particle means from t_s on
    ends_m: npt.NDArray[np.float32]  # (n_offsets, P, 2) the particles at t_s + H + m dt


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
    """

    t_s: float
    pos_m: FloatArray
    vel_m_s: FloatArray
    phi_rad: float
    theta_rad: float


@dataclass(frozen=True)
class TrackerRejection:
    """A rejected target, by id (``decision.target_index`` indexes ``candidate_ids``)."""

    target_id: str
    t_s: float
    reason: str
    candidate_ids: tuple[str, ...]
    decision: RejectionDecision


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
        for ``E`` seconds (module docstring); set it to the longest fix interval expected.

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
        self._rng = rng
        self._n_offsets = prediction_offsets(prediction_cache_s, params.horizon.dt_s)
        self._predictions: dict[str, _Prediction] = {}
        self.tables = build_mpc(params)
        self._qp = QpMpc(self.tables, params) if params.mpc_mode == "qp" else None
        self._estimates: dict[str, TargetEstimate] = {}
        self._stale: set[str] = set()
        self._edge_counts: dict[str, int] = {}
        self._rejected: dict[str, TrackerRejection] = {}
        self._near_ceiling_s = 0.0
        self._phi_c = 0.0
        self._theta_c = 0.0
        self._thrust_est = 0.0  # model T at the last step
        self._thrust_cmd = 0.0  # model-frame T_d held since the last step
        self._last_t_s: float | None = None
        self._hold_m: FloatArray | None = None
        self.n_bad_fixes = 0
        self.n_bad_observations = 0

    # ----------------------------------------------------------------- targets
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
        try:
            if not isinstance(target_id, str) or not target_id:
                raise InputError(f"target_id must be a non-empty string, got {target_id!r}")
            p = _finite_vec(pos_m, 2, f"fix position of {target_id}")
            est = self._estimates.get(target_id)
            est_p = self.params.estimator
            if est is None:
                if not math.isfinite(t_s):
                    raise InputError(f"fix time of {target_id} must be finite, got {t_s!r}")
                new = new_estimate(t_s, p, speed_m_s, cog_rad, est_p)
            else:
                new = update_estimate(est, t_s, p, speed_m_s, cog_rad, est_p)
        except InputError:
            self.n_bad_fixes += 1
            raise
        self._estimates[target_id] = new
        self._predictions.pop(target_id, None)  # regenerated at the next step (section 2.1)
        self._edge_counts.setdefault(target_id, 0)
        self._stale.discard(target_id)

    def _known(self, target_id: str) -> None:
        if target_id not in self._estimates:
            raise InputError(f"unknown target {target_id!r}")

    def mark_stale(self, target_id: str) -> None:
        """Stop planning for a target (no recent fixes); a new fix reactivates it."""
        self._known(target_id)
        self._stale.add(target_id)

    def drop(self, target_id: str) -> None:
        """Forget a target entirely (a rejected id stays rejected for the session)."""
        self._known(target_id)
        del self._estimates[target_id]
        self._predictions.pop(target_id, None)
        self._stale.discard(target_id)
        self._edge_counts.pop(target_id, None)

    @property
    def estimates(self) -> dict[str, TargetEstimate]:
        """A copy of the current estimates by id."""
        return dict(self._estimates)

    @property
    def edge_counts(self) -> dict[str, int]:
        """Steps each tracked target has spent at (or beyond) the frame edge (section 2.5)."""
        return dict(self._edge_counts)

    def active_ids(self) -> tuple[str, ...]:
        """Tracked, not stale, not rejected, sorted."""
        return tuple(
            sorted(i for i in self._estimates if i not in self._stale and i not in self._rejected)
        )

    # -------------------------------------------------------------------- step
    def _observation_state(self, obs: VehicleObservation) -> FloatArray:
        pos = _finite_vec(obs.pos_m, 3, "vehicle position")
        vel = _finite_vec(obs.vel_m_s, 3, "vehicle velocity")
        if not (
            math.isfinite(obs.t_s) and math.isfinite(obs.phi_rad) and math.isfinite(obs.theta_rad)
        ):
            raise InputError(f"vehicle observation has non-finite time or attitude: {obs!r}")
        if self._last_t_s is not None and obs.t_s < self._last_t_s:
            raise InputError(
                f"vehicle observation at t={obs.t_s} s is older than the last ({self._last_t_s} s)"
            )
        elapsed_s = self.params.horizon.dt_s if self._last_t_s is None else obs.t_s - self._last_t_s
        # eq. 2.11 row 3 integrated over the elapsed time with the held command
        t_est = thrust_response(self._thrust_est, self._thrust_cmd, elapsed_s, self.params.vehicle)
        x = np.empty(NX)
        x[PHI], x[THETA], x[THRUST] = obs.phi_rad, obs.theta_rad, t_est
        x[3:6], x[6:9] = pos, vel
        x[PHI_C], x[THETA_C] = self._phi_c, self._theta_c
        return x

    def step(self, obs: VehicleObservation) -> TrackerOutput:
        """One control cycle; raises :class:`InputError` for a bad observation (state unchanged)."""
        try:
            x_k = self._observation_state(obs)
        except InputError:
            self.n_bad_observations += 1
            raise
        p = self.params
        ids = self.active_ids()
        plan: Plan | None = None
        share = math.nan
        if ids:
            self._hold_m = None
            plan, ends = self._plan(ids, obs.t_s)
            y_ref = np.asarray(reference_vector(plan, p.camera, p.horizon), dtype=np.float64)
            z_plan = float(np.asarray(plan.z_m))
            share = self._predicted_share(ends, plan)
        else:
            if self._hold_m is None:
                self._hold_m = x_k[3:6].copy()
            y_ref = hold_reference(self._hold_m, p.camera, p.horizon)
            z_plan = float(self._hold_m[2])
            self._near_ceiling_s = 0.0  # no plan, no rejection dwell
        z_now = float(x_k[5])
        if self._qp is not None:
            u = self._qp.solve(x_k, y_ref, z_now)
        else:
            u = mpc_gain_step(self.tables, x_k, y_ref, z_now)
        lim = apply_limits(u, self._phi_c, self._theta_c, p.horizon.dt_s, p.vehicle)
        cmd = AttitudeCommand(float(lim.phi_rad), float(lim.theta_rad), float(lim.thrust))
        # controller memory (eq. 2.12 integrated, after the limits: no wind-up)
        self._phi_c, self._theta_c = cmd.phi_rad, cmd.theta_rad
        self._thrust_est = float(x_k[THRUST])
        self._thrust_cmd = float(vertical_thrust(cmd))
        self._last_t_s = obs.t_s
        new_rejections = self._update_rejection(obs, z_plan) if plan is not None else ()
        return TrackerOutput(
            t_s=obs.t_s,
            command=cmd,
            u_raw=np.asarray(u, dtype=np.float64),
            x_k=x_k,
            plan=plan,
            reference=y_ref,
            z_plan_m=z_plan,
            band=band_index(z_now, self.tables.edges),
            hovering=plan is None,
            active_ids=self.active_ids(),
            stale_ids=tuple(sorted(self._stale)),
            rejected=tuple(self._rejected.values()),
            rejections=new_rejections,
            predicted_in_frame=share,
        )

    def _plan(self, ids: tuple[str, ...], t_s: float) -> tuple[Plan, npt.NDArray[np.float32]]:
        """The plan for ``ids`` at ``t_s`` from their stored predictions (made if missing).

        Returns the plan and the active targets' particles at ``t_s + H``, (T, P, 2).
        """
        hz = self.params.horizon
        k, n_off = hz.n_steps, self._n_offsets
        offs: dict[str, int] = {}
        need = []
        for i in ids:
            pred = self._predictions.get(i)
            m = math.nan if pred is None else float(np.rint((t_s - pred.t_s) / hz.dt_s))
            if not 0 <= m < n_off:  # no prediction, or it does not reach t + H
                need.append(i)
            else:
                offs[i] = int(m)
        if need:
            summary = predict_summary(
                stack_estimates([self._estimates[i] for i in need]),
                t_s,
                hz,
                self.params.estimator.n_particles,
                self._rng,
                n_offsets=n_off,
            )
            ends = summary.endpoints_m  # (N, P, n_off, 2)
            for n, i in enumerate(need):
                self._predictions[i] = _Prediction(
                    t_s, summary.mean_m[n], np.ascontiguousarray(ends[n].swapaxes(0, 1))
                )
                offs[i] = 0
        preds = [self._predictions[i] for i in ids]
        means = np.stack(
            [q.mean_m[offs[i] : offs[i] + k + 1] for i, q in zip(ids, preds, strict=True)]
        )
        ends_now = np.stack([q.ends_m[offs[i]] for i, q in zip(ids, preds, strict=True)])
        f_lo = ends_now.min(axis=1).astype(np.float64)  # (T, 2) per-axis extremes at t + H
        f_hi = ends_now.max(axis=1).astype(np.float64)
        batch = plan_from_summaries(
            means[None], f_lo[None], f_hi[None], np.ones((1, len(ids)), dtype=np.bool_), self.params
        )
        z_need = np.asarray(batch.z_unclamped_m)[0]
        plan = Plan(xy_m=batch.xy_m[0], z_m=np.asarray(batch.z_m)[0], z_unclamped_m=z_need)
        return plan, ends_now

    def _predicted_share(self, ends: npt.NDArray[np.float32], plan: Plan) -> float:
        """Share of the particles at ``t + H`` (all targets) in a level frame on the plan there."""
        pts = np.asarray(ends, dtype=np.float64).reshape(-1, 2)  # (T*P, 2)
        xy = np.asarray(plan.xy_m, dtype=np.float64)[-1]
        veh = np.array([xy[0], xy[1], float(np.asarray(plan.z_m))])
        coords = image_coords(pts, veh, 0.0, 0.0, self.params.camera)
        return float(np.mean(in_frame(coords)))

    def _update_rejection(
        self, obs: VehicleObservation, z_plan_m: float
    ) -> tuple[TrackerRejection, ...]:
        p = self.params
        cand = tuple(sorted(i for i in self._estimates if i not in self._rejected))
        if not cand:
            return ()
        ests = [self._estimates[i] for i in cand]
        pos = np.array([e.pos_m for e in ests], dtype=np.float64).reshape(len(cand), 2)
        cog = np.array([e.cog_rad for e in ests], dtype=np.float64)  # 0 rad while unknown
        active = np.array([i not in self._stale for i in cand], dtype=bool)
        coords = image_coords(
            pos, np.asarray(obs.pos_m, dtype=np.float64), obs.phi_rad, obs.theta_rad, p.camera
        )
        edge = edge_or_out(coords, p.rejection.edge_fraction)  # section 2.5
        state = RejectionState(
            self._near_ceiling_s,
            np.array([self._edge_counts[i] for i in cand], dtype=np.int64),
            np.zeros(len(cand), dtype=bool),
        )
        state, decision = update_rejection(
            state,
            obs.t_s,
            p.horizon.dt_s,
            float(obs.pos_m[2]),
            z_plan_m,
            p.altitude.z_max_m,
            edge,
            pos,
            cog,
            p.rejection,
            active,
        )
        self._near_ceiling_s = state.near_ceiling_s
        for i, n in zip(cand, state.edge_counts, strict=True):
            self._edge_counts[i] = int(n)
        if decision is None:
            return ()
        tid = cand[decision.target_index]
        rej = TrackerRejection(
            target_id=tid,
            t_s=obs.t_s,
            reason=decision.reason_for(tid),
            candidate_ids=cand,
            decision=decision,
        )
        self._rejected[tid] = rej
        return (rej,)
