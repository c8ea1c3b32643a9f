"""Fly a live demo's session offline, like for like, and print both scores.

    .venv/bin/python scripts/demo_vs_offline.py DEMO_DIR [--duration-s 120]

DEMO_DIR is a ``gcs-tracker demo`` output (its ``metrics.json``, ``vehicle.jsonl`` and
``targets.jsonl``) of a demo that draws its scenario for ``--duration-s`` (the replay's
``--tail-s``). The offline closed loop (:func:`gcs_tracker.sim.closed_loop.simulate`,
the demo's configuration with its camera) flies the demo's scenario (kind, seed, rogue,
``--duration-s`` as the demo was given it) three ways:

1. as ``gcs-tracker simulate`` does: scenario time 0 on, 20 m above the group;
2. over the demo's scored stretch: from the scenario time the vehicle entered attitude
   control (``tau0``, from the truth logs), 20 m above the group then;
3. that stretch from the live start state: hovering where and as high as the vehicle
   was at ``tau0`` (home, the group's initial centroid, after the take-off).

The difference of 3 to the demo is what the live path (links, delays, clock scaling,
sim-vehicle's truth model) adds; 1 to 2 is the stretch, 2 to 3 the start state.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
from gcs_tracker.sim.closed_loop import SimConfig, simulate
from gcs_tracker.sim.scenarios import Scenario, make_scenarios

TRACKING_MODES = ("OFFBOARD", "GUIDED")


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def live_start(folder: Path) -> tuple[float, dict[str, Any]]:
    """The scenario time at which the vehicle entered attitude control, and its row."""
    t0_s = float(_rows(folder / "targets.jsonl")[0]["t_s"])  # scenario time 0
    for row in _rows(folder / "vehicle.jsonl"):
        if row["armed"] and row["mode"] in TRACKING_MODES:
            return float(row["t_unix_s"]) - t0_s, row
    raise SystemExit(f"{folder}: the vehicle never entered attitude control")


def from_tau(sc: Scenario, tau0_s: float) -> Scenario:
    """The scenario from ``tau0_s`` on, its time restarting at 0."""
    k = round(tau0_s / float(sc.t_s[1] - sc.t_s[0]))
    return replace(sc, t_s=sc.t_s[k:] - sc.t_s[k], pos_m=sc.pos_m[:, k:],
                   speed_m_s=sc.speed_m_s[:, k:], cog_rad=sc.cog_rad[:, k:])  # fmt: skip


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("demo_dir", type=Path)
    p.add_argument("--duration-s", type=float, default=120.0, help="the demo's --duration-s")
    args = p.parse_args(argv)
    folder: Path = args.demo_dir
    live = json.loads((folder / "metrics.json").read_text())
    camera = str(live["camera"])
    overrides = [
        f"camera.mount={camera}",
        f"camera.fov_h_deg={live['fov_h_deg']}",
        f"camera.fov_v_deg={live['fov_v_deg']}",
        f"altitude.z_max_m={live['z_max_m']}",
    ]
    params = load_settings(DEFAULT_CONFIG, overrides).to_tracker_params()
    tau0_s, row = live_start(folder)
    scored_s = float(live["duration_s"])
    sc = make_scenarios(live["scenario"], 1, int(live["seed"]), rogue=bool(live["rogue"]),
                        duration_s=args.duration_s, dt_s=params.horizon.dt_s,
                        tail_s=tau0_s + scored_s)[0]  # fmt: skip
    stretch = from_tau(sc, tau0_s)
    home_offset = sc.pos_m[:, 0].mean(axis=0) - stretch.pos_m[:, 0].mean(axis=0)
    sim_rng = np.random.SeedSequence(int(live["seed"])).spawn(2)[1]
    runs = [
        ("offline (simulate)", sc, SimConfig(params=params, duration_s=args.duration_s)),
        ("demo's stretch", stretch, SimConfig(params=params, duration_s=scored_s)),
        ("stretch, live start", stretch, SimConfig(params=params, duration_s=scored_s,
         start_offset_m=(float(home_offset[0]), float(home_offset[1])),
         start_alt_m=float(row["alt_m"]))),
    ]  # fmt: skip
    print(f"{folder}: {live['scenario']}, seed {live['seed']}, rogue {live['rogue']}, "
          f"{camera} camera; tracking from scenario time {tau0_s:.1f} s at "
          f"{row['alt_m']:.1f} m, scored {scored_s:.1f} s; {sc.source}")  # fmt: skip
    for name, scenario, sim in runs:
        rec = simulate(scenario, sim, np.random.default_rng(sim_rng))
        m = rec.metrics
        print(f"{name:<22}{m['out_of_frame_pct']:6.1f} % out of frame, flight time "
              f"{m['normalized_flight_time_pct']:5.1f} %, peak "
              f"{rec.vehicle_pos_m[:, 2].max():6.1f} m, rejected at "
              f"{[round(t, 1) for t, _ in rec.rejections]} s")  # fmt: skip
    t_track = float(row["t_unix_s"])
    rejected = [round(t - t_track, 1) for t in live["rejected_at_s"].values()]
    print(f"{'live demo':<22}{live['out_of_frame_pct']:6.1f} % out of frame, flight time "
          f"{live['normalized_flight_time_pct']:5.1f} %, peak {live['peak_altitude_m']:6.1f} m, "
          f"rejected at {rejected} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
