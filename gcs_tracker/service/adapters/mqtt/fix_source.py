"""MQTT intake of target fixes: a source of raw messages, then parse, gate, hand over.

Two layers, so tests run without a network:

* a :class:`FixSource` yields raw ``(topic, payload)`` messages. :class:`MqttFixSource`
  is the real one (aiomqtt 2.x, reconnects with exponential backoff when the broker is
  lost, every wait bounded by a timeout, aiomqtt/paho errors re-raised as
  :class:`gcs_tracker.errors.BrokerError`); :class:`MemoryFixSource` is the in-memory
  fake beside it.
* :class:`FixIntake` parses each message (:func:`fix_schema.parse_fix`), admits it
  through a :class:`fix_gate.FixGate`, and hands accepted :class:`TargetFix` values to a
  callback. Every refusal is logged with its reason and counted; bad input never stops
  the intake. It also ticks the gate's staleness clock and reports target events.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import aiomqtt

from gcs_tracker.errors import BrokerError, ConfigError, FixRejectedError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait, cancel_safe
from gcs_tracker.service.domain.fix_gate import FixGate, TargetEvent
from gcs_tracker.service.domain.fix_schema import (
    FIX_TOPIC_FILTER,
    MAX_PAYLOAD_BYTES,
    OWNTRACKS_TOPIC_FILTER,
    TargetFix,
    parse_fix,
)

log = logging.getLogger(__name__)

REFUSED_BY_TRACKER = "refused_by_tracker"

# MQTT packets are small and come in bursts (one fix per target per GPS epoch): with
# Nagle's algorithm on, the second packet of a burst waits for the first one's delayed
# ACK (~40 ms on Linux). Every client of ours turns it off; brokers should too
# (mosquitto: ``set_tcp_nodelay true``).
TCP_NODELAY_OPTIONS: tuple[tuple[int, int, int], ...] = (
    (socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),
)


@dataclass(frozen=True)
class RawMessage:
    """One message as received: topic and undecoded payload."""

    topic: str
    payload: bytes


class FixSource(Protocol):
    """Anything that yields raw messages (the MQTT subscriber, or the in-memory fake)."""

    def messages(self) -> AsyncIterator[RawMessage]:
        """Yield messages until the source is closed (or forever)."""
        ...


class MemoryFixSource:
    """In-memory :class:`FixSource` for tests: ``put`` messages, ``close`` to end."""

    def __init__(self) -> None:
        self._queue: asyncio.Queue[RawMessage | None] = asyncio.Queue()

    def put(self, topic: str, payload: bytes | str) -> None:
        data = payload.encode() if isinstance(payload, str) else payload
        self._queue.put_nowait(RawMessage(topic, data))

    def close(self) -> None:
        """End :meth:`messages` after the messages already queued."""
        self._queue.put_nowait(None)

    async def messages(self) -> AsyncIterator[RawMessage]:
        while (item := await self._queue.get()) is not None:
            yield item


@dataclass(frozen=True)
class MqttConfig:
    """Connection parameters of :class:`MqttFixSource` (seconds)."""

    hostname: str = "127.0.0.1"
    port: int = 1883
    topics: tuple[str, ...] = (FIX_TOPIC_FILTER, OWNTRACKS_TOPIC_FILTER)
    identifier: str | None = None
    username: str | None = None
    password: str | None = None
    connect_timeout_s: float = 5.0
    operation_timeout_s: float = 5.0
    keepalive_s: int = 10
    backoff_min_s: float = 0.2
    backoff_max_s: float = 10.0
    max_failures: int | None = None  # consecutive failed connects before BrokerError; None = never

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536:
            raise ConfigError(f"MQTT port must be in 1..65535, got {self.port}")
        if not self.topics:
            raise ConfigError("at least one MQTT topic filter is needed")
        if not 0.0 < self.backoff_min_s <= self.backoff_max_s:
            raise ConfigError("need 0 < backoff_min_s <= backoff_max_s")
        if not (self.connect_timeout_s > 0 and self.operation_timeout_s > 0):
            raise ConfigError("MQTT timeouts must be > 0")

    def backoff_s(self, failures: int) -> float:
        """Delay before the next connect after ``failures`` consecutive failures."""
        return min(self.backoff_max_s, self.backoff_min_s * 2.0 ** max(failures - 1, 0))


class MqttFixSource:
    """Subscribes to the fix topics and yields raw messages, reconnecting on loss.

    Parameters
    ----------
    config : MqttConfig
        Broker address, topic filters, timeouts and backoff.

    Notes
    -----
    Messages published while the connection is down are lost (a clean session each
    time): fixes are perishable, and the gate refuses stale ones anyway.
    """

    def __init__(self, config: MqttConfig) -> None:
        self.config = config
        self.connected = False
        self.n_connects = 0
        self.n_connection_losses = 0
        self._client: aiomqtt.Client | None = None

    async def messages(self) -> AsyncIterator[RawMessage]:
        cfg = self.config
        failures = 0
        while True:
            try:
                async with contextlib.AsyncExitStack() as stack:
                    client = aiomqtt.Client(
                        cfg.hostname,
                        cfg.port,
                        identifier=cfg.identifier,
                        username=cfg.username,
                        password=cfg.password,
                        timeout=cfg.operation_timeout_s,
                        keepalive=cfg.keepalive_s,
                        socket_options=TCP_NODELAY_OPTIONS,
                    )
                    async with asyncio.timeout(cfg.connect_timeout_s):  # wait_for inside
                        await cancel_safe(stack.enter_async_context(client))
                        for topic in cfg.topics:
                            await cancel_safe(client.subscribe(topic, qos=0))
                    failures = 0
                    self.connected, self._client = True, client
                    self.n_connects += 1
                    log.info("MQTT connected to %s:%d, subscribed to %s", cfg.hostname, cfg.port,
                             ", ".join(cfg.topics))  # fmt: skip
                    async for message in client.messages:
                        yield RawMessage(message.topic.value, _payload_bytes(message.payload))
            except (aiomqtt.MqttError, TimeoutError, OSError) as exc:
                was_connected = self.connected
                self.connected, self._client = False, None
                failures += 1
                if was_connected:
                    self.n_connection_losses += 1
                if cfg.max_failures is not None and failures >= cfg.max_failures:
                    raise BrokerError(
                        f"MQTT broker {cfg.hostname}:{cfg.port} unreachable after "
                        f"{failures} attempts: {exc or type(exc).__name__}"
                    ) from exc
                delay_s = cfg.backoff_s(failures)
                log.warning("MQTT %s (%s); retrying in %.1f s",
                            "connection lost" if was_connected else "connect failed",
                            exc or type(exc).__name__, delay_s)  # fmt: skip
                await asyncio.sleep(delay_s)
            finally:
                self.connected, self._client = False, None

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        """Publish on the subscriber's connection; :class:`BrokerError` if it is down."""
        client = self._client
        if client is None:
            raise BrokerError(f"not connected to the MQTT broker; cannot publish on {topic!r}")
        try:
            await cancel_safe(  # aiomqtt's wait_for may swallow our cancel (3.11)
                client.publish(
                    topic, payload, qos=0, retain=retain, timeout=self.config.operation_timeout_s
                )
            )
        except aiomqtt.MqttError as exc:
            raise BrokerError(f"publish on {topic!r} failed: {exc}") from exc


def _payload_bytes(payload: object) -> bytes:
    if isinstance(payload, bytes | bytearray):
        return bytes(payload)
    if payload is None:
        return b""
    return str(payload).encode()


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
        Larger payloads are refused unread.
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
            fix = parse_fix(message.topic, message.payload, self._max_payload_bytes)
        except FixRejectedError as exc:
            self.gate.count(exc.reason)
            self._refused(message, exc)
            return None
        try:
            events = self.gate.admit(fix, now_s)
        except FixRejectedError as exc:
            self._refused(message, exc)
            return None
        self._emit(events)
        try:
            self._on_fix(fix)
        except InputError as exc:
            self._counts[REFUSED_BY_TRACKER] += 1
            log.warning("fix on %r refused by the tracker: %s", message.topic[:80], exc)
            return None
        self._counts["accepted"] += 1
        return fix

    def tick(self) -> list[TargetEvent]:
        """Apply staleness now; report and return the events."""
        events = self.gate.tick(self._clock())
        self._emit(events)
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
            aclose = getattr(messages, "aclose", None)
            if aclose is not None:  # close the connection now, not at garbage collection
                await aclose()

    async def _tick_forever(self) -> None:
        while True:
            await asyncio.sleep(self._tick_period_s)
            self.tick()

    def _refused(self, message: RawMessage, exc: FixRejectedError) -> None:
        self._counts["rejected"] += 1
        self.last_rejection = (exc.reason, exc.detail)
        log.warning("fix on %r rejected [%s]: %s", message.topic[:80], exc.reason, exc.detail)

    def _emit(self, events: list[TargetEvent]) -> None:
        for event in events:
            log.info(
                "target %s %s (last fix t=%.3f)", event.target_id, event.kind, event.last_fix_t_s
            )
            if self._on_event is not None:
                self._on_event(event)
