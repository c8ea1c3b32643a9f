"""Status document: schema, encoding, and publication through a real mosquitto."""

from __future__ import annotations

import asyncio
import json
import math
from typing import Any

import aiomqtt
import pytest

from gcs_tracker.errors import BrokerError, InputError
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig, MqttFixSource
from gcs_tracker.service.adapters.mqtt.status_sink import (
    AiomqttPublisher,
    MqttStatusSink,
    status_publisher,
)
from gcs_tracker.service.domain.service_event import ServiceEvent, ServiceEventKind
from gcs_tracker.service.domain.status_schema import STATUS_TOPIC, encode_status
from gcs_tracker.service.ports import RawMessage


def sample_status(**changes: Any) -> dict[str, Any]:
    status: dict[str, Any] = {
        "version": 1,
        "t_s": 1_700_000_000.5,
        "tracking": True,
        "holding": None,
        "mode": "OFFBOARD",
        "armed": True,
        "targets": [
            {"id": "a", "state": "active", "age_s": 0.4, "reason": None},
            {"id": "b", "state": "stale", "age_s": 7.0, "reason": "silent 7.0 s"},
            {"id": "c", "state": "rejected", "age_s": 0.2, "reason": "score 2.1 (distance)"},
        ],
        "stale": ["b"],
        "dropped": [],
        "rejected": {"c": "score 2.1 (distance)"},
        "conflict": {},
        "desired_alt_m": 84.5,
        "actual_alt_m": 80.25,
        "predicted_in_frame_share": 0.8,
        "intake": {"received": 10, "accepted": 8, "rejected": 2, "refused_by_tracker": 0},
        "fix_rejections": {"nan": 1, "duplicate": 1},
        "last_rejection": ["duplicate", "fix of 'a' at t=1 was already accepted"],
        "service": {"steps": 120, "setpoints_sent": 600},
        "link": {
            "rtt_ms": 12.5,
            "one_way_delay_ms": 6.2,
            "telemetry_age_ms": 9.0,
            "degraded": None,
        },
    }
    status.update(changes)
    return status


def test_encode_round_trips_the_document() -> None:
    status = sample_status(extra_counter=3)  # extra keys pass through
    decoded = json.loads(encode_status(status))
    assert decoded == status


def test_non_finite_numbers_become_null() -> None:
    decoded = json.loads(
        encode_status(sample_status(actual_alt_m=math.nan, desired_alt_m=math.inf))
    )
    assert decoded["actual_alt_m"] is None and decoded["desired_alt_m"] is None


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"predicted_in_frame_share": 1.5}, "predicted_in_frame_share"),
        ({"version": 2}, "version"),
        ({"t_s": "now"}, "t_s"),
        ({"targets": [{"id": "a", "state": "lost"}]}, "targets.0.state"),
        ({"intake": {"received": "many"}}, "intake.received"),
    ],
)
def test_malformed_status_is_refused(changes: dict[str, Any], field: str) -> None:
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        encode_status(sample_status(**changes))


async def next_message(client: aiomqtt.Client, timeout_s: float = 5.0) -> aiomqtt.Message:
    async with asyncio.timeout(timeout_s):
        async for message in client.messages:
            return message
    raise AssertionError("no message")


def payload_of(message: aiomqtt.Message) -> bytes:
    assert isinstance(message.payload, bytes)
    return message.payload


@pytest.mark.integration
async def test_status_through_real_broker_is_retained(mosquitto_broker: tuple[str, int]) -> None:
    host, port = mosquitto_broker
    topic = "test/status/retained"
    async with aiomqtt.Client(host, port, timeout=2.0) as pub:
        sink = MqttStatusSink(AiomqttPublisher(pub), topic=topic)
        await sink.publish(sample_status())
        await sink.publish(sample_status(t_s=1_700_000_001.0))
    assert sink.n_published == 2
    async with aiomqtt.Client(host, port, timeout=2.0) as late:  # connects afterwards
        await late.subscribe(topic)
        message = await next_message(late)
    assert message.retain
    assert isinstance(message.payload, bytes)
    assert json.loads(message.payload) == sample_status(t_s=1_700_000_001.0)
    async with aiomqtt.Client(host, port, timeout=2.0) as cleanup:
        await cleanup.publish(topic, b"", retain=True)  # clear the retained message


@pytest.mark.integration
async def test_status_and_events_over_the_intake_connection(
    mosquitto_broker: tuple[str, int],
) -> None:
    host, port = mosquitto_broker
    source = MqttFixSource(MqttConfig(hostname=host, port=port, backoff_min_s=0.05))
    sink = MqttStatusSink(source, topic="test/status/intake", events_topic="test/events")
    with pytest.raises(BrokerError, match="not connected"):
        await sink.publish(sample_status())

    async def first_message() -> RawMessage:
        async for message in source.messages():
            return message
        raise AssertionError("source ended")

    consume = asyncio.create_task(first_message())  # keeps the source connected
    try:
        async with aiomqtt.Client(host, port, timeout=2.0) as sub:
            await sub.subscribe("test/status/intake")
            await sub.subscribe("test/events", qos=1)
            async with asyncio.timeout(5):
                while not source.connected:
                    await asyncio.sleep(0.01)
            await sink.publish(sample_status())
            await sink.publish_event(ServiceEvent(ServiceEventKind.DROPPED, 3.0, "a"))
            messages = [await next_message(sub), await next_message(sub)]
            got = {str(m.topic): json.loads(payload_of(m)) for m in messages}
    finally:
        consume.cancel()
    assert got["test/status/intake"]["targets"][1]["state"] == "stale"
    assert got["test/events"]["kind"] == "dropped"
    assert {str(m.topic): m.qos for m in messages}["test/events"] == 1
    async with aiomqtt.Client(host, port, timeout=2.0) as cleanup:
        await cleanup.publish("test/status/intake", b"", retain=True)


@pytest.mark.integration
async def test_periodic_publisher(mosquitto_broker: tuple[str, int]) -> None:
    host, port = mosquitto_broker
    topic = "test/status/periodic"
    counter = iter(range(1000))

    def snapshot() -> dict[str, Any]:
        return sample_status(t_s=float(next(counter)))

    async with aiomqtt.Client(host, port, timeout=2.0) as sub:
        await sub.subscribe(topic)
        async with aiomqtt.Client(host, port, timeout=2.0) as pub:
            task = asyncio.create_task(status_publisher(pub, snapshot, period_s=0.02, topic=topic))
            seen = [json.loads(payload_of(await next_message(sub)))["t_s"] for _ in range(5)]
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
    assert seen == sorted(seen) and len(set(seen)) == 5
    async with aiomqtt.Client(host, port, timeout=2.0) as cleanup:
        await cleanup.publish(topic, b"", retain=True)


async def test_default_topic_is_documented_one() -> None:
    assert STATUS_TOPIC == "gcs-tracker/status"
