"""``gcs-tracker fuzz``: generated and mutated inputs through the receive paths, in-process.

Targets (``--target``):

* ``fix``: MQTT messages (native fixes and OwnTracks, valid and mutated, odd topics)
  through :class:`FixIntake` (``parse_fix``, :class:`FixGate`) into the core
  :class:`Tracker`, with gate ticks and tracker steps in between
  (:mod:`gcs_tracker.tools.fuzz_fix`);
* ``mavlink-tracker``: MAVLink datagrams into the tracker's link, the function a UDP
  datagram reaches (:mod:`gcs_tracker.tools.fuzz_mavlink`);
* ``mavlink-vehicle``: MAVLink datagrams into sim-vehicle's endpoint, its physics
  stepped between them;
* ``all``: the three, ``--n-inputs`` each.

It prints, per target, the inputs per second, the crashes (exceptions that escaped, or
that a last-resort handler had to catch) and the corruptions (broken invariants), each
with the seed and index that reproduce it and the file in ``--out`` holding the input's
bytes. Exit status 0 when nothing was found, 1 otherwise. The same ``--seed`` generates
the same inputs.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

from gcs_tracker.flags import Default, add_flags, parser
from gcs_tracker.tools import fuzz_fix, fuzz_mavlink
from gcs_tracker.tools.fuzz_findings import TargetReport

Runner = Callable[[int, int, Path], TargetReport]
TARGETS: dict[str, Runner] = {
    "fix": fuzz_fix.run,
    "mavlink-tracker": fuzz_mavlink.run_tracker,
    "mavlink-vehicle": fuzz_mavlink.run_vehicle,
}


def build_parser() -> argparse.ArgumentParser:
    p = parser("gcs-tracker fuzz", "Generated and mutated inputs through the receive paths.")
    add_flags(
        p,
        ["--target", "--n-inputs", "--seed", "--out", "--json"],
        {"--seed": Default(0, "0"), "--out": Path("out/fuzz")},
    )
    return p


def fuzz(target: str, n_inputs: int, seed: int, out: Path) -> list[TargetReport]:
    """Run the fuzzer on ``target`` (or every target for ``"all"``)."""
    names = list(TARGETS) if target == "all" else [target]
    with warnings.catch_warnings():  # numpy's warnings on odd values: the checks judge them
        warnings.simplefilter("ignore", RuntimeWarning)
        return [TARGETS[name](n_inputs, seed, out) for name in names]


def _text(r: TargetReport) -> str:
    lines = [
        f"{r.target}: {r.n_inputs} inputs in {r.elapsed_s:.1f} s ({r.inputs_per_s:.0f}/s), "
        f"{r.n_crashes} crashes, {r.n_corruptions} corruptions"
    ]
    top = ", ".join(f"{k} {v}" for k, v in r.outcomes.most_common(8))
    lines.append(f"  outcomes: {top}")
    for f in r.findings:
        lines.append(f"  {f.kind} at index {f.index} (seed {f.seed}, {f.mutation}): {f.what}")
        lines.append(f"    input: {f.saved}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.n_inputs < 1:
        print("gcs-tracker fuzz: --n-inputs must be >= 1", file=sys.stderr)
        return 2
    reports = fuzz(args.target, args.n_inputs, args.seed, args.out)
    if args.json:
        print(json.dumps([r.as_dict() for r in reports], indent=2))
    else:
        print("\n".join(_text(r) for r in reports))
    found = sum(r.n_crashes + r.n_corruptions for r in reports)
    return 1 if found else 0
