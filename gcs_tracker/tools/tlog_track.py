"""A vehicle's trajectory from a ``.tlog``, as rows of the truth log's shape.

The autopilot is the first system whose HEARTBEAT names an autopilot (not a ground
station or companion). One row per GLOBAL_POSITION_INT it sent, with:

- ``t_s`` = ``t_unix_s``: the record's stamp (the logger's clock: the tracker's and
  sim-vehicle's is the shared scaled clock, so the row lines up with the target log);
- ``lat_deg``, ``lon_deg``, ``alt_m`` (``relative_alt``: above home) from that message;
- ``roll_rad``, ``pitch_rad``: the latest ATTITUDE;
- ``mode``, ``armed``: the latest HEARTBEAT (the firmware's mode names: PX4's or
  ArduCopter's, as ``autopilot_modes.identify`` reads its HEARTBEAT);
- ``thrust``: the latest SET_ATTITUDE_TARGET addressed to it (the commanded thrust: the
  link carries no measured one; the truth log's is the motors' after their lag);
- ``gimbal_q``: the camera's attitude (w, x, y, z; NED, yaw from north) from the latest
  GIMBAL_DEVICE_ATTITUDE_STATUS of the vehicle's system (any of its components), turned
  to north as the gimbal adapter does (``adapters/mavlink/gimbal.py``); absent until one
  arrived. A status with a bad quaternion is counted and skipped.

A position before any attitude, heartbeat or setpoint is not a row: it is counted, with
the first reason, as the JSONL reader counts bad lines.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import InputError
from gcs_tracker.service.adapters.mavlink.autopilot_modes import identify, mode_name
from gcs_tracker.service.adapters.mavlink.gimbal import decode_attitude_status
from gcs_tracker.service.adapters.mavlink.tlog import TlogRead, read_tlog

_NOT_AUTOPILOTS = frozenset(
    {mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_TYPE_GIMBAL}
)


def _is_autopilot(msg: Any) -> bool:
    return msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_AUTOPILOTS


def vehicle_rows_from_tlog(path: Path) -> tuple[list[dict[str, Any]], int, str | None]:
    """(rows, positions not made rows or bad records, the first reason) of a ``.tlog``.

    Raises
    ------
    InputError
        If the file cannot be read or holds no row.
    """
    report = TlogRead()
    rows: list[dict[str, Any]] = []
    skipped = 0
    first: str | None = None
    vehicle: tuple[int, int] | None = None
    attitude: tuple[float, float] | None = None
    beat: tuple[str, bool] | None = None
    thrust: float | None = None
    yaw: float | None = None
    gimbal_q: list[float] | None = None
    for t_s, msg in read_tlog(path, report):
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and vehicle is None and _is_autopilot(msg):
            vehicle = src
        if vehicle is None:
            continue
        if kind == "SET_ATTITUDE_TARGET" and msg.target_system == vehicle[0]:
            thrust = float(msg.thrust)
        if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS" and src[0] == vehicle[0]:
            try:
                q_earth = decode_attitude_status(msg, yaw).q_earth
            except InputError as exc:
                skipped += 1
                first = first or f"{path.name}: at {t_s:.3f} s: {exc}"
                continue
            gimbal_q = None if q_earth is None else list(q_earth)
        if src != vehicle:
            continue
        if kind == "HEARTBEAT":
            custom = msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            conv, _ = identify(msg.autopilot, msg.type)  # None: PX4's names (mode_name)
            beat = (mode_name(conv, msg.custom_mode) if custom else "UNKNOWN", armed)
        elif kind == "ATTITUDE":
            attitude = (float(msg.roll), float(msg.pitch))
            yaw = float(msg.yaw)
        elif kind == "GLOBAL_POSITION_INT":
            if attitude is None or beat is None or thrust is None:
                skipped += 1
                first = first or f"{path.name}: a position at {t_s:.3f} s before " + (
                    "ATTITUDE and a HEARTBEAT" if thrust is not None else "any SET_ATTITUDE_TARGET"
                )
                continue
            rows.append({
                "t_s": t_s, "t_unix_s": t_s, "lat_deg": msg.lat * 1e-7,
                "lon_deg": msg.lon * 1e-7, "alt_m": msg.relative_alt * 1e-3,
                "roll_rad": attitude[0], "pitch_rad": attitude[1], "thrust": thrust,
                "mode": beat[0], "armed": beat[1],
            })  # fmt: skip
            if gimbal_q is not None:
                rows[-1]["gimbal_q"] = gimbal_q
    if not rows:
        why = first or report.first_error or "no autopilot HEARTBEAT or GLOBAL_POSITION_INT"
        raise InputError(f"tlog {str(path)!r} holds no vehicle position ({why})")
    first = first or (f"{path.name}: {report.first_error}" if report.first_error else None)
    return rows, skipped + report.bad_records, first
