"""The demo's fallbacks: the embedded amqtt broker lets in only the demo's generated
credentials, on loopback; ``demo --mqtt URL`` passes the credential flags to the tracker
and the replay. The broker runs as its own process (as the demo starts it), and real
aiomqtt clients connect to it."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import aiomqtt
import pytest

from gcs_tracker.tools import demo
from gcs_tracker.tools.broker_auth import write_credentials
from gcs_tracker.tools.embedded_broker import loopback_host, read_passwords
from gcs_tracker.tools.processes import ChildProcesses, free_port, wait_tcp


@pytest.fixture
def embedded(tmp_path: Path) -> Iterator[tuple[int, dict[str, str]]]:
    """The embedded broker on a free port with fresh passwords: (port, {user: password})."""
    auth = tmp_path / "auth"
    files = write_credentials(auth, mosquitto=False)
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_tracker.tools.embedded_broker", f"--port={port}",
         f"--password-dir={auth}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        wait_tcp(port, proc, 20.0, "the embedded broker")
        yield port, {u: f.read_text().strip() for u, f in files.items()}
    finally:
        proc.terminate()
        proc.wait(timeout=10)


async def _connects(port: int, user: str | None, password: str | None) -> bool:
    try:
        async with aiomqtt.Client("127.0.0.1", port, username=user, password=password, timeout=5):
            return True
    except aiomqtt.MqttError:
        return False


async def test_only_the_generated_credentials_get_in(embedded: tuple[int, dict[str, str]]) -> None:
    port, passwords = embedded
    assert not await _connects(port, None, None)  # anonymous
    assert not await _connects(port, "tracker", "not-the-password")
    assert not await _connects(port, "stranger", passwords["tracker"])
    assert not await _connects(port, "tracker", passwords["replay"])  # another's password
    got: list[bytes] = []
    async with (
        aiomqtt.Client("127.0.0.1", port, username="tracker", password=passwords["tracker"]) as sub,
        aiomqtt.Client("127.0.0.1", port, username="replay", password=passwords["replay"]) as pub,
    ):
        await sub.subscribe("gcs-tracker/targets/+/fix")
        await asyncio.sleep(0.2)
        await pub.publish("gcs-tracker/targets/t0/fix", b"{}")
        async with asyncio.timeout(10):
            async for message in sub.messages:
                assert isinstance(message.payload, bytes)
                got.append(message.payload)
                break
    assert got == [b"{}"]


def test_it_refuses_to_listen_beyond_loopback_or_without_passwords(tmp_path: Path) -> None:
    assert loopback_host("127.0.0.1") == "127.0.0.1" and loopback_host("::1") == "::1"
    for host in ("0.0.0.0", "::", "192.168.1.10", "example.org"):
        with pytest.raises(ValueError, match="loopback only"):
            loopback_host(host)
    with pytest.raises(ValueError, match="nobody could connect"):
        read_passwords(tmp_path)
    write_credentials(tmp_path / "auth", mosquitto=False)
    cmd = [sys.executable, "-m", "gcs_tracker.tools.embedded_broker", f"--port={free_port()}"]
    wide = subprocess.run([*cmd, "--host=0.0.0.0", f"--password-dir={tmp_path / 'auth'}"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert wide.returncode == 2 and "loopback only" in wide.stderr
    empty = subprocess.run([*cmd, f"--password-dir={tmp_path}"], capture_output=True, text=True,
                           timeout=60)  # fmt: skip
    assert empty.returncode == 2 and "nobody could connect" in empty.stderr


def test_demo_mqtt_url_passes_the_credentials_to_tracker_and_replay(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    args = demo.build_parser().parse_args(
        ["--mqtt=mqtt://127.0.0.1:1", "--mqtt-username=alice", f"--mqtt-password-file={pw}"]
    )
    flags = demo.mqtt_flags(args)
    assert flags == ("--mqtt-username=alice", f"--mqtt-password-file={pw}")
    procs = ChildProcesses()
    url, kind, credentials = demo.start_broker(procs, tmp_path, args.mqtt, flags)
    assert (url, kind) == ("mqtt://127.0.0.1:1", "external") and not procs.running
    assert credentials == {"tracker": list(flags), "replay": list(flags)}
    assert demo.mqtt_flags(demo.build_parser().parse_args([])) == ()
