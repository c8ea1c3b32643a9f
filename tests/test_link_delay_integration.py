"""The live loop over a delayed link: real sim-vehicle, UDP through a delaying relay.

``sim_vehicle.link_delay.DelayRelay`` holds every datagram for the one-way delay, each
way. With 300 ms (simulated) one-way, the tracker measures the round trip (TIMESYNC),
predicts its state over it, and the loop stays sane: walking targets framed, a calm
vehicle. Beyond ``max_delay_s`` the tracker stops with LINK_DEGRADED, says why (status
and a ``link_degraded`` event) and the vehicle is left holding.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import numpy as np
import pytest
from lead_fix import LeadFixSource
from sim_vehicle_process import sim_vehicle

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.service_event import ServiceEventKind
from gcs_tracker.service.ports import MODE_HOLD
from gcs_tracker.tools.demo import DemoOptions, run_demo
from sim_vehicle.link_delay import DelayRelay

HOME = GeoOrigin(47.397742, 8.545594, 488.0)  # sim-vehicle's default home


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_300_ms_link_flies_walking_targets_sanely(
    mosquitto_broker: tuple[str, int], tmp_path: Path
) -> None:
    host, port = mosquitto_broker
    out = tmp_path / "demo"
    m = run_demo(
        DemoOptions(
            duration_s=60.0,
            speed=2.0,
            scenario="walk",
            camera="gimbaled",
            mqtt=f"mqtt://{host}:{port}",
            out=out,
            seed=0,
            link_delay_ms=300.0,
        )
    )
    status = [json.loads(line) for line in (out / "status.jsonl").read_text().splitlines()]
    links = [s["link"] for s in status if s["link"]["rtt_ms"] is not None]
    assert links, "the round trip was never measured"
    # 300 ms each way at 2x is 150 ms of wall time each way: the round trip is at least 300
    assert np.median([lk["rtt_ms"] for lk in links]) >= 300.0
    assert m["tracker_exit_code"] == 0 and m["duration_s"] > 55.0
    # generous bounds: blind, the same run flies at ~40 deg mean tilt (tests/README)
    assert m["mean_tilt_deg"] < 15.0, m
    assert m["out_of_frame_pct"] < 5.0, m


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_beyond_the_delay_limit_the_tracker_holds_and_says_why() -> None:
    speed = 4.0
    config = ServiceConfig(
        start_alt_m=10.0, status_rate_hz=4.0, origin_mode="fixed", origin=HOME,
        max_delay_s=0.2,  # the relay below: 300 ms (simulated) each way
    )  # fmt: skip
    sink = MemoryStatusSink()
    async with sim_vehicle(speed) as port:
        relay = DelayRelay(("127.0.0.1", port), 0.3 / speed)
        relay_port = await relay.start()
        try:
            link = MavlinkLink(f"udpout:127.0.0.1:{relay_port}", MavlinkLinkConfig(speed=speed))
            async with link:
                clock = ScaledClock(speed=speed, anchor_s=time.time())
                source = LeadFixSource(clock, HOME)  # the first admitted fix takes it up
                svc = TrackerService(
                    Tracker(TrackerParams(), np.random.default_rng(0)),
                    link,
                    source,
                    FixGate(GateConfig(allow=("lead",))),
                    sink,
                    config,
                    clock,
                )
                source.admitted = svc.state.fix_admitted.is_set
                reason = await asyncio.wait_for(svc.run(), 100.0)
                await asyncio.sleep(0.5)  # the held vehicle's HEARTBEATs, through the relay
                mode = link.latest_telemetry()
        finally:
            relay.close()
    assert reason == ExitReason.LINK_DEGRADED
    kinds = [e.kind for e in sink.events]
    assert ServiceEventKind.LINK_DEGRADED in kinds
    degraded = next(e for e in sink.events if e.kind == ServiceEventKind.LINK_DEGRADED)
    assert degraded.reason is not None and "one-way delay" in degraded.reason
    assert kinds.index(ServiceEventKind.LINK_DEGRADED) < kinds.index(
        ServiceEventKind.TRACKING_STOPPED
    )
    assert mode is not None and mode.mode == MODE_HOLD
