"""The paper's metrics (section 3.4; docs/MODEL.md, "Metrics") from truth arrays.

Used by the offline simulator and by ``gcs-tracker score`` (truth logs). Inputs are the
true vehicle path and attitude in MAVLink convention (roll, pitch; converted to the
paper's phi, theta by :func:`gcs_tracker.frames.mavlink_to_paper_attitude_array`), the
normalised thrust ``thrust01`` (hover 0.5 with thrust-to-weight 2), and the true target
positions. Every input may carry leading batch dimensions ``...`` (Monte-Carlo runs).

Time averages are trapezoidal over the samples' times, so unevenly logged truth is
weighted by time, not by sample count.

Metrics
-------
- normalised flight time (%): hover thrust / time-mean thrust * 100 (power ~ thrust);
- targets outside the frame (%): time mean of (targets outside the true camera
  footprint) / (all targets) * 100; a rejected target counts as outside from its
  rejection time on;
- mean and peak altitude (m);
- mean tilt (deg): angle between the body z axis and the vertical,
  ``acos(cos(roll) cos(pitch))`` (computed with atan2), exact for any yaw;
- time to frame all (s): from the first sample to the first instant when every target
  not yet rejected is in frame (NaN if never);
- per-target time in frame (%);
- tilt statistics (:func:`tilt_statistics`): the 95th percentile of the tilt (deg) and the
  time (s) spent at a tilt of 40 deg or more;
- mean frame error (m, :func:`mean_frame_error_m`): the time mean of the horizontal
  distance between the camera's frame centre on the ground and the planned centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import image_coords, in_frame
from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import InputError
from gcs_tracker.frames import mavlink_to_paper_attitude_array

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

HOVER_THRUST01 = 0.5


@dataclass(frozen=True)
class Metrics:
    """The paper's metrics; each field has the batch shape ``...`` of the inputs
    (``per_target_in_frame_pct`` has ``(..., T)``)."""

    out_of_frame_pct: FloatArray
    normalized_flight_time_pct: FloatArray
    mean_altitude_m: FloatArray
    mean_tilt_deg: FloatArray
    time_to_frame_all_s: FloatArray
    peak_altitude_m: FloatArray
    per_target_in_frame_pct: FloatArray

    def to_dict(self) -> dict[str, Any]:
        """Plain floats (or nested lists for batched metrics), for JSON and reports."""
        return {k: np.asarray(v).tolist() for k, v in self.__dict__.items()}

    def mean(self) -> Metrics:
        """Average over all batch runs (``time_to_frame_all_s``: NaN-ignoring mean)."""
        pt = np.asarray(self.per_target_in_frame_pct)
        ttf = np.asarray(self.time_to_frame_all_s, dtype=np.float64)
        finite = ttf[np.isfinite(ttf)]
        return Metrics(
            out_of_frame_pct=np.asarray(np.mean(self.out_of_frame_pct)),
            normalized_flight_time_pct=np.asarray(np.mean(self.normalized_flight_time_pct)),
            mean_altitude_m=np.asarray(np.mean(self.mean_altitude_m)),
            mean_tilt_deg=np.asarray(np.mean(self.mean_tilt_deg)),
            time_to_frame_all_s=np.asarray(finite.mean() if finite.size else np.nan),
            peak_altitude_m=np.asarray(np.mean(self.peak_altitude_m)),
            per_target_in_frame_pct=pt.reshape(-1, pt.shape[-1]).mean(axis=0),
        )


def time_average(values: npt.ArrayLike, t_s: npt.ArrayLike) -> FloatArray:
    """Trapezoidal time average over the last axis.

    Parameters
    ----------
    values : array_like, shape (..., n)
    t_s : array_like, shape (n,) or (..., n)
        Strictly increasing sample times.
    """
    v = np.asarray(values, dtype=np.float64)
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), v.shape)
    dt = np.diff(t, axis=-1)
    span = t[..., -1] - t[..., 0]
    area = np.sum(0.5 * (v[..., 1:] + v[..., :-1]) * dt, axis=-1)
    return np.asarray(area / span, dtype=np.float64)


def tilt_rad(roll_rad: npt.ArrayLike, pitch_rad: npt.ArrayLike) -> FloatArray:
    """Angle of the body z axis from the vertical for Z-Y-X Euler angles (any yaw)."""
    r = np.asarray(roll_rad, dtype=np.float64)
    p = np.asarray(pitch_rad, dtype=np.float64)
    # body z in the world frame has vertical part cos r cos p and horizontal length
    # sqrt(sin^2 r + cos^2 r sin^2 p); atan2 keeps small tilts accurate (acos does not)
    horizontal = np.hypot(np.sin(r), np.cos(r) * np.sin(p))
    return np.asarray(np.arctan2(horizontal, np.cos(r) * np.cos(p)), dtype=np.float64)


#: the tilt (deg) above which :func:`tilt_statistics` counts the time
STEEP_TILT_DEG = 40.0


def tilt_statistics(
    tilt: npt.ArrayLike, t_s: npt.ArrayLike, steep_deg: float = STEEP_TILT_DEG
) -> tuple[FloatArray, FloatArray]:
    """95th-percentile tilt (deg) and the seconds at a tilt of ``steep_deg`` or more.

    Each sample stands for the time until the next one (the last sample for none), so
    the time is a sum of sample intervals, not a count of samples.

    Parameters
    ----------
    tilt : array_like, shape (..., n)
        Tilt from the vertical (rad).
    t_s : array_like, shape (n,) or (..., n)
        Strictly increasing sample times.

    Returns
    -------
    p95_deg, steep_s : ndarray, shape (...)
    """
    tl = np.asarray(tilt, dtype=np.float64)
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), tl.shape)
    p95 = np.degrees(np.percentile(tl, 95.0, axis=-1))
    steep = tl[..., :-1] >= np.radians(steep_deg) - 1e-12
    steep_s = np.sum(np.diff(t, axis=-1) * steep, axis=-1)
    return np.asarray(p95, dtype=np.float64), np.asarray(steep_s, dtype=np.float64)


def mean_frame_error_m(
    frame_centre_m: npt.ArrayLike, planned_xy_m: npt.ArrayLike, t_s: npt.ArrayLike
) -> FloatArray:
    """Time mean of ``|frame centre - planned centre|`` over the samples with a plan.

    Parameters
    ----------
    frame_centre_m, planned_xy_m : array_like, shape (..., n, 2)
        Where the camera's optical axis meets the ground, and the plan's centre (NaN
        while hovering without a target: those samples are left out).
    t_s : array_like, shape (n,) or (..., n)

    Returns
    -------
    ndarray, shape (...)
        NaN where no sample has a plan.
    """
    err = np.linalg.norm(
        np.asarray(frame_centre_m, dtype=np.float64) - np.asarray(planned_xy_m, np.float64),
        axis=-1,
    )
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), err.shape)
    ok = np.isfinite(err)
    dt = np.diff(t, axis=-1)
    w = dt * (ok[..., :-1] & ok[..., 1:])
    e = np.where(ok, err, 0.0)
    area = np.sum(0.5 * (e[..., 1:] + e[..., :-1]) * w, axis=-1)
    span = np.sum(w, axis=-1)
    out = np.where(span > 0, area / np.where(span > 0, span, 1.0), np.nan)
    return np.asarray(out, dtype=np.float64)


def in_frame_mask(
    targets_pos_m: npt.ArrayLike,
    vehicle_pos_m: npt.ArrayLike,
    roll_rad: npt.ArrayLike,
    pitch_rad: npt.ArrayLike,
    camera: CameraParams,
) -> BoolArray:
    """Which targets lie inside the true camera footprint at each sample.

    Parameters
    ----------
    targets_pos_m : array_like, shape (..., T, n, 2)
        True east/north target positions.
    vehicle_pos_m : array_like, shape (..., n, 3)
        True vehicle position, ENU metres (z = altitude above ground).
    roll_rad, pitch_rad : array_like, shape (..., n)
        True attitude, MAVLink convention.
    camera : CameraParams

    Returns
    -------
    ndarray of bool, shape (..., n, T)
    """
    tp = np.asarray(targets_pos_m, dtype=np.float64)
    vp = np.asarray(vehicle_pos_m, dtype=np.float64)
    roll = np.asarray(roll_rad, dtype=np.float64)
    pitch = np.asarray(pitch_rad, dtype=np.float64)
    if tp.ndim < 3 or tp.shape[-1] != 2:
        raise InputError(f"targets_pos_m must have shape (..., T, n, 2), got {tp.shape}")
    if vp.shape[-1] != 3 or vp.shape[:-1] != tp.shape[:-3] + tp.shape[-2:-1]:
        raise InputError(
            f"vehicle_pos_m must have shape (..., n, 3) = {tp.shape[:-3] + tp.shape[-2:-1]}"
            f" + (3,), got {vp.shape}"
        )
    if roll.shape != vp.shape[:-1] or pitch.shape != vp.shape[:-1]:
        raise InputError(
            f"roll_rad and pitch_rad must have shape {vp.shape[:-1]}, got {roll.shape}"
            f" and {pitch.shape}"
        )
    for name, arr in (
        ("targets_pos_m", tp),
        ("vehicle_pos_m", vp),
        ("roll", roll),
        ("pitch", pitch),
    ):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name} holds non-finite values")
    phi, theta, _ = mavlink_to_paper_attitude_array(roll, pitch, np.full_like(roll, HOVER_THRUST01))
    points = np.swapaxes(tp, -3, -2)  # (..., n, T, 2): one set of T points per sample
    coords = image_coords(points, vp, phi, theta, camera)
    return np.asarray(in_frame(coords), dtype=bool)


def summarize(
    t_s: npt.ArrayLike,
    inside: npt.ArrayLike,
    alt_m: npt.ArrayLike,
    tilt: npt.ArrayLike,
    thrust01: npt.ArrayLike,
    rejected_at_s: npt.ArrayLike | None = None,
    hover_thrust01: float = HOVER_THRUST01,
) -> Metrics:
    """The metrics from an in-frame mask and the vehicle's truth.

    Parameters
    ----------
    t_s : array_like, shape (n,) or (..., n)
    inside : array_like of bool, shape (..., n, T)
        Target in the true footprint (before rejection is applied).
    alt_m, tilt, thrust01 : array_like, shape (..., n)
        Altitude above ground, tilt (rad), normalised thrust 0..1.
    rejected_at_s : array_like, shape (..., T), optional
        Rejection time of each target (+inf or NaN: never rejected).
    hover_thrust01 : float
    """
    ins = np.asarray(inside, dtype=bool)
    z = np.asarray(alt_m, dtype=np.float64)
    th = np.asarray(thrust01, dtype=np.float64)
    tl = np.asarray(tilt, dtype=np.float64)
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), z.shape)
    if ins.ndim < 2 or ins.shape[:-1] != z.shape or th.shape != z.shape or tl.shape != z.shape:
        raise InputError(
            f"need inside (..., n, T) and alt/tilt/thrust (..., n); got {ins.shape}, "
            f"{z.shape}, {tl.shape}, {th.shape}"
        )
    if z.shape[-1] < 2 or np.any(np.diff(t, axis=-1) <= 0):
        raise InputError("need at least two samples with strictly increasing t_s")
    for name, arr in (("alt_m", z), ("tilt", tl), ("thrust01", th)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name} holds non-finite values")
    n_targets = ins.shape[-1]
    if rejected_at_s is None:
        rej = np.full((*z.shape[:-1], n_targets), np.inf)
    else:
        rej = np.asarray(rejected_at_s, dtype=np.float64)
        if rej.shape != (*z.shape[:-1], n_targets):
            raise InputError(f"rejected_at_s must have shape {(*z.shape[:-1], n_targets)}")
        rej = np.where(np.isnan(rej), np.inf, rej)
    active = t[..., :, None] < rej[..., None, :]  # (..., n, T)
    seen = ins & active  # rejected targets count as outside from their rejection on
    out_share = 1.0 - seen.mean(axis=-1)
    all_in = np.all(seen | ~active, axis=-1) & np.any(active, axis=-1)
    first = np.argmax(all_in, axis=-1)
    ttf = np.where(
        np.any(all_in, axis=-1),
        np.take_along_axis(t, first[..., None], axis=-1)[..., 0] - t[..., 0],
        np.nan,
    )
    mean_thrust = time_average(th, t)
    if np.any(mean_thrust <= 0):
        raise InputError("mean thrust01 must be > 0")
    return Metrics(
        out_of_frame_pct=100.0 * time_average(out_share, t),
        normalized_flight_time_pct=100.0 * hover_thrust01 / mean_thrust,
        mean_altitude_m=time_average(z, t),
        mean_tilt_deg=np.degrees(time_average(tl, t)),
        time_to_frame_all_s=np.asarray(ttf, dtype=np.float64),
        peak_altitude_m=np.max(z, axis=-1),
        per_target_in_frame_pct=100.0
        * time_average(np.moveaxis(seen, -1, -2).astype(np.float64), t[..., None, :]),
    )


def compute_metrics(
    t_s: npt.ArrayLike,
    vehicle_pos_m: npt.ArrayLike,
    roll_rad: npt.ArrayLike,
    pitch_rad: npt.ArrayLike,
    thrust01: npt.ArrayLike,
    targets_pos_m: npt.ArrayLike,
    camera: CameraParams,
    rejected_at_s: npt.ArrayLike | None = None,
    hover_thrust01: float = HOVER_THRUST01,
) -> Metrics:
    """All metrics from truth arrays.

    Parameters
    ----------
    t_s : array_like, shape (n,) or (..., n)
    vehicle_pos_m : array_like, shape (..., n, 3)
        ENU metres, z = altitude above ground.
    roll_rad, pitch_rad : array_like, shape (..., n)
        MAVLink attitude (paper phi = roll, theta = -pitch).
    thrust01 : array_like, shape (..., n)
        MAVLink normalised thrust (hover ``hover_thrust01``).
    targets_pos_m : array_like, shape (..., T, n, 2)
        True target positions (as in ``Scenario.pos_m``).
    camera : CameraParams
    rejected_at_s : array_like, shape (..., T), optional
    """
    vp = np.asarray(vehicle_pos_m, dtype=np.float64)
    inside = in_frame_mask(targets_pos_m, vp, roll_rad, pitch_rad, camera)
    return summarize(
        t_s,
        inside,
        vp[..., 2],
        tilt_rad(roll_rad, pitch_rad),
        thrust01,
        rejected_at_s=rejected_at_s,
        hover_thrust01=hover_thrust01,
    )
