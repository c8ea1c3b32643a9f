"""FixGate (fake clock), FixIntake over the in-memory source, and over a real mosquitto."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import Awaitable, Callable

import aiomqtt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.errors import BrokerError, ConfigError, FixRejectedError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait, cancel_safe
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig, MqttFixSource
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.domain.fix_gate import (
    EventKind,
    FixGate,
    GateConfig,
    TargetEvent,
    TargetState,
)
from gcs_tracker.service.domain.fix_schema import TargetFix, encode_fix
from gcs_tracker.service.domain.target_conflict import ConflictConfig
from gcs_tracker.service.ports import RawMessage

# these tests pin ordering and staleness: every id trusted, conflict detection off
TRUST_ALL = ("*",)
NO_CONFLICT = ConflictConfig(n_evidence=1_000_000)

T0 = 1_700_000_000.0


def fx(target_id: str, t_s: float, lat_deg: float = 47.0) -> TargetFix:
    return TargetFix(target_id, t_s, lat_deg, 8.0)


class FakeClock:
    def __init__(self, t_s: float = T0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


# ---------------------------------------------------------------- FixGate


def gate_reason(gate: FixGate, fix: TargetFix, now_s: float) -> str:
    with pytest.raises(FixRejectedError) as info:
        gate.admit(fix, now_s)
    return info.value.reason


def test_gate_orders_by_gps_time_not_arrival() -> None:
    gate = FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT))
    assert gate.admit(fx("a", T0), T0) == [TargetEvent(T0, "a", EventKind.NEW, T0)]
    assert gate.admit(fx("a", T0 + 1.0), T0 + 0.5) == []
    assert gate_reason(gate, fx("a", T0 + 1.0, lat_deg=1.0), T0 + 1.1) == "duplicate"
    assert gate_reason(gate, fx("a", T0 + 0.5), T0 + 1.2) == "out_of_order"
    # another target has its own ordering
    gate.admit(fx("b", T0 + 0.2), T0 + 1.3)
    assert gate.targets["a"].last_fix_t_s == T0 + 1.0
    assert gate.targets["a"].n_accepted == 2
    assert gate.rejections == {"duplicate": 1, "out_of_order": 1}
    assert gate.n_accepted == 3


def test_gate_future_and_past_limits_are_inclusive_tolerances() -> None:
    gate = FixGate(
        GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT, future_tolerance_s=2.0, max_age_s=30.0)
    )
    assert gate_reason(gate, fx("a", T0 + 2.5), T0) == "from_future"
    assert gate_reason(gate, fx("a", T0 - 30.5), T0) == "from_past"
    assert gate.targets == {}  # nothing recorded by refused fixes
    gate.admit(fx("a", T0 + 2.0), T0)
    gate.admit(fx("b", T0 - 30.0), T0)
    assert gate.rejections == {"from_future": 1, "from_past": 1}


def test_gate_limits_number_of_targets() -> None:
    gate = FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT, max_targets=2))
    gate.admit(fx("a", T0), T0)
    gate.admit(fx("b", T0), T0)
    assert gate_reason(gate, fx("c", T0), T0) == "too_many_targets"
    gate.admit(fx("a", T0 + 1), T0 + 1)  # known targets still pass


def test_gate_staleness_transitions_with_fake_clock() -> None:
    gate = FixGate(
        GateConfig(
            allow=TRUST_ALL,
            conflict=NO_CONFLICT,
            stale_after_s=5.0,
            drop_after_s=20.0,
            max_age_s=15.0,
        )
    )
    gate.admit(fx("a", T0), T0)
    gate.admit(fx("b", T0), T0)
    assert gate.tick(T0 + 4.9) == []
    gate.admit(fx("b", T0 + 4.0), T0 + 4.9)  # b keeps talking
    assert gate.tick(T0 + 5.0) == [TargetEvent(T0 + 5.0, "a", EventKind.STALE, T0)]
    assert gate.ids(TargetState.STALE) == ["a"] and gate.ids(TargetState.ACTIVE) == ["b"]
    assert gate.tick(T0 + 6.0) == []  # reported once
    # a recovers with a new fix
    assert gate.admit(fx("a", T0 + 7.0), T0 + 7.0) == [
        TargetEvent(T0 + 7.0, "a", EventKind.RECOVERED, T0 + 7.0)
    ]
    # b silent since T0 + 4.9: stale at +9.9, dropped after +24.9
    assert [e.kind for e in gate.tick(T0 + 10.0)] == [EventKind.STALE]
    assert gate.tick(T0 + 25.0) == [
        TargetEvent(T0 + 25.0, "a", EventKind.STALE, T0 + 7.0),  # a silent since +7
        TargetEvent(T0 + 25.0, "b", EventKind.DROPPED, T0 + 4.0),
    ]
    assert "b" not in gate.targets
    # a dropped target comes back as new, with fresh ordering; a fix older than one it had
    # cannot bring it back: drop_after_s > max_age_s + future_tolerance_s (GateConfig)
    assert gate_reason(gate, fx("b", T0 + 3.0), T0 + 25.1) == "from_past"
    assert [e.kind for e in gate.admit(fx("b", T0 + 25.0), T0 + 25.1)] == [EventKind.NEW]


def test_gate_reports_stale_before_drop_when_ticked_late() -> None:
    gate = FixGate(
        GateConfig(
            allow=TRUST_ALL,
            conflict=NO_CONFLICT,
            stale_after_s=5.0,
            drop_after_s=20.0,
            max_age_s=15.0,
        )
    )
    gate.admit(fx("a", T0), T0)
    assert [e.kind for e in gate.tick(T0 + 100.0)] == [EventKind.STALE, EventKind.DROPPED]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"stale_after_s": 10.0, "drop_after_s": 5.0},
        {"drop_after_s": 30.0},  # not above max_age_s (30) + future_tolerance_s (0.5)
        {"max_age_s": 59.5},  # 59.5 + 0.5 = drop_after_s (60): a dropped id could go back
        {"future_tolerance_s": -1.0},
        {"max_age_s": math.nan},
        {"max_targets": 0},
    ],
)
def test_gate_config_validation(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        GateConfig(**kwargs)  # type: ignore[arg-type]


@given(
    st.lists(
        st.tuples(st.sampled_from("abc"), st.integers(0, 40)),
        min_size=1,
        max_size=60,
    )
)
@settings(max_examples=200, deadline=None)
def test_gate_accepts_exactly_the_running_maxima(arrivals: list[tuple[str, int]]) -> None:
    """Independent model: a fix passes iff its time exceeds every earlier one of its target."""
    gate = FixGate(
        GateConfig(
            allow=TRUST_ALL,
            conflict=NO_CONFLICT,
            max_age_s=1e6,
            future_tolerance_s=1e6,
            drop_after_s=3e6,
        )
    )
    newest: dict[str, int] = {}
    expected_rejections = 0
    for i, (target, t) in enumerate(arrivals):
        now_s = T0 + i * 0.01  # all within stale_after_s: no staleness here
        should_pass = target not in newest or t > newest[target]
        try:
            gate.admit(fx(target, T0 + t), now_s)
            assert should_pass
            newest[target] = t
        except FixRejectedError as exc:
            assert not should_pass
            assert exc.reason == ("duplicate" if t == newest[target] else "out_of_order")
            expected_rejections += 1
    assert gate.n_accepted + sum(gate.rejections.values()) == len(arrivals)
    assert sum(gate.rejections.values()) == expected_rejections
    assert {k: r.last_fix_t_s for k, r in gate.targets.items()} == {
        k: T0 + t for k, t in newest.items()
    }


# ---------------------------------------------------------------- FixIntake, in memory


def payload(t_s: float, **extra: object) -> bytes:
    body: dict[str, object] = {"v": 1, "lat_deg": 47.0, "lon_deg": 8.0, "t_gps_s": t_s}
    body.update(extra)
    return json.dumps(body).encode()


TOPIC = "gcs-tracker/targets/t1/fix"


async def test_intake_over_memory_source_counts_every_reason() -> None:
    clock = FakeClock()
    source = MemoryFixSource()
    accepted: list[TargetFix] = []
    events: list[TargetEvent] = []
    gate = FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT, future_tolerance_s=2.0))
    intake = FixIntake(source, gate, accepted.append, on_event=events.append, clock=clock)
    source.put(TOPIC, payload(T0))
    source.put(TOPIC, b"{not json")
    source.put(TOPIC, payload(T0, colour="red"))
    source.put(TOPIC, b'{"v": 1, "lat_deg": NaN, "lon_deg": 8, "t_gps_s": 1}')
    source.put(TOPIC, payload(T0 + 1, lat_deg=123.0))
    source.put(TOPIC, payload(T0))  # duplicate
    source.put(TOPIC, payload(T0 - 0.5))  # out of order
    source.put(TOPIC, payload(T0 + 600))  # from the future
    source.put(TOPIC, payload(T0 - 600))  # from the past
    source.put("gcs-tracker/targets/t1/position", payload(T0 + 1))
    source.put(TOPIC, b" " * 5000)
    source.put(TOPIC, payload(T0 + 1))  # still accepted after all that
    source.close()
    await asyncio.wait_for(intake.run(), timeout=5)
    assert [f.t_s for f in accepted] == [T0, T0 + 1]
    assert intake.rejections == {
        "malformed_json": 1,
        "unknown_field": 1,
        "nan": 1,
        "out_of_range": 1,
        "duplicate": 1,
        "out_of_order": 1,
        "from_future": 1,
        "from_past": 1,
        "bad_topic": 1,
        "too_large": 1,
    }
    assert intake.counters == {"received": 12, "accepted": 2, "rejected": 10,
                               "refused_by_tracker": 0}  # fmt: skip
    assert [e.kind for e in events] == [EventKind.NEW]


async def test_intake_survives_a_tracker_that_refuses_a_fix() -> None:
    source = MemoryFixSource()
    seen: list[float] = []

    def on_fix(fix: TargetFix) -> None:
        if fix.t_s == T0 + 1:
            raise InputError("tracker says no")
        seen.append(fix.t_s)

    intake = FixIntake(
        source,
        FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT, future_tolerance_s=2.0)),
        on_fix,
        clock=FakeClock(),
    )
    for k in range(3):
        source.put(TOPIC, payload(T0 + k))
    source.close()
    await asyncio.wait_for(intake.run(), timeout=5)
    assert seen == [T0, T0 + 2]
    assert intake.counters["refused_by_tracker"] == 1 and intake.counters["accepted"] == 2


async def test_intake_ticks_staleness_while_running() -> None:
    clock = FakeClock()
    source = MemoryFixSource()
    events: list[TargetEvent] = []
    gate = FixGate(
        GateConfig(
            allow=TRUST_ALL,
            conflict=NO_CONFLICT,
            stale_after_s=1.0,
            drop_after_s=2.0,
            max_age_s=1.0,
        )
    )
    intake = FixIntake(source, gate, lambda f: None, on_event=events.append, clock=clock,
                       tick_period_s=0.01)  # fmt: skip
    task = asyncio.create_task(intake.run())
    source.put(TOPIC, payload(T0))
    await wait_until(lambda: len(events) == 1)
    clock.t_s = T0 + 2.5
    await wait_until(lambda: len(events) == 3)
    source.close()
    await asyncio.wait_for(task, timeout=5)
    assert [e.kind for e in events] == [EventKind.NEW, EventKind.STALE, EventKind.DROPPED]


async def wait_until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


# ---------------------------------------------------------------- real broker


def fast_config(host: str, port: int, **kw: object) -> MqttConfig:
    base: dict[str, object] = {
        "hostname": host,
        "port": port,
        "connect_timeout_s": 2.0,
        "operation_timeout_s": 2.0,
        "backoff_min_s": 0.05,
        "backoff_max_s": 0.2,
    }
    base.update(kw)
    return MqttConfig(**base)  # type: ignore[arg-type]


async def run_intake(
    host: str,
    port: int,
    body: Callable[[MqttFixSource, list[TargetFix], FixIntake], Awaitable[None]],
) -> FixIntake:
    source = MqttFixSource(fast_config(host, port))
    accepted: list[TargetFix] = []
    intake = FixIntake(
        source, FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT)), accepted.append
    )
    task = asyncio.create_task(intake.run())
    try:
        await wait_until(lambda: source.connected)
        await body(source, accepted, intake)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    assert not source.connected  # the connection was closed on the way out
    return intake


@pytest.mark.integration
async def test_real_broker_valid_and_invalid_fixes(mosquitto_broker: tuple[str, int]) -> None:
    host, port = mosquitto_broker
    now = time.time()
    good_ot = {"_type": "location", "lat": 47.1, "lon": 8.2, "tst": int(now) - 1, "vel": 18,
               "cog": 90, "acc": 5, "batt": 77, "tid": "ph"}  # fmt: skip
    cases: list[tuple[str, bytes]] = [
        (TOPIC, payload(now - 2.0)),
        (TOPIC, b"{{{"),
        (TOPIC, payload(now - 1.5, lat_deg="47")),
        (TOPIC, b'{"v": 1, "lat_deg": NaN, "lon_deg": 8, "t_gps_s": 1}'),
        (TOPIC, payload(now - 1.4, lon_deg=181.0)),
        (TOPIC, payload(now - 1.3, temperature_c=20)),
        (TOPIC, payload(now - 1.2, note="x" * 10_000)),
        (TOPIC, payload(now + 3600.0)),
        (TOPIC, payload(now - 3600.0)),
        (TOPIC, payload(now - 2.0)),  # duplicate
        (TOPIC, payload(now - 3.0)),  # out of order
        ("owntracks/bob/phone", json.dumps(good_ot).encode()),
        ("owntracks/bob/phone", b'{"_type": "lwt", "tst": 1}'),
        (TOPIC, payload(now - 1.0)),  # good again
    ]

    async def body(source: MqttFixSource, accepted: list[TargetFix], intake: FixIntake) -> None:
        async with aiomqtt.Client(host, port, timeout=2.0) as pub:
            for topic, data in cases:
                await pub.publish(topic, data, qos=1)
        await wait_until(lambda: intake.counters["received"] == len(cases))
        assert [(f.target_id, f.t_s) for f in accepted] == [
            ("t1", now - 2.0),
            ("bob/phone", float(int(now) - 1)),
            ("t1", now - 1.0),
        ]
        assert accepted[1].speed_m_s == pytest.approx(5.0)  # 18 km/h
        assert accepted[1].course_rad == pytest.approx(math.pi / 2)

    intake = await run_intake(host, port, body)
    assert intake.rejections == {
        "malformed_json": 1,
        "schema": 1,
        "nan": 1,
        "out_of_range": 1,
        "unknown_field": 1,
        "too_large": 1,
        "from_future": 1,
        "from_past": 1,
        "duplicate": 1,
        "out_of_order": 1,
        "ignored_type": 1,
    }


@pytest.mark.integration
async def test_real_broker_publish_through_source(mosquitto_broker: tuple[str, int]) -> None:
    host, port = mosquitto_broker

    async def body(source: MqttFixSource, accepted: list[TargetFix], intake: FixIntake) -> None:
        fix = TargetFix("loop", time.time() - 0.5, 1.0, 2.0, speed_m_s=3.0)
        topic, data = encode_fix(fix)
        await source.publish(topic, data)  # the source sees its own publication
        await wait_until(lambda: len(accepted) == 1)
        assert accepted == [fix]

    await run_intake(host, port, body)


@pytest.mark.integration
async def test_reconnects_after_broker_restart(mosquitto_process: object) -> None:
    broker = mosquitto_process
    host, port = broker.host, broker.port  # type: ignore[attr-defined]
    source = MqttFixSource(fast_config(host, port))
    accepted: list[TargetFix] = []
    intake = FixIntake(
        source, FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT)), accepted.append
    )
    task = asyncio.create_task(intake.run())
    try:
        await wait_until(lambda: source.connected)
        broker.stop()  # type: ignore[attr-defined]
        await wait_until(lambda: not source.connected)
        with pytest.raises(BrokerError, match="not connected"):
            await source.publish("x", b"")
        await asyncio.sleep(0.3)  # a few failed reconnects with backoff
        broker.start()  # type: ignore[attr-defined]
        await wait_until(lambda: source.connected, timeout_s=10)
        assert source.n_connects == 2 and source.n_connection_losses == 1
        async with aiomqtt.Client(host, port, timeout=2.0) as pub:
            await pub.publish(TOPIC, payload(time.time() - 0.1), qos=1)
        await wait_until(lambda: len(accepted) == 1)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task


@pytest.mark.integration
async def test_gives_up_with_broker_error_when_configured(free_tcp_port: int) -> None:
    source = MqttFixSource(fast_config("127.0.0.1", free_tcp_port, max_failures=3))
    intake = FixIntake(
        source, FixGate(GateConfig(allow=TRUST_ALL, conflict=NO_CONFLICT)), lambda f: None
    )
    with pytest.raises(BrokerError, match="unreachable after 3 attempts"):
        await asyncio.wait_for(intake.run(), timeout=10)


def test_backoff_doubles_up_to_the_cap() -> None:
    cfg = MqttConfig(backoff_min_s=0.5, backoff_max_s=4.0)  # unit 0.5: the band's middle
    assert [cfg.backoff_s(n) for n in range(1, 7)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    with pytest.raises(ConfigError):
        MqttConfig(port=0)


def test_raw_message_is_a_value() -> None:
    assert RawMessage("a", b"x") == RawMessage("a", b"x")


@given(
    st.lists(
        st.tuples(st.sampled_from("abc"), st.floats(0.0, 4.0), st.booleans()),
        min_size=1,
        max_size=40,
    )
)
@settings(max_examples=200, deadline=None)
def test_gate_staleness_matches_a_model(steps: list[tuple[str, float, bool]]) -> None:
    """Independent model: state follows from the time since each target's last arrival."""
    cfg = GateConfig(
        allow=TRUST_ALL,
        conflict=NO_CONFLICT,
        stale_after_s=3.0,
        drop_after_s=7.0,
        max_age_s=6.0,  # drop_after_s > max_age_s + future_tolerance_s
    )
    gate = FixGate(cfg)
    now_s = T0
    last_arrival: dict[str, float] = {}
    reported_stale: set[str] = set()
    for k, (target, dt_s, send) in enumerate(steps):
        now_s += dt_s
        if send:
            # stamped as it arrives (+ k us, so times strictly increase): always accepted
            gate.admit(fx(target, now_s + k * 1e-6), now_s)
            last_arrival[target] = now_s
            reported_stale.discard(target)
        events = gate.tick(now_s)
        for event in events:
            silent_s = now_s - last_arrival[event.target_id]
            if event.kind is EventKind.DROPPED:
                assert silent_s >= cfg.drop_after_s
                del last_arrival[event.target_id]
                reported_stale.discard(event.target_id)
            else:
                assert event.kind is EventKind.STALE and silent_s >= cfg.stale_after_s
                assert event.target_id not in reported_stale  # each transition once
                reported_stale.add(event.target_id)
        for target, t_arr in last_arrival.items():
            silent_s = now_s - t_arr
            assert silent_s < cfg.drop_after_s
            expected = TargetState.STALE if silent_s >= cfg.stale_after_s else TargetState.ACTIVE
            assert gate.targets[target].state is expected
        assert set(gate.targets) == set(last_arrival)


# ------------------------------------------- cancellation is never swallowed (shutdown)


async def _wait_for_confirmed_as_cancelled(
    wrap: Callable[[Awaitable[None]], Awaitable[None]],
) -> tuple[asyncio.Task[None], list[str]]:
    """A task in ``asyncio.wait_for(fut)`` (as aiomqtt's publish) cancelled in the very
    callback that completes ``fut``; returns the task and what it did afterwards."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[None] = loop.create_future()
    trail: list[str] = []

    async def publisher() -> None:
        await wrap(asyncio.wait_for(fut, timeout=30.0))
        trail.append("went on after the cancel")

    task = asyncio.create_task(publisher())
    await asyncio.sleep(0.01)  # now waiting for the confirmation

    def confirm_and_cancel() -> None:
        task.cancel()  # the TaskGroup's abort ...
        fut.set_result(None)  # ... and the broker's confirmation, in one iteration

    loop.call_soon(confirm_and_cancel)
    await asyncio.wait([task], timeout=2.0)
    return task, trail


async def _plain(aw: Awaitable[None]) -> None:
    await aw


async def test_cancel_safe_reraises_a_cancel_that_wait_for_returned_through() -> None:
    import sys

    task, trail = await _wait_for_confirmed_as_cancelled(_plain)
    if sys.version_info < (3, 12):  # the bug this guards against (CPython gh-86296)
        assert trail == ["went on after the cancel"] and not task.cancelled()
    task, trail = await _wait_for_confirmed_as_cancelled(cancel_safe)
    assert trail == [] and task.cancelled()


async def test_cancel_safe_keeps_timeouts_and_plain_results() -> None:
    async def value() -> int:
        await asyncio.sleep(0)
        return 7

    assert await cancel_safe(value()) == 7
    with pytest.raises(TimeoutError):  # an enclosing timeout still becomes TimeoutError
        async with asyncio.timeout(0.02):
            await cancel_safe(asyncio.sleep(1.0))
    assert await cancel_safe(value()) == 7  # and its uncancel left nothing behind


async def test_cancel_and_wait_lets_our_own_cancel_through() -> None:
    async def slow_to_stop() -> None:  # cleans up for a while once cancelled
        try:
            await asyncio.sleep(10.0)
        finally:
            await asyncio.shield(asyncio.sleep(0.2))

    trail: list[str] = []
    children: list[asyncio.Task[None]] = []

    async def parent(stop: Callable[[asyncio.Task[None]], Awaitable[None]]) -> None:
        child = asyncio.create_task(slow_to_stop())
        children.append(child)
        await asyncio.sleep(0.01)
        await stop(child)
        trail.append("went on after the cancel")

    async def old_pattern(child: asyncio.Task[None]) -> None:
        child.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await child

    for stop, swallowed in ((old_pattern, True), (cancel_and_wait, False)):
        trail.clear()
        task = asyncio.create_task(parent(stop))
        await asyncio.sleep(0.05)  # the parent waits for its child to stop
        task.cancel()
        await asyncio.wait([task], timeout=2.0)
        assert task.done()
        assert (trail == ["went on after the cancel"]) is swallowed
        assert task.cancelled() is not swallowed
        await asyncio.wait(children, timeout=2.0)
        assert children[-1].done()  # the child was stopped either way


async def test_cancel_and_wait_raises_what_the_task_failed_with() -> None:
    async def fails() -> None:
        raise InputError("boom")

    child = asyncio.create_task(fails())
    await asyncio.sleep(0)
    with pytest.raises(InputError, match="boom"):
        await cancel_and_wait(child)
