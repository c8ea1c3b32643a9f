"""Camera geometry: exact projection of ground points for a tilted body-fixed camera.

Frame and rotation (docs/MODEL.md, introduction; docs/ARCHITECTURE.md, "Frames")
--------------------------------------------------------------------------------
Paper frame: x east, y north, z up, ground at z = 0, yaw held at 0. The attitude is
the aerospace ZYX (yaw-pitch-roll) Euler rotation in NED with yaw 0,
``R_nb = R_y(pitch) R_x(roll)``, with MAVLink ``roll = phi`` and ``pitch = -theta``.
Expressed in the paper frame the body axes are

    forward (body x) = (0, cos theta, -sin theta)
    right   (body y) = (cos phi, -sin theta sin phi, -cos theta sin phi)
    down    (body z) = (-sin phi, -sin theta cos phi, -cos theta cos phi)

so the thrust vector (-down) = (sin phi, sin theta cos phi, cos theta cos phi): positive
phi tilts it toward +x, positive theta toward +y, as in rows 7-8 of A.

The body-fixed camera looks along body z (down), its image ``u`` axis along body y
(east at zero tilt, the ``fov_h`` axis), its ``v`` axis along body x (north, the
``fov_v`` axis). For a ground point at offset ``r`` from the vehicle, with depth
``w = r . down``:

    u = (r . right) / (w tan(fov_h / 2)),   v = (r . forward) / (w tan(fov_v / 2))

and ``|u| <= 1, |v| <= 1`` is inside the frame. The frame centre on the ground is
``x - z tan(phi) / cos(theta), y - z tan(theta)``, which for small angles is eq. 2.14-2.15:
``x_cam = x - z phi``, ``y_cam = y - z theta``. A gimbaled camera is stabilised nadir:
``phi = theta = 0`` whatever the attitude.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: depth (m) below which a point counts as behind the camera / on its horizon
_MIN_DEPTH_M = 1e-9


def camera_axes(
    phi_rad: npt.ArrayLike, theta_rad: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Body right, forward and down axes in the paper frame, each of shape (..., 3).

    The image ``u`` axis is ``right``, ``v`` is ``forward``, the optical axis ``down``.
    """
    phi = np.asarray(phi_rad, dtype=np.float64)
    theta = np.asarray(theta_rad, dtype=np.float64)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    zero = np.zeros(np.broadcast_shapes(phi.shape, theta.shape))
    right = np.stack(np.broadcast_arrays(cp, -st * sp, -ct * sp), axis=-1)
    forward = np.stack(np.broadcast_arrays(zero, ct, -st), axis=-1)
    down = np.stack(np.broadcast_arrays(-sp, -st * cp, -ct * cp), axis=-1)
    return right, forward, down


def _attitude(
    phi_rad: npt.ArrayLike, theta_rad: npt.ArrayLike, camera: CameraParams
) -> tuple[FloatArray, FloatArray]:
    phi = np.asarray(phi_rad, dtype=np.float64)
    theta = np.asarray(theta_rad, dtype=np.float64)
    if camera.gimbaled:
        return np.zeros_like(phi), np.zeros_like(theta)  # stabilised: nadir
    return phi, theta


def image_coords(
    points_m: npt.ArrayLike,
    vehicle_pos_m: npt.ArrayLike,
    phi_rad: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
    camera: CameraParams,
) -> FloatArray:
    """Normalised image coordinates of ground points (exact projection). (batch)

    Parameters
    ----------
    points_m : array_like, shape (..., N, 2)
        Ground points (east, north), z = 0.
    vehicle_pos_m : array_like, shape (..., 3)
        Vehicle (camera) position (east, north, altitude above ground).
    phi_rad, theta_rad : array_like, shape (...)
        Paper roll and pitch (ignored for a gimbaled camera).
    camera : CameraParams

    Returns
    -------
    ndarray, shape (..., N, 2)
        ``(u, v)``; ``|u| <= 1 and |v| <= 1`` is inside the frame; ``+inf`` for points
        behind the camera or on its horizon.

    Examples
    --------
    >>> cam = CameraParams(gimbaled=True, fov_h_rad=math.pi / 2, fov_v_rad=math.pi / 2)
    >>> image_coords([[50.0, -25.0]], [0.0, 0.0, 100.0], 0.0, 0.0, cam).round(6).tolist()
    [[0.5, -0.25]]
    """
    pts = np.asarray(points_m, dtype=np.float64)
    veh = np.asarray(vehicle_pos_m, dtype=np.float64)
    if pts.ndim < 2 or pts.shape[-1] != 2:
        raise InputError(f"points_m must have shape (..., N, 2), got {pts.shape}")
    if veh.shape[-1:] != (3,):
        raise InputError(f"vehicle_pos_m must have shape (..., 3), got {veh.shape}")
    phi, theta = _attitude(phi_rad, theta_rad, camera)
    # the axes of camera_axes, one component at a time (..., 1); r = point - vehicle
    phi1, theta1 = phi[..., None], theta[..., None]
    sp, cp, st, ct = np.sin(phi1), np.cos(phi1), np.sin(theta1), np.cos(theta1)
    r0 = pts[..., 0] - veh[..., None, 0]
    r1 = pts[..., 1] - veh[..., None, 1]
    r2 = -veh[..., None, 2]
    zero = np.zeros(np.broadcast_shapes(phi1.shape, theta1.shape))
    # the dot products r . axis, summed in numpy's order for a last axis of 3
    depth = (r0 * -sp + r1 * (-st * cp)) + r2 * (-ct * cp)
    u = (r0 * cp + r1 * (-st * sp)) + r2 * (-ct * sp)
    v = (r0 * zero + r1 * ct) + r2 * -st
    front = depth > _MIN_DEPTH_M
    safe_depth = np.where(front, depth, 1.0)
    out: FloatArray = np.empty((*depth.shape, 2))
    out[..., 0] = np.where(front, u / (safe_depth * math.tan(camera.fov_h_rad / 2)), np.inf)
    out[..., 1] = np.where(front, v / (safe_depth * math.tan(camera.fov_v_rad / 2)), np.inf)
    return out


def in_frame(coords: npt.ArrayLike) -> BoolArray:
    """True where ``|u| <= 1 and |v| <= 1`` (the whole frame). Shape (..., N)."""
    c = np.asarray(coords, dtype=np.float64)
    out: BoolArray = np.all(np.abs(c) <= 1.0, axis=-1)
    return out


def inside_buffer(coords: npt.ArrayLike, buffer: float) -> BoolArray:
    """True where the point is inside the usable frame, shrunk by the buffer fraction."""
    c = np.asarray(coords, dtype=np.float64)
    out: BoolArray = np.all(np.abs(c) <= 1.0 - buffer, axis=-1)
    return out


def at_edge(coords: npt.ArrayLike, edge_fraction: float) -> BoolArray:
    """True where a point is in the frame but beyond ``edge_fraction`` of the half-frame.

    Points outside the frame are not "at the edge" (they are out; count them apart).
    """
    c = np.abs(np.asarray(coords, dtype=np.float64))
    out: BoolArray = np.all(c <= 1.0, axis=-1) & np.any(c > edge_fraction, axis=-1)
    return out


def edge_or_out(coords: npt.ArrayLike, edge_fraction: float) -> BoolArray:
    """True where a point is at the frame edge or already outside the frame. Shape (..., N).

    What rejection counts as "at the edge" (section 2.5): :func:`at_edge` or not
    :func:`in_frame` (points behind the camera included).
    """
    c = np.abs(np.asarray(coords, dtype=np.float64))
    inside = np.all(c <= 1.0, axis=-1)
    out: BoolArray = (inside & np.any(c > edge_fraction, axis=-1)) | ~inside
    return out


def footprint_corners(
    vehicle_pos_m: npt.ArrayLike,
    phi_rad: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
    camera: CameraParams,
) -> FloatArray:
    """Ground quadrilateral seen by the camera, corners (u, v) = (+,+), (-,+), (-,-), (+,-).

    Parameters
    ----------
    vehicle_pos_m : array_like, shape (..., 3)
    phi_rad, theta_rad : array_like, shape (...)
    camera : CameraParams

    Returns
    -------
    ndarray, shape (..., 4, 2)
        Corner points (east, north); ``nan`` for a corner ray that misses the ground.
    """
    veh = np.asarray(vehicle_pos_m, dtype=np.float64)
    phi, theta = _attitude(phi_rad, theta_rad, camera)
    right, forward, down = camera_axes(phi[..., None], theta[..., None])  # (..., 1, 3)
    su = np.array([1.0, -1.0, -1.0, 1.0])[:, None] * math.tan(camera.fov_h_rad / 2)
    sv = np.array([1.0, 1.0, -1.0, -1.0])[:, None] * math.tan(camera.fov_v_rad / 2)
    rays = su * right + sv * forward + down  # (..., 4, 3)
    dz = rays[..., 2]
    hits = dz < 0.0
    s = np.where(hits, -veh[..., None, 2] / np.where(hits, dz, -1.0), np.nan)
    out: FloatArray = veh[..., None, :2] + s[..., None] * rays[..., :2]
    return out


def frame_centre_m(
    vehicle_pos_m: npt.ArrayLike,
    phi_rad: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
    camera: CameraParams,
) -> FloatArray:
    """Ground point of the optical axis: ``(x - z tan(phi) / cos(theta), y - z tan(theta))``.

    The exact form of eq. 2.14-2.15 (module docstring); the vehicle's own ground point for
    a gimbaled camera. (batch)

    Parameters
    ----------
    vehicle_pos_m : array_like, shape (..., 3)
    phi_rad, theta_rad : array_like, shape (...)
    camera : CameraParams

    Returns
    -------
    ndarray, shape (..., 2)
    """
    veh = np.asarray(vehicle_pos_m, dtype=np.float64)
    phi, theta = _attitude(phi_rad, theta_rad, camera)
    z = veh[..., 2]
    out: FloatArray = np.stack(
        [veh[..., 0] - z * np.tan(phi) / np.cos(theta), veh[..., 1] - z * np.tan(theta)], axis=-1
    )
    return out


def required_altitude_m(offsets_m: npt.ArrayLike, camera: CameraParams) -> FloatArray:
    """Lowest nadir altitude that frames every offset with the buffer. (batch)

    ``z = max_i max(|dx_i| / ((1 - b) tan(h / 2)), |dy_i| / ((1 - b) tan(v / 2)))``
    (docs/MODEL.md, "Trajectory and camera geometry"; rectangular FOV).

    Parameters
    ----------
    offsets_m : array_like, shape (..., N, 2)
        Points relative to the frame centre (east, north).
    camera : CameraParams

    Returns
    -------
    ndarray, shape (...)
        Altitude in metres (0 for N = 0).
    """
    off = np.asarray(offsets_m, dtype=np.float64)
    if off.ndim < 2 or off.shape[-1] != 2:
        raise InputError(f"offsets_m must have shape (..., N, 2), got {off.shape}")
    usable = 1.0 - camera.buffer
    half = np.array([math.tan(camera.fov_h_rad / 2), math.tan(camera.fov_v_rad / 2)])
    need = np.abs(off) / (usable * half)  # (..., N, 2)
    out: FloatArray = np.max(need, axis=(-2, -1), initial=0.0)
    return out
