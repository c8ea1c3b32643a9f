"""The tracker's status log (``DIR/status.jsonl``, one JSON document per line) as the
demo and the measurement scripts read it while the tracker runs: its newest document,
waits on it, and the last reported gimbal state."""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs_tracker.errors import DemoError


def last_status(path: Path) -> dict[str, Any] | None:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        with contextlib.suppress(ValueError):
            doc = json.loads(line)
            if isinstance(doc, dict):
                return doc
    return None


def wait_status(
    proc: subprocess.Popen[bytes], status_path: Path, timeout_s: float, what: str,
    ready: Callable[[dict[str, Any]], bool],
) -> None:  # fmt: skip
    """Until the tracker's latest status document is ``ready`` (``what`` names it)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise DemoError(f"the tracker exited with code {proc.returncode}; see tracker.log")
        doc = last_status(status_path)
        if doc is not None and ready(doc):
            return
        time.sleep(0.1)
    raise DemoError(f"the tracker was not {what} after {timeout_s} s; see tracker.log")


def wait_tracking(proc: subprocess.Popen[bytes], status_path: Path, timeout_s: float) -> None:
    """Until the tracker's status says it is tracking (vehicle in OFFBOARD or GUIDED)."""
    wait_status(proc, status_path, timeout_s, "tracking", lambda doc: bool(doc.get("tracking")))


def wait_running(proc: subprocess.Popen[bytes], status_path: Path, timeout_s: float) -> None:
    """Until the tracker publishes its status (it then waits for the first fix to arm)."""
    wait_status(proc, status_path, timeout_s, "running", lambda doc: "holding" in doc)


def last_gimbal(status_log: Path) -> dict[str, Any] | None:
    """The tracker's last reported gimbal state (status ``gimbal``), None if it had none."""
    last = None
    with contextlib.suppress(OSError):
        for line in status_log.read_text(encoding="utf-8").splitlines():
            with contextlib.suppress(ValueError, TypeError, AttributeError):
                last = json.loads(line).get("gimbal", last)
    return last if isinstance(last, dict) else None
