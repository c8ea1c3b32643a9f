"""Command line: argument dispatch only. Each subcommand lives in its own module.

``gcs-tracker [run options]`` runs the real-time service; ``gcs-tracker SUBCOMMAND ...``
runs one of the tools below. Subcommand modules are imported lazily so that
``gcs-tracker bench`` does not pay for asyncio/MQTT imports and vice versa. Every
subcommand's options come from one table, :data:`gcs_tracker.flags.FLAGS`.
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import argparse

# subcommand -> (module, one-line help). Each module defines main(argv: list[str]) -> int
# and build_parser() -> argparse.ArgumentParser (its options, from gcs_tracker.flags).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("gcs_tracker.config.run", "run the tracker service (the default)"),
    "bench": ("gcs_tracker.bench", "benchmark the numeric core"),
    "simulate": ("gcs_tracker.sim.simulate_cli", "one offline closed-loop session"),
    "study": ("gcs_tracker.sim.study_cli", "reproduce the paper's trade studies"),
    "replay": ("gcs_tracker.tools.replay", "publish a scenario's target fixes over MQTT"),
    "score": ("gcs_tracker.tools.score", "the paper's metrics from truth logs"),
    "report": ("gcs_tracker.tools.report", "a session's logs as one self-contained HTML report"),
    "check-config": ("gcs_tracker.config.check_config", "validate a configuration file"),
    "demo": ("gcs_tracker.tools.demo", "broker + sim-vehicle + replay + tracker, then metrics"),
    "fuzz": ("gcs_tracker.tools.fuzz", "fuzz the fix intake and the MAVLink receive paths"),
}


def _usage() -> str:
    lines = ["usage: gcs-tracker [SUBCOMMAND] [options]", "", "subcommands:"]
    lines += [f"  {name:<13} {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += [
        "",
        "Without a subcommand, runs the service: gcs-tracker --link udpin:HOST:PORT ...",
        "(its options: gcs-tracker run --help; any subcommand: gcs-tracker SUBCOMMAND --help)",
    ]
    return "\n".join(lines)


def subcommand_parser(name: str) -> argparse.ArgumentParser:
    """The argument parser of subcommand ``name`` (its module is imported now)."""
    module = importlib.import_module(SUBCOMMANDS[name][0])
    p: argparse.ArgumentParser = module.build_parser()
    return p


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if args and args[0] in SUBCOMMANDS:
        name, rest = args[0], args[1:]
    else:
        name, rest = "run", args
    module = importlib.import_module(SUBCOMMANDS[name][0])
    code: int = module.main(rest)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
