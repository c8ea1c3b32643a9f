"""Paired study runs of two versions of the code: the buffer study's buffer-0 rows.

``run`` simulates the buffer study's buffer-0 rows (walk, bike, car; gimbaled and fixed
camera; z_max 1000 m, no rogue, no rejection; the seed, runs and random streams of
``gcs-tracker study buffer``) with the ``gcs_tracker`` on the import path, in this
process, and writes each run's metrics to a JSON file. Run it once per version (a
``git worktree`` of the other commit on ``PYTHONPATH``), then ``compare`` prints per row
the mean +- standard error of each metric and of the paired difference (new - old):

    PYTHONPATH=/tmp/old .venv/bin/python scripts/code_pairs.py run /tmp/old.json
    .venv/bin/python scripts/code_pairs.py run /tmp/new.json
    .venv/bin/python scripts/code_pairs.py compare /tmp/old.json /tmp/new.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

import gcs_tracker
from gcs_tracker.sim.closed_loop import SimConfig, simulate_batch
from gcs_tracker.sim.studies import particle_generator, scenario_for_run, study_configs
from gcs_tracker.sim.traces import scan_catalogue

METRICS = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg")


def _run(out_path: str, kinds: list[str], seed: int, n_runs: int) -> None:
    print(f"gcs_tracker from {gcs_tracker.__file__}", file=sys.stderr)
    rows: dict[str, dict[str, list[float]]] = {}
    for index, cfg in enumerate(study_configs("buffer")):
        if cfg.buffer != 0.0 or cfg.target_kind not in kinds:
            continue
        traces = tuple(scan_catalogue(cfg.target_kind).require().traces)
        runs = range(n_runs)
        scenarios = [scenario_for_run(cfg, seed, r, traces, 300.0) for r in runs]
        rngs = [particle_generator(seed, index, r) for r in runs]
        recs = simulate_batch(scenarios, SimConfig(params=cfg.tracker_params(200)), rngs)
        rows[f"{cfg.target_kind} {cfg.camera}"] = {
            m: [float(rec.metrics[m]) for rec in recs] for m in METRICS
        }
        print(f"{cfg.target_kind} {cfg.camera}: done", file=sys.stderr)
    with open(out_path, "w") as fh:
        json.dump(rows, fh)


def _mean_se(values: np.ndarray) -> str:
    return f"{values.mean():10.4g} +- {values.std(ddof=1) / math.sqrt(values.size):.2g}"


def _compare(old_path: str, new_path: str) -> None:
    with open(old_path) as fh:
        old = json.load(fh)
    with open(new_path) as fh:
        new = json.load(fh)
    for row, metrics in old.items():
        for m, values in metrics.items():
            a, b = np.array(values), np.array(new[row][m])
            print(
                f"{row:14s} {m:27s} old {_mean_se(a)}  new {_mean_se(b)}  "
                f"difference {_mean_se(b - a)}  equal runs {int(np.sum(a == b))}/{a.size}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate the rows, write the metrics to OUT")
    run.add_argument("out")
    run.add_argument("--kinds", nargs="+", default=["walk", "bike", "car"])
    run.add_argument("--seed", type=int, default=1)
    run.add_argument("--runs", type=int, default=35)
    cmp = sub.add_parser("compare", help="paired differences of two run files")
    cmp.add_argument("old")
    cmp.add_argument("new")
    args = ap.parse_args()
    if args.command == "run":
        _run(args.out, args.kinds, args.seed, args.runs)
    else:
        _compare(args.old, args.new)


if __name__ == "__main__":
    main()
