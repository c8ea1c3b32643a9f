"""The gimbal inside the service: wiring, status, release, and ``require`` before arming.

The service runs with test_app's in-memory vehicle and tracker and the fake gimbal
manager of test_gimbal_pointing.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from test_app import TRUST_ALL, RecordingTracker, ScriptedVehicle, Sink, _feed, _fix_at
from test_gimbal_pointing import FakeGimbal

from gcs_tracker.clock import ScaledClock
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.gimbal_report import GimbalPointingConfig


async def _fly(
    gimbal: Any, config: GimbalPointingConfig
) -> tuple[ExitReason, ScriptedVehicle, Sink, TrackerService]:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    vehicle = ScriptedVehicle(clock)
    sink, source = Sink(), MemoryFixSource()
    link: Any = vehicle
    svc = TrackerService(
        RecordingTracker(), link, source, FixGate(GateConfig(allow=TRUST_ALL)), sink,
        ServiceConfig(max_duration_s=3.0, status_rate_hz=5.0), clock, gimbal=(gimbal, config),
    )  # fmt: skip
    fixes = [_fix_at("a", clock.now_s() + 0.1 * i, 30.0 + i, -40.0) for i in range(5)]
    feeder = asyncio.create_task(_feed(svc, source, fixes))
    try:
        reason = await asyncio.wait_for(svc.run(), timeout=20)
    finally:
        feeder.cancel()
    return reason, vehicle, sink, svc


async def test_the_service_points_reports_and_releases_the_gimbal() -> None:
    fake = FakeGimbal(rate_deg_s=90.0)
    reason, vehicle, sink, _ = await _fly(fake, GimbalPointingConfig())
    assert reason is ExitReason.STOPPED
    states = [d["gimbal"]["state"] for d in sink.docs]
    assert "at_nadir" in states
    at = next(d["gimbal"] for d in sink.docs if d["gimbal"]["state"] == "at_nadir")
    assert at["pitch_deg"] is not None and abs(at["pitch_deg"] + 90.0) <= 2.0
    assert fake.calls[:3] == ["discover", "take", "point -90 0"]
    assert fake.calls[-1] == "release"  # handed back after the vehicle was left holding
    assert ("arm", None) in vehicle.events


async def test_a_required_gimbal_that_is_absent_stops_the_service_before_arming() -> None:
    fake = FakeGimbal(present=False)
    reason, vehicle, _, svc = await _fly(fake, GimbalPointingConfig(control="require"))
    assert reason is ExitReason.HANDSHAKE_FAILED
    assert ("arm", None) not in vehicle.events  # never armed: it was required
    assert svc.state.gimbal.state.value == "absent"


async def test_an_absent_gimbal_is_reported_and_the_flight_goes_on() -> None:
    reason, vehicle, sink, _ = await _fly(FakeGimbal(present=False), GimbalPointingConfig())
    assert reason is ExitReason.STOPPED and ("arm", None) in vehicle.events
    assert sink.docs[-1]["gimbal"]["state"] == "absent"


async def test_a_backend_without_gimbal_control_is_reported() -> None:
    reason, vehicle, sink, _ = await _fly(None, GimbalPointingConfig())
    assert reason is ExitReason.STOPPED and ("arm", None) in vehicle.events
    assert sink.docs[-1]["gimbal"]["state"] == "unsupported"
