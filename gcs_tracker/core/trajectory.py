"""Desired vehicle trajectory over the horizon (eq. 2.7-2.8, Fig. 2.2).

Per horizon point ``t = 0, dt, ..., H`` (eq. 2.7) the desired ``(x~, y~)`` is the centre
of the bounding rectangle of the active targets' expected positions (particle means,
Fig. 2.2). The desired altitude ``z~`` is one constant over the horizon: the lowest
altitude at which a nadir footprint centred on ``(x~, y~)(H)`` holds every particle of
every active target at ``t = H`` inside the frame shrunk by the buffer, clamped to
``[z_min, z_max]`` (section 2.2; docs/MODEL.md, "Trajectory and camera geometry"). This is
the plan of a gimbaled (nadir) camera, and by default of a body-fixed one too. With
``TrackerParams.tilted_frame_plan`` (off by default) a body-fixed camera's altitude and
centre are re-planned in its tilted frame at the lean it will hold
(:mod:`core.reference_shaping`, :mod:`core.tilted_frame`), with the same guarantee in that
frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import image_coords, in_frame, required_altitude_m
from gcs_tracker.core.params import AltitudeParams, CameraParams, HorizonParams
from gcs_tracker.core.tilted_frame import lean_attitude_rad
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]

#: outputs per horizon step in [Y~]: x, y, z, phi, theta (+ x_cam, y_cam if body-fixed)
NY_GIMBALED = 5
NY_FIXED = 7


@dataclass(frozen=True)
class Plan:
    """The desired trajectory.

    Attributes
    ----------
    xy_m : ndarray, shape (..., S, 2)
        Bounding-rectangle centres (east, north) at ``t_now + [0, dt, ..., H]``.
    z_m : ndarray, shape (...)
        The constant desired altitude, clamped to the allowed range.
    z_unclamped_m : ndarray, shape (...), or None
        The altitude the targets need before clamping (None when not computed).
    z_profile_m : ndarray, shape (..., S), or None
        The altitude to fly at each point (:mod:`core.altitude_ramp`), reaching ``z_m``
        at ``t + H`` unless above it; None: ``z_m`` over the whole horizon.
    frame_lean : ndarray, shape (..., 2), or None
        The lean (tangents) of the tilted frame the altitude and centre were planned in
        (a body-fixed camera, :mod:`core.tilted_frame`): the optical axis meets the
        ground at ``xy_m`` at ``t + H``; None: a nadir frame centred there.
    """

    xy_m: FloatArray
    z_m: FloatArray
    z_unclamped_m: FloatArray | None = None
    z_profile_m: FloatArray | None = None
    frame_lean: FloatArray | None = None


def plan_trajectory(
    expected_m: npt.ArrayLike,
    final_lo_m: npt.ArrayLike,
    final_hi_m: npt.ArrayLike,
    active: npt.ArrayLike,
    camera: CameraParams,
    altitude: AltitudeParams,
) -> Plan:
    """Bounding-rectangle centres (eq. 2.7) and the constant framing altitude. (batch)

    The altitude frames every active particle at ``t = H`` about the centre there. The
    largest ``|particle - centre|`` per axis is attained at the particles' per-axis
    minimum or maximum, and rounding is monotonic, so the extremes alone give the same
    altitude as every particle (``tests/plan_reference.py`` checks this on particles).

    Parameters
    ----------
    expected_m : array_like, shape (..., T, S, 2)
        Expected positions (particle means) at ``t_now + [0, dt, ..., H]`` (Fig. 2.2).
    final_lo_m, final_hi_m : array_like, shape (..., T, 2)
        Per-axis minimum and maximum of each target's particles at ``t = H``.
    active : array_like of bool, shape (..., T)
        Targets planned for (not rejected, not stale); at least one per batch element.
    camera : CameraParams
        Field of view and buffer.
    altitude : AltitudeParams
        ``z_min`` and ``z_max``.

    Returns
    -------
    Plan
        ``xy_m`` (..., S, 2), ``z_m`` (...) clamped to ``[z_min, z_max]`` and
        ``z_unclamped_m`` (...) before the clamp.

    Raises
    ------
    InputError
        For malformed shapes or when a batch element has no active target.
    """
    means = np.asarray(expected_m, dtype=np.float64)
    lo_h = np.asarray(final_lo_m, dtype=np.float64)
    hi_h = np.asarray(final_hi_m, dtype=np.float64)
    act = np.asarray(active, dtype=np.bool_)
    if means.ndim < 3 or means.shape[-1] != 2 or act.shape != means.shape[:-2]:
        raise InputError(
            f"expected_m must be (..., T, S, 2) with active (..., T), got {means.shape}, "
            f"{act.shape}"
        )
    if lo_h.shape != (*act.shape, 2) or hi_h.shape != lo_h.shape:
        raise InputError(f"final_lo_m and final_hi_m must have shape {(*act.shape, 2)}")
    if not np.all(np.any(act, axis=-1)):
        raise InputError("no active target to plan for")
    mask = act[..., None, None]
    lo = np.where(mask, means, np.inf).min(axis=-3)
    hi = np.where(mask, means, -np.inf).max(axis=-3)
    xy = 0.5 * (lo + hi)  # eq. 2.7: bounding-rectangle centre per horizon point
    centre_h = xy[..., None, -1, :]  # (..., 1, 2): the centre at t = H
    ext = np.concatenate([lo_h - centre_h, hi_h - centre_h], axis=-2)  # (..., 2T, 2)
    ext = np.where(np.concatenate([act, act], axis=-1)[..., None], ext, 0.0)
    z_need = np.asarray(required_altitude_m(ext, camera), dtype=np.float64)
    z = np.minimum(np.maximum(z_need, altitude.z_min_m), altitude.z_max_m)  # np.clip, faster
    return Plan(xy_m=xy, z_m=z, z_unclamped_m=z_need)


def predicted_share(
    particles_h_m: npt.ArrayLike, active: npt.ArrayLike, plan: Plan, camera: CameraParams
) -> FloatArray:
    """Share of the active targets' particles at ``t + H`` that the plan frames. (batch)

    The frame is that of a level camera at the plan's centre and altitude at ``t + H``
    or, for a plan with a ``frame_lean``, the body-fixed camera's tilted frame at that
    lean aimed at the centre (the vehicle ``z_m frame_lean`` ahead of it); below 1 when
    the altitude is clamped at the ceiling.

    Parameters
    ----------
    particles_h_m : array_like, shape (R, T, P, 2)
        Every particle at ``t + H``.
    active : array_like of bool, shape (R, T)
        The targets planned for (at least one per row).
    plan : Plan
        ``xy_m`` (R, S, 2) and ``z_m`` (R,).
    camera : CameraParams

    Returns
    -------
    ndarray, shape (R,)
    """
    pts = np.asarray(particles_h_m, dtype=np.float64)
    n_r, n_t, n_p = pts.shape[:3]
    z = np.asarray(plan.z_m, dtype=np.float64)
    veh = np.column_stack([np.asarray(plan.xy_m)[:, -1], z])
    phi = theta = np.zeros(n_r)
    if plan.frame_lean is not None:
        lean = np.asarray(plan.frame_lean, dtype=np.float64)
        veh[:, :2] += z[:, None] * lean  # the optical axis meets the ground at the centre
        phi, theta = lean_attitude_rad(lean)
    inside = in_frame(image_coords(pts.reshape(n_r, n_t * n_p, 2), veh, phi, theta, camera))
    mask = np.repeat(np.asarray(active, dtype=np.bool_), n_p, axis=1)  # (R, T*P)
    out: FloatArray = (inside & mask).sum(axis=1) / mask.sum(axis=1)
    return out


def reference_vector(
    plan: Plan,
    camera: CameraParams,
    horizon: HorizonParams,
    lean: npt.ArrayLike | None = None,
) -> FloatArray:
    """The stacked reference ``[Y~]`` of eq. 2.8 for horizon steps 1..K. (batch)

    Per step ``[x~, y~, z~, 0, 0]`` (gimbaled) or ``[x~, y~, z~, 0, 0, x~, y~]``
    (body-fixed: the camera centre should also sit on ``(x~, y~)``); the zeros are the
    desired roll and pitch; ``z~`` is the plan's altitude profile where it has one. With
    a ``lean`` profile (:mod:`core.lead`) the desired roll
    and pitch are the lean, and a body-fixed camera's vehicle reference stands
    ``z~ lean`` ahead of ``(x~, y~)``, where its tilted frame centre lands on
    ``(x~, y~)`` (the camera rows keep ``(x~, y~)``).

    Parameters
    ----------
    plan : Plan
        ``xy_m`` (..., K + 1, 2) and ``z_m`` (...) or ``z_profile_m`` (..., K + 1).
    camera : CameraParams
    horizon : HorizonParams
    lean : array_like, shape (..., K + 1, 2), optional
        Roll and pitch to hold at each point (tangents of the angles); None: level.

    Returns
    -------
    ndarray, shape (..., K * ny)
    """
    xy = plan.xy_m
    n_k = horizon.n_steps
    if xy.shape[-2:] != (n_k + 1, 2):
        raise InputError(f"plan.xy_m must end in ({n_k + 1}, 2), got {xy.shape}")
    steps = xy[..., 1:, :]  # steps 1..K
    if plan.z_profile_m is None:
        z_pts = np.asarray(plan.z_m, dtype=np.float64)[..., None, None]
    else:
        z_pts = np.asarray(plan.z_profile_m, dtype=np.float64)[..., 1:, None]
    z = np.broadcast_to(z_pts, (*steps.shape[:-1], 1))
    if lean is None:
        att = np.zeros((*steps.shape[:-1], 2))
        veh = steps
    else:
        lean_a = np.asarray(lean, dtype=np.float64)
        if lean_a.shape != xy.shape:
            raise InputError(f"lean must have the plan's shape {xy.shape}, got {lean_a.shape}")
        att = lean_a[..., 1:, :]
        veh = steps if camera.gimbaled else steps + z * att  # frame centre on (x~, y~)
    parts = [veh, z, att] if camera.gimbaled else [veh, z, att, steps]
    block = np.concatenate(parts, axis=-1)  # (..., K, ny)
    out: FloatArray = block.reshape((*block.shape[:-2], -1))
    return out


def hold_reference(
    hold_m: npt.ArrayLike, camera: CameraParams, horizon: HorizonParams
) -> FloatArray:
    """``[Y~]`` (eq. 2.8) that hovers at ``hold_m`` over the whole horizon. (batch)

    The reference with no active target: per step ``[x, y, z, 0, 0]`` (gimbaled) or
    ``[x, y, z, 0, 0, x, y]`` (body-fixed), i.e. :func:`reference_vector` of a plan that
    stays at ``hold_m``.

    Parameters
    ----------
    hold_m : array_like, shape (..., 3)
        Position to hold (east, north, altitude).
    camera : CameraParams
    horizon : HorizonParams

    Returns
    -------
    ndarray, shape (..., K * ny)
    """
    hold = np.asarray(hold_m, dtype=np.float64)
    if hold.shape[-1:] != (3,):
        raise InputError(f"hold_m must have shape (..., 3), got {hold.shape}")
    xy = np.broadcast_to(hold[..., None, :2], (*hold.shape[:-1], horizon.n_steps + 1, 2))
    return reference_vector(Plan(xy_m=xy, z_m=hold[..., 2]), camera, horizon)
