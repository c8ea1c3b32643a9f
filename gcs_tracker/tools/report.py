"""``gcs-tracker report DIR``: a session's logs as one self-contained HTML report.

Reads what a demo or a live session leaves in ``DIR``: the truth logs ``vehicle.jsonl``
(sim-vehicle's, or a live vehicle's in the same format) and ``targets.jsonl`` (the
replayer's), the tracker's status log ``status.jsonl`` (planned altitude, target states,
rejections, refused fixes) and ``metrics.json`` when present (else the logs are scored
here, as ``gcs-tracker score`` does). A ``*.tlog`` in DIR is named in the report and not
read. Writes ``report.html`` in DIR (or in ``--out``): plots embedded
(:mod:`gcs_tracker.sim.session_report`), no network needed to open it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.errors import GcsTrackerError
from gcs_tracker.flags import Default, add_flags, parser
from gcs_tracker.sim.session_report import SessionData, render_html
from gcs_tracker.tools.score import (
    TARGET_KEYS,
    VEHICLE_KEYS,
    camera_from_args,
    read_jsonl,
    rejection_times,
    score_logs,
)

DEFAULT_Z_MAX_M = 200.0  # the configuration's altitude.z_max_m, when the logs do not say
DEFAULT_TILT_MAX_DEG = 45.0
METRIC_KEYS = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m",
               "mean_tilt_deg", "p95_tilt_deg", "tilt_over_40_s", "peak_altitude_m", "z_max_m",
               "camera", "fov_h_deg", "fov_v_deg", "duration_s", "n_targets",
               "scenario", "rogue", "speed", "tracker_exit_code", "final_mode", "final_alt_m",
               "rejected_at_s", "per_target_in_frame_pct")  # fmt: skip


def _status_docs(path: Path) -> Iterator[dict[str, Any]]:
    with contextlib.suppress(OSError), path.open(encoding="utf-8") as fh:
        for line in fh:
            with contextlib.suppress(ValueError):
                doc = json.loads(line)
                if isinstance(doc, dict) and isinstance(doc.get("t_s"), int | float):
                    yield doc


StatusParts = tuple[
    Any, list[tuple[float, dict[str, str]]], list[tuple[float, str, str]], dict[str, int]
]


def _status_parts(path: Path) -> StatusParts:
    """(planned (K, 2) or None, states, rejections, fix refusals) from a status log."""
    planned: list[tuple[float, float]] = []
    states: list[tuple[float, dict[str, str]]] = []
    rejections: list[tuple[float, str, str]] = []
    refusals: dict[str, int] = {}
    seen: set[str] = set()
    for doc in _status_docs(path):
        t = float(doc["t_s"])
        if isinstance(doc.get("desired_alt_m"), int | float):
            planned.append((t, float(doc["desired_alt_m"])))
        targets = [x for x in doc.get("targets", ()) if isinstance(x, dict) and "id" in x]
        states.append((t, {str(x["id"]): str(x.get("state", "active")) for x in targets}))
        for x in targets:
            if x.get("state") == "rejected" and str(x["id"]) not in seen:
                seen.add(str(x["id"]))
                rejections.append((t, str(x["id"]), str(x.get("reason") or "")))
        if isinstance(doc.get("fix_rejections"), dict):
            refusals = {str(k): int(v) for k, v in doc["fix_rejections"].items()}
    stride = max(1, len(states) // 600)  # the state chart needs no more
    arr = np.array(planned) if planned else None
    return arr, states[::stride], rejections, refusals


def session_data(folder: Path) -> SessionData:
    """The report's data from a session folder (InputError if the truth logs are unusable)."""
    vehicle = read_jsonl(folder / "vehicle.jsonl", VEHICLE_KEYS)
    targets = read_jsonl(folder / "targets.jsonl", TARGET_KEYS)
    status = folder / "status.jsonl"
    notes = [f"session folder {folder}"]
    metrics: dict[str, Any] = {}
    with contextlib.suppress(OSError, ValueError):
        metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    camera = camera_from_args(
        str(metrics.get("camera", "gimbaled")),
        float(metrics.get("fov_h_deg", 70.0)),
        float(metrics.get("fov_v_deg", 70.0)),
        float(metrics.get("buffer", 0.0)),
    )
    if "out_of_frame_pct" not in metrics:
        rejected = rejection_times(status) if status.exists() else None
        metrics = score_logs(vehicle.rows, targets.rows, camera, rejected_at=rejected)
        notes.append("no metrics.json: scored from the truth logs here")
    tlogs = sorted(p.name for p in folder.glob("*.tlog"))
    notes.append(f"MAVLink telemetry logs (not read): {', '.join(tlogs)}" if tlogs else "no .tlog")
    if not status.exists():
        notes.append("no status.jsonl: no planned altitude, target states or rejections")
    rows = sorted(vehicle.rows, key=lambda r: float(r.get("t_unix_s", r["t_s"])))
    first = rows[0]
    origin = GeoOrigin(float(first["lat_deg"]), float(first["lon_deg"]))
    t_s = np.array([float(r.get("t_unix_s", r["t_s"])) for r in rows])
    enu = geodetic_to_enu(
        origin,
        np.array([float(r["lat_deg"]) for r in rows]),
        np.array([float(r["lon_deg"]) for r in rows]),
    )
    enu[:, 2] = [float(r["alt_m"]) for r in rows]
    by_id: dict[str, list[tuple[float, float, float]]] = {}
    for r in targets.rows:
        by_id.setdefault(str(r["id"]), []).append(
            (float(r["t_s"]), float(r["lat_deg"]), float(r["lon_deg"]))
        )
    tracks = {}
    for tid, pts in by_id.items():
        a = np.array(sorted(pts))
        e_n = geodetic_to_enu(origin, a[:, 1], a[:, 2])
        tracks[tid] = np.column_stack([a[:, 0], e_n[:, 0], e_n[:, 1]])
    parts = _status_parts(status) if status.exists() else (None, [], [], {})
    planned, states, rejections, refusals = parts
    shown = {k: metrics[k] for k in METRIC_KEYS if k in metrics}
    return SessionData(
        title=f"gcs-tracker session report: {folder.name}",
        metrics=shown,
        camera=camera,
        z_max_m=float(metrics.get("z_max_m", DEFAULT_Z_MAX_M)),
        tilt_max_deg=DEFAULT_TILT_MAX_DEG,
        t_s=t_s,
        vehicle_enu_m=enu,
        phi_rad=np.array([float(r["roll_rad"]) for r in rows]),  # paper phi = MAVLink roll
        theta_rad=np.array([-float(r["pitch_rad"]) for r in rows]),  # theta = -pitch
        targets=tracks,
        planned=planned,
        states=states,
        rejections=rejections,
        fix_refusals=refusals,
        notes=[*notes, f"local plane: metres from the vehicle's first position {origin}"],
    )


def write_report(folder: Path, out: Path) -> Path:
    """Write the report of the session in ``folder`` to ``out``; the path."""
    out.write_text(render_html(session_data(folder)), encoding="utf-8")
    return out


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker report``."""
    p = parser(
        "gcs-tracker report",
        "A session's logs (vehicle.jsonl, targets.jsonl, status.jsonl, metrics.json) as one "
        "self-contained HTML file: metrics, ground tracks and footprints, altitude and tilt, "
        "target states and rejections.",
    )
    p.add_argument("folder", type=Path, metavar="DIR", help="the session's folder (demo --out)")
    add_flags(p, ["--out"], {"--out": Default(None, "DIR itself")})
    return p


def main(argv: list[str]) -> int:
    """Write the report; 0 on success, 2 for an unusable folder."""
    args = build_parser().parse_args(argv)
    out = (args.out if args.out is not None else args.folder) / "report.html"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        path = write_report(args.folder, out)
    except (GcsTrackerError, OSError) as exc:
        print(f"gcs-tracker report: {exc}", file=sys.stderr)
        return 2
    size_kb = path.stat().st_size / 1024
    print(f"wrote {path} ({size_kb:.0f} KiB)")
    return 0
