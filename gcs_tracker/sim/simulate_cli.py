"""``gcs-tracker simulate``: one offline closed-loop session, its metrics and its picture.

Writes ``DIR/metrics.json`` (the paper's metrics and the session's settings) and
``DIR/session.png`` (ground tracks, vehicle path, altitude, attitude, out-of-frame count:
the paper's Fig. 3.3/3.4).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from gcs_tracker.core.params import AltitudeParams, CameraParams, RejectionParams, TrackerParams
from gcs_tracker.errors import GcsTrackerError
from gcs_tracker.sim.closed_loop import SimConfig, simulate
from gcs_tracker.sim.plots import plot_session
from gcs_tracker.sim.scenarios import make_scenario, recordings_scan
from sim_vehicle.errors import ParamError
from sim_vehicle.wind import WindParams


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcs-tracker simulate", description="Run one offline closed-loop tracking session."
    )
    p.add_argument("--scenario", choices=("walk", "bike", "car"), default="walk")
    p.add_argument("--camera", choices=("gimbaled", "fixed"), default="gimbaled")
    p.add_argument("--rogue", action="store_true", help="one target turned 150-180 deg away")
    p.add_argument(
        "--rejection",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="allow target rejection (default on)",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, default=300.0, help="session length (s)")
    p.add_argument("--z-max", type=float, default=200.0, help="altitude ceiling (m)")
    p.add_argument("--fov", type=float, default=70.0, help="camera field of view (deg)")
    p.add_argument("--buffer", type=float, default=0.0, help="frame buffer fraction [0, 1)")
    p.add_argument("--gps-rate", type=float, default=1.0, help="fix rate (Hz)")
    p.add_argument("--gps-noise", type=float, default=0.0, help="fix position noise (m, 1 sigma)")
    p.add_argument("--gps-latency", type=float, default=0.0, help="fix latency (s)")
    p.add_argument("--wind-east", type=float, default=0.0, help="mean wind to the east (m/s)")
    p.add_argument("--wind-north", type=float, default=0.0, help="mean wind to the north (m/s)")
    p.add_argument("--gust", type=float, default=0.0, help="gust sigma per axis (m/s)")
    p.add_argument(
        "--traces",
        choices=("real", "auto", "synthetic"),
        default="real",
        help="target source: real GPS traces (data/traces and $GCS_TRACKER_TRACES; an error "
        "if there is none), auto (real if any, else synthetic) or synthetic (default: real)",
    )
    p.add_argument("--out", type=Path, default=Path("out/simulate"), help="output directory")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    try:
        fov = math.radians(args.fov)
        params = TrackerParams(
            camera=CameraParams(
                gimbaled=args.camera == "gimbaled", fov_h_rad=fov, fov_v_rad=fov, buffer=args.buffer
            ),
            altitude=replace(AltitudeParams(), z_max_m=args.z_max),
            rejection=replace(RejectionParams(), enabled=args.rejection),
        )
        sim = SimConfig(
            params=params,
            duration_s=args.duration,
            gps_rate_hz=args.gps_rate,
            gps_noise_m=args.gps_noise,
            gps_latency_s=args.gps_latency,
            wind=None
            if args.wind_east == args.wind_north == args.gust == 0.0
            else WindParams(
                mean_ned_m_s=(args.wind_north, args.wind_east, 0.0),
                gust_sigma_m_s=(args.gust, args.gust, 0.5 * args.gust),
            ),
        )
        traces, scan = recordings_scan(args.scenario, args.traces)
        print(scan.summary() if scan is not None else f"synthetic {args.scenario} tracks")
        seq = np.random.SeedSequence(args.seed)
        scn_rng, sim_rng = (np.random.default_rng(s) for s in seq.spawn(2))
        scenario = make_scenario(
            args.scenario,
            scn_rng,
            duration_s=args.duration,
            rogue=args.rogue,
            traces=traces,
        )
        t0 = time.perf_counter()
        rec = simulate(scenario, sim, sim_rng)
        elapsed_s = time.perf_counter() - t0
    except (GcsTrackerError, ParamError, ValueError) as exc:
        print(f"gcs-tracker simulate: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "settings": {
            "scenario": args.scenario,
            "camera": args.camera,
            "rogue": args.rogue,
            "rejection": args.rejection,
            "seed": args.seed,
            "duration_s": args.duration,
            "z_max_m": args.z_max,
            "fov_deg": args.fov,
            "buffer": args.buffer,
            "gps_rate_hz": args.gps_rate,
            "gps_noise_m": args.gps_noise,
            "gps_latency_s": args.gps_latency,
            "wind_east_m_s": args.wind_east,
            "wind_north_m_s": args.wind_north,
            "gust_sigma_m_s": args.gust,
            "source": rec.source,
            "rogue_indices": list(rec.rogue_indices),
        },
        "traces": scan.as_dict() if scan is not None else {"synthetic": args.scenario},
        "metrics": rec.metrics,
        "rejections": [
            {"t_s": t, "target": j, "reason": r}
            for (t, j), r in zip(rec.rejections, rec.reasons, strict=True)
        ],
        "bad_fixes": rec.bad_fixes,
        "wall_time_s": elapsed_s,
    }
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    title = (
        f"{args.scenario}, {args.camera} camera, rejection {'on' if args.rejection else 'off'}"
        f"{', rogue' if args.rogue else ''}, seed {args.seed}: out of frame "
        f"{rec.metrics['out_of_frame_pct']:.0f} %, flight time "
        f"{rec.metrics['normalized_flight_time_pct']:.0f} %, mean altitude "
        f"{rec.metrics['mean_altitude_m']:.0f} m"
    )
    png = plot_session(rec, out / "session.png", title=title)
    m = rec.metrics
    print(
        f"out of frame {m['out_of_frame_pct']:.1f} %, normalised flight time "
        f"{m['normalized_flight_time_pct']:.1f} %, mean altitude {m['mean_altitude_m']:.1f} m, "
        f"mean tilt {m['mean_tilt_deg']:.1f} deg ({elapsed_s:.2f} s wall)"
    )
    print(f"targets: perturbed copies of {rec.source}")
    print(f"wrote {out / 'metrics.json'} and {png}")
    return 0
