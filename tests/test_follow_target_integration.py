"""FOLLOW_TARGET over real UDP: pymavlink senders, the listening source, the real gate.

First the source alone: good packets from a trusted sender are admitted as fixes; a
stranger's system id, a garbled datagram, a NaN, a stamp from the past, a burst faster
than the rate limit and a flood that overfills the receive queue are each refused and
counted, and admit nothing. Then the whole loop (``gcs-tracker demo --targets-over
mavlink``: Mosquitto for the status, sim-vehicle, ``gcs-tracker follow-me`` and the
tracker as processes): the FOLLOW_TARGET targets are tracked and framed.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.clock import ScaledClock
from gcs_tracker.service.adapters.mavlink.follow_target import (
    FollowTargetConfig,
    FollowTargetSource,
)
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.follow_target import (
    EST_POS,
    EST_VEL,
    FollowTargetPolicy,
    parse_senders,
)
from gcs_tracker.service.ports import DecodedFix, FixItem
from gcs_tracker.tools.demo import DemoOptions, run_demo
from gcs_tracker.tools.follow_me import follow_me, sender_settings
from gcs_tracker.tools.replay import DEFAULT_ORIGIN, build_plan, plan_fixes

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

LAT_E7, LON_E7 = 473_977_420, 85_455_940
NAN3 = [math.nan] * 3


def _send(conn: mavutil.mavfile, stamp_ms: int, vel: list[float] | None = None,
          lat_e7: int = LAT_E7, lon_e7: int = LON_E7) -> None:  # fmt: skip
    vel = vel or [1.0, 0.0, 0.0]
    conn.mav.follow_target_send(stamp_ms, EST_POS | EST_VEL, lat_e7, lon_e7, 488.0, vel,
                                NAN3, [1.0, *NAN3], NAN3, NAN3, 0)  # fmt: skip


async def _until(cond: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.02)


async def test_packets_over_udp_are_admitted_and_bad_ones_refused_and_counted(
    free_udp_port: int,
) -> None:
    policy = FollowTargetPolicy({(201, 190): "alice"}, max_rate_hz=5.0)
    config = FollowTargetConfig(f"udpin:127.0.0.1:{free_udp_port}", policy, queue_size=8)
    fixes: list[TargetFix] = []
    gate = FixGate(GateConfig(allow=("alice",)))
    alice = mavutil.mavlink_connection(f"udpout:127.0.0.1:{free_udp_port}", source_system=201,
                                       source_component=190)  # fmt: skip
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{free_udp_port}", source_system=66,
                                          source_component=190)  # fmt: skip
    async with FollowTargetSource(config, time.time) as source:
        intake = FixIntake(source, gate, fixes.append)
        # a flood before anyone reads: 8 packets queued, the other 12 dropped unread
        for _ in range(20):
            alice.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        await asyncio.sleep(0.3)
        task = asyncio.create_task(intake.consume(source))
        await _until(lambda: intake.rejections.get("flood", 0) == 12)
        assert source.counters["ignored"] == 8 and fixes == []

        _send(alice, 100_000)
        t_first = time.monotonic()
        await _until(lambda: len(fixes) == 1)
        _send(alice, 100_050)  # 50 ms later: faster than 5 Hz
        _send(stranger, 100_100)
        alice.write(b"\xfd\x09not mavlink at all")
        await _until(lambda: intake.counters["rejected"] >= 15)
        await asyncio.sleep(0.25)
        _send(alice, 100_300, vel=[math.nan, 0.0, 0.0])
        await asyncio.sleep(0.25)
        _send(alice, 40_000)  # a minute older than the first: from the past
        # 1 s after the first (its stamp says so): sent any sooner, it would tell the
        # clock that the first one had been delayed
        await asyncio.sleep(max(0.0, 1.2 - (time.monotonic() - t_first)))
        _send(alice, 101_000, lat_e7=473_977_600)
        await _until(lambda: len(fixes) == 2)
        task.cancel()
    rejections = dict(intake.rejections)
    assert rejections == {"flood": 12, "too_frequent": 1, "unknown_sender": 1, "garbled": 1,
                          "nan": 1, "from_past": 1}, rejections  # fmt: skip
    assert [f.target_id for f in fixes] == ["alice", "alice"]
    # the sender's interval (sent 1.2 s apart), less the delay the clock learnt meanwhile
    assert fixes[1].t_s - fixes[0].t_s == pytest.approx(1.0, abs=0.05)
    assert fixes[1].lat_deg == pytest.approx(47.39776, rel=0, abs=1e-9) and intake.sources == {
        "alice": "mavlink"
    }
    assert gate.targets["alice"].n_accepted == 2


async def test_follow_me_sends_each_target_from_its_own_system_as_the_plan_says(
    free_udp_port: int,
) -> None:
    plan = build_plan("walk", 0, duration_s=4.0)
    clock = ScaledClock(speed=4.0, anchor_s=time.time())
    senders = parse_senders(sender_settings(plan, 201).split(","))
    config = FollowTargetConfig(f"udpin:127.0.0.1:{free_udp_port}", FollowTargetPolicy(senders))
    items: list[FixItem] = []
    async with FollowTargetSource(config, clock.now_s) as source:

        async def collect() -> None:
            async for item in source.messages():
                items.append(item)

        task = asyncio.create_task(collect())
        n_sent = await follow_me(plan, (201, "127.0.0.1", free_udp_port), DEFAULT_ORIGIN, clock)
        await _until(lambda: len(items) >= n_sent)
        task.cancel()
    assert all(isinstance(i, DecodedFix) for i in items), items
    assert source.counters["ignored"] >= len(plan.ids)  # each target's HEARTBEAT
    got = [i.fix for i in items if isinstance(i, DecodedFix)]
    want = [f for epoch in plan_fixes(plan, DEFAULT_ORIGIN, 0.0) for f in epoch]
    assert len(got) == len(want) == n_sent
    for tid in plan.ids:
        g = [f for f in got if f.target_id == tid]
        w = [f for f in want if f.target_id == tid]
        for a, b in zip(g, w, strict=True):
            assert (a.lat_deg, a.lon_deg) == pytest.approx((b.lat_deg, b.lon_deg), abs=1e-7)
            assert a.speed_m_s == pytest.approx(b.speed_m_s, abs=1e-4)
            assert a.course_rad is not None and b.course_rad is not None
            assert math.cos(a.course_rad - b.course_rad) == pytest.approx(1.0, abs=1e-6)
            assert a.alt_m == pytest.approx(DEFAULT_ORIGIN.alt_m)
        # in GPS-time order (how exactly the stamps' intervals survive the sender clock is
        # the UDP test's and the unit tests' to check: here sender and receiver share a loop)
        assert all(y.t_s > x.t_s for x, y in itertools.pairwise(g))
        span_s = w[-1].t_s - w[0].t_s  # the stamps' span, less at most the first's delay
        assert g[-1].t_s - g[0].t_s == pytest.approx(span_s, abs=0.5)


async def test_the_service_takes_mqtt_and_follow_target_fixes_at_once(free_udp_port: int) -> None:
    """One service, two sources in its task group: walker ``a`` over MQTT (in memory),
    walker ``b`` as FOLLOW_TARGET over UDP, through one gate into the real Tracker; the
    vehicle (the in-memory PX4-like fake) flies over both and the status names sources."""
    from gcs_tracker.core.geodesy import enu_to_geodetic
    from gcs_tracker.core.params import EstimatorParams, TrackerParams
    from gcs_tracker.core.tracker import Tracker
    from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
    from gcs_tracker.service.adapters.fake.link import FakeLink, FakeVehicleParams
    from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
    from gcs_tracker.service.app.service import TrackerService
    from gcs_tracker.service.app.service_config import ServiceConfig
    from gcs_tracker.service.domain.exit_reasons import ExitReason
    from gcs_tracker.service.domain.fix_schema import encode_fix

    speed = 4.0  # the 3 s command age (below) is 0.75 wall s: room on a loaded machine
    clock = ScaledClock(speed=speed, anchor_s=time.time())
    home = FakeVehicleParams().home
    mqtt = MemoryFixSource()
    policy = FollowTargetPolicy({(201, 190): "b"})
    follow = FollowTargetSource(FollowTargetConfig(f"udpin:127.0.0.1:{free_udp_port}", policy),
                                clock.now_s)  # fmt: skip
    tracker = Tracker(TrackerParams(estimator=EstimatorParams(n_particles=30)),
                      np.random.default_rng(1))  # fmt: skip
    gate = FixGate(GateConfig(allow=("a", "b")))
    config = ServiceConfig(start_alt_m=20.0, max_duration_s=25.0, max_command_age_s=3.0)
    vehicle = FakeVehicleParams(offboard_loss_s=3.0)  # its failsafe no sooner than our limit
    link = FakeLink(vehicle, speed=speed)
    svc = TrackerService(tracker, link, mqtt, gate, MemoryStatusSink(), config, clock,
                         more_sources={"follow-target-intake": follow})  # fmt: skip
    b = mavutil.mavlink_connection(f"udpout:127.0.0.1:{free_udp_port}", source_system=201,
                                   source_component=190)  # fmt: skip

    async def walkers() -> None:  # 30 m east of home, 4 m apart, from the start
        t0 = clock.now_s()
        for k in range(60):
            lat, lon, _ = enu_to_geodetic(home, [30.0, 0.0, 0.0])
            mqtt.put(*encode_fix(TargetFix("a", clock.now_s(), float(lat), float(lon))))
            lat, lon, _ = enu_to_geodetic(home, [34.0, 0.0, 0.0])
            _send(b, round((clock.now_s() - t0) * 1000) + 5000, vel=[0.0, 0.0, 0.0],
                  lat_e7=round(lat * 1e7), lon_e7=round(lon * 1e7))  # fmt: skip
            await clock.sleep(1.0)
            assert k < 59

    async with follow:
        feeder = asyncio.create_task(walkers())
        reason = await asyncio.wait_for(svc.run(), timeout=60)
        feeder.cancel()
    assert reason is ExitReason.STOPPED
    status = svc.status()
    assert {t["id"]: t["source"] for t in status["targets"]} == {"a": "mqtt", "b": "mavlink"}
    assert all(t["state"] == "active" for t in status["targets"])
    assert status["fix_rejections"] == {}
    north, east, _ = svc.link.latest_telemetry().pos_ned_m  # type: ignore[union-attr]
    assert math.hypot(east - 32.0, north) < 5.0  # over the pair, between the two


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_follow_target_target_is_framed_in_the_full_loop(
    mosquitto_broker: tuple[str, int], tmp_path: Path
) -> None:
    host, port = mosquitto_broker
    out = tmp_path / "demo"
    metrics = run_demo(DemoOptions(duration_s=40.0, speed=2.0, mqtt=f"mqtt://{host}:{port}",
                                   out=out, seed=0, ui=False, targets_over="mavlink"))  # fmt: skip
    assert metrics["took_off"] and metrics["targets_over"] == "mavlink"
    assert metrics["out_of_frame_pct"] < 5.0, metrics
    docs = [json.loads(line) for line in (out / "status.jsonl").read_text().splitlines()]
    last = next(d for d in reversed(docs) if d["targets"])
    assert {t["source"] for t in last["targets"]} == {"mavlink"}
    assert all(t["state"] == "active" for t in last["targets"]), last["targets"]
    refused = last["fix_rejections"]
    assert not {"unknown_sender", "garbled", "nan", "too_frequent", "flood"} & set(refused)


def test_a_follow_target_port_in_use_ends_the_service_before_anything_opens(
    free_udp_port: int, tmp_path: Path
) -> None:
    import socket
    import subprocess
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", free_udp_port))
        proc = subprocess.run(
            [sys.executable, "-m", "gcs_tracker.cli", "--mqtt=mqtt://127.0.0.1:9",
             "--set=follow_target.enabled=true", "--set=follow_target.senders=201/190=a",
             f"--set=follow_target.link=udpin:127.0.0.1:{free_udp_port}",
             f"--status-log={tmp_path / 'status.jsonl'}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 6, proc.stderr  # INTAKE_FAILED
    assert "follow_target.link cannot be opened" in proc.stderr
    assert not (tmp_path / "status.jsonl").exists()  # nothing ran
