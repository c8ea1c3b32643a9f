"""The demo's picture (``demo.png``): ground tracks of the targets and the vehicle, and
the altitude flown against the planned one, from the truth logs and the status log."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

HOME = "47.397742,8.545594,488.0"  # sim-vehicle's default home; the replay's origin (demo)


def _iter_status(path: Path) -> Iterator[dict[str, Any]]:
    with contextlib.suppress(OSError), path.open(encoding="utf-8") as fh:
        for line in fh:
            with contextlib.suppress(ValueError):
                doc = json.loads(line)
                if isinstance(doc, dict):
                    yield doc


def plot_demo(
    vehicle_rows: list[dict[str, Any]],
    target_rows: list[dict[str, Any]],
    status_path: Path,
    path: Path,
    metrics: dict[str, Any],
) -> Path:
    """Ground tracks of the targets, the vehicle's path, and altitude (actual, planned)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu

    lat, lon, alt = (float(v) for v in HOME.split(","))
    origin = GeoOrigin(lat, lon, alt)
    t0 = float(metrics["t_start_s"])
    fig, (ax_xy, ax_z) = plt.subplots(1, 2, figsize=(12, 5.5), width_ratios=(1.1, 1))
    by_id: dict[str, list[tuple[float, float, float]]] = {}
    for r in target_rows:
        by_id.setdefault(str(r["id"]), []).append((r["t_s"], r["lat_deg"], r["lon_deg"]))
    for tid, pts in sorted(by_id.items()):
        arr = np.array(sorted(pts))
        enu = geodetic_to_enu(origin, arr[:, 1], arr[:, 2])
        (line,) = ax_xy.plot(enu[:, 0], enu[:, 1], lw=1.2, label=f"target {tid}")
        ax_xy.plot(enu[-1, 0], enu[-1, 1], "o", color=line.get_color(), ms=4)
    v_t = np.array([float(r.get("t_unix_s", r["t_s"])) for r in vehicle_rows])
    v_enu = geodetic_to_enu(
        origin,
        np.array([float(r["lat_deg"]) for r in vehicle_rows]),
        np.array([float(r["lon_deg"]) for r in vehicle_rows]),
    )
    v_alt = np.array([float(r["alt_m"]) for r in vehicle_rows])
    ax_xy.plot(v_enu[:, 0], v_enu[:, 1], "k-", lw=1.8, label="vehicle")
    ax_xy.plot(v_enu[0, 0], v_enu[0, 1], "k^", ms=7, label="home")
    ax_xy.set(xlabel="east (m)", ylabel="north (m)", title="ground tracks")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize=8, loc="best")
    ax_z.plot(v_t - t0, v_alt, "k-", label="vehicle altitude")
    plan = [
        (float(d["t_s"]) - t0, float(d["desired_alt_m"]))
        for d in _iter_status(status_path)
        if d.get("desired_alt_m") is not None
    ]
    if plan:
        pt = np.array(plan)
        ax_z.plot(pt[:, 0], pt[:, 1], "--", color="tab:orange", label="planned altitude")
    ax_z.axvspan(0.0, float(metrics["duration_s"]), color="tab:green", alpha=0.08, label="scored")
    ax_z.set(xlabel="time since the first target fix (s)", ylabel="altitude above home (m)")
    ax_z.set_title(
        f"{metrics['camera']} camera: {metrics['out_of_frame_pct']:.1f} % out of frame, "
        f"flight time {metrics['normalized_flight_time_pct']:.1f} %",
        fontsize=10,
    )
    ax_z.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
