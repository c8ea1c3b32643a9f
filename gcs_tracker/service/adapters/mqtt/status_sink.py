"""The status document and service events on MQTT.

:class:`MqttStatusSink` (the service's :class:`ports.StatusSink`) validates a status
dict against :class:`domain.status_schema.StatusMessage` and publishes it, retained,
through any :class:`ports.Publisher`: the intake's own connection
(:class:`fix_source.MqttFixSource` has ``publish``) or an ``aiomqtt.Client`` wrapped in
:class:`AiomqttPublisher`. :func:`status_publisher` is the periodic loop for callers
that hold a bare aiomqtt client.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import Any

import aiomqtt

from gcs_tracker.errors import BrokerError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.domain.service_event import ServiceEvent, encode_event
from gcs_tracker.service.domain.status_schema import (
    EVENTS_TOPIC,
    STATUS_TOPIC,
    StatusMessage,
    encode_status,
)
from gcs_tracker.service.ports import Publisher

EVENT_QOS = 1  # an event is said once: the broker acknowledges it (status is re-sent: 0)


class AiomqttPublisher:
    """:class:`Publisher` over a connected ``aiomqtt.Client`` (errors become BrokerError)."""

    def __init__(self, client: aiomqtt.Client, timeout_s: float = 5.0) -> None:
        self._client = client
        self._timeout_s = timeout_s

    async def publish(
        self, topic: str, payload: bytes, *, retain: bool = False, qos: int = 0
    ) -> None:
        try:
            await cancel_safe(  # aiomqtt's wait_for may swallow our cancel (3.11)
                self._client.publish(
                    topic, payload, qos=qos, retain=retain, timeout=self._timeout_s
                )
            )
        except aiomqtt.MqttError as exc:
            raise BrokerError(f"publish on {topic!r} failed: {exc}") from exc


class MqttStatusSink:
    """Publishes status documents (retained, QoS 0) and service events (QoS 1, not retained).

    Implements the service's ``StatusSink`` (``await sink.publish(status_dict)``,
    ``await sink.publish_event(event)``).
    """

    def __init__(
        self,
        publisher: Publisher,
        topic: str = STATUS_TOPIC,
        events_topic: str = EVENTS_TOPIC,
        retain: bool = True,
    ) -> None:
        self._publisher = publisher
        self.topic = topic
        self.events_topic = events_topic
        self._retain = retain
        self.n_published = 0
        self.n_events_published = 0

    async def publish(self, status: Mapping[str, Any] | StatusMessage) -> None:
        """Validate and publish; InputError if malformed, BrokerError if not delivered."""
        payload = encode_status(status)
        await self._publisher.publish(self.topic, payload, retain=self._retain)
        self.n_published += 1

    async def publish_event(self, event: ServiceEvent) -> None:
        """One event on the events topic: QoS 1 (acknowledged), not retained."""
        await self._publisher.publish(
            self.events_topic, encode_event(event), retain=False, qos=EVENT_QOS
        )
        self.n_events_published += 1


async def status_publisher(
    client: aiomqtt.Client,
    snapshot: Callable[[], Mapping[str, Any] | StatusMessage],
    *,
    period_s: float = 0.5,
    topic: str = STATUS_TOPIC,
    timeout_s: float = 5.0,
) -> None:
    """Publish ``snapshot()`` on ``topic`` every ``period_s`` until cancelled.

    Raises
    ------
    BrokerError
        When a publication fails (the client is then unusable; reconnect and restart).
    """
    if not period_s > 0:
        raise ValueError(f"period_s must be > 0, got {period_s!r}")
    sink = MqttStatusSink(AiomqttPublisher(client, timeout_s), topic=topic)
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    while True:
        await sink.publish(snapshot())
        next_t += period_s
        delay = next_t - loop.time()
        if delay < 0:  # fell behind: skip missed slots rather than bursting
            next_t = loop.time()
            delay = 0.0
        await asyncio.sleep(delay)
