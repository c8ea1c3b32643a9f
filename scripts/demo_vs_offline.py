"""Fly a live demo's session offline, like for like, and print the scores side by side.

    .venv/bin/python scripts/demo_vs_offline.py DEMO_DIR [--duration-s 120]

DEMO_DIR is a ``gcs-tracker demo`` output (``metrics.json``, ``vehicle.jsonl``,
``targets.jsonl``) of a demo that draws its scenario for ``--duration-s`` (the replay's
``--tail-s``). The offline closed loop flies the demo's scenario with the demo's camera,
field of view and ceiling (:func:`gcs_tracker.tools.demo_twin.offline_twins`): as
``gcs-tracker simulate`` does, over the demo's scored stretch, and that stretch from the
live start state. The last against the demo is what the live path (links, delays, clock
scaling, sim-vehicle's truth model) adds; the first two differ by the stretch, the second
and third by the start state.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
from gcs_tracker.tools.demo_twin import live_start, offline_twins


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("demo_dir", type=Path)
    p.add_argument("--duration-s", type=float, default=120.0, help="the demo's --duration-s")
    args = p.parse_args(argv)
    folder: Path = args.demo_dir
    live = json.loads((folder / "metrics.json").read_text())
    overrides = [
        f"camera.mount={live['camera']}",
        f"camera.fov_h_deg={live['fov_h_deg']}",
        f"camera.fov_v_deg={live['fov_v_deg']}",
        f"altitude.z_max_m={live['z_max_m']}",
    ]
    params = load_settings(DEFAULT_CONFIG, overrides).to_tracker_params()
    start = live_start(folder)
    scored_s = float(live["duration_s"])
    print(f"{folder}: {live['scenario']}, seed {live['seed']}, rogue {live['rogue']}, "
          f"{live['camera']} camera; tracking from scenario time {start.tau0_s:.1f} s at "
          f"{start.alt_m:.1f} m, scored {scored_s:.1f} s")  # fmt: skip
    twins = offline_twins(params, live["scenario"], int(live["seed"]), bool(live["rogue"]),
                          args.duration_s, start, scored_s)  # fmt: skip
    for name, rec in twins.items():
        m = rec.metrics
        print(f"{name:<12}{m['out_of_frame_pct']:6.1f} % out of frame, flight time "
              f"{m['normalized_flight_time_pct']:5.1f} %, p95 tilt {m['p95_tilt_deg']:5.2f} deg, "
              f"peak {float(np.max(rec.vehicle_pos_m[:, 2])):6.1f} m, rejected at "
              f"{[round(t, 1) for t, _ in rec.rejections]} s")  # fmt: skip
    t_track_s = start.tau0_s + float(json.loads(
        (folder / "targets.jsonl").read_text().splitlines()[0])["t_s"])  # fmt: skip
    rejected = [round(t - t_track_s, 1) for t in live["rejected_at_s"].values()]
    print(f"{'live demo':<12}{live['out_of_frame_pct']:6.1f} % out of frame, flight time "
          f"{live['normalized_flight_time_pct']:5.1f} %, p95 tilt {live['p95_tilt_deg']:5.2f} "
          f"deg, peak {live['peak_altitude_m']:6.1f} m, rejected at {rejected} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
