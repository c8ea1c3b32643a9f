"""Spoofing, implausible fixes and a flood of ids against the real service and Mosquitto.

The service runs as it does in the field except for the vehicle: the real MQTT intake
(:class:`MqttFixSource`) and status sink on a real Mosquitto, the real parser, gate and
core :class:`Tracker` in a process of its own (:class:`ProcessStepper`, as the service
runs it: the flood's 100,000 refusals on the event loop do not share the GIL with the
tracker's steps), and the in-memory PX4-like :class:`FakeLink` on the scaled
clock. Four listed walkers publish from one client; other clients, as anyone on the
broker could, (1) re-publish two of the listed ids 1.9 s ahead with a fake group 300 m
east, (2) send a fix 5,000 km away and a 60 m jump, (3) publish 100,000 unknown ids.
``pytest -s`` prints the measured figures.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import sys
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
from conftest import MosquittoProcess, _require_mosquitto

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import enu_to_geodetic
from gcs_tracker.core.params import EstimatorParams, TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.service.adapters.fake.link import FakeLink, FakeVehicleParams
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig, MqttFixSource
from gcs_tracker.service.adapters.mqtt.status_sink import MqttStatusSink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.tracker_worker import ProcessStepper
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig, TargetState
from gcs_tracker.service.domain.fix_schema import TargetFix, TargetKind, encode_fix

SPEED = 1.0  # real time: a loaded machine must not stall the tracker (1 s command age)
HOME = FakeVehicleParams().home
WALKERS = {"walker-0": (38.0, 28.0), "walker-1": (38.0, 32.0),
           "walker-2": (42.0, 28.0), "walker-3": (42.0, 32.0)}  # fmt: skip
SPOOFED = ("walker-0", "walker-3")  # a diagonal: the others' centre is the group's
FAKE_OFFSET_M = (300.0, 0.0)  # the fake group: 300 m east of the genuine one
STATUS_TOPIC = "test/admission/status"
N_FLOOD = 100_000
GENUINE_ONLY = sorted(set(WALKERS) - set(SPOOFED))


@pytest.fixture
def unbounded_broker(tmp_path: Path) -> Iterator[MosquittoProcess]:
    """A private mosquitto that queues every QoS 0 message for a slow subscriber.

    By default mosquitto keeps at most 1,000 queued messages per client and drops the
    rest; then the tracker would see only part of the flood. Unbounded, it faces all
    100,000 (and the genuine fixes wait behind them): the harder case.
    """
    broker = MosquittoProcess(_require_mosquitto(), tmp_path)
    broker.conf.write_text(broker.conf.read_text() + "max_queued_messages 0\nmax_queued_bytes 0\n")
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


def fix_at(tid: str, t_s: float, east_m: float, north_m: float) -> TargetFix:
    lat, lon, _ = enu_to_geodetic(HOME, [east_m, north_m, 0.0])
    return TargetFix(tid, t_s, float(lat), float(lon), kind=TargetKind.WALK)


async def genuine(client: aiomqtt.Client, clock: ScaledClock) -> None:
    """The listed walkers, standing, one fix each per GPS second (scaled clock)."""
    while True:
        await clock.sleep(1.0 - clock.now_s() % 1.0 + 0.002)
        t = math.floor(clock.now_s())
        for tid, (e, n) in WALKERS.items():
            await client.publish(*encode_fix(fix_at(tid, t, e, n)))


async def spoofer(client: aiomqtt.Client, clock: ScaledClock, sent: list[float]) -> None:
    """Re-publishes the spoofed ids 1.9 s ahead, at the fake group, 0.3 s after each epoch."""
    while True:
        await clock.sleep(1.0 - clock.now_s() % 1.0 + 0.3)
        now = clock.now_s()
        sent.append(now)
        for tid in SPOOFED:
            e, n = WALKERS[tid]
            fake = fix_at(tid, now + 1.9, e + FAKE_OFFSET_M[0], n + FAKE_OFFSET_M[1])
            await client.publish(*encode_fix(fake))


def settled(link: FakeLink) -> bool:
    """Above the group's centre (within 3 m) and nearly still (under 0.5 m/s)."""
    telem = link.latest_telemetry()
    if telem is None:
        return False
    north, east, _ = telem.pos_ned_m
    v_n, v_e, _ = telem.vel_ned_m_s
    return math.hypot(east - 40.0, north - 30.0) < 3.0 and math.hypot(v_n, v_e) < 0.5


def vehicle_en(link: FakeLink) -> np.ndarray:
    telem = link.latest_telemetry()
    assert telem is not None
    north, east, _ = telem.pos_ned_m
    return np.array([east, north])


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
async def test_spoofing_implausible_fixes_and_a_flood_against_mosquitto(
    unbounded_broker: MosquittoProcess, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="gcs_tracker.service.app.fix_intake")
    host, port = unbounded_broker.host, unbounded_broker.port
    clock = ScaledClock(speed=SPEED, anchor_s=time.time())
    link = FakeLink(speed=SPEED)
    source = MqttFixSource(MqttConfig(hostname=host, port=port, backoff_min_s=0.05))
    gate = FixGate(GateConfig(allow=("walker-*",)))
    params = TrackerParams(estimator=EstimatorParams(n_particles=30))
    stepper = ProcessStepper(partial(Tracker, params, np.random.default_rng(1)))
    config = ServiceConfig(start_alt_m=20.0, status_rate_hz=2.0, max_duration_s=None)
    svc = TrackerService(None, link, source, gate, MqttStatusSink(source, topic=STATUS_TOPIC),
                         config, clock, stepper=stepper)  # fmt: skip
    status_sizes: list[int] = []
    figures: dict[str, Any] = {}

    async def monitor(client: aiomqtt.Client) -> None:
        await client.subscribe(STATUS_TOPIC)
        async for message in client.messages:
            assert isinstance(message.payload, bytes)
            status_sizes.append(len(message.payload))

    async with (
        aiomqtt.Client(host, port) as walkers,
        aiomqtt.Client(host, port) as spoof,
        aiomqtt.Client(host, port) as bad,
        aiomqtt.Client(host, port) as watcher,
    ):
        service = asyncio.create_task(svc.run())
        tasks = [
            asyncio.create_task(genuine(walkers, clock)),
            asyncio.create_task(monitor(watcher)),
        ]
        try:
            # ---- the vehicle frames the four walkers
            async with asyncio.timeout(clock.wall_s(60.0)):
                while not (svc.tracking and len(gate.ids(TargetState.ACTIVE)) == 4
                           and settled(link)):  # fmt: skip
                    await asyncio.sleep(0.05)
            # ---- (1) a spoofer re-publishes two listed ids 1.9 s ahead at the fake group
            start_en = vehicle_en(link)
            towards = np.array(FAKE_OFFSET_M) / np.linalg.norm(FAKE_OFFSET_M)
            sent: list[float] = []
            tasks.append(asyncio.create_task(spoofer(spoof, clock, sent)))
            conflict_at: dict[str, float] = {}
            max_towards_m = 0.0
            t_end = clock.now_s() + 12.0
            while clock.now_s() < t_end:
                for tid in SPOOFED:
                    if tid not in conflict_at and tid in gate.ids(TargetState.CONFLICT):
                        conflict_at[tid] = clock.now_s()
                max_towards_m = max(max_towards_m, float((vehicle_en(link) - start_en) @ towards))
                await asyncio.sleep(0.02)
            figures["conflict_after_s"] = {t: round(c - sent[0], 2) for t, c in conflict_at.items()}
            figures["towards_fake_m"] = round(max_towards_m, 2)
            assert set(conflict_at) == set(SPOOFED), gate.targets
            assert all(c - sent[0] <= 3.0 for c in conflict_at.values()), figures
            assert max_towards_m <= 10.0, figures
            doc = svc.status()
            assert set(doc["conflict"]) == set(SPOOFED)
            for entry in doc["targets"]:
                if entry["id"] in SPOOFED:
                    assert entry["state"] == "conflict" and entry["counts"]["from_future"] >= 3
            assert gate.ids(TargetState.ACTIVE) == GENUINE_ONLY

            # ---- (2) a fix 5,000 km away and a 60 m jump of a listed walker
            before = dict(svc.intake.rejections)
            await clock.sleep(1.0 - clock.now_s() % 1.0 + 0.5)
            now = clock.now_s()
            far = TargetFix("walker-2", now, 4.9e-324, HOME.lon_deg, kind=TargetKind.WALK)
            await bad.publish(*encode_fix(far))
            e, n = WALKERS["walker-2"]
            await bad.publish(*encode_fix(fix_at("walker-2", now + 0.1, e + 60.0, n)))
            async with asyncio.timeout(clock.wall_s(5.0)):
                while svc.intake.rejections.get("implausible_speed", 0) <= before.get(
                    "implausible_speed", 0
                ):
                    await asyncio.sleep(0.02)
            after = svc.intake.rejections
            assert after.get("too_far", 0) == before.get("too_far", 0) + 1
            assert after["implausible_speed"] == before.get("implausible_speed", 0) + 1
            await clock.sleep(2.0)
            assert "walker-2" in gate.ids(TargetState.ACTIVE)  # one bad fix poisons nothing

            # ---- (3) 100,000 unknown ids, as fast as one client publishes them
            received0 = svc.intake.counters["received"]
            lines0 = len(caplog.records)
            t_flood = time.monotonic()
            now = clock.now_s()
            proc = await asyncio.create_subprocess_exec(
                sys.executable, str(Path(__file__).with_name("mqtt_flood.py")), host, str(port),
                str(N_FLOOD), repr(now), repr(HOME.lat_deg), repr(HOME.lon_deg),
                stdout=asyncio.subprocess.PIPE,
            )  # fmt: skip
            out, _ = await asyncio.wait_for(proc.communicate(), timeout=120.0)
            assert proc.returncode == 0
            publish_wall_s = float(out.decode().strip())
            states_seen: set[str] = set()
            async with asyncio.timeout(120.0):  # until the tracker has read them all
                while svc.intake.rejections.get("not_allowed", 0) < N_FLOOD:
                    states_seen |= {t["state"] for t in svc.status()["targets"]
                                    if t["id"] in GENUINE_ONLY}  # fmt: skip
                    await asyncio.sleep(0.1)
            figures["genuine_states_during_flood"] = sorted(states_seen)
            consume_wall_s = time.monotonic() - t_flood
            await clock.sleep(2.5)  # fresh genuine fixes after the flood
            figures.update(
                flood_publish_wall_s=round(publish_wall_s, 2),
                flood_consumed_wall_s=round(consume_wall_s, 2),
                flood_received=svc.intake.counters["received"] - received0,
                flood_log_lines=len(caplog.records) - lines0,
            )
            assert svc.intake.rejections["not_allowed"] == N_FLOOD
            assert gate.ids(TargetState.ACTIVE) == GENUINE_ONLY
            assert set(gate.targets) == set(WALKERS)
            # at most two lines (the first, then a summary with the count) per reason per
            # 10 s interval: the flood's 100,000 refusals are a handful of lines
            flood_lines = [r.getMessage() for r in caplog.records[lines0:]]
            not_allowed = [m for m in flood_lines if "not_allowed" in m]
            figures["flood_not_allowed_lines"] = len(not_allowed)
            assert len(not_allowed) <= 2 * (consume_wall_s / (10.0 / SPEED) + 1), flood_lines
            await clock.sleep(1.5)
            doc_bytes = len(json.dumps(svc.status()))
            figures.update(status_max_bytes=max(status_sizes), status_now_bytes=doc_bytes)
            assert max(status_sizes) < 10_000, figures
        finally:
            print(f"\ntarget admission figures: {figures}")
            svc.request_stop()
            assert await asyncio.wait_for(service, timeout=20) is ExitReason.STOPPED
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
