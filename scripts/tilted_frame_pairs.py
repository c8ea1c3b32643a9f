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
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np

from gcs_tracker.core.params import TrackerParams
from gcs_tracker.sim.closed_loop import SessionRecord, SimConfig, simulate_batch
from gcs_tracker.sim.studies import StudyConfig, particle_generator, scenario_for_run, study_configs
from gcs_tracker.sim.traces import scan_catalogue

METRICS = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg")
Metrics = dict[str, np.ndarray]


def _mean_se(values: np.ndarray) -> str:
    return f"{values.mean():7.2f} +- {values.std(ddof=1) / math.sqrt(values.size):.2f}"


def paired_rows(
    seed: int,
    n_runs: int,
    kinds: list[str],
    params_for: Callable[[TrackerParams, bool], TrackerParams],
    extra: Callable[[list[SessionRecord]], Metrics] | None = None,
) -> Iterator[tuple[StudyConfig, dict[bool, Metrics]]]:
    """The buffer study's fixed-camera, buffer-0 rows of ``kinds``, each flown with
    ``params_for(params, False)`` and ``params_for(params, True)`` on the same runs: per
    row, the metrics (and ``extra``'s) of every run, off and on."""
    for index, cfg in enumerate(study_configs("buffer")):
        if cfg.camera != "fixed" or cfg.buffer != 0.0 or cfg.target_kind not in kinds:
            continue
        traces = tuple(scan_catalogue(cfg.target_kind).require().traces)
        runs = range(n_runs)
        scenarios = [scenario_for_run(cfg, seed, r, traces, 300.0) for r in runs]
        metrics = {}
        for on in (False, True):
            params = params_for(cfg.tracker_params(200), on)
            rngs = [particle_generator(seed, index, r) for r in runs]
            recs = simulate_batch(scenarios, SimConfig(params=params), rngs)
            got = {m: np.array([rec.metrics[m] for rec in recs]) for m in METRICS}
            metrics[on] = got | (extra(recs) if extra else {})
        yield cfg, metrics


def print_pairs(
    cfg: StudyConfig, seed: int, metrics: dict[bool, Metrics], off_name: str, on_name: str
) -> None:
    """Each metric's mean +- standard error off, on, and of the paired difference."""
    for m in metrics[False]:
        off, on = metrics[False][m], metrics[True][m]
        print(
            f"{cfg.target_kind} seed {seed} {m:27s} {off_name} {_mean_se(off)}  "
            f"{on_name} {_mean_se(on)}  difference {_mean_se(on - off)}",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs", type=int, default=35)
    ap.add_argument("--kinds", nargs="+", default=["bike", "car"])
    args = ap.parse_args()
    rows = paired_rows(
        args.seed, args.runs, args.kinds, lambda p, on: replace(p, tilted_frame_plan=on)
    )
    for cfg, metrics in rows:
        print_pairs(cfg, args.seed, metrics, "nadir", "tilted")


if __name__ == "__main__":
    main()
