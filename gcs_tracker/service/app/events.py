"""The ``events`` task: service events from a bounded queue to the StatusSink.

Any task records an event with :meth:`EventQueue.emit`, which never waits: the queue
holds at most ``capacity`` events, and when it is full the oldest is dropped and counted
(``n_dropped``), so neither a slow broker nor a burst of transitions can hold up the
control path or grow memory. :func:`run_events` publishes them in order; while the
broker is unreachable the event at the head waits and is retried every
``RETRY_PERIOD_S``, so events raised during an outage arrive, in order, once the
connection is back (as many as the queue holds). A cancel is never swallowed
(:func:`adapters.aio.cancellation.cancel_safe`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import deque

from gcs_tracker.errors import BrokerError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.domain.service_event import ServiceEvent
from gcs_tracker.service.ports import StatusSink

log = logging.getLogger(__name__)

EVENT_QUEUE_CAPACITY = 256
RETRY_PERIOD_S = 0.2  # wall s between attempts while the broker is unreachable


class EventQueue:
    """A bounded FIFO of events that drops its oldest when full (never blocks)."""

    def __init__(self, capacity: int = EVENT_QUEUE_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"event queue capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._events: deque[ServiceEvent] = deque()
        self._ready = asyncio.Event()
        self._empty = asyncio.Event()
        self._empty.set()
        self.n_emitted = 0
        self.n_dropped = 0  # oldest events pushed out by a full queue
        self.n_published = 0
        self.n_failed = 0  # failed publication attempts (the event is retried)

    def __len__(self) -> int:
        return len(self._events)

    def emit(self, event: ServiceEvent) -> None:
        """Queue ``event``; when full, drop (and count) the oldest first."""
        if len(self._events) >= self.capacity:
            dropped = self._events.popleft()
            self.n_dropped += 1
            log.warning("event queue full: %s event of %s dropped", dropped.kind, dropped.target_id)
        self._events.append(event)
        self.n_emitted += 1
        self._ready.set()
        self._empty.clear()

    def peek(self) -> ServiceEvent | None:
        """The oldest queued event, or None."""
        return self._events[0] if self._events else None

    def done(self, event: ServiceEvent, *, published: bool = True) -> None:
        """``event`` is through: remove it unless a full queue already dropped it."""
        if self._events and self._events[0] is event:
            self._events.popleft()
        self.n_published += published
        if not self._events:
            self._ready.clear()
            self._empty.set()

    async def wait_ready(self) -> None:
        """Until an event is queued."""
        await self._ready.wait()

    async def drained(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (wall) for the queue to empty; whether it did."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._empty.wait()
        return not self._events

    def counters(self) -> dict[str, int]:
        """Counts for the status document."""
        return {
            "emitted": self.n_emitted,
            "published": self.n_published,
            "dropped": self.n_dropped,
            "failed": self.n_failed,
            "queued": len(self._events),
        }


async def run_events(queue: EventQueue, sink: StatusSink) -> None:
    """Publish each queued event in order, until cancelled; retry across outages."""
    while True:
        await queue.wait_ready()
        event = queue.peek()
        if event is None:  # pragma: no cover - ready is only set with an event queued
            continue
        try:
            await cancel_safe(sink.publish_event(event))
        except BrokerError as exc:  # the intake reconnects; the event waits for it
            queue.n_failed += 1
            log.debug("event not published yet: %s", exc)
            await asyncio.sleep(RETRY_PERIOD_S)
            continue
        except InputError as exc:  # an unencodable event is a bug: say so, skip it
            log.error("event not published: %s", exc)
            queue.done(event, published=False)
            continue
        queue.done(event)
