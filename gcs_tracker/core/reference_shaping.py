"""How the tracking cycle shapes a plan into a reference the vehicle can fly. (batch)

Three carried filters, each over ``B`` runs and each a function of the plans alone (never
of the vehicle's attitude), applied in this order by :class:`ReferenceShaper`:

1. :class:`PlanBlend`: the plan's centre, time-aligned with the previous step's, closes
   the gap to a new prediction with time constant ``BLEND_TAU_S`` (the plan jumps at
   every fix, by a metre or so at bike speeds, and would otherwise kick the vehicle at
   every fix);
2. :class:`core.altitude_ramp.AltitudeRamp`: the altitude over the horizon;
3. :class:`core.lead.LeanFeedForward`: the lean the plan needs (attitude reference, and
   the body-fixed camera's lead); for a body-fixed camera with ``bounded_lead``,
   :class:`core.bounded_lead.BoundedLead`, the same goal reached by a lead of bounded
   speed and acceleration.

For a body-fixed camera with the feed-forward on, the altitude (the ramp's goal) and the
centre are then those of the tilted frame at the lean the feed-forward will hold at
``t + H`` (:mod:`core.tilted_frame`) instead of the nadir frame's; a gimbaled camera's
plan is the nadir one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.altitude_ramp import AltitudeRamp
from gcs_tracker.core.bounded_lead import BoundedLead
from gcs_tracker.core.camera import required_altitude_m
from gcs_tracker.core.estimate_bank import EstimateBank
from gcs_tracker.core.lead import LeanFeedForward
from gcs_tracker.core.nominal_path import NominalPaths
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.prediction_store import PredictionStore
from gcs_tracker.core.tilted_frame import tilted_altitude_m, tilted_framing
from gcs_tracker.core.trajectory import Plan
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: time constant (s) with which the reference centre closes a jump of the plan
BLEND_TAU_S = 1.0
#: time constant (s) with which a body-fixed camera's aim follows the tilted frame's
AIM_TAU_S = 24.0


class PlanBlend:
    """The plan centres of ``B`` runs, blended into each new plan (module docstring).

    The emitted plan is ``xy(s) + delta exp(-s / tau)`` over the horizon ``s``, where
    ``delta`` is the gap between the previous emitted plan (at the current time) and the
    new one, shrunk by ``exp(-elapsed / tau)``: continuous from step to step, equal to
    the new plan once the gap has closed.

    Parameters
    ----------
    n_runs : int
    n_points : int
        ``S``, points per plan.
    dt_s : float
        Spacing of the points (s).
    """

    def __init__(self, n_runs: int, n_points: int, dt_s: float) -> None:
        self._dt_s = dt_s
        self._decay = np.exp(-np.arange(n_points) * dt_s / BLEND_TAU_S)  # exp(-s / tau)
        self._xy = np.full((n_runs, n_points, 2), np.nan)  # NaN: none carried
        self._t_s = np.full(n_runs, np.nan)

    def update(self, runs: npt.ArrayLike, t_s: float, xy_m: FloatArray) -> FloatArray:
        """The emitted plans (R, S, 2) of ``runs`` for their new plans ``xy_m`` (R, S, 2)."""
        idx = np.asarray(runs, dtype=np.intp)
        prev = self._xy[idx]
        elapsed_s = t_s - self._t_s[idx]
        elapsed_s = np.where(np.isnan(elapsed_s), 0.0, elapsed_s)
        n_pts = prev.shape[1]
        at = np.minimum(np.maximum(np.rint(elapsed_s / self._dt_s).astype(np.intp), 0), n_pts - 1)
        now_prev = prev[np.arange(idx.size), at]  # the previous plan at t_s
        gap = (now_prev - xy_m[:, 0, :]) * np.exp(-elapsed_s / BLEND_TAU_S)[:, None]
        gap = np.where(np.isnan(gap), 0.0, gap)  # nothing carried: the plan as is
        out: FloatArray = xy_m + gap[:, None, :] * self._decay[None, :, None]
        self._xy[idx], self._t_s[idx] = out, t_s
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the carried plans of ``runs``."""
        idx = np.asarray(runs, dtype=np.intp)
        self._xy[idx] = np.nan
        self._t_s[idx] = np.nan


class AimOffset:
    """The aim offsets (R, 2) of ``B`` runs, carried from step to step.

    Where the tilted frame should be aimed, relative to the plan's centre at ``t + H``
    (:func:`core.tilted_frame.tilted_framing`), moves with every new set of particle
    boxes; the carried offset closes the gap to each new one by
    ``1 - exp(-elapsed / AIM_TAU_S)``. The altitude is then planned for the carried aim
    (:func:`core.tilted_frame.tilted_altitude_m`), so the framing guarantee holds for
    the aim actually flown.
    """

    def __init__(self, n_runs: int) -> None:
        self._offset = np.full((n_runs, 2), np.nan)  # NaN: none carried
        self._t_s = np.full(n_runs, np.nan)

    def update(self, runs: npt.ArrayLike, t_s: float, target_m: FloatArray) -> FloatArray:
        """The carried offsets (R, 2) of ``runs`` moved towards ``target_m`` (R, 2)."""
        idx = np.asarray(runs, dtype=np.intp)
        prev = self._offset[idx]
        elapsed_s = t_s - self._t_s[idx]
        blend = -np.expm1(-np.nan_to_num(elapsed_s) / AIM_TAU_S)[:, None]
        out: FloatArray = np.where(np.isnan(prev), target_m, prev + (target_m - prev) * blend)
        self._offset[idx], self._t_s[idx] = out, t_s
        return out

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget the carried offsets of ``runs``."""
        idx = np.asarray(runs, dtype=np.intp)
        self._offset[idx] = np.nan
        self._t_s[idx] = np.nan


class ReferenceShaper:
    """The plan blend, altitude ramp and lean feed-forward of ``B`` runs (module docstring).

    Each is on when its flag in ``params`` is (``plan_blend``, ``altitude_ramp``,
    ``lean_feed_forward``); with ``nominal_centre`` the plan's centre is drawn over the
    targets' nominal paths (:mod:`core.nominal_path`, :meth:`summaries`).

    Parameters
    ----------
    params : TrackerParams
    n_runs : int
    store : PredictionStore, optional
        The runs' predictions (:meth:`summaries`; required with ``nominal_centre``).
    """

    def __init__(
        self, params: TrackerParams, n_runs: int, store: PredictionStore | None = None
    ) -> None:
        hz, p = params.horizon, params
        self._camera, self._altitude, self._horizon_s = p.camera, p.altitude, hz.horizon_s
        self._tilted = p.tilted_frame_plan and not p.camera.gimbaled
        self._store = store
        self.nominal: NominalPaths | None = None
        if p.nominal_centre and store is not None:
            speed = p.estimator.min_speed_m_s
            self.nominal = NominalPaths(n_runs, hz, store.n_offsets, speed)
        self._blend = PlanBlend(n_runs, hz.n_points, hz.dt_s) if p.plan_blend else None
        gimbaled = self._gimbaled = p.camera.gimbaled
        self._camera = p.camera
        self._ramp = AltitudeRamp(n_runs, hz, p.altitude, gimbaled) if p.altitude_ramp else None
        lead_type = BoundedLead if p.bounded_lead and not gimbaled else LeanFeedForward
        on = p.lean_feed_forward
        self._lead: LeanFeedForward | BoundedLead | None = None
        if on:
            self._lead = lead_type(n_runs, hz.n_points, hz.dt_s, p.vehicle)
        self._aim = AimOffset(n_runs)

    def summaries(
        self,
        t_s: float,
        runs: npt.NDArray[np.intp],
        active: BoolArray,
        estimates: EstimateBank,
        rngs: Sequence[np.random.Generator],
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`PredictionStore.summaries`, the means replaced by the nominal paths.

        With ``nominal_centre`` off, the store's summaries as they are.
        """
        if self._store is None:
            raise InputError("the reference shaper has no prediction store")
        means, lo, hi = self._store.summaries(t_s, runs, active, estimates, rngs)
        if self.nominal is not None:  # the centre over nominal paths, the altitude over particles
            means = self.nominal.centres(t_s, runs, active, estimates)
        return means, lo, hi

    def expected_at_h(self, run: int) -> FloatArray:
        """(T, 3, 2): :meth:`PredictionStore.at_h` with the mean the last plan used.

        The nominal path's point at ``t + H`` with ``nominal_centre``, else the particle mean.
        """
        if self._store is None:
            raise InputError("the reference shaper has no prediction store")
        rows = self._store.at_h(run)
        if self.nominal is not None:
            rows[:, 0] = self.nominal.at_h(run)
        return rows

    def shape(
        self,
        runs: npt.ArrayLike,
        t_s: float,
        plan: Plan,
        z_now_m: FloatArray,
        boxes: tuple[FloatArray, FloatArray, BoolArray] | None = None,
        xy_now_m: FloatArray | None = None,
    ) -> tuple[Plan, FloatArray | None]:
        """The shaped plan of ``runs`` and its lean profile (None without the feed-forward).

        With the feed-forward on, a body-fixed camera and ``boxes``, the altitude and the
        centre are planned in the tilted frame (:meth:`_shape_tilted`); otherwise the
        plan's altitude and centre are kept (the nadir frame).

        Parameters
        ----------
        runs : array_like of int, shape (R,)
        t_s : float
        plan : Plan
            The runs' plans (``xy_m`` (R, S, 2), ``z_m`` (R,)).
        z_now_m : ndarray, shape (R,)
            The vehicles' altitudes (where a new altitude ramp starts).
        boxes : (lo_m, hi_m, active), optional
            Per-axis extremes of each target's particles at ``t + H`` (R, T, 2) and the
            targets planned for (R, T).
        xy_now_m : ndarray, shape (R, 2), optional
            The vehicles' horizontal positions. With a gimbaled camera the ramp then
            descends no lower than the altitude whose nadir frame, centred on the vehicle
            rather than on the plan's centre, holds what the plan's frame holds: ``z~``
            plus the offset over the half-frame's slope (:func:`core.camera.required_altitude_m`
            of the offset), so the vehicle does not come down before it is over a plan
            that jumped (a rejection).
        """
        if self._blend is not None:
            plan = replace(plan, xy_m=self._blend.update(runs, t_s, plan.xy_m))
        if self._tilted and self._lead is not None and boxes is not None:
            return self._shape_tilted(runs, t_s, plan, z_now_m, boxes, self._lead)
        if self._ramp is not None:
            hold_m = None
            if xy_now_m is not None and self._gimbaled:
                offset_m = np.asarray(xy_now_m, dtype=np.float64) - plan.xy_m[:, 0, :]
                hold_m = plan.z_m + required_altitude_m(offset_m[:, None, :], self._camera)
            profile = self._ramp.profile(runs, t_s, plan.z_m, z_now_m, hold_m)
            plan = replace(plan, z_profile_m=profile)
        if self._lead is None:
            return plan, None
        z_m = plan.z_m if plan.z_profile_m is None else plan.z_profile_m[:, 0]
        return plan, self._lead.profile(runs, t_s, plan.xy_m, z_m)

    def _shape_tilted(
        self,
        runs: npt.ArrayLike,
        t_s: float,
        plan: Plan,
        z_now_m: FloatArray,
        boxes: tuple[FloatArray, FloatArray, BoolArray],
        lead: LeanFeedForward | BoundedLead,
    ) -> tuple[Plan, FloatArray]:
        """A body-fixed camera's plan framed in its tilted frame at the lean held at ``t + H``.

        The lean profile as for any camera (its rate limit from the altitude asked now, the
        ramp's start, which does not depend on the goal); then the lean the feed-forward
        will carry at ``t + H`` (:meth:`LeanFeedForward.ahead`) sets the tilted frame in
        which every box at ``t + H`` is framed: its aim (eq. 3 of :mod:`core.tilted_frame`),
        where the optical axis should meet the ground, is carried relative to the plan's
        centre at ``t + H`` (:class:`AimOffset`) and moves the plan's centre by that
        constant over the horizon (the camera rows track it, the vehicle stands ``z lean``
        ahead of it: :func:`core.trajectory.reference_vector`); the least altitude about
        the carried aim (eq. 4) replaces the nadir one (clamped: the ramp's goal).
        """
        alt = self._altitude
        ramp = self._ramp
        z_start = plan.z_m if ramp is None else ramp.start_m(runs, t_s, z_now_m)
        lean = lead.profile(runs, t_s, plan.xy_m, z_start)
        lean_h = lead.ahead(runs, self._horizon_s)
        lo, hi, active = boxes
        aim, _ = tilted_framing(lo, hi, active, lean_h, self._camera)  # eq. (3)
        centre_h = plan.xy_m[:, -1, :]
        offset = self._aim.update(runs, t_s, aim - centre_h)
        z_need = tilted_altitude_m(lo, hi, active, lean_h, centre_h + offset, self._camera)
        z = np.clip(z_need, alt.z_min_m, alt.z_max_m)
        xy = plan.xy_m + offset[:, None, :]
        plan = Plan(xy_m=xy, z_m=z, z_unclamped_m=z_need, frame_lean=lean_h)
        if self._ramp is not None:
            plan = replace(plan, z_profile_m=self._ramp.profile(runs, t_s, z, z_now_m))
        return plan, lean

    def reset(self, runs: npt.ArrayLike) -> None:
        """Forget what is carried for ``runs`` (a hover: the next plan starts afresh)."""
        for carried in (self._blend, self._ramp, self._lead, self._aim):
            if carried is not None:
                carried.reset(runs)
