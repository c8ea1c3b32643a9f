"""The fixed camera's tilted-frame plan paired against the nadir plan on the buffer study's runs.

Runs the buffer study's fixed-camera, buffer-0 rows (bike and car, z_max 1000 m, no
rogue; the same configuration indices, seed, runs and random streams as ``gcs-tracker
study buffer``) twice, with ``TrackerParams.tilted_frame_plan`` off and on, in this
process (one core), and prints per kind the mean +- standard error of each metric and of
the paired difference (on - off).

    .venv/bin/python scripts/tilted_frame_pairs.py --seed 1 --runs 35
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from gcs_tracker.sim.closed_loop import SimConfig, simulate_batch
from gcs_tracker.sim.studies import particle_generator, scenario_for_run, study_configs
from gcs_tracker.sim.traces import scan_catalogue

METRICS = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg")


def _mean_se(values: np.ndarray) -> str:
    return f"{values.mean():7.2f} +- {values.std(ddof=1) / math.sqrt(values.size):.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs", type=int, default=35)
    ap.add_argument("--kinds", nargs="+", default=["bike", "car"])
    args = ap.parse_args()
    for index, cfg in enumerate(study_configs("buffer")):
        if cfg.camera != "fixed" or cfg.buffer != 0.0 or cfg.target_kind not in args.kinds:
            continue
        traces = tuple(scan_catalogue(cfg.target_kind).require().traces)
        runs = range(args.runs)
        scenarios = [scenario_for_run(cfg, args.seed, r, traces, 300.0) for r in runs]
        metrics = {}
        for tilted in (False, True):
            params = replace(cfg.tracker_params(200), tilted_frame_plan=tilted)
            rngs = [particle_generator(args.seed, index, r) for r in runs]
            recs = simulate_batch(scenarios, SimConfig(params=params), rngs)
            metrics[tilted] = {m: np.array([rec.metrics[m] for rec in recs]) for m in METRICS}
        for m in METRICS:
            off, on = metrics[False][m], metrics[True][m]
            print(
                f"{cfg.target_kind} seed {args.seed} {m:27s} nadir {_mean_se(off)}  "
                f"tilted {_mean_se(on)}  difference {_mean_se(on - off)}"
            )


if __name__ == "__main__":
    main()
