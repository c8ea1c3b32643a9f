"""``gcs-tracker check-config [FILE] [--set section.key=value ...] [--camera fixed ...] [--json]``.

Loads a configuration exactly as the service would (file, then ``GCS_TRACKER_*``
environment variables, then the settings flags ``run`` takes, then ``--set``), prints the
validated settings and the derived core parameters, or prints every problem and exits
with status 2 (as ``run`` does for the same configuration).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

from gcs_tracker.config.settings import Settings, configured_values, settings_from_args
from gcs_tracker.errors import ConfigError
from gcs_tracker.flags import SETTINGS_FLAGS, add_flags, parser


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker check-config``: ``run``'s settings flags and ``--json``."""
    p = parser(
        "gcs-tracker check-config",
        "Validate a gcs-tracker configuration as the service would load it (the file, the "
        "environment, the flags below and --set) and show the result.",
    )
    p.add_argument("file", nargs="?", type=Path, help="TOML file (instead of --config)")
    add_flags(p, SETTINGS_FLAGS, configured=configured_values)
    add_flags(p, ["--json"])
    return p


def derived(settings: Settings) -> dict[str, Any]:
    """The core parameters the service will run with (SI units, radians)."""
    params = settings.to_tracker_params()
    out = dataclasses.asdict(params)
    out["vehicle"]["c_d_per_s"] = params.vehicle.c_d_per_s
    out["vehicle"]["c_dz_per_s"] = params.vehicle.c_dz_per_s
    out["horizon"]["n_steps"] = params.horizon.n_steps
    return out


def report(settings: Settings) -> dict[str, Any]:
    return {
        "settings": settings.model_dump(mode="json"),
        "tracker_params": derived(settings),
        "gate": dataclasses.asdict(settings.to_gate_config()),
    }


def _text(settings: Settings) -> str:
    rep = report(settings)
    lines = [f"configuration OK: {settings.config_file or '(defaults and environment only)'}"]
    for section, values in rep["settings"].items():
        if isinstance(values, dict):
            lines.append(f"[{section}]")
            lines += [f"  {k} = {json.dumps(v)}" for k, v in values.items()]
        else:
            lines.append(f"{section} = {json.dumps(values)}")
    p = rep["tracker_params"]
    lines += [
        "derived:",
        f"  c_d' = {p['vehicle']['c_d_per_s']:.4f} 1/s, "
        f"c_dz' = {p['vehicle']['c_dz_per_s']:.4f} 1/s",
        f"  tilt_max = {p['vehicle']['tilt_max_rad']:.4f} rad, "
        f"fov = {p['camera']['fov_h_rad']:.4f} x {p['camera']['fov_v_rad']:.4f} rad",
        f"  K = {p['horizon']['n_steps']} MPC steps of {p['horizon']['dt_s']} s",
        f"  camera half-angle tan = {math.tan(p['camera']['fov_h_rad'] / 2):.4f}",
    ]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.file is not None:
            args.config = args.file
        settings = settings_from_args(args)
        text = json.dumps(report(settings), indent=2) if args.json else _text(settings)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(text)
    return 0
