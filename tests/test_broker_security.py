"""The authenticated broker, TLS, a refused client, and broker loss: with the real Mosquitto.

The broker is the shipped setup (:mod:`gcs_tracker.tools.broker_auth`: no anonymous
clients, each target may publish only its own fix topic, only the tracker publishes the
status and events), started by ``tests/conftest.py``'s ``auth_mosquitto``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import subprocess
import time
from pathlib import Path

import aiomqtt
import pytest
from conftest import MosquittoProcess, _require_mosquitto
from test_app import ScriptedVehicle

from gcs_tracker.clock import ScaledClock
from gcs_tracker.config.settings import load_settings
from gcs_tracker.errors import BrokerRefusedError, ConfigError
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.mqtt.connection import MqttSecurity, is_refusal
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig, MqttFixSource
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix, encode_fix
from gcs_tracker.tools.broker_auth import ACL

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]


def _client(broker: MosquittoProcess, user: str | None, password: str | None) -> aiomqtt.Client:
    return aiomqtt.Client(broker.host, broker.port, username=user, password=password, timeout=5)


async def _refusal(broker: MosquittoProcess, user: str | None, password: str | None) -> bool:
    try:
        async with _client(broker, user, password):
            return False
    except aiomqtt.MqttError as exc:
        return is_refusal(exc)


async def test_anonymous_and_wrong_password_are_refused(auth_mosquitto: MosquittoProcess) -> None:
    b = auth_mosquitto
    assert await _refusal(b, None, None)  # anonymous
    assert await _refusal(b, "tracker", "not-the-password")
    assert await _refusal(b, "nobody", "x")
    assert not await _refusal(b, "tracker", b.passwords["tracker"])


async def _received(
    broker: MosquittoProcess, publisher: str, topics: list[str], wait_s: float = 1.0
) -> set[str]:
    """Topics the tracker receives when ``publisher`` publishes on each of ``topics``."""
    got: set[str] = set()
    async with _client(broker, "tracker", broker.passwords["tracker"]) as sub:
        for t in ("gcs-tracker/#", "owntracks/#"):
            await sub.subscribe(t)
        async with _client(broker, publisher, broker.passwords[publisher]) as pub:
            for topic in topics:
                await pub.publish(topic, b"{}", qos=1)  # acknowledged even when denied

        async def collect() -> None:
            async for message in sub.messages:
                got.add(message.topic.value)

        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(collect(), timeout=wait_s)
    return got


async def test_a_target_may_publish_only_its_own_fix_topic(
    auth_mosquitto: MosquittoProcess,
) -> None:
    own, other = "gcs-tracker/targets/t0/fix", "gcs-tracker/targets/t1/fix"
    status, events = "gcs-tracker/status", "gcs-tracker/events"
    got = await _received(auth_mosquitto, "t0", [own, other, status, events])
    assert got == {own}  # another target's topic, the status and the events are denied
    # the tracker publishes its status and events; the replayer every target's fix
    got = await _received(auth_mosquitto, "tracker", [status, events, own])
    assert got == {status, events}
    assert await _received(auth_mosquitto, "replay", [own, other, status]) == {own, other}


def test_the_shipped_acl_is_the_one_the_tools_write() -> None:
    assert (ROOT / "config" / "mosquitto.acl").read_text() == ACL


async def test_the_fix_source_does_not_retry_a_refusal(auth_mosquitto: MosquittoProcess) -> None:
    b = auth_mosquitto
    security = MqttSecurity(username="tracker", password="wrong")
    source = MqttFixSource(MqttConfig(b.host, b.port, security=security, connect_timeout_s=3))
    t0 = time.monotonic()
    with pytest.raises(BrokerRefusedError, match="refused") as info:
        async for _ in source.messages():
            pass
    assert time.monotonic() - t0 < 3.0
    assert "wrong" not in str(info.value)  # the password is never in a message
    assert "wrong" not in repr(security)


async def test_refused_credentials_exit_before_arming(auth_mosquitto: MosquittoProcess) -> None:
    b = auth_mosquitto
    clock = ScaledClock(speed=5.0)
    vehicle = ScriptedVehicle(clock)
    security = MqttSecurity(username="tracker", password="wrong")
    source = MqttFixSource(MqttConfig(b.host, b.port, security=security))
    link: object = vehicle
    svc = TrackerService(
        None, link, source, FixGate(GateConfig()), MemoryStatusSink(), ServiceConfig(), clock,  # type: ignore[arg-type]
        stepper=_NoStepper(),
    )  # fmt: skip
    reason = await asyncio.wait_for(svc.run(), timeout=20)
    assert reason is ExitReason.BROKER_REFUSED
    kinds = [e[0] for e in vehicle.events]
    assert "arm" not in kinds and "takeoff" not in kinds and not vehicle.setpoints


class _NoStepper:
    """A stepper that is never asked to step (the service stops before any fix)."""

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    async def step(self, *args: object) -> object:
        raise AssertionError("no step before the broker accepts the connection")


async def test_credentials_from_settings_reach_the_broker(
    auth_mosquitto: MosquittoProcess, monkeypatch: pytest.MonkeyPatch
) -> None:
    b = auth_mosquitto
    url = f"mqtt://{b.host}:{b.port}"
    monkeypatch.setenv("GCS_TRACKER_MQTT__PASSWORD", b.passwords["tracker"])
    from_env = load_settings(None, [f"mqtt.url={url}", "mqtt.username=tracker"])
    monkeypatch.delenv("GCS_TRACKER_MQTT__PASSWORD")
    from_file = load_settings(
        None,
        [f"mqtt.url={url}", "mqtt.username=tracker",
         f"mqtt.password_file={b.password_files['tracker']}"],
    )  # fmt: skip
    for settings in (from_env, from_file):
        source = MqttFixSource(settings.to_mqtt_config())
        stream = source.messages()
        task = asyncio.ensure_future(stream.__anext__())
        await asyncio.wait_for(source.wait_connected(), timeout=10)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration):
            await task
        await stream.aclose()
        assert b.passwords["tracker"] not in repr(settings.mqtt)
        assert b.passwords["tracker"] not in repr(settings.to_mqtt_config())


def _retry_delays_s(caplog: pytest.LogCaptureFixture, logger: str) -> list[float]:
    pattern = re.compile(r"retry(?:ing)? in (\d+\.\d+) s")
    return [float(m.group(1)) for r in caplog.records if r.name == logger
            if (m := pattern.search(r.getMessage()))]  # fmt: skip


#: a loaded machine's allowance on top of the schedule, for the wall-clock check only
LOAD_SLACK_S = 2.0


async def test_fixes_flow_again_within_a_second_of_the_broker_return(
    auth_mosquitto: MosquittoProcess, caplog: pytest.LogCaptureFixture
) -> None:
    """Broker down 3 s: every retry is due within 0.625 s, so the subscriber is back within
    about that of the broker's return (measured and printed; on an idle machine 0.2-0.3 s)."""
    caplog.set_level(logging.DEBUG, logger="gcs_tracker.service.adapters.mqtt.fix_source")
    b = auth_mosquitto
    cfg = load_settings(
        None,
        [f"mqtt.url=mqtt://{b.host}:{b.port}", "mqtt.username=tracker",
         f"mqtt.password_file={b.password_files['tracker']}"],
    ).to_mqtt_config()  # fmt: skip
    source = MqttFixSource(cfg)
    received: list[float] = []

    async def consume() -> None:
        async for _ in source.messages():
            received.append(time.monotonic())

    async def publish_every(period_s: float) -> None:
        k = 0
        while True:
            with contextlib.suppress(aiomqtt.MqttError, OSError):
                async with _client(b, "t0", b.passwords["t0"]) as pub:
                    while True:
                        fix = TargetFix("t0", time.time(), 47.0, 8.0)
                        await pub.publish(*encode_fix(fix))
                        k += 1
                        await asyncio.sleep(period_s)
            await asyncio.sleep(0.02)

    consumer = asyncio.create_task(consume())
    publisher = asyncio.create_task(publish_every(0.02))
    try:
        await asyncio.wait_for(source.wait_connected(), timeout=10)
        while not received:
            await asyncio.sleep(0.01)
        await asyncio.to_thread(b.stop)
        await asyncio.sleep(3.0)
        await asyncio.to_thread(b.start)  # returns once the port accepts connections
        t_back = time.monotonic()
        while not any(t > t_back for t in received):
            await asyncio.sleep(0.005)
            assert time.monotonic() - t_back < 10.0, "no fix after the broker came back"
        first_s = min(t for t in received if t > t_back) - t_back
        print(f"first fix {first_s * 1e3:.0f} ms after the broker's return")
        delays = _retry_delays_s(caplog, "gcs_tracker.service.adapters.mqtt.fix_source")
        assert len(delays) >= 3 and max(delays) <= 0.625  # the schedule: capped, jittered
        assert len(set(delays)) > 1
        assert first_s <= 1.0 + LOAD_SLACK_S
        assert source.n_connection_losses == 1
    finally:
        for task in (consumer, publisher):
            task.cancel()
        await asyncio.gather(consumer, publisher, return_exceptions=True)


def test_backoff_is_capped_and_jittered() -> None:
    cfg = MqttConfig(backoff_min_s=0.1, backoff_max_s=0.5, backoff_jitter=0.25)
    mid = [cfg.backoff_s(n) for n in range(1, 6)]
    assert mid == pytest.approx([0.1, 0.2, 0.4, 0.5, 0.5])
    assert cfg.backoff_s(9, 0.0) == pytest.approx(0.375)
    assert cfg.backoff_s(9, 0.999999) == pytest.approx(0.625, abs=1e-5)
    # the shipped default finds a returning broker within a second
    shipped = load_settings().to_mqtt_config()
    assert max(shipped.backoff_s(n, 0.999999) for n in range(1, 50)) < 0.7


def test_security_settings_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs an mqtts"):
        MqttSecurity(ca_file=tmp_path)
    with pytest.raises(ConfigError, match="needs a username"):
        MqttSecurity(password="x")
    with pytest.raises(ConfigError, match="not a readable file"):
        MqttSecurity(tls=True, ca_file=tmp_path / "missing.pem")
    with pytest.raises(ConfigError, match="not both"):
        load_settings(None, ["mqtt.password=x", f"mqtt.password_file={tmp_path / 'p'}",
                             "mqtt.username=u"])  # fmt: skip
    assert load_settings(None, ["mqtt.url=mqtts://broker.example"]).mqtt.host_port() == (
        "broker.example", 8883,
    )  # fmt: skip


# ------------------------------------------------------------------ TLS


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


@pytest.fixture
def tls_files(tmp_path: Path) -> dict[str, Path]:
    """A throw-away CA and a server certificate for 127.0.0.1 (openssl)."""
    d = tmp_path / "tls"
    d.mkdir()
    ca_key, ca, key, csr, crt = (
        d / n for n in ("ca.key", "ca.pem", "srv.key", "srv.csr", "srv.pem")
    )
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out",
             str(ca), "-days", "2", "-subj", "/CN=gcs-tracker test CA")  # fmt: skip
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr),
             "-subj", "/CN=127.0.0.1")  # fmt: skip
    ext = d / "ext.cnf"
    ext.write_text("subjectAltName=IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
             "-CAcreateserial", "-out", str(crt), "-days", "2", "-extfile", str(ext))  # fmt: skip
    return {"ca": ca, "cert": crt, "key": key}


async def test_mqtts_with_a_ca_file_and_credentials(
    tmp_path: Path, tls_files: dict[str, Path]
) -> None:
    broker = MosquittoProcess(_require_mosquitto(), tmp_path, users=("tracker",))
    conf = broker.conf.read_text()
    broker.conf.write_text(conf.replace(
        f"listener {broker.port} {broker.host}\n",
        f"listener {broker.port} {broker.host}\ncafile {tls_files['ca']}\n"
        f"certfile {tls_files['cert']}\nkeyfile {tls_files['key']}\n",
    ))  # fmt: skip
    broker.start()
    try:
        settings = load_settings(
            None,
            [f"mqtt.url=mqtts://{broker.host}:{broker.port}", "mqtt.username=tracker",
             f"mqtt.password_file={broker.password_files['tracker']}",
             f"mqtt.ca_file={tls_files['ca']}"],
        )  # fmt: skip
        options = settings.mqtt.security().client_options()
        async with aiomqtt.Client(broker.host, broker.port, timeout=5, **options) as c:
            await c.publish("gcs-tracker/status", b"{}", qos=1)
        # without the CA the broker's certificate is not trusted; plain MQTT is not TLS
        untrusted = MqttSecurity("tracker", broker.passwords["tracker"], tls=True)
        with pytest.raises(aiomqtt.MqttError):
            async with aiomqtt.Client(
                broker.host, broker.port, timeout=5, **untrusted.client_options()
            ):
                pass
        plain = MqttSecurity("tracker", broker.passwords["tracker"])
        with pytest.raises(aiomqtt.MqttError):
            async with aiomqtt.Client(
                broker.host, broker.port, timeout=3, **plain.client_options()
            ):
                pass
    finally:
        broker.stop()


async def test_replay_reconnects_and_resumes(
    auth_mosquitto: MosquittoProcess, caplog: pytest.LogCaptureFixture
) -> None:
    """Broker down 2 s mid-replay: the replay carries on, fixes flow again soon after."""
    from gcs_tracker.tools.replay import DEFAULT_ORIGIN, RETRY_S, build_plan, replay

    caplog.set_level(logging.DEBUG, logger="gcs_tracker.tools.replay")
    b = auth_mosquitto
    plan = build_plan("walk", 0, duration_s=8.0, source="synthetic")
    cfg = MqttConfig(b.host, b.port, security=MqttSecurity("tracker", b.passwords["tracker"]))
    source = MqttFixSource(cfg)
    received: list[float] = []

    async def consume() -> None:
        async for _ in source.messages():
            received.append(time.monotonic())

    consumer = asyncio.create_task(consume())
    security = MqttSecurity("replay", b.passwords["replay"])
    task = asyncio.create_task(
        replay(plan, b.host, b.port, DEFAULT_ORIGIN, ScaledClock(), security=security)
    )
    try:
        async with asyncio.timeout(20):
            while len(received) < 2 * len(plan.ids):  # two epochs through
                await asyncio.sleep(0.05)
        await asyncio.to_thread(b.stop)
        await asyncio.sleep(2.0)
        await asyncio.to_thread(b.start)
        t_back = time.monotonic()
        n_sent = await asyncio.wait_for(task, timeout=30)
        after = [t - t_back for t in received if t > t_back]
        assert after, "no fix after the broker came back"
        print(f"replay: first fix {after[0] * 1e3:.0f} ms after the broker's return")
        delays = _retry_delays_s(caplog, "gcs_tracker.tools.replay")
        assert delays and max(delays) <= RETRY_S * 1.25  # the schedule
        assert after[0] <= 1.0 + LOAD_SLACK_S  # its reconnect and the tracker's
        n_ids = len(plan.ids)
        assert n_sent % n_ids == 0 and n_sent < n_ids * plan.t_fix_s.size  # epochs skipped
        assert len(after) >= n_ids  # it resumed: at least an epoch after the return
    finally:
        for t in (consumer, task):
            t.cancel()
        await asyncio.gather(consumer, task, return_exceptions=True)
