"""ChangeSignal: the adapters' wait for a condition on their state, with a timeout."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import (
    ChangeSignal,
    LatestValue,
    deadline_after,
    time_left,
    until_closed,
)
from gcs_tracker.service.ports import LinkCounters


class _State:
    def __init__(self) -> None:
        self.value = 0
        self.closed = False
        self.signal = ChangeSignal(lambda: self.closed)

    def set(self, value: int) -> None:
        self.value = value
        self.signal.notify()


async def test_wait_returns_when_a_change_makes_the_condition_true() -> None:
    st = _State()

    async def later() -> None:
        for v in (1, 2, 3):
            await asyncio.sleep(0.01)
            st.set(v)

    task = asyncio.create_task(later())
    t0 = time.monotonic()
    await st.signal.wait_until(lambda: st.value == 3, 2.0, lambda: "never")
    assert st.value == 3 and time.monotonic() - t0 < 1.0
    await task


async def test_already_true_returns_at_once_even_when_closed() -> None:
    st = _State()
    st.closed = True
    await st.signal.wait_until(lambda: True, 0.0, lambda: "never")


async def test_timeout_raises_the_message() -> None:
    st = _State()
    t0 = time.monotonic()
    with pytest.raises(LinkError, match=r"^arm: not armed$"):
        await st.signal.wait_until(lambda: False, 0.05, lambda: "arm: not armed")
    assert 0.04 <= time.monotonic() - t0 < 1.0


async def test_closing_ends_every_wait_even_an_endless_one() -> None:
    st = _State()
    waits = [
        asyncio.create_task(st.signal.wait_until(lambda: False, t, lambda: "mode"))
        for t in (math.inf, 30.0)
    ]
    await asyncio.sleep(0.01)
    assert not any(w.done() for w in waits)
    st.closed = True
    st.signal.notify()
    for w in waits:
        with pytest.raises(LinkError, match=r"^mode: the link was closed$"):
            await asyncio.wait_for(w, 1.0)


async def test_changed_wakes_at_the_next_notify_only() -> None:
    st = _State()
    st.signal.notify()  # before anyone waits: not seen by a later waiter
    waiter = asyncio.create_task(st.signal.changed())
    await asyncio.sleep(0.01)
    assert not waiter.done()
    st.signal.notify()
    await asyncio.wait_for(waiter, 1.0)


def test_deadlines_are_monotonic_wall_seconds() -> None:
    d = deadline_after(10.0)
    assert 9.0 < time_left(d) <= 10.0
    assert time_left(deadline_after(-1.0)) < 0.0


def test_counters_plus_adds_and_leaves_the_original() -> None:
    c = LinkCounters(bad_packets=2)
    d = c.plus(bad_packets=1, setpoints_sent=5)
    assert (d.bad_packets, d.setpoints_sent, d.packets_received) == (3, 5, 0)
    assert (c.bad_packets, c.setpoints_sent) == (2, 0)
    with pytest.raises(AttributeError):  # a misspelt counter is a bug, not a count
        c.plus(no_such_counter=1)


async def test_until_closed_yields_then_ends_quietly_on_close_but_raises_otherwise() -> None:
    st = _State()
    waits: list[float] = []

    async def next_item(timeout_s: float) -> int:
        waits.append(timeout_s)
        if st.value == 2:
            st.closed = True
            raise LinkError("telemetry: the link was closed")
        st.value += 1
        return st.value

    assert [v async for v in until_closed(next_item, lambda: st.closed)] == [1, 2]
    assert waits == [math.inf] * 3  # no timeout of its own

    async def failing(timeout_s: float) -> int:
        raise LinkError("telemetry: socket gone")

    with pytest.raises(LinkError, match="socket gone"):
        async for _ in until_closed(failing, lambda: False):
            pass


async def test_latest_value_waits_for_a_reading_put_after_the_call() -> None:
    st = _State()
    latest: LatestValue[str] = LatestValue(st.signal, "gimbal: no attitude")
    latest.put("old")
    assert latest.value == "old"

    async def later() -> None:
        await asyncio.sleep(0.01)
        latest.put("new")
        st.signal.notify()

    task = asyncio.create_task(later())
    assert await latest.next(2.0) == "new"  # not the reading already there
    await task
    with pytest.raises(LinkError, match=r"^gimbal: no attitude in 0\.0 s$"):
        await latest.next(0.01)
    assert latest.value == "new"
