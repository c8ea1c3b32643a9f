"""No flight without targets, and a hold where the vehicle is when the broker is lost.

The service (gcs_tracker/service/app) with the scripted in-memory autopilot of
test_app.py and the in-memory fix source: before the first admitted fix nothing is
armed or streamed and the status says ``waiting_for_fix``; a lost broker makes every
target stale at once (the core then holds where the vehicle is) and says
``broker_lost``, the return says ``resumed``; one target falling silent freezes nobody.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from test_app import TRUST_ALL, RecordingTracker, ScriptedVehicle, _fix_at

from gcs_tracker.clock import ScaledClock
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import encode_fix
from gcs_tracker.service.domain.service_event import ServiceEventKind
from gcs_tracker.service.ports import MODE_HOLD, MODE_OFFBOARD


def _service(
    veh: ScriptedVehicle, clock: ScaledClock, gate: GateConfig | None = None, **cfg: Any
) -> tuple[TrackerService, RecordingTracker, MemoryStatusSink, MemoryFixSource]:
    tracker, sink, source = RecordingTracker(), MemoryStatusSink(), MemoryFixSource()
    link: Any = veh
    svc = TrackerService(
        tracker, link, source, FixGate(gate or GateConfig(allow=TRUST_ALL)), sink,
        ServiceConfig(**{"max_duration_s": None, "status_rate_hz": 20.0, **cfg}), clock,
    )  # fmt: skip
    return svc, tracker, sink, source


async def _until(check: Any, clock: ScaledClock, scaled_s: float, what: str) -> None:
    """Wait (a guard of ``scaled_s`` on the scaled clock) until ``check()``."""
    deadline = time.monotonic() + clock.wall_s(scaled_s)
    while not check():
        assert time.monotonic() < deadline, f"never: {what}"
        await asyncio.sleep(0.005)


async def _stop(svc: TrackerService, task: asyncio.Task[ExitReason]) -> ExitReason:
    svc.request_stop()
    return await asyncio.wait_for(task, timeout=10)


async def test_nothing_is_armed_or_streamed_until_the_first_admitted_fix() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    # no allow-list: an unknown id needs a second, consistent fix before it is admitted
    svc, tracker, sink, source = _service(veh, clock, GateConfig())
    task = asyncio.create_task(svc.run())
    await _until(lambda: svc.origin is not None, clock, 5.0, "the vehicle's home")
    await clock.sleep(3.0)  # 3 scaled s with the broker up and no fix
    assert [e[0] for e in veh.events] == ["heartbeat"] and not veh.setpoints
    assert svc.status()["holding"] == "waiting_for_fix" and not svc.tracking
    assert sink.docs and all(d["holding"] == "waiting_for_fix" for d in sink.docs)
    now = clock.now_s()
    source.put(*encode_fix(_fix_at("w1", now, 3.0, 4.0)))  # unconfirmed: not admitted
    await clock.sleep(1.0)
    assert [e[0] for e in veh.events] == ["heartbeat"] and not veh.setpoints
    assert svc.status()["holding"] == "waiting_for_fix"
    source.put(*encode_fix(_fix_at("w1", now + 1.0, 4.0, 4.0)))  # confirms it: admitted
    await _until(lambda: svc.tracking, clock, 5.0, "tracking after the first admitted fix")
    kinds = [e[0] for e in veh.events]
    assert kinds[:4] == ["heartbeat", "arm", "takeoff", "stream"]
    assert svc.status()["holding"] is None
    assert [f[0] for f in tracker.fixes] == ["w1", "w1"]
    assert await _stop(svc, task) is ExitReason.STOPPED
    assert veh.events[-1] == ("mode", MODE_HOLD)


async def test_an_airborne_vehicle_is_left_alone_until_the_first_fix() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock, armed=True, mode=MODE_HOLD, alt_m=30.0)
    svc, _, _, source = _service(veh, clock)
    task = asyncio.create_task(svc.run())
    await _until(lambda: svc.origin is not None, clock, 5.0, "the vehicle's home")
    await clock.sleep(2.0)
    assert [e[0] for e in veh.events] == ["heartbeat"] and veh.mode == MODE_HOLD
    assert not veh.setpoints
    source.put(*encode_fix(_fix_at("w1", clock.now_s(), 3.0, 4.0)))
    await _until(lambda: svc.tracking, clock, 5.0, "tracking")
    assert [e[0] for e in veh.events][:3] == ["heartbeat", "stream", "mode"]  # no arm
    assert veh.mode == MODE_OFFBOARD
    await _stop(svc, task)


async def _tracking_three(
    stale_after_s: float = 5.0,
) -> tuple[TrackerService, RecordingTracker, MemoryStatusSink, MemoryFixSource, Any]:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    gate = GateConfig(allow=TRUST_ALL, stale_after_s=stale_after_s, drop_after_s=60.0)
    svc, tracker, sink, source = _service(veh, clock, gate)
    task = asyncio.create_task(svc.run())
    await _until(lambda: svc.origin is not None, clock, 5.0, "the vehicle's home")
    source.put(*encode_fix(_fix_at("w1", clock.now_s(), 0.0, 0.0)))
    await _until(lambda: svc.tracking, clock, 5.0, "tracking")
    for _ in range(2):
        now = clock.now_s()
        for i, tid in enumerate(("w1", "w2", "w3")):
            source.put(*encode_fix(_fix_at(tid, now, 3.0 * i, 0.0)))
        await clock.sleep(0.5)
    assert svc.status()["holding"] is None
    return svc, tracker, sink, source, task


async def test_a_lost_broker_holds_at_once_and_its_return_resumes() -> None:
    svc, tracker, sink, source, task = await _tracking_three()
    clock = svc.clock
    assert tracker.stale == []
    source.lose_broker()
    t_lost = clock.now_s()
    # well before the gate's stale_after_s (5 s): every target out of the framing at once
    await _until(lambda: sorted(tracker.stale) == ["w1", "w2", "w3"], clock, 1.0, "all stale")
    assert clock.now_s() - t_lost < 1.0
    status = svc.status()
    assert status["holding"] == "broker_lost"
    assert status["stale"] == ["w1", "w2", "w3"]
    assert all(t["reason"] == "broker lost" for t in status["targets"])
    await clock.sleep(6.0)  # past stale_after_s: the gate's own staleness says nothing new
    await _until(lambda: sink.docs[-1]["holding"] == "broker_lost", clock, 1.0, "published")
    holds = [e for e in sink.events if e.kind is ServiceEventKind.HOLDING]
    assert [(e.reason, e.details["n_targets"]) for e in holds] == [("broker_lost", 3)]
    stale_events = [e.target_id for e in sink.events if e.kind is ServiceEventKind.STALE]
    assert sorted(stale_events) == ["w1", "w2", "w3"]  # once each
    assert svc.tracking  # holding in OFFBOARD: the tracker keeps command
    source.restore_broker()
    await _until(lambda: any(e.kind is ServiceEventKind.RESUMED for e in sink.events), clock,
                 1.0, "resumed")  # fmt: skip
    assert svc.status()["holding"] == "no_active_target"  # until a fix comes
    source.put(*encode_fix(_fix_at("w2", clock.now_s(), 3.0, 0.0)))
    await _until(lambda: svc.status()["holding"] is None, clock, 1.0, "w2 framed again")
    assert svc.status()["stale"] == ["w1", "w3"]
    assert await _stop(svc, task) is ExitReason.STOPPED


async def test_one_silent_target_does_not_freeze_the_others() -> None:
    svc, tracker, sink, source, task = await _tracking_three(stale_after_s=2.0)
    clock = svc.clock
    for _ in range(8):  # w3 falls silent; w1 and w2 go on for 4 scaled s
        now = clock.now_s()
        for i, tid in enumerate(("w1", "w2")):
            source.put(*encode_fix(_fix_at(tid, now, 3.0 * i, 0.0)))
        await clock.sleep(0.5)
    assert tracker.stale == ["w3"]
    status = svc.status()
    assert status["holding"] is None and status["stale"] == ["w3"]
    assert not any(e.kind is ServiceEventKind.HOLDING for e in sink.events)
    assert await _stop(svc, task) is ExitReason.STOPPED
