"""The intake: parse each raw message, gate it, hand the accepted fixes over.

:class:`FixIntake` parses each message (:func:`domain.fix_schema.parse_fix`), admits it
through a :class:`domain.fix_gate.FixGate`, and hands accepted :class:`TargetFix` values
to a callback. Every refusal is counted under its reason and logged, at most one line
per reason per ``log_interval_s`` (:class:`app.rejection_log.RateLimitedLog`); bad input
never stops the intake. It also ticks the gate's staleness clock and reports target
events (and hands over the held first fix of a newly confirmed target before the one
that confirmed it).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from collections.abc import AsyncGenerator, Callable, Mapping

from gcs_tracker.errors import ConfigError, FixRejectedError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait
from gcs_tracker.service.app.rejection_log import RateLimitedLog
from gcs_tracker.service.domain.fix_gate import EventKind, FixGate, TargetEvent
from gcs_tracker.service.domain.fix_schema import (
    MAX_OWNTRACKS_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    TargetFix,
    parse_fix,
    quote,
)
from gcs_tracker.service.domain.fix_topics import DEFAULT_TOPICS, FixTopics
from gcs_tracker.service.ports import FixSource, RawMessage

log = logging.getLogger(__name__)

REFUSED_BY_TRACKER = "refused_by_tracker"


class FixIntake:
    """Parse, gate and hand over fixes from a :class:`FixSource`.

    Parameters
    ----------
    source : FixSource
        Where raw messages come from.
    gate : FixGate
        Per-target ordering and staleness (owns the rejection counters).
    on_fix : callable
        Called with each accepted :class:`TargetFix` (e.g. ``tracker_fix_handler`` or
        ``queue.put_nowait``). If it raises :class:`InputError` the fix is counted as
        ``refused_by_tracker`` and the intake carries on.
    on_event : callable, optional
        Called with each :class:`TargetEvent` (new, stale, recovered, dropped).
    clock : callable
        Receiver time in Unix seconds (default :func:`time.time`); tests pass a fake.
    tick_period_s : float
        How often :meth:`run` applies staleness.
    max_payload_bytes : int
        Larger native payloads are refused unread.
    topics : FixTopics
        The configured topic filters: which topics carry fixes, and the id each names.
    max_owntracks_payload_bytes : int
        Larger OwnTracks payloads are refused unread.
    reference : callable, optional
        The point (lat, lon) the gate's radius is measured from, or None (yet).
    log_interval_s : float
        At most one warning line per rejection reason per this many clock seconds.
    """

    def __init__(
        self,
        source: FixSource,
        gate: FixGate,
        on_fix: Callable[[TargetFix], None],
        *,
        on_event: Callable[[TargetEvent], None] | None = None,
        clock: Callable[[], float] = time.time,
        tick_period_s: float = 0.5,
        max_payload_bytes: int = MAX_PAYLOAD_BYTES,
        reference: Callable[[], tuple[float, float] | None] | None = None,
        log_interval_s: float = 10.0,
        topics: FixTopics = DEFAULT_TOPICS,
        max_owntracks_payload_bytes: int = MAX_OWNTRACKS_PAYLOAD_BYTES,
    ) -> None:
        if not tick_period_s > 0:
            raise ConfigError(f"tick_period_s must be > 0, got {tick_period_s!r}")
        self.source = source
        self.gate = gate
        self._on_fix = on_fix
        self._on_event = on_event
        self._clock = clock
        self._tick_period_s = tick_period_s
        self._max_payload_bytes = max_payload_bytes
        self._max_owntracks_payload_bytes = max_owntracks_payload_bytes
        self._topics = topics
        self._max_id_chars = gate.config.max_id_chars
        self._reference = reference
        self.warnings = RateLimitedLog(log, log_interval_s, clock)
        self._counts: Counter[str] = Counter()
        self.last_rejection: tuple[str, str] | None = None  # (reason, message)

    @property
    def counters(self) -> Mapping[str, int]:
        """``received``, ``accepted``, ``rejected`` and ``refused_by_tracker`` counts."""
        return {
            k: self._counts[k] for k in ("received", "accepted", "rejected", REFUSED_BY_TRACKER)
        }

    @property
    def rejections(self) -> Mapping[str, int]:
        """Rejection counts per reason code."""
        return self.gate.rejections

    def handle(self, message: RawMessage) -> TargetFix | None:
        """Process one message; return the accepted fix, or ``None`` if refused."""
        self._counts["received"] += 1
        now_s = self._clock()
        try:
            target_id, _ = self._topics.match(message.topic, self._max_id_chars)
        except FixRejectedError as exc:
            self.gate.count(exc.reason)
            self._refused(message, exc)
            return None
        try:
            self.gate.check_allowed(target_id)  # an unknown id: its payload is never read
        except FixRejectedError as exc:
            self._refused(message, exc)
            return None
        try:
            fix = parse_fix(
                message.topic,
                message.payload,
                self._max_payload_bytes,
                self._max_id_chars,
                topics=self._topics,
                max_owntracks_payload_bytes=self._max_owntracks_payload_bytes,
            )
        except FixRejectedError as exc:
            self.gate.count(exc.reason)
            self._refused(message, exc)
            return None
        reference = None if self._reference is None else self._reference()
        try:
            events = self.gate.admit(fix, now_s, reference)
        except FixRejectedError as exc:
            self._refused(message, exc)
            self._emit(self.gate.drain_events())  # e.g. the target is now in conflict
            return None
        self._emit(events)
        for event in events:  # a confirmed newcomer: its held first fix goes first
            if event.kind is EventKind.NEW and event.first_fix is not None:
                self._hand_over(message, event.first_fix)
        return fix if self._hand_over(message, fix) else None

    def _hand_over(self, message: RawMessage, fix: TargetFix) -> bool:
        try:
            self._on_fix(fix)
        except InputError as exc:
            self._counts[REFUSED_BY_TRACKER] += 1
            self.warnings.warn(
                REFUSED_BY_TRACKER, f"fix on {quote(message.topic)} refused by the tracker: {exc}"
            )
            return False
        self._counts["accepted"] += 1
        return True

    def tick(self) -> list[TargetEvent]:
        """Apply staleness now; report and return the events."""
        events = self.gate.tick(self._clock())
        self._emit(events)
        self.warnings.flush()
        return events

    async def run(self) -> None:
        """Consume the source until it ends (the MQTT source never does), ticking staleness."""
        ticker = asyncio.create_task(self._tick_forever(), name="fix-staleness")
        messages = self.source.messages()
        try:
            async for message in messages:
                self.handle(message)
        finally:
            await cancel_and_wait(ticker)
            if isinstance(messages, AsyncGenerator):  # close the connection now, not at GC
                await messages.aclose()

    async def _tick_forever(self) -> None:
        while True:
            await asyncio.sleep(self._tick_period_s)
            self.tick()

    def _refused(self, message: RawMessage, exc: FixRejectedError) -> None:
        self._counts["rejected"] += 1
        self.last_rejection = (exc.reason, exc.detail)
        self.warnings.warn(
            exc.reason, f"fix on {quote(message.topic)} rejected [{exc.reason}]: {exc.detail}"
        )

    def _emit(self, events: list[TargetEvent]) -> None:
        for event in events:
            log.info(
                "target %s %s (last fix t=%.3f)%s",
                event.target_id,
                event.kind,
                event.last_fix_t_s,
                "" if event.reason is None else f": {event.reason}",
            )
            if self._on_event is not None:
                self._on_event(event)
