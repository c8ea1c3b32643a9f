"""``gcs-tracker study rejection|buffer|fov|hard``: Table 3.2, Fig. 3.5, Fig. 3.7, hard cases.

Writes ``DIR/<study>.json`` (one row per configuration), ``DIR/<study>.md`` (our numbers
beside the paper's, the findings checked, differences explained) and ``DIR/<study>*.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gcs_tracker.errors import GcsTrackerError
from gcs_tracker.flags import add_flags, parser
from gcs_tracker.sim.closed_loop import SimConfig
from gcs_tracker.sim.hard_report import write_hard
from gcs_tracker.sim.studies import STUDIES, json_rows, run_study, study_configs
from gcs_tracker.sim.study_report import STUDY_WRITERS
from gcs_tracker.sim.traces import scan_catalogue


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker study``."""
    p = parser("gcs-tracker study", "Reproduce one of the paper's trade studies.")
    p.add_argument("study", choices=STUDIES, help="the study: %(choices)s")
    own = {"--out": Path("out/studies"), "--seed": 1, "--particles": 200}
    names = ["--runs", "--out", "--seed", "--workers", "--scheduler", "--duration-s",
             "--particles", "--chunk", "--no-progress"]  # fmt: skip
    add_flags(p, names, own)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        kinds = sorted({c.target_kind for c in study_configs(args.study)})
        scans = {k: scan_catalogue(k).require() for k in kinds}  # real traces only
        for scan in scans.values():
            print(scan.summary())
        traces = {k: scan.traces for k, scan in scans.items()}
        t0 = time.perf_counter()
        rows = run_study(
            args.study,
            args.runs,
            args.seed,
            traces_by_kind=traces,
            sim=SimConfig(duration_s=args.duration_s),
            n_particles=args.particles,
            chunk_runs=args.chunk,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not args.no_progress,
        )
        elapsed_s = time.perf_counter() - t0
    except GcsTrackerError as exc:
        print(f"gcs-tracker study: {exc}", file=sys.stderr)
        return 2
    for r in rows:  # name the recordings: those loaded, and those the runs drew
        r["traces"] = scans[r["target_kind"]].as_dict()
        r["recordings_drawn"] = sorted({s.split("@")[0] for s in r["per_run"]["source"]})
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    stored = json_rows(args.study, rows)
    (out / f"{args.study}.json").write_text(json.dumps(stored, indent=2) + "\n")
    (out / f"{args.study}_runs.json").write_text(json.dumps(rows, indent=1) + "\n")
    writers = {**STUDY_WRITERS, "hard": write_hard}
    files = writers[args.study](rows, out, elapsed_s)
    print(f"{args.study} study: {len(rows)} configurations x {args.runs} runs in {elapsed_s:.1f} s")
    for f in [out / f"{args.study}.json", *files]:
        print(f"  wrote {f}")
    return 0
