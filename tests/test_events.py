"""Service events: the value and its JSON, the bounded queue, one event per transition
(with the in-memory sink), and the events topic through a real Mosquitto."""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass
from typing import Any

import aiomqtt
import pytest
from conftest import MosquittoProcess
from test_app import Out, RecordingTracker, ScriptedVehicle, _fix_at, _run, _service
from test_status import payload_of

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.tracker import TrackerRejection
from gcs_tracker.errors import InputError
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.fake.link import FakeLink
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig, MqttFixSource
from gcs_tracker.service.adapters.mqtt.status_sink import MqttStatusSink
from gcs_tracker.service.app.events import EventQueue, run_events
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import encode_fix
from gcs_tracker.service.domain.service_event import (
    ServiceEvent,
    ServiceEventKind,
    encode_event,
)

#: these runs test events, not the stale-command stop (pinned at 1 s in test_app): the limit
#: is widened so that a loaded machine starving the loop cannot end a run early
STALL_LIMIT_S = 5.0

K = ServiceEventKind


def test_event_encoding_has_the_same_six_keys_for_every_kind() -> None:
    stale = ServiceEvent(K.STALE, 12.5, "alice/phone", "no fix for 5.0 s", {"last_fix_t_s": 7.0})
    assert json.loads(encode_event(stale)) == {
        "version": 1,
        "kind": "stale",
        "t_s": 12.5,
        "target_id": "alice/phone",
        "reason": "no fix for 5.0 s",
        "details": {"last_fix_t_s": 7.0},
    }
    stop = ServiceEvent(K.TRACKING_STOPPED, 3.0, None, "TELEMETRY_LOST", {"exit_code": 4})
    doc = json.loads(encode_event(stop))
    assert doc["target_id"] is None and doc["details"] == {"exit_code": 4}
    assert set(doc) == set(json.loads(encode_event(stale)))


def test_event_values_are_checked_and_frozen() -> None:
    with pytest.raises(InputError, match="needs a target id"):
        ServiceEvent(K.DROPPED, 1.0)
    with pytest.raises(InputError, match="has no target id"):
        ServiceEvent(K.TRACKING_STARTED, 1.0, "a")
    with pytest.raises(InputError, match="finite"):
        ServiceEvent(K.STALE, math.nan, "a")
    with pytest.raises(InputError, match="flat scalar"):
        ServiceEvent(K.STALE, 1.0, "a", details={"x": [1, 2]})  # type: ignore[dict-item]
    details = {"last_fix_t_s": math.inf}
    event = ServiceEvent(K.STALE, 1.0, "a", details=details)
    details["last_fix_t_s"] = 5.0  # the caller's dict is copied
    assert json.loads(encode_event(event))["details"] == {"last_fix_t_s": None}
    with pytest.raises(TypeError):
        event.details["x"] = 1  # type: ignore[index]


def _ev(i: int) -> ServiceEvent:
    return ServiceEvent(K.ACTIVE, float(i), f"t{i}")


async def test_a_full_queue_drops_the_oldest_and_counts_it() -> None:
    queue = EventQueue(capacity=3)
    for i in range(5):
        queue.emit(_ev(i))
    assert len(queue) == 3 and queue.n_dropped == 2
    sink = MemoryStatusSink()
    task = asyncio.create_task(run_events(queue, sink))
    assert await queue.drained(2.0)
    task.cancel()
    assert [e.target_id for e in sink.events] == ["t2", "t3", "t4"]
    assert queue.counters() == {
        "emitted": 5, "published": 3, "dropped": 2, "failed": 0, "queued": 0,
    }  # fmt: skip


async def test_events_wait_out_a_broker_outage_in_order_and_emit_never_blocks() -> None:
    queue = EventQueue(capacity=4)
    sink = MemoryStatusSink()
    sink.broker_up = False
    task = asyncio.create_task(run_events(queue, sink))
    for i in range(6):
        queue.emit(_ev(i))  # a plain call: it cannot wait for the broker
    await asyncio.sleep(0.5)  # a couple of retries against the dead broker
    assert sink.events == [] and queue.n_failed >= 2 and not task.done()
    sink.broker_up = True
    assert await queue.drained(5.0)
    task.cancel()
    assert [e.target_id for e in sink.events] == ["t2", "t3", "t4", "t5"]
    assert queue.n_dropped == 2


@dataclass
class RejectingTracker(RecordingTracker):
    """The recording stand-in whose core rejects ``bad`` at its first step with a fix of
    it (as core.tracker does, a rejection is reported at the step that makes it)."""

    rejected: bool = False

    def step(self, obs: Any) -> Out:
        out = super().step(obs)
        if self.rejected or not any(f[0] == "bad" for f in self.fixes):
            return out
        self.rejected = True
        rejection = TrackerRejection("bad", 0.0, "too far from the group", ("bad",), None)  # type: ignore[arg-type]
        return Out(out.command, predicted_in_frame=0.8, rejections=(rejection,))


async def test_each_transition_publishes_exactly_one_event_in_order() -> None:
    clock = ScaledClock(speed=4.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    sink, source, link = MemoryStatusSink(), MemoryFixSource(), veh
    gate = FixGate(GateConfig(stale_after_s=2.0, drop_after_s=5.0, max_age_s=4.0, allow=("*",)))
    config = ServiceConfig(max_duration_s=12.0, max_command_age_s=STALL_LIMIT_S)
    svc = TrackerService(RejectingTracker(), link, source, gate, sink, config, clock)  # type: ignore[arg-type]
    t = clock.now_s()
    fixes = [_fix_at("quiet", t + 0.2, 0.0, 0.0), _fix_at("bad", t + 0.4, 900.0, 0.0)]
    fixes += [_fix_at("bad", t + 0.6 + 0.2 * i, 900.0, 0.0) for i in range(3)]
    fixes += [_fix_at("steady", t + 1.2 + 0.2 * i, 5.0, 0.0) for i in range(4)]

    async def comeback() -> None:  # "quiet" returns once it was dropped
        while not any(e.kind is K.DROPPED for e in sink.events):
            await asyncio.sleep(0.01)
        source.put(*encode_fix(_fix_at("quiet", clock.now_s(), 1.0, 0.0)))

    back = asyncio.create_task(comeback())
    reason = await _run(svc, source, fixes)
    back.cancel()
    assert reason is ExitReason.STOPPED
    got = [(e.kind, e.target_id) for e in sink.events]
    quiet = [k for k, tid in got if tid == "quiet"]
    bad = [k for k, tid in got if tid == "bad"]
    # after its comeback "quiet" may go stale (and be dropped) again before the run ends:
    # how far it gets depends on when the handshake let tracking start, not on the events
    assert quiet[:4] == [K.ACTIVE, K.STALE, K.DROPPED, K.ACTIVE]
    assert quiet[4:] in ([], [K.STALE], [K.STALE, K.DROPPED])
    assert bad == [K.ACTIVE, K.REJECTED, K.STALE, K.DROPPED]
    assert [k for k, tid in got if tid == "steady"] == [K.ACTIVE, K.STALE, K.DROPPED]
    # "quiet"'s first fix takes the vehicle up (no flight without targets)
    assert got[:2] == [(K.ACTIVE, "quiet"), (K.TRACKING_STARTED, None)]
    assert got[-1] == (K.TRACKING_STOPPED, None)
    by_kind = {(e.kind, e.target_id): e for e in sink.events}
    rejected = by_kind[(K.REJECTED, "bad")]
    assert rejected.reason == "too far from the group"
    stale = next(e for e in sink.events if e.kind is K.STALE)
    assert stale.reason is not None and stale.reason.startswith("no fix for")
    assert stale.details["last_fix_t_s"] == pytest.approx(t + 0.2)
    comeback_event = [e for e in sink.events if e.target_id == "quiet"][3]
    assert comeback_event.details["previous"] == "dropped"
    first = next(e for e in sink.events if e.target_id == "quiet")
    assert first.details["previous"] is None
    stop = sink.events[-1]
    assert stop.reason == "STOPPED" and stop.details == {
        "exit_code": 0, "was_tracking": True, "on_exit": "hold", "tracking_reason": None,
    }  # fmt: skip
    times = [e.t_s for e in sink.events]
    assert times == sorted(times)
    assert svc.status()["events"]["dropped"] == 0


async def test_a_failed_handshake_still_says_why_the_service_stopped() -> None:
    clock = ScaledClock(speed=10.0)
    veh = ScriptedVehicle(clock, refuse_arm=True)
    svc, _, sink, source = _service(veh, clock)
    assert await _run(svc, source, []) is ExitReason.HANDSHAKE_FAILED
    service_events = [e for e in sink.events if e.target_id is None]  # not the lead's
    assert [(e.kind, e.reason) for e in service_events] == [
        (K.TRACKING_STOPPED, "HANDSHAKE_FAILED")
    ]
    assert service_events[0].details["was_tracking"] is False


async def test_a_broker_outage_neither_stops_nor_slows_the_service() -> None:
    clock = ScaledClock(speed=4.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, _, sink, source = _service(
        veh,
        clock,
        GateConfig(stale_after_s=1.0, drop_after_s=3.0, max_age_s=2.0, allow=("*",)),
        max_duration_s=6.0,
        max_command_age_s=STALL_LIMIT_S,
    )
    sink.broker_up = False
    reason = await _run(svc, source, [_fix_at("quiet", clock.now_s() + 0.2, 0.0, 0.0)])
    assert reason is ExitReason.STOPPED
    assert sink.events == [] and sink.n_refused > 0
    assert veh.events[-1] == ("mode", "AUTO.LOITER")  # held at the end, as ever
    assert svc.state.events.n_emitted == 5  # started, active, stale, dropped, stopped
    assert veh.setpoints and svc.counters.stale_commands == 0  # the stream never stalled


@pytest.mark.integration
async def test_events_arrive_in_order_over_a_real_broker_qos1_not_retained(
    mosquitto_process: MosquittoProcess,
) -> None:
    """A service run (in-memory PX4-like vehicle, MQTT intake and sink on a real
    Mosquitto): a subscriber of the events topic sees each transition once, in order."""
    host, port = mosquitto_process.host, mosquitto_process.port
    topic = "test/gcs-tracker/events"
    speed = 5.0
    clock = ScaledClock(speed=speed, anchor_s=time.time())
    source = MqttFixSource(MqttConfig(hostname=host, port=port, backoff_min_s=0.05))
    sink = MqttStatusSink(source, topic="test/gcs-tracker/status", events_topic=topic)
    gate = FixGate(GateConfig(stale_after_s=2.0, drop_after_s=5.0, max_age_s=4.0, allow=("*",)))
    svc = TrackerService(
        RejectingTracker(), FakeLink(speed=speed), source, gate, sink,  # type: ignore[arg-type]
        ServiceConfig(start_alt_m=10.0, max_duration_s=12.0, max_command_age_s=STALL_LIMIT_S),
        clock,
    )  # fmt: skip
    got: list[aiomqtt.Message] = []

    async def collect(sub: aiomqtt.Client) -> None:
        async for message in sub.messages:
            got.append(message)

    async def targets(pub: aiomqtt.Client) -> None:
        while not (svc.origin is not None and source.connected):
            await asyncio.sleep(0.01)
        # a lead target takes the vehicle up (no flight without targets)
        await pub.publish(*encode_fix(_fix_at("lead", clock.now_s(), 0.0, 0.0)), qos=1)
        while not svc.tracking:
            await asyncio.sleep(0.01)
        t0 = clock.now_s()
        for i, (tid, east_m) in enumerate((("quiet", 0.0), ("bad", 900.0), ("bad", 900.0))):
            fix_topic, payload = encode_fix(_fix_at(tid, t0 + 0.3 * i, east_m, 0.0))
            await pub.publish(fix_topic, payload, qos=1)
            await clock.sleep(0.3)

    async with (
        aiomqtt.Client(host, port, timeout=5.0) as sub,
        aiomqtt.Client(host, port, timeout=5.0) as pub,
    ):
        await sub.subscribe(topic, qos=1)
        collector = asyncio.create_task(collect(sub))
        feeder = asyncio.create_task(targets(pub))
        try:
            reason = await asyncio.wait_for(svc.run(), timeout=30)
            async with asyncio.timeout(5.0):  # the last one was confirmed before the exit
                while not got or json.loads(payload_of(got[-1]))["kind"] != "tracking_stopped":
                    await asyncio.sleep(0.01)
        finally:
            feeder.cancel()
            collector.cancel()
    assert reason is ExitReason.STOPPED
    docs = [json.loads(payload_of(m)) for m in got]
    assert all(m.qos == 1 and not m.retain for m in got)
    kinds = [(d["kind"], d["target_id"]) for d in docs]
    assert kinds[0] == ("active", "lead")  # it may go stale during the take-off
    assert kinds.index(("tracking_started", None)) < kinds.index(("active", "quiet"))
    assert kinds[-1] == ("tracking_stopped", None)
    assert [k for k, tid in kinds if tid == "lead"] == ["active", "stale", "dropped"]
    assert [k for k, tid in kinds if tid == "quiet"] == ["active", "stale", "dropped"]
    assert [k for k, tid in kinds if tid == "bad"] == ["active", "rejected", "stale", "dropped"]
    assert len(kinds) == 12  # nothing twice, nothing else
    assert docs[-1]["reason"] == "STOPPED" and docs[-1]["details"]["exit_code"] == 0
    rejected = next(d for d in docs if d["kind"] == "rejected")
    assert rejected["reason"] == "too far from the group"
    assert [d["t_s"] for d in docs] == sorted(d["t_s"] for d in docs)
    assert svc.state.events.counters()["published"] == 12


async def test_only_the_first_stop_request_is_an_event_and_tracking_starts_once() -> None:
    state = ServiceState(ServiceConfig(), now_s=lambda: 42.0)
    state.tracking = True
    state.tracking = True  # no change: no second event
    state.airborne = True
    state.request_stop(ExitReason.TRACKER_STALLED)
    state.request_stop(ExitReason.STOPPED)  # the setpoint task asks on every slot
    events = [state.events.peek()]
    assert len(state.events) == 2
    state.events.done(events[0])  # type: ignore[arg-type]
    stop = state.events.peek()
    assert events[0] is not None and events[0].kind is K.TRACKING_STARTED
    assert stop is not None and stop.kind is K.TRACKING_STOPPED and stop.t_s == 42.0
    assert stop.reason == "TRACKER_STALLED"
    assert dict(stop.details) == {
        "exit_code": 7, "was_tracking": True, "on_exit": "hold", "tracking_reason": None,
    }  # fmt: skip
