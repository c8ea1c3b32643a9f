"""The best flight time any framing rule could give: an oracle that frames the truth.

Normalised flight time (:mod:`gcs_tracker.sim.metrics`) is hover thrust over the time
mean of the truth model's thrust. Along a given vehicle path the truth model
(:mod:`sim_vehicle.dynamics`) fixes that thrust: its velocity equation

    dv/dt = thrust01 TW g n + g_down - D v

solved for the thrust vector gives ``thrust01 = |a + D v + g e_up| / (TW g)``
(:func:`path_thrust01`), with ``D = diag(c_d, c_d, c_dz)`` from :class:`HexParams`.

The oracle path (:func:`oracle_path`) is the least one a nadir frame allows: over the
centre of the true targets' bounding rectangle, at the lowest altitude whose frame holds
every true target (:func:`core.camera.required_altitude_m`, clamped to the allowed
range), starting where the sessions start (``start_alt_m``) and climbing at most
``climb_m_s`` until it meets that altitude. ``lead_s`` frames the truth ``lead_s``
ahead instead (what a rule that must frame ``t + H`` ahead of time needs); past the last
sample the truth is extrapolated at its last velocity. A body-fixed camera's oracle
(:func:`fixed_camera_oracle_path`) holds the lean drag at the group's speed needs
(:func:`steady_attitude_rad`) and flies at the least altitude whose tilted frame holds
every true target (:func:`tilted_frame_altitude_m`, a linear programme).

:func:`ramped_altitude_m` replays the tracker's altitude ramp over a recorded plan (the
altitude today's rule asks). :func:`thrust_budget` splits a flown session's mean thrust
into what the physics of its own path asks (lean from drag at its speed, the climb) and
the rest.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.ndimage import uniform_filter1d
from scipy.optimize import linprog

from gcs_tracker.core.altitude_ramp import AltitudeRamp
from gcs_tracker.core.camera import camera_axes, required_altitude_m
from gcs_tracker.core.params import AltitudeParams, CameraParams, HorizonParams
from gcs_tracker.errors import InputError
from gcs_tracker.sim.metrics import time_average
from sim_vehicle.dynamics import HexParams

FloatArray = npt.NDArray[np.float64]

#: the oracle's largest climb rate (m/s) from the start altitude to the framing altitude
CLIMB_M_S = 5.0
#: the window (s) over which the oracle's velocity is averaged before differentiating it
#: (the truth is piecewise linear between 1 s fixes: its acceleration is a train of kicks)
SMOOTH_S = 1.0


def path_thrust01(
    t_s: npt.ArrayLike,
    pos_m: npt.ArrayLike,
    hex_params: HexParams,
    smooth_s: float = 0.0,
    with_acceleration: bool = True,
) -> FloatArray:
    """The truth model's normalised thrust that flies the path ``pos_m``. (batch)

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Uniform sample times.
    pos_m : array_like, shape (..., n, 3)
        ENU path (z = altitude).
    hex_params : HexParams
        Drag, thrust-to-weight and gravity of the truth model.
    smooth_s : float
        Moving-average window (s) of the velocity before it is differentiated (0: none).
    with_acceleration : bool
        False: the steady thrust of each sample's velocity (``a = 0``).

    Returns
    -------
    ndarray, shape (..., n)
    """
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(pos_m, dtype=np.float64)
    if t.ndim != 1 or t.size < 3 or p.shape[-2:] != (t.size, 3):
        raise InputError(f"need t_s (n >= 3,) and pos_m (..., n, 3); got {t.shape}, {p.shape}")
    dt = float(t[1] - t[0])
    if not (dt > 0 and np.allclose(np.diff(t), dt)):
        raise InputError("t_s must be uniform and increasing")
    v = np.gradient(p, dt, axis=-2)
    width = round(smooth_s / dt)
    if width > 1:
        v = uniform_filter1d(v, width, axis=-2, mode="nearest")
    a = np.gradient(v, dt, axis=-2) if with_acceleration else np.zeros_like(v)
    g = hex_params.g_m_s2
    drag = np.array([hex_params.c_d_per_s, hex_params.c_d_per_s, hex_params.c_dz_per_s])
    force = a + drag * v + np.array([0.0, 0.0, g])
    out: FloatArray = np.linalg.norm(force, axis=-1) / (hex_params.thrust_to_weight * g)
    return out


def flight_time_pct(
    t_s: npt.ArrayLike, thrust01: npt.ArrayLike, hex_params: HexParams
) -> FloatArray:
    """Normalised flight time (%): hover thrust over the time-mean thrust, as the metric."""
    out: FloatArray = 100.0 * hex_params.hover_thrust01 / time_average(thrust01, t_s)
    return out


def _truth_at(t_s: FloatArray, truth_m: FloatArray, lead_s: float) -> FloatArray:
    """The truth ``lead_s`` later, (..., n, T, 2); extrapolated at the last velocity."""
    if lead_s == 0.0:
        return truth_m
    tq = t_s + lead_s
    flat = np.moveaxis(truth_m, -3, -1)  # (..., T, 2, n)
    idx = np.interp(tq, t_s, np.arange(t_s.size, dtype=np.float64))
    lo = np.clip(np.floor(idx).astype(np.intp), 0, t_s.size - 2)
    w = idx - lo
    inside = flat[..., lo] * (1.0 - w) + flat[..., lo + 1] * w
    last_v = (flat[..., -1] - flat[..., -2]) / (t_s[-1] - t_s[-2])
    beyond = np.maximum(tq - t_s[-1], 0.0)
    out = inside + last_v[..., None] * beyond
    return np.moveaxis(out, -1, -3)


def oracle_path(
    t_s: npt.ArrayLike,
    truth_m: npt.ArrayLike,
    camera: CameraParams,
    altitude: AltitudeParams,
    start_alt_m: float,
    lead_s: float = 0.0,
    climb_m_s: float = CLIMB_M_S,
) -> tuple[FloatArray, FloatArray]:
    """The least path whose nadir frame holds the true targets (module docstring). (batch)

    Parameters
    ----------
    t_s : array_like, shape (n,)
    truth_m : array_like, shape (..., n, T, 2)
        True target positions.
    camera, altitude : the frame (FOV, buffer) and the allowed altitude range.
    start_alt_m : float
        Where every session starts.
    lead_s : float
        Frame the truth this much later (0: now).
    climb_m_s : float
        Largest climb rate from the start to the framing altitude.

    Returns
    -------
    pos_m : ndarray, shape (..., n, 3)
        The path (bounding-rectangle centre, altitude).
    need_m : ndarray, shape (..., n)
        The framing altitude (clamped) before the climb limit.
    """
    t = np.asarray(t_s, dtype=np.float64)
    tr = _truth_at(t, np.asarray(truth_m, dtype=np.float64), lead_s)
    if tr.ndim < 3 or tr.shape[-1] != 2 or tr.shape[-3] != t.size:
        raise InputError(f"truth_m must have shape (..., {t.size}, T, 2), got {tr.shape}")
    centre = 0.5 * (tr.min(axis=-2) + tr.max(axis=-2))  # (..., n, 2)
    need = required_altitude_m(tr - centre[..., None, :], camera)
    need = np.clip(need, altitude.z_min_m, altitude.z_max_m)
    z = np.minimum(need, start_alt_m + climb_m_s * (t - t[0]))
    pos: FloatArray = np.concatenate([centre, z[..., None]], axis=-1)
    return pos, np.asarray(need, dtype=np.float64)


def steady_attitude_rad(
    vel_m_s: npt.ArrayLike, hex_params: HexParams
) -> tuple[FloatArray, FloatArray]:
    """The paper-frame ``(phi, theta)`` whose thrust balances drag at level velocity ``vel_m_s``.

    Parameters
    ----------
    vel_m_s : array_like, shape (..., 2)
        East/north velocity.
    """
    v = np.asarray(vel_m_s, dtype=np.float64)
    fx, fy = hex_params.c_d_per_s * v[..., 0], hex_params.c_d_per_s * v[..., 1]
    fz = np.full(fx.shape, hex_params.g_m_s2)
    norm = np.sqrt(fx * fx + fy * fy + fz * fz)
    # thrust direction (sin phi, sin theta cos phi, cos theta cos phi) (core.camera)
    return np.arcsin(fx / norm), np.arctan2(fy, fz)


def tilted_frame_altitude_m(
    points_m: npt.ArrayLike,
    phi_rad: float,
    theta_rad: float,
    camera: CameraParams,
    z_min_m: float,
) -> tuple[float, FloatArray]:
    """Least altitude (and where) a body-fixed camera at ``(phi, theta)`` frames every point.

    For a held attitude each frame edge is a plane through the camera, so "inside the
    frame" is linear in the vehicle's position: ``|r . right| <= tan(h / 2) (r . down)``
    and ``|r . forward| <= tan(v / 2) (r . down)`` with ``r = point - vehicle``
    (:mod:`core.camera`). The least altitude is a linear programme in ``(x, y, z)``.

    Parameters
    ----------
    points_m : array_like, shape (T, 2)
    phi_rad, theta_rad : float
        The held attitude (paper frame).
    camera : CameraParams
        FOV and buffer.
    z_min_m : float

    Returns
    -------
    z_m : float
    xy_m : ndarray, shape (2,)
        One vehicle position at that altitude.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
        raise InputError(f"points_m must have shape (T >= 1, 2), got {pts.shape}")
    right, fwd, down = (a[0] for a in camera_axes(np.array([phi_rad]), np.array([theta_rad])))
    usable = 1.0 - camera.buffer
    th, tv = (usable * np.tan(f / 2.0) for f in (camera.fov_h_rad, camera.fov_v_rad))
    planes = np.stack([right - th * down, -right - th * down, fwd - tv * down, -fwd - tv * down])
    p3 = np.column_stack([pts, np.zeros(len(pts))])
    # (p - veh) . a <= 0 for every point p and plane a:  -a . veh <= -p . a
    a_ub = -np.repeat(planes, len(p3), axis=0)
    b_ub = -(p3 @ planes.T).T.ravel()
    res = linprog(
        [0.0, 0.0, 1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 2 + [(z_min_m, None)]
    )
    if not res.success:
        raise InputError(f"no altitude frames the points at this attitude: {res.message}")
    return float(res.x[2]), np.asarray(res.x[:2], dtype=np.float64)


def fixed_camera_oracle_path(
    t_s: npt.ArrayLike,
    truth_m: npt.ArrayLike,
    camera: CameraParams,
    altitude: AltitudeParams,
    start_alt_m: float,
    hex_params: HexParams,
    climb_m_s: float = CLIMB_M_S,
) -> tuple[FloatArray, FloatArray]:
    """The oracle for a body-fixed camera: its tilted frame at the steady lean. (batch)

    At each sample the vehicle holds the lean that drag at the group's velocity needs
    (the bounding-rectangle centre's, averaged over ``SMOOTH_S``; :func:`steady_attitude_rad`)
    and flies at the least altitude whose tilted frame holds every true target
    (:func:`tilted_frame_altitude_m`), from ``start_alt_m`` climbing at most ``climb_m_s``.
    The returned path keeps the group's centre horizontally (the stand-off moves with the
    group), so its lean is the group's and only the altitude differs from :func:`oracle_path`.

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Uniform sample times.
    truth_m : array_like, shape (B, n, T, 2)

    Returns
    -------
    pos_m : ndarray, shape (B, n, 3)
    need_m : ndarray, shape (B, n)
        The tilted frame's least altitude (clamped) before the climb limit.
    """
    t = np.asarray(t_s, dtype=np.float64)
    tr = np.asarray(truth_m, dtype=np.float64)
    if tr.ndim != 4 or tr.shape[1] != t.size or tr.shape[-1] != 2:
        raise InputError(f"truth_m must have shape (B, {t.size}, T, 2), got {tr.shape}")
    centre = 0.5 * (tr.min(axis=-2) + tr.max(axis=-2))  # (B, n, 2)
    dt = float(t[1] - t[0])
    vel = np.gradient(centre, dt, axis=1)
    vel = uniform_filter1d(vel, max(round(SMOOTH_S / dt), 1), axis=1, mode="nearest")
    phi, theta = steady_attitude_rad(vel, hex_params)
    need = np.empty(tr.shape[:2])
    for b, k in np.ndindex(*need.shape):
        need[b, k], _ = tilted_frame_altitude_m(
            tr[b, k], float(phi[b, k]), float(theta[b, k]), camera, altitude.z_min_m
        )
    need = np.minimum(need, altitude.z_max_m)
    z = np.minimum(need, start_alt_m + climb_m_s * (t - t[0]))
    pos: FloatArray = np.concatenate([centre, z[..., None]], axis=-1)
    return pos, need


def ramped_altitude_m(
    t_s: npt.ArrayLike,
    need_m: npt.ArrayLike,
    horizon: HorizonParams,
    altitude: AltitudeParams,
    start_alt_m: float,
    gimbaled: bool = True,
) -> FloatArray:
    """The altitude the tracker's ramp (:class:`core.altitude_ramp.AltitudeRamp`) asks now.

    Replays the ramp over a recorded plan: at each sample the plan's framing altitude
    ``need_m`` (the goal at ``t + H``) goes in and the profile's first point comes out.

    Parameters
    ----------
    t_s : array_like, shape (n,)
    need_m : array_like, shape (B, n)
        The plan's (clamped) framing altitude at each sample.
    horizon, altitude : the tracker's horizon and altitude range.
    start_alt_m : float
        Where the sessions start (the first profile starts there).
    gimbaled : bool
        The camera (the ramp's descent limit depends on it).

    Returns
    -------
    ndarray, shape (B, n)
    """
    t = np.asarray(t_s, dtype=np.float64)
    need = np.asarray(need_m, dtype=np.float64)
    if need.ndim != 2 or need.shape[1] != t.size:
        raise InputError(f"need_m must have shape (B, {t.size}), got {need.shape}")
    ramp = AltitudeRamp(need.shape[0], horizon, altitude, gimbaled)
    runs = np.arange(need.shape[0])
    z_now = np.full(need.shape[0], start_alt_m)
    out = np.empty_like(need)
    for k, tk in enumerate(t.tolist()):
        out[:, k] = ramp.profile(runs, tk, need[:, k], z_now)[:, 0]
    return out


def thrust_budget(
    t_s: npt.ArrayLike,
    vel_m_s: npt.ArrayLike,
    tilt_rad: npt.ArrayLike,
    thrust01: npt.ArrayLike,
    hex_params: HexParams,
) -> dict[str, FloatArray]:
    """Flight times (%) of a flown session's thrust and of what its physics asks. (batch)

    Parameters
    ----------
    t_s : array_like, shape (n,)
    vel_m_s : array_like, shape (..., n, 3)
        The vehicle's ENU velocity.
    tilt_rad, thrust01 : array_like, shape (..., n)
        Its tilt and its true thrust.
    hex_params : HexParams

    Returns
    -------
    dict of ndarray, shape (...)
        ``measured`` (the thrust), ``tilt_climb`` (hover x (1 + c_dz vz / g) / cos(tilt),
        sample by sample), ``steady`` (the steady thrust at the vehicle's velocity:
        lean from drag at its speed and the climb, no acceleration), ``lean_alone``
        (hover / cos(tilt)), ``speed_lean`` (the steady thrust of the horizontal
        velocity alone).
    """
    v = np.asarray(vel_m_s, dtype=np.float64)
    tl = np.asarray(tilt_rad, dtype=np.float64)
    g = hex_params.g_m_s2
    hover = hex_params.hover_thrust01
    climb = 1.0 + hex_params.c_dz_per_s * v[..., 2] / g
    side = hex_params.c_d_per_s * np.hypot(v[..., 0], v[..., 1]) / g
    return {
        "measured": flight_time_pct(t_s, thrust01, hex_params),
        "tilt_climb": flight_time_pct(t_s, hover * climb / np.cos(tl), hex_params),
        "steady": flight_time_pct(t_s, hover * np.hypot(climb, side), hex_params),
        "lean_alone": flight_time_pct(t_s, hover / np.cos(tl), hex_params),
        "speed_lean": flight_time_pct(t_s, hover * np.hypot(1.0, side), hex_params),
    }
