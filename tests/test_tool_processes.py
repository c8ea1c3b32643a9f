"""The tools' child-process helpers (:mod:`gcs_tracker.tools.processes`): waiting for a
child that may end by itself, or be cut short by a stop request."""

from __future__ import annotations

import subprocess
import sys
import threading

import pytest

from gcs_tracker.tools.processes import terminate, wait_or_stop

pytestmark = pytest.mark.timeout(60)  # a stop request ignored: a 600 s wait, failed here
SLEEPER = [sys.executable, "-c", "import time; time.sleep(600)"]


def test_a_child_that_exits_gives_its_code() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    assert wait_or_stop(proc, 60.0, threading.Event()) == 3
    assert wait_or_stop(proc, 60.0, None) == 3


def test_a_stop_request_ends_the_wait_and_leaves_the_child_to_the_caller() -> None:
    proc = subprocess.Popen(SLEEPER)
    try:
        stop = threading.Event()
        stop.set()  # asked before: a wait of 600 s returns at once (or the test times out)
        assert wait_or_stop(proc, 600.0, stop) is None
        assert proc.poll() is None  # still running: stopping it is the caller's
        later = threading.Event()
        threading.Timer(0.3, later.set).start()  # asked while it waits
        assert wait_or_stop(proc, 600.0, later) is None and later.is_set()
    finally:
        terminate(proc, 5.0)


def test_a_child_still_running_at_the_timeout_gives_none() -> None:
    proc = subprocess.Popen(SLEEPER)
    try:
        assert wait_or_stop(proc, 0.3, None) is None
        assert proc.poll() is None
    finally:
        terminate(proc, 5.0)
