"""Child processes of the tools: start, wait for a TCP port, read a line, stop.

The demo and the latency benchmark both start a broker and a ``sim-vehicle`` as child
processes; what they share lives here, public, so neither reaches into the other.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from gcs_tracker.errors import ToolError

MOSQUITTO_CANDIDATES = ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto")


def terminate(proc: subprocess.Popen[bytes], timeout_s: float) -> int:
    """SIGTERM ``proc`` (SIGKILL after ``timeout_s``) unless it has exited; its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return int(proc.returncode)


def wait_or_stop(
    proc: subprocess.Popen[bytes], timeout_s: float, stop: threading.Event | None
) -> int | None:
    """``proc``'s exit code if it exits within ``timeout_s``; None if it still runs then, or
    when ``stop`` is set first (looked at every 0.2 s)."""
    deadline = time.monotonic() + timeout_s
    while (left_s := deadline - time.monotonic()) > 0.0 and not (stop and stop.is_set()):
        with contextlib.suppress(subprocess.TimeoutExpired):
            return proc.wait(timeout=min(left_s, 0.2))
    return None


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port free now (TCP by default; ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_tcp(port: int, proc: subprocess.Popen[bytes], timeout_s: float, what: str) -> None:
    """Until ``127.0.0.1:port`` accepts a connection; ToolError if ``proc`` exits first
    or ``timeout_s`` (wall) passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ToolError(f"{what} exited with code {proc.returncode} while starting")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return
        time.sleep(0.05)
    raise ToolError(f"{what} did not accept connections on port {port} in {timeout_s} s")


def mosquitto_binary() -> str | None:
    """The Mosquitto executable (Debian's path first), or None when it is not installed."""
    for path in MOSQUITTO_CANDIDATES:
        if os.access(path, os.X_OK):
            return path
    return shutil.which("mosquitto")


def read_line(stream: IO[bytes], timeout_s: float) -> str | None:
    """One line from a child's stdout, or None after ``timeout_s`` (a reader thread)."""
    box: list[bytes] = []
    reader = threading.Thread(target=lambda: box.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return box[0].decode(errors="replace") if box else None


def drain(stream: IO[bytes], sink: IO[bytes]) -> None:
    """Copy the rest of ``stream`` into ``sink`` in a daemon thread."""
    threading.Thread(target=lambda: shutil.copyfileobj(stream, sink), daemon=True).start()


@dataclass
class ChildProcesses:
    """Named child processes with a log file each, stopped in reverse order of start."""

    running: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)
    logs: list[IO[bytes]] = field(default_factory=list)

    def start(
        self, name: str, cmd: list[str], out_dir: Path, stdout_pipe: bool = False
    ) -> subprocess.Popen[bytes]:
        """Start ``cmd`` in a session of its own; stderr (and stdout) to ``out_dir/name.log``."""
        log = (out_dir / f"{name}.log").open("wb")
        self.logs.append(log)
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE if stdout_pipe else log,
            stderr=log,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,  # Ctrl-C reaches the tool only: it stops them in order
        )
        self.running.append((name, proc))
        return proc

    def stop(self, name: str, timeout_s: float = 15.0) -> int | None:
        """SIGTERM one process (SIGKILL after ``timeout_s``); its exit code."""
        for i, (n, proc) in enumerate(self.running):
            if n == name:
                del self.running[i]
                return terminate(proc, timeout_s)
        return None

    def stop_all(self) -> None:
        """Stop every process still running, newest first, and close the logs."""
        while self.running:
            _, proc = self.running.pop()
            terminate(proc, 10.0)
        for log in self.logs:
            log.close()
