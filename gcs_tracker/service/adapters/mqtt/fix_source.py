"""MQTT intake of target fixes: :class:`MqttFixSource`, the real :class:`ports.FixSource`.

aiomqtt 2.x; it reconnects when the broker is lost, with a backoff that doubles from
``backoff_min_s`` up to ``backoff_max_s`` (0.5 s by default, so a returning broker is
found within about that) with +-25 % jitter, every wait is bounded by a timeout, and
aiomqtt/paho errors are re-raised as :class:`gcs_tracker.errors.BrokerError`. A broker
that refuses the credentials is not retried: :class:`gcs_tracker.errors.BrokerRefusedError`.
Credentials and TLS are :class:`connection.MqttSecurity`. Its connection also publishes
(the status).
Parsing and gating are the application's (:mod:`gcs_tracker.service.app.fix_intake`); the
in-memory source beside it is :class:`adapters.fake.fix_source.MemoryFixSource`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import aiomqtt

from gcs_tracker.errors import BrokerError, BrokerRefusedError, ConfigError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.adapters.mqtt.connection import MqttSecurity, is_refusal
from gcs_tracker.service.adapters.mqtt.socket_options import TCP_NODELAY_OPTIONS
from gcs_tracker.service.domain.fix_topics import FIX_TOPIC_FILTER, OWNTRACKS_TOPIC_FILTER
from gcs_tracker.service.ports import RawMessage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MqttConfig:
    """Connection parameters of :class:`MqttFixSource` (seconds)."""

    hostname: str = "127.0.0.1"
    port: int = 1883
    topics: tuple[str, ...] = (FIX_TOPIC_FILTER, OWNTRACKS_TOPIC_FILTER)
    identifier: str | None = None
    security: MqttSecurity = field(default_factory=MqttSecurity)
    connect_timeout_s: float = 5.0
    operation_timeout_s: float = 5.0
    keepalive_s: int = 10
    backoff_min_s: float = 0.1
    backoff_max_s: float = 0.5
    backoff_jitter: float = 0.25  # each delay drawn uniformly within +-25 % of its value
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
        if not 0.0 <= self.backoff_jitter < 1.0:
            raise ConfigError("need 0 <= backoff_jitter < 1")

    def backoff_s(self, failures: int, unit: float = 0.5) -> float:
        """Delay before the next connect after ``failures`` consecutive failures.

        ``unit`` in [0, 1) places it in the jitter band (0.5: its middle); the delay never
        exceeds ``backoff_max_s * (1 + backoff_jitter)``.
        """
        nominal = min(self.backoff_max_s, self.backoff_min_s * 2.0 ** max(failures - 1, 0))
        return nominal * (1.0 + self.backoff_jitter * (2.0 * unit - 1.0))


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
        self._up = asyncio.Event()  # set while a connection is accepted (CONNACK success)
        self._down = asyncio.Event()  # set while it is not
        self._down.set()

    async def wait_connected(self) -> None:
        """Return once the broker has accepted a connection (CONNACK success)."""
        await self._up.wait()

    async def wait_disconnected(self) -> None:
        """Return once the connection is down (at once while it is)."""
        await self._down.wait()

    def _set_connected(self, client: aiomqtt.Client | None) -> None:
        self.connected, self._client = client is not None, client
        (self._up if client is not None else self._down).set()
        (self._down if client is not None else self._up).clear()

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
                        **cfg.security.client_options(),
                        timeout=cfg.operation_timeout_s,
                        keepalive=cfg.keepalive_s,
                        socket_options=TCP_NODELAY_OPTIONS,
                    )
                    async with asyncio.timeout(cfg.connect_timeout_s):  # wait_for inside
                        await cancel_safe(stack.enter_async_context(client))
                        for topic in cfg.topics:
                            await cancel_safe(client.subscribe(topic, qos=0))
                    failures = 0
                    self._set_connected(client)
                    self.n_connects += 1
                    log.info("MQTT connected to %s:%d, subscribed to %s", cfg.hostname, cfg.port,
                             ", ".join(cfg.topics))  # fmt: skip
                    async for message in client.messages:
                        yield RawMessage(message.topic.value, _payload_bytes(message.payload))
            except (aiomqtt.MqttError, TimeoutError, OSError) as exc:
                if is_refusal(exc):
                    raise BrokerRefusedError(
                        f"MQTT broker {cfg.hostname}:{cfg.port} refused the client "
                        f"(user {cfg.security.username or '(none)'}): {exc}"
                    ) from exc
                was_connected = self.connected
                self._set_connected(None)
                failures += 1
                if was_connected:
                    self.n_connection_losses += 1
                if cfg.max_failures is not None and failures >= cfg.max_failures:
                    raise BrokerError(
                        f"MQTT broker {cfg.hostname}:{cfg.port} unreachable after "
                        f"{failures} attempts: {exc or type(exc).__name__}"
                    ) from exc
                delay_s = cfg.backoff_s(failures, random.random())
                log.log(retry_log_level(failures), "MQTT %s (%s, %d in a row); retrying in %.2f s",
                            "connection lost" if was_connected else "connect failed",
                            exc or type(exc).__name__, failures, delay_s)  # fmt: skip
                await asyncio.sleep(delay_s)
            finally:
                self._set_connected(None)

    async def publish(
        self, topic: str, payload: bytes, *, retain: bool = False, qos: int = 0
    ) -> None:
        """Publish on the subscriber's connection; :class:`BrokerError` if it is down."""
        client = self._client
        if client is None:
            raise BrokerError(f"not connected to the MQTT broker; cannot publish on {topic!r}")
        try:
            await cancel_safe(  # aiomqtt's wait_for may swallow our cancel (3.11)
                client.publish(
                    topic, payload, qos=qos, retain=retain, timeout=self.config.operation_timeout_s
                )
            )
        except aiomqtt.MqttError as exc:
            raise BrokerError(f"publish on {topic!r} failed: {exc}") from exc


def retry_log_level(failures: int) -> int:
    """WARNING for the 1st, 10th and every 100th failure in a row, else DEBUG (no flood)."""
    return logging.WARNING if failures in (1, 10) or failures % 100 == 0 else logging.DEBUG


def _payload_bytes(payload: object) -> bytes:
    if isinstance(payload, bytes | bytearray):
        return bytes(payload)
    if payload is None:
        return b""
    return str(payload).encode()
