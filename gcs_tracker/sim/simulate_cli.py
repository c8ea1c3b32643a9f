"""``gcs-tracker simulate``: one offline closed-loop session, its metrics and its picture.

Writes ``DIR/metrics.json`` (the paper's metrics and the session's settings),
``DIR/session.png`` (ground tracks, vehicle path, altitude, attitude, out-of-frame count:
the paper's Fig. 3.3/3.4) and ``DIR/report.html``, the session report a demo writes too
(:mod:`gcs_tracker.sim.session_report`).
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
from gcs_tracker.flags import add_flags, parser
from gcs_tracker.sim.closed_loop import SimConfig, simulate
from gcs_tracker.sim.plots import plot_session
from gcs_tracker.sim.scenarios import make_scenario, recordings_scan
from gcs_tracker.sim.session_report import from_record, render_html
from sim_vehicle.errors import ParamError
from sim_vehicle.wind import WindParams


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker simulate``."""
    p = parser("gcs-tracker simulate", "Run one offline closed-loop tracking session.")
    own = {"--camera": "gimbaled", "--rejection": True, "--seed": 1, "--z-max-m": 200.0,
           "--fov-deg": 70.0, "--buffer": 0.0, "--source": "real",
           "--out": Path("out/simulate")}  # fmt: skip
    names = ["--scenario", "--camera", "--rogue", "--rejection", "--seed", "--duration-s",
             "--z-max-m", "--fov-deg", "--buffer", "--gps-rate-hz", "--gps-noise-m",
             "--gps-latency-s", "--wind-east-m-s", "--wind-north-m-s", "--gust-sigma-m-s",
             "--source", "--out"]  # fmt: skip
    add_flags(p, names, own)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        fov = math.radians(args.fov_deg)
        params = TrackerParams(
            camera=CameraParams(
                gimbaled=args.camera == "gimbaled", fov_h_rad=fov, fov_v_rad=fov, buffer=args.buffer
            ),
            altitude=replace(AltitudeParams(), z_max_m=args.z_max_m),
            rejection=replace(RejectionParams(), enabled=args.rejection),
        )
        sim = SimConfig(
            params=params,
            duration_s=args.duration_s,
            gps_rate_hz=args.gps_rate_hz,
            gps_noise_m=args.gps_noise_m,
            gps_latency_s=args.gps_latency_s,
            wind=None
            if args.wind_east_m_s == args.wind_north_m_s == args.gust_sigma_m_s == 0.0
            else WindParams(
                mean_ned_m_s=(args.wind_north_m_s, args.wind_east_m_s, 0.0),
                gust_sigma_m_s=(*(args.gust_sigma_m_s,) * 2, 0.5 * args.gust_sigma_m_s),
            ),
        )
        traces, scan = recordings_scan(args.scenario, args.source)
        print(scan.summary() if scan is not None else f"synthetic {args.scenario} tracks")
        seq = np.random.SeedSequence(args.seed)
        scn_rng, sim_rng = (np.random.default_rng(s) for s in seq.spawn(2))
        scenario = make_scenario(
            args.scenario,
            scn_rng,
            duration_s=args.duration_s,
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
            "duration_s": args.duration_s,
            "z_max_m": args.z_max_m,
            "fov_deg": args.fov_deg,
            "buffer": args.buffer,
            "gps_rate_hz": args.gps_rate_hz,
            "gps_noise_m": args.gps_noise_m,
            "gps_latency_s": args.gps_latency_s,
            "wind_east_m_s": args.wind_east_m_s,
            "wind_north_m_s": args.wind_north_m_s,
            "gust_sigma_m_s": args.gust_sigma_m_s,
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
    report = from_record(rec, title, args.z_max_m, math.degrees(params.vehicle.tilt_max_rad))
    (out / "report.html").write_text(render_html(report), encoding="utf-8")
    m = rec.metrics
    print(
        f"out of frame {m['out_of_frame_pct']:.1f} %, normalised flight time "
        f"{m['normalized_flight_time_pct']:.1f} %, mean altitude {m['mean_altitude_m']:.1f} m, "
        f"mean tilt {m['mean_tilt_deg']:.1f} deg ({elapsed_s:.2f} s wall)"
    )
    print(f"targets: perturbed copies of {rec.source}")
    print(f"wrote {out / 'metrics.json'}, {png} and {out / 'report.html'}")
    return 0
