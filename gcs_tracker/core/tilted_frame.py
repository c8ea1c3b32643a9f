"""The framing altitude and aim of a body-fixed camera held at a lean. (batch)

A body-fixed camera on a vehicle that leans into the group's motion (:mod:`core.lead`)
sees a tilted frame: longer along the track (its far half reaches further than a nadir
frame's), narrower across the track near the vehicle. This module plans for that frame
instead of the nadir footprint (docs/MODEL.md, "Trajectory and camera geometry").

Frame edges as planes (:mod:`core.camera`)
------------------------------------------
At the attitude ``(phi, theta)`` with body axes ``right``, ``forward``, ``down`` and
``t_u = (1 - b) tan(fov_h / 2)``, ``t_v = (1 - b) tan(fov_v / 2)``, a ground point ``p``
is inside the frame shrunk by the buffer ``b`` when, with ``r = p - vehicle``,
``|r . right| <= t_u (r . down)`` and ``|r . forward| <= t_v (r . down)`` (the exact
projection of :func:`core.camera.image_coords`). Each edge is a plane through the camera
with normal

    w_1 = right - t_u down,  w_2 = -right - t_u down,  w_3 = forward - t_v down,
    w_4 = -forward - t_v down,                      inside:  r . w_i <= 0  (i = 1..4)  (1)

Aim and altitude
----------------
The lean ``l`` is carried as tangents (:mod:`core.lead`): ``tan(theta) = l_y``,
``tan(phi) = l_x cos(theta)``, and the optical axis meets the ground at the aim
``a = vehicle_xy - z l`` (eq. 2.14-2.15, exact form). With the vehicle at ``(a + z l, z)``
(1) reads ``(p - a) . w_i,xy <= z k_i`` with ``k_i = (l, 1) . w_i``, and since
``(l, 1) = -down / (cos phi cos theta)``, ``k_i = t_i / (cos phi cos theta)`` (``t_u`` for
``i = 1, 2``, ``t_v`` for ``3, 4``): positive, so a point inside at one altitude stays
inside at every higher one with the same aim. Over boxes (each target's particles at
``t + H``, per-axis extremes) the worst point of plane ``i`` is the support

    M_i = max over boxes and corners of p . w_i,xy                                   (2)

(a linear function is largest at a corner). The aim gives both edges of a pair the same
slack, ``z k_i - M_i + a . w_i,xy`` (``k_1 = k_2``, ``k_3 = k_4``; ``w_1 - w_2 = 2 right``):

    a . right_xy = (M_1 - M_2) / 2,   a . forward_xy = (M_3 - M_4) / 2               (3)

a 2 x 2 system (determinant ``cos phi cos theta``) whose aim does not depend on the
altitude; at zero lean it is the centre of the boxes' bounding rectangle. The least
altitude that frames every box about that aim is

    z = max_i (M_i - a . w_i,xy) cos(phi) cos(theta) / t_i                           (4)

which at zero lean is the nadir footprint's (:func:`core.camera.required_altitude_m`).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import camera_axes
from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]


def lean_attitude_rad(lean: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Paper roll and pitch ``(phi, theta)`` of a lean given as tangents (..., 2).

    ``tan(theta) = l_y`` and ``tan(phi) = l_x cos(theta)``: the attitude whose exact frame
    centre lies ``z l`` behind the vehicle (:func:`core.camera.frame_centre_m`).
    """
    lv = np.asarray(lean, dtype=np.float64)
    theta = np.arctan(lv[..., 1])
    phi = np.arctan(lv[..., 0] * np.cos(theta))
    return phi, theta


def edge_planes(lean: npt.ArrayLike, camera: CameraParams) -> tuple[FloatArray, FloatArray]:
    """Horizontal parts of the frame's edge normals (1) and their ``k_i / z`` factors.

    Returns
    -------
    w_xy : ndarray, shape (..., 4, 2)
        ``w_i,xy`` for ``i = 1..4``.
    scale : ndarray, shape (..., 4)
        ``cos(phi) cos(theta) / t_i``: altitude per metre of ``M_i - a . w_i,xy`` (4).
    """
    phi, theta = lean_attitude_rad(lean)
    right, forward, down = camera_axes(phi, theta)  # (..., 3) each
    usable = 1.0 - camera.buffer
    t_u = usable * math.tan(camera.fov_h_rad / 2.0)
    t_v = usable * math.tan(camera.fov_v_rad / 2.0)
    w = np.stack(
        [right - t_u * down, -right - t_u * down, forward - t_v * down, -forward - t_v * down],
        axis=-2,
    )  # (..., 4, 3)
    tilt = (np.cos(phi) * np.cos(theta))[..., None]
    scale: FloatArray = tilt / np.array([t_u, t_u, t_v, t_v])
    out: FloatArray = w[..., :2]
    return out, scale


def box_support_m(
    lo_m: npt.ArrayLike, hi_m: npt.ArrayLike, active: npt.ArrayLike, w_xy: npt.ArrayLike
) -> FloatArray:
    """``M_i`` of (2): the largest ``p . w_i`` over the active boxes' corners. (batch)

    Parameters
    ----------
    lo_m, hi_m : array_like, shape (..., T, 2)
        Per-axis extremes of each target's box.
    active : array_like of bool, shape (..., T)
        At least one per batch element.
    w_xy : array_like, shape (..., 4, 2)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    lo = np.asarray(lo_m, dtype=np.float64)[..., :, None, :]  # (..., T, 1, 2)
    hi = np.asarray(hi_m, dtype=np.float64)[..., :, None, :]
    w = np.asarray(w_xy, dtype=np.float64)[..., None, :, :]  # (..., 1, 4, 2)
    per_box = np.maximum(lo * w, hi * w).sum(axis=-1)  # (..., T, 4): best corner per axis
    act = np.asarray(active, dtype=np.bool_)[..., None]
    out: FloatArray = np.where(act, per_box, -np.inf).max(axis=-2)
    return out


def tilted_altitude_m(
    lo_m: npt.ArrayLike,
    hi_m: npt.ArrayLike,
    active: npt.ArrayLike,
    lean: npt.ArrayLike,
    aim_m: npt.ArrayLike,
    camera: CameraParams,
) -> FloatArray:
    """Least altitude (4) at which the tilted frame aimed at ``aim_m`` holds every box. (batch)

    Shapes as :func:`tilted_framing`, with ``aim_m`` (..., 2) where the optical axis
    meets the ground; unclamped. The aim need not be the one of (3): the altitude frames
    every box about whichever aim is flown.
    """
    w_xy, scale = edge_planes(lean, camera)
    m = box_support_m(lo_m, hi_m, active, w_xy)  # (..., 4), eq. (2)
    aim = np.asarray(aim_m, dtype=np.float64)
    slack_need = m - np.einsum("...ij,...j->...i", w_xy, aim)  # M_i - a . w_i
    out: FloatArray = np.max(slack_need * scale, axis=-1)  # eq. (4)
    return out


def tilted_framing(
    lo_m: npt.ArrayLike,
    hi_m: npt.ArrayLike,
    active: npt.ArrayLike,
    lean: npt.ArrayLike,
    camera: CameraParams,
) -> tuple[FloatArray, FloatArray]:
    """Aim (3) and least altitude (4) of the tilted frame that holds every box. (batch)

    Parameters
    ----------
    lo_m, hi_m : array_like, shape (..., T, 2)
        Per-axis minimum and maximum of each target's particles (east, north).
    active : array_like of bool, shape (..., T)
        The boxes to frame; at least one per batch element.
    lean : array_like, shape (..., 2)
        The lean held (tangents, :mod:`core.lead`).
    camera : CameraParams
        Field of view and buffer (``gimbaled`` is not consulted: the frame is tilted).

    Returns
    -------
    aim_m : ndarray, shape (..., 2)
        Where the optical axis should meet the ground; the vehicle is at
        ``aim + z lean``.
    z_m : ndarray, shape (...)
        The least altitude (unclamped) at which the tilted frame about ``aim`` holds
        every active box inside the frame shrunk by the buffer.

    Raises
    ------
    InputError
        For malformed shapes or a batch element with no active box.
    """
    lo = np.asarray(lo_m, dtype=np.float64)
    hi = np.asarray(hi_m, dtype=np.float64)
    act = np.asarray(active, dtype=np.bool_)
    lv = np.asarray(lean, dtype=np.float64)
    if lo.shape != hi.shape or lo.shape != (*act.shape, 2) or lv.shape != (*act.shape[:-1], 2):
        raise InputError(
            f"need lo_m, hi_m (..., T, 2), active (..., T), lean (..., 2); got {lo.shape}, "
            f"{hi.shape}, {act.shape}, {lv.shape}"
        )
    if not np.all(np.any(act, axis=-1)):
        raise InputError("no active box to frame")
    w_xy, _ = edge_planes(lv, camera)
    m = box_support_m(lo, hi, act, w_xy)  # (..., 4), eq. (2)
    # eq. (3): rows right_xy = (w_1 - w_2) / 2 and forward_xy = (w_3 - w_4) / 2
    basis = 0.5 * (w_xy[..., 0::2, :] - w_xy[..., 1::2, :])  # (..., 2, 2)
    rhs = 0.5 * (m[..., 0::2] - m[..., 1::2])  # (..., 2)
    aim: FloatArray = np.asarray(np.linalg.solve(basis, rhs[..., None])[..., 0], np.float64)
    return aim, tilted_altitude_m(lo, hi, act, lv, aim, camera)
