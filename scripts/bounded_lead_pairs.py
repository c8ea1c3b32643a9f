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
from tilted_frame_pairs import Metrics, paired_rows, print_pairs  # beside this script

from gcs_tracker.core.camera import frame_centre_m
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.sim.closed_loop import SessionRecord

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


def frame_lags(recs: list[SessionRecord]) -> Metrics:
    lags = np.array([frame_lag(rec) for rec in recs])
    return {"frame_lag_m": lags[:, 0], "frame_lag_z": lags[:, 1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs", type=int, default=35)
    ap.add_argument("--kinds", nargs="+", default=["bike", "car"])
    ap.add_argument("--tilted", action="store_true", help="tilted-frame plan on in both")
    args = ap.parse_args()

    def params_for(params: TrackerParams, on: bool) -> TrackerParams:
        return replace(params, bounded_lead=on, tilted_frame_plan=args.tilted)

    for cfg, metrics in paired_rows(args.seed, args.runs, args.kinds, params_for, frame_lags):
        print_pairs(cfg, args.seed, metrics, "rate-limited", "bounded")


if __name__ == "__main__":
    main()
