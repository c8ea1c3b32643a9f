"""Container health: is a process still writing its JSON-lines log?

``python -m gcs_tracker.tools.healthcheck FILE [--max-age-s S]`` exits 0 when FILE was
written within the last S seconds (wall clock) and its last complete line is a JSON
object, else 1 with the reason on stdout (what ``docker inspect`` shows). compose.yaml
points it at each service's own output: the tracker's status log (one document per
status period), sim-vehicle's truth log and the replayer's targets log. A process that
hangs, dies or writes garbage turns unhealthy within S seconds; one that never started
writing is unhealthy after the healthcheck's start period.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

TAIL_BYTES = 65_536  # the last line is looked for in the file's last 64 KiB


def check(path: Path, max_age_s: float, now_s: float) -> str | None:
    """The reason ``path`` is unhealthy, or None when it is healthy."""
    try:
        stat = path.stat()
    except OSError as exc:
        return f"{path}: not written yet ({exc.strerror})"
    age_s = now_s - stat.st_mtime
    if age_s > max_age_s:
        return f"{path}: last written {age_s:.1f} s ago (limit {max_age_s:g} s)"
    with path.open("rb") as fh:
        fh.seek(max(0, stat.st_size - TAIL_BYTES))
        lines = fh.read().split(b"\n")
    complete = [ln for ln in lines[:-1] if ln.strip()]  # the last may be half written
    if not complete:
        return f"{path}: no complete line yet"
    try:
        doc = json.loads(complete[-1])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return f"{path}: last line is not JSON ({exc})"
    if not isinstance(doc, dict):
        return f"{path}: last line is a JSON {type(doc).__name__}, not an object"
    return None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m gcs_tracker.tools.healthcheck",
        description="exit 0 if FILE is a fresh JSON-lines log, else 1 with the reason",
    )
    ap.add_argument("file", type=Path, help="the JSON-lines log the process keeps writing")
    ap.add_argument("--max-age-s", type=float, default=10.0, help="wall seconds (%(default)s)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    reason = check(args.file, args.max_age_s, time.time())
    if reason is not None:
        print(f"unhealthy: {reason}")
        return 1
    print(f"healthy: {args.file} written {time.time() - os.path.getmtime(args.file):.1f} s ago")
    return 0


if __name__ == "__main__":
    sys.exit(main())
