"""The body-fixed camera's bounded lead paired against the rate-limited lean on the same runs.

Runs the buffer study's fixed-camera, buffer-0 rows (bike and car, z_max 1000 m, no
rogue; the same configuration indices, seed, runs and random streams as ``gcs-tracker
study buffer``) twice, with ``TrackerParams.bounded_lead`` off and on (``--tilted``: with
the tilted-frame plan on in both), in this process (one core), and prints per kind the
mean +- standard error of each metric and of the paired difference (on - off). Besides
the sessions' metrics, ``frame_lag_m`` is the time mean, over the samples where the
plan's centre moves faster than 3 m/s, of where the camera's frame centre lands along
the plan's direction of motion relative to the planned centre (negative: behind), and
``frame_lag_z`` the same over the altitude.

    .venv/bin/python scripts/bounded_lead_pairs.py --seed 1 --runs 35
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from gcs_tracker.core.camera import frame_centre_m
from gcs_tracker.sim.closed_loop import SessionRecord, SimConfig, simulate_batch
from gcs_tracker.sim.studies import particle_generator, scenario_for_run, study_configs
from gcs_tracker.sim.traces import scan_catalogue

METRICS = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg")
MOVING_M_S = 3.0


def frame_lag(rec: SessionRecord) -> tuple[float, float]:
    """Mean along-track offset (m, and over the altitude) of the frame centre from the plan's."""
    centre = frame_centre_m(rec.vehicle_pos_m, rec.phi_rad, rec.theta_rad, rec.camera)
    vel = np.gradient(rec.planned_xy_m, rec.t_s, axis=0)
    speed = np.linalg.norm(vel, axis=-1)
    moving = np.isfinite(speed) & (speed > MOVING_M_S)
    along = np.sum((centre - rec.planned_xy_m) * vel, axis=-1) / np.maximum(speed, 1e-9)
    if not np.any(moving):
        return math.nan, math.nan
    z = rec.vehicle_pos_m[moving, 2]
    return float(np.mean(along[moving])), float(np.mean(along[moving] / z))


def _mean_se(values: np.ndarray) -> str:
    return f"{values.mean():7.2f} +- {values.std(ddof=1) / math.sqrt(values.size):.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs", type=int, default=35)
    ap.add_argument("--kinds", nargs="+", default=["bike", "car"])
    ap.add_argument("--tilted", action="store_true", help="tilted-frame plan on in both")
    args = ap.parse_args()
    for index, cfg in enumerate(study_configs("buffer")):
        if cfg.camera != "fixed" or cfg.buffer != 0.0 or cfg.target_kind not in args.kinds:
            continue
        traces = tuple(scan_catalogue(cfg.target_kind).require().traces)
        runs = range(args.runs)
        scenarios = [scenario_for_run(cfg, args.seed, r, traces, 300.0) for r in runs]
        metrics = {}
        for bounded in (False, True):
            params = replace(
                cfg.tracker_params(200), bounded_lead=bounded, tilted_frame_plan=args.tilted
            )
            rngs = [particle_generator(args.seed, index, r) for r in runs]
            recs = simulate_batch(scenarios, SimConfig(params=params), rngs)
            got = {m: np.array([rec.metrics[m] for rec in recs]) for m in METRICS}
            lags = np.array([frame_lag(rec) for rec in recs])
            got["frame_lag_m"], got["frame_lag_z"] = lags[:, 0], lags[:, 1]
            metrics[bounded] = got
        for m in metrics[False]:
            off, on = metrics[False][m], metrics[True][m]
            print(
                f"{cfg.target_kind} seed {args.seed} {m:27s} rate-limited {_mean_se(off)}  "
                f"bounded {_mean_se(on)}  difference {_mean_se(on - off)}",
                flush=True,
            )


if __name__ == "__main__":
    main()
