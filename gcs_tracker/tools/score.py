"""``gcs-tracker score``: the paper's metrics from the truth logs of a live session.

Reads the simulated vehicle's truth log (``--vehicle-log``, written by sim-vehicle's
``--log``: JSONL with ``t_s``, ``lat_deg``, ``lon_deg``, ``alt_m``, ``roll_rad``,
``pitch_rad``, ``thrust`` (0..1), ``mode``, ``armed``), or a ``.tlog`` of the session (the
tracker's ``--tlog`` or sim-vehicle's: the rows are read from its MAVLink messages,
:mod:`gcs_tracker.tools.tlog_track`), and the replayer's target truth log
(``--targets-log``: ``t_s``, ``id``, ``lat_deg``, ``lon_deg``), and computes the metrics
with :func:`gcs_tracker.sim.metrics.compute_metrics`, the very code the offline simulator
scores with.

Both logs must share one clock: the replayer writes the scaled clock (Unix seconds at
``--speed 1``), and the vehicle log's ``t_unix_s`` is used when present (else its
``t_s``). Only the samples in which the tracker flew the vehicle (armed, ``mode`` a
firmware's attitude-control mode: PX4 OFFBOARD, ArduCopter GUIDED or GUIDED_NOGPS, and
once a setpoint arrived: a truth log's ``setpoints_rx`` > 0, as ArduCopter takes off in
GUIDED before any; ``--window all`` for every armed sample) inside the targets' time span
are scored. For the gimbaled camera the frame check uses the camera's actual attitude
where the log has it (the truth log's ``gimbal_q``, or a ``.tlog``'s
GIMBAL_DEVICE_ATTITUDE_STATUS; :mod:`gcs_tracker.core.gimbal_camera`) and assumes nadir
elsewhere; the metrics say how many samples had which (``camera_attitude``).
Positions are converted to one local east/north plane around the vehicle's first scored
sample (the plane's origin does not change a metric). Rejections are not in the truth
logs: give their times (``--status-log``, the tracker's status JSONL) to count a rejected
target as out of frame from then on, as the offline simulator does. ``--out DIR`` also
writes the metrics to ``DIR/metrics.json``.

Beside the paper's metrics it reports the limits the vehicle is held to in every study
and live (:mod:`gcs_tracker.sim.hard_report`): the 95th-percentile tilt
(``p95_tilt_deg``) and the seconds at a tilt of 40 deg or more (``tilt_over_40_s``), both
from :func:`gcs_tracker.sim.metrics.tilt_statistics` as ``gcs-tracker simulate`` computes
them (the seconds are a sum of the logged samples' own intervals: live samples are
irregular), and the peak altitude against the ceiling ``--z-max-m`` (the configuration's
``altitude.z_max_m`` unless given): ``z_max_m``, ``peak_over_z_max_m`` and
``limits`` (``tilt_over_40_ok``: at most 1 s; ``peak_ok``: at most z_max + 0.5 m).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.core.gimbal_camera import camera_attitude_from_gimbal
from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import GcsTrackerError, InputError
from gcs_tracker.flags import Default, add_flags, parser
from gcs_tracker.service.domain.autopilot_conventions import CONVENTIONS
from gcs_tracker.tools.score_limits import (
    configured_values,
    configured_z_max_m,
    limit_checks,
    limit_lines,
)
from gcs_tracker.tools.tlog_track import vehicle_rows_from_tlog

FloatArray = npt.NDArray[np.float64]

VEHICLE_KEYS = ("t_s", "lat_deg", "lon_deg", "alt_m", "roll_rad", "pitch_rad", "thrust")
TARGET_KEYS = ("t_s", "id", "lat_deg", "lon_deg")
TRACKING_MODES = frozenset().union(*(c.control_modes for c in CONVENTIONS.values()))


@dataclass(frozen=True)
class LogRead:
    """Rows of a JSONL log that had the needed keys with finite values, and the rest."""

    rows: list[dict[str, Any]]
    n_bad: int
    first_error: str | None


def read_jsonl(path: Path, keys: Iterable[str]) -> LogRead:
    """Read a JSONL truth log; lines that are not objects with ``keys`` are counted, skipped.

    Raises
    ------
    InputError
        If the file cannot be read or holds no usable line.
    """
    need = tuple(keys)
    rows: list[dict[str, Any]] = []
    n_bad, first_error = 0, None
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read log {str(path)!r}: {exc}") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise ValueError("not a JSON object")
            missing = [k for k in need if k not in row]
            if missing:
                raise ValueError(f"missing {', '.join(missing)}")
            for k in need:
                if k != "id" and not (
                    isinstance(row[k], int | float) and math.isfinite(float(row[k]))
                ):
                    raise ValueError(f"{k} is not a finite number: {row[k]!r}")
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            n_bad += 1
            if first_error is None:
                first_error = f"{path.name}:{lineno}: {exc}"
            continue
        rows.append(row)
    if not rows:
        raise InputError(f"log {str(path)!r} holds no usable line ({first_error or 'empty'})")
    return LogRead(rows, n_bad, first_error)


def read_vehicle_log(path: Path) -> LogRead:
    """The vehicle's rows from its truth log (JSONL) or, for a ``.tlog``, from the MAVLink
    traffic it recorded (:mod:`gcs_tracker.tools.tlog_track`)."""
    if path.suffix.lower() == ".tlog":
        return LogRead(*vehicle_rows_from_tlog(path))
    return read_jsonl(path, VEHICLE_KEYS)


def _vehicle_time(row: dict[str, Any]) -> float:
    value = row.get("t_unix_s", row["t_s"])
    return float(value)


def _targets_at(
    rows: list[dict[str, Any]], origin: GeoOrigin, t_s: FloatArray
) -> tuple[list[str], FloatArray]:
    """Each target's east/north at the times ``t_s`` (linear interpolation). (T, n, 2)."""
    by_id: dict[str, list[tuple[float, float, float]]] = {}
    for r in rows:
        by_id.setdefault(str(r["id"]), []).append(
            (float(r["t_s"]), float(r["lat_deg"]), float(r["lon_deg"]))
        )
    ids = sorted(by_id)
    out = np.empty((len(ids), t_s.size, 2))
    for i, tid in enumerate(ids):
        arr = np.array(sorted(set(by_id[tid])))
        t, keep = np.unique(arr[:, 0], return_index=True)
        enu = geodetic_to_enu(origin, arr[keep, 1], arr[keep, 2])
        out[i, :, 0] = np.interp(t_s, t, enu[:, 0])
        out[i, :, 1] = np.interp(t_s, t, enu[:, 1])
    return ids, out


def score_logs(
    vehicle_rows: list[dict[str, Any]],
    target_rows: list[dict[str, Any]],
    camera: CameraParams,
    window: str = "tracking",
    rejected_at: dict[str, float] | None = None,
    z_max_m: float | None = None,
) -> dict[str, Any]:
    """The metrics of a session from its truth rows (see the module docstring).

    ``rejected_at`` maps target ids to the time they were rejected (the tracker's status
    log): from then on they count as out of frame, as in the offline simulator.
    ``z_max_m``, the ceiling the tracker flew with, adds :func:`limit_checks`.

    Returns a JSON-ready dict: the paper's metrics (``out_of_frame_pct``,
    ``normalized_flight_time_pct``, ``mean_altitude_m``), ``mean_tilt_deg``, the rest of
    :class:`gcs_tracker.sim.metrics.Metrics`, ``p95_tilt_deg`` and ``tilt_over_40_s``
    (:func:`gcs_tracker.sim.metrics.tilt_statistics`), the camera scored with and the
    window.

    Raises
    ------
    InputError
        If fewer than two vehicle samples fall in the scored window.
    """
    from gcs_tracker.sim.metrics import compute_metrics, tilt_rad, tilt_statistics

    if window not in ("tracking", "all"):
        raise InputError(f"window must be 'tracking' or 'all', got {window!r}")
    t_tgt = np.array([float(r["t_s"]) for r in target_rows])
    lo, hi = float(t_tgt.min()), float(t_tgt.max())

    def scored(r: dict[str, Any]) -> bool:
        flying = bool(r.get("armed", True))
        if window == "tracking":
            flying = flying and str(r.get("mode", "")) in TRACKING_MODES
            flying = flying and float(r.get("setpoints_rx", 1)) > 0  # .tlog rows: always
        return flying and lo <= _vehicle_time(r) <= hi

    rows = sorted((r for r in vehicle_rows if scored(r)), key=_vehicle_time)
    t_list: list[float] = []
    kept: list[dict[str, Any]] = []
    for r in rows:  # strictly increasing times (a repeated time stamp is dropped)
        t = _vehicle_time(r)
        if not t_list or t > t_list[-1]:
            t_list.append(t)
            kept.append(r)
    if len(kept) < 2:
        raise InputError(
            f"fewer than two vehicle samples in the scored window ({window}, targets' span "
            f"{lo:.3f}..{hi:.3f} s): do the logs share a clock, and did the tracker fly?"
        )
    t_s = np.array(t_list)
    origin = GeoOrigin(float(kept[0]["lat_deg"]), float(kept[0]["lon_deg"]))
    lat = np.array([float(r["lat_deg"]) for r in kept])
    lon = np.array([float(r["lon_deg"]) for r in kept])
    veh = geodetic_to_enu(origin, lat, lon)
    veh[:, 2] = [float(r["alt_m"]) for r in kept]  # above home = above the (flat) ground
    ids, targets = _targets_at(target_rows, origin, t_s)
    camera_q, logged = _gimbal_attitudes(kept) if camera.gimbaled else (None, 0)
    roll_rad = np.array([float(r["roll_rad"]) for r in kept])
    pitch_rad = np.array([float(r["pitch_rad"]) for r in kept])
    m = compute_metrics(
        t_s,
        veh,
        roll_rad,
        pitch_rad,
        np.array([float(r["thrust"]) for r in kept]),
        targets,
        camera,
        rejected_at_s=np.array([(rejected_at or {}).get(tid, np.inf) for tid in ids]),
        camera_attitude_rad=None if camera_q is None else camera_attitude_from_gimbal(camera_q),
    )
    result: dict[str, Any] = {
        k: (v if isinstance(v, list) else float(v)) for k, v in m.to_dict().items()
    }
    result["per_target_in_frame_pct"] = dict(
        zip(ids, m.to_dict()["per_target_in_frame_pct"], strict=True)
    )
    p95_deg, steep_s = tilt_statistics(tilt_rad(roll_rad, pitch_rad), t_s)
    result.update(p95_tilt_deg=float(p95_deg), tilt_over_40_s=float(steep_s))
    if z_max_m is not None:
        result.update(limit_checks(result, z_max_m))
    result.update(
        camera=camera.name,
        fov_h_deg=math.degrees(camera.fov_h_rad),
        fov_v_deg=math.degrees(camera.fov_v_rad),
        buffer=camera.buffer,
        window=window,
        n_samples=int(t_s.size),
        n_targets=len(ids),
        duration_s=float(t_s[-1] - t_s[0]),
        t_start_s=float(t_s[0]),
        t_end_s=float(t_s[-1]),
        camera_attitude=(
            {"logged": logged, "assumed_nadir": int(t_s.size) - logged}
            if camera.gimbaled
            else "body"
        ),
    )
    return result


_NADIR_Q = (math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0)  # pitch -90 deg, yaw 0 (earth)


def _gimbal_attitudes(rows: list[dict[str, Any]]) -> tuple[FloatArray | None, int]:
    """The rows' ``gimbal_q`` (nadir where missing or not a unit quaternion), and how many
    rows had one; (None, 0) if none had."""
    qs: list[tuple[float, ...]] = []
    logged = 0
    for r in rows:
        q = r.get("gimbal_q")
        ok = (
            isinstance(q, list) and len(q) == 4
            and all(isinstance(v, int | float) and math.isfinite(v) for v in q)
            and abs(math.sqrt(sum(float(v) ** 2 for v in q)) - 1.0) < 0.1
        )  # fmt: skip
        qs.append(tuple(float(v) for v in q) if ok and q is not None else _NADIR_Q)
        logged += int(ok)
    return (np.array(qs), logged) if logged else (None, 0)


def rejection_times(status_path: Path) -> dict[str, float]:
    """First status time at which each rejected target appears (the scaled clock)."""
    out: dict[str, float] = {}
    try:
        lines = status_path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(f"cannot read status log {str(status_path)!r}: {exc}") from None
    for line in lines:
        try:
            doc = json.loads(line)
            for tid in doc.get("rejected") or {}:
                out.setdefault(str(tid), float(doc["t_s"]))
        except (ValueError, TypeError, AttributeError, KeyError):
            continue
    return out


def camera_from_args(
    camera: str, fov_h_deg: float, fov_v_deg: float, buffer: float
) -> CameraParams:
    """``--camera``, ``--fov-h-deg``, ``--fov-v-deg`` and ``--buffer`` -> CameraParams."""
    try:
        return CameraParams(
            gimbaled=camera == "gimbaled",
            fov_h_rad=math.radians(fov_h_deg),
            fov_v_rad=math.radians(fov_v_deg),
            buffer=buffer,
        )
    except ValueError as exc:
        raise InputError(f"camera: {exc}") from None


def format_metrics(m: dict[str, Any]) -> str:
    """A short human-readable table."""
    lines = [
        f"camera            {m['camera']} {m['fov_h_deg']:.0f}x{m['fov_v_deg']:.0f} deg",
        f"scored            {m['duration_s']:.1f} s, {m['n_samples']} samples, "
        f"{m['n_targets']} targets ({m['window']})",
        f"out of frame      {m['out_of_frame_pct']:.1f} %",
        f"norm. flight time {m['normalized_flight_time_pct']:.1f} %",
        f"mean altitude     {m['mean_altitude_m']:.1f} m (peak {m['peak_altitude_m']:.1f} m)",
        f"mean tilt         {m['mean_tilt_deg']:.1f} deg (p95 {m['p95_tilt_deg']:.1f} deg)",
    ]
    lines += limit_lines(m)
    att = m.get("camera_attitude")
    if isinstance(att, dict):
        logged, nadir = att["logged"], att["assumed_nadir"]
        lines.append(f"camera attitude   {logged} samples logged, {nadir} assumed nadir")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker score``."""
    p = parser(
        "gcs-tracker score",
        "The paper's metrics from the truth logs of a live session (sim-vehicle's and the "
        "replay's), scored as the offline simulator scores.",
    )
    own = {
        "--camera": "gimbaled",
        "--fov-deg": 70.0,
        "--fov-h-deg": Default(None, "the --fov-deg value"),
        "--fov-v-deg": Default(None, "the --fov-deg value"),
        "--buffer": 0.0,
        "--status-log": Default(None, "none: rejections not counted"),
        "--out": Default(None, "none: print only"),
    }
    names = ["--vehicle-log", "--targets-log", "--camera", "--fov-deg", "--fov-h-deg",
             "--fov-v-deg", "--buffer", "--z-max-m", "--window", "--status-log", "--json",
             "--out"]  # fmt: skip
    add_flags(
        p, names, own, required=["--vehicle-log", "--targets-log"], configured=configured_values
    )
    return p


def main(argv: list[str]) -> int:
    """Score a session; 0 on success, 2 for unusable input (with the reason on stderr)."""
    args = build_parser().parse_args(argv)
    try:
        fov_h_deg = args.fov_deg if args.fov_h_deg is None else args.fov_h_deg
        fov_v_deg = args.fov_deg if args.fov_v_deg is None else args.fov_v_deg
        camera = camera_from_args(args.camera, fov_h_deg, fov_v_deg, args.buffer)
        vehicle = read_vehicle_log(args.vehicle_log)
        targets = read_jsonl(args.targets_log, TARGET_KEYS)
        rejected = None if args.status_log is None else rejection_times(args.status_log)
        z_max_m = configured_z_max_m() if args.z_max_m is None else args.z_max_m
        if z_max_m is None:
            print("gcs-tracker score: the configuration does not load, so no ceiling is "
                  "checked; give --z-max-m", file=sys.stderr)  # fmt: skip
        metrics = score_logs(vehicle.rows, targets.rows, camera, args.window, rejected, z_max_m)
    except GcsTrackerError as exc:
        print(f"gcs-tracker score: {exc}", file=sys.stderr)
        return 2
    for name, log in (("vehicle", vehicle), ("targets", targets)):
        if log.n_bad:
            print(
                f"gcs-tracker score: skipped {log.n_bad} bad line(s) of the {name} log "
                f"(first: {log.first_error})",
                file=sys.stderr,
            )
    metrics["bad_lines"] = {"vehicle": vehicle.n_bad, "targets": targets.n_bad}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", "utf-8")
    print(json.dumps(metrics, indent=2) if args.json else format_metrics(metrics))
    return 0
