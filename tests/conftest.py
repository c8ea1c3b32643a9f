"""Shared fixtures: a real Mosquitto broker on loopback, and free ports.

``mosquitto_broker`` starts the Debian ``mosquitto`` binary (``apt install mosquitto``;
CI installs it) once per session with a temporary configuration listening on a free
loopback port, waits until it accepts TCP connections, yields ``(host, port)`` and
stops it. Without the binary the dependent tests fail with a clear message when
``CI=true`` and are skipped elsewhere.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

MOSQUITTO_CANDIDATES = ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto")
BROKER_START_TIMEOUT_S = 10.0


BATCH_NICENESS = 10  # CPU weight 110 against a flight's 1024 (Linux CFS)


def _in_flight_group(item: pytest.Item) -> bool:
    return item.get_closest_marker("slow") is not None and item.get_closest_marker("batch") is None


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Keep the slow tests (real-time flights, the browser demos) on one xdist worker,
    first; the batch tests last.

    ``scripts/test.sh`` runs two workers with ``--dist loadgroup``: the slow tests are one
    unit of work, first in the queue, so one worker flies them one after another from the
    start while the other takes the rest; no two of the long flights (the demos, the
    browser demos, hold, hover, spoofing) run at once on a two-core machine; the short
    sim-vehicle flights of the other tests may run beside one. The tests that keep the
    cores busy without a schedule of their own (marked ``batch``: a study's pool of one
    process per core, a Dask cluster) come last and run at a lower CPU priority
    (:func:`pytest_runtest_setup`), so beside a flight at 2x, whose tracker must not pause
    for the vehicle's 1 s setpoint-loss failsafe (0.5 s of wall time; in one fresh-clone
    CI run the PX4 demo's tracker paused 0.62 s beside a study's pool at equal priority),
    they take only what the flight leaves. Without xdist the group mark is inert and the
    order the same.
    """
    for item in items:
        if _in_flight_group(item):
            item.add_marker(pytest.mark.xdist_group("slow"))
    rank = {True: 0, False: 1}
    items.sort(key=lambda it: 2 if it.get_closest_marker("batch") else rank[_in_flight_group(it)])


def pytest_runtest_setup(item: pytest.Item) -> None:
    """A batch test lowers its xdist worker's CPU priority (``os.nice``; its child
    processes inherit it) for the rest of the run: a lowered priority cannot be raised
    back, so the batch tests come last. Without xdist nothing flies beside it: no change.
    """
    if item.get_closest_marker("batch") is not None and "PYTEST_XDIST_WORKER" in os.environ:
        current = os.nice(0)
        if current < BATCH_NICENESS:
            os.nice(BATCH_NICENESS - current)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def find_free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_STREAM)


def find_free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_DGRAM)


@pytest.fixture
def free_tcp_port() -> int:
    return find_free_tcp_port()


@pytest.fixture
def free_udp_port() -> int:
    return find_free_udp_port()


def _mosquitto_binary() -> str | None:
    for path in MOSQUITTO_CANDIDATES:
        if os.access(path, os.X_OK):
            return path
    return shutil.which("mosquitto")


def _wait_for_tcp(host: str, port: int, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"mosquitto exited with code {proc.returncode} during start-up")
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"mosquitto did not accept connections on {host}:{port} in {timeout_s} s")


class MosquittoProcess:
    """A running mosquitto: ``host``, ``port``, and ``stop()``/``start()`` for outage tests.

    With ``users`` it is the shipped, authenticated setup (no anonymous clients, the ACL
    of :mod:`gcs_tracker.tools.broker_auth`): ``password_files[user]`` and
    ``passwords[user]`` are each user's credentials.
    """

    def __init__(
        self, binary: str, workdir: Path, port: int | None = None,
        users: tuple[str, ...] | None = None,
    ) -> None:  # fmt: skip
        from gcs_tracker.tools.broker_auth import broker_conf, write_credentials

        self.binary = binary
        self.host = "127.0.0.1"
        self.port = port if port is not None else find_free_tcp_port()
        self.workdir = workdir
        self.conf = workdir / f"mosquitto-{self.port}.conf"
        self.logfile = workdir / f"mosquitto-{self.port}.log"
        self.password_files: dict[str, Path] = {}
        self.passwords: dict[str, str] = {}
        if users is not None:
            auth = workdir / f"auth-{self.port}"
            self.password_files = write_credentials(auth, users)
            self.passwords = {u: f.read_text().strip() for u, f in self.password_files.items()}
            self.conf.write_text(broker_conf(self.port, auth, self.host))
        else:
            self.conf.write_text(
                f"listener {self.port} {self.host}\n"
                "allow_anonymous true\n"
                "persistence false\n"
                "set_tcp_nodelay true\n"
                "log_dest stderr\n"
                "log_type error\n"
                "log_type warning\n"
            )
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        with self.logfile.open("ab") as log:
            self.proc = subprocess.Popen(
                [self.binary, "-c", str(self.conf)], stdout=log, stderr=subprocess.STDOUT
            )
        try:
            _wait_for_tcp(self.host, self.port, self.proc, BROKER_START_TIMEOUT_S)
        except RuntimeError as exc:
            self.stop()
            raise RuntimeError(f"{exc}; log:\n{self.logfile.read_text()}") from None

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.proc = None


def _require_mosquitto() -> str:
    binary = _mosquitto_binary()
    if binary is None:
        msg = (
            "the mosquitto broker binary is not installed (looked in "
            f"{', '.join(MOSQUITTO_CANDIDATES)} and PATH); install it with "
            "'apt-get install mosquitto'"
        )
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return binary


@pytest.fixture(scope="session")
def mosquitto_broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, int]]:
    """A real mosquitto on a free loopback port for the whole session: ``(host, port)``."""
    broker = MosquittoProcess(_require_mosquitto(), tmp_path_factory.mktemp("mosquitto"))
    broker.start()
    try:
        yield broker.host, broker.port
    finally:
        broker.stop()


#: the authenticated broker's users: the tracker, the replayer, two targets
AUTH_USERS = ("tracker", "replay", "t0", "t1")


@pytest.fixture
def auth_mosquitto(tmp_path: Path) -> Iterator[MosquittoProcess]:
    """A private, started, authenticated mosquitto (users :data:`AUTH_USERS`, the ACL)."""
    broker = MosquittoProcess(_require_mosquitto(), tmp_path, users=AUTH_USERS)
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


@pytest.fixture
def mosquitto_process(tmp_path: Path) -> Iterator[MosquittoProcess]:
    """A private, started mosquitto that the test may ``stop()`` and ``start()`` again."""
    broker = MosquittoProcess(_require_mosquitto(), tmp_path)
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()
