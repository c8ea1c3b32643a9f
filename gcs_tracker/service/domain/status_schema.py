"""The status document on MQTT ``gcs-tracker/status``, and target events.

:class:`StatusMessage` is the schema of the JSON the service publishes (retained, so a
dashboard that connects late sees the latest at once): targets (active, stale, dropped,
rejected with reasons), desired and actual altitude, the predicted in-frame share,
counters, and the vehicle's mode and armed flag. :class:`MqttStatusSink` validates a
status dict against it and publishes it through any :class:`Publisher`: the intake's
own connection (:class:`intake.MqttFixSource` has ``publish``) or an ``aiomqtt.Client``
wrapped in :class:`AiomqttPublisher`. :func:`status_publisher` is the periodic loop for
callers that hold a bare aiomqtt client. Non-finite numbers are published as ``null``.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal, Protocol

import aiomqtt
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from gcs_tracker.errors import BrokerError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.domain.fix_gate import TargetEvent

log = logging.getLogger(__name__)

STATUS_TOPIC = "gcs-tracker/status"
EVENTS_TOPIC = "gcs-tracker/events"


class TargetStatus(BaseModel):
    """One target as the status reports it."""

    model_config = ConfigDict(extra="allow", frozen=True)

    id: str
    state: Literal["active", "stale", "dropped", "rejected"]
    age_s: float | None = None  # receiver time minus the GPS time of its newest fix
    reason: str | None = None  # why it is stale/dropped/rejected


class StatusMessage(BaseModel):
    """Version 1 of the ``gcs-tracker/status`` document (see docs/MQTT.md).

    Extra keys are allowed and passed through, so the service can add counters without
    breaking readers; the keys below are guaranteed.
    """

    model_config = ConfigDict(extra="allow", frozen=True, ser_json_inf_nan="null")

    version: Literal[1] = 1
    t_s: float  # receiver time, Unix seconds
    tracking: bool = False  # the vehicle is under attitude control by the tracker
    mode: str | None = None  # autopilot flight mode, None before telemetry
    armed: bool | None = None
    targets: list[TargetStatus] = Field(default_factory=list)
    stale: list[str] = Field(default_factory=list)
    dropped: list[str] = Field(default_factory=list)
    rejected: dict[str, str | None] = Field(default_factory=dict)  # id -> reason
    desired_alt_m: float | None = None  # the planner's z~ (eq. 2.8)
    actual_alt_m: float | None = None
    predicted_in_frame_share: Annotated[float, Field(ge=0.0, le=1.0)] | None = None
    intake: dict[str, int] = Field(default_factory=dict)  # received / accepted / rejected
    fix_rejections: dict[str, int] = Field(default_factory=dict)  # per reason code
    last_rejection: tuple[str, str] | None = None  # (reason, message)
    service: dict[str, float] = Field(default_factory=dict)


def encode_status(status: Mapping[str, Any] | StatusMessage) -> bytes:
    """Validate and serialise a status document; :class:`InputError` if it is malformed."""
    try:
        msg = status if isinstance(status, StatusMessage) else StatusMessage.model_validate(status)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()[:5]
        )
        raise InputError(f"status document is malformed: {problems}") from None
    return msg.model_dump_json().encode()


class StatusEvent(BaseModel):
    """One target transition (new, stale, recovered, dropped, rejected)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    version: Literal[1] = 1
    t_s: float
    target_id: str
    kind: str
    last_fix_t_s: float | None = None


def encode_event(event: TargetEvent) -> bytes:
    """A target event as JSON for ``gcs-tracker/events``."""
    return (
        StatusEvent(
            t_s=event.t_s,
            target_id=event.target_id,
            kind=event.kind.value,
            last_fix_t_s=event.last_fix_t_s,
        )
        .model_dump_json()
        .encode()
    )


class Publisher(Protocol):
    """Publishes bytes on a topic; raises :class:`BrokerError` when it cannot."""

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False) -> None: ...


class AiomqttPublisher:
    """:class:`Publisher` over a connected ``aiomqtt.Client`` (errors become BrokerError)."""

    def __init__(self, client: aiomqtt.Client, timeout_s: float = 5.0) -> None:
        self._client = client
        self._timeout_s = timeout_s

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        try:
            await cancel_safe(  # aiomqtt's wait_for may swallow our cancel (3.11)
                self._client.publish(topic, payload, qos=0, retain=retain, timeout=self._timeout_s)
            )
        except aiomqtt.MqttError as exc:
            raise BrokerError(f"publish on {topic!r} failed: {exc}") from exc


class MqttStatusSink:
    """Publishes status documents (retained) and target events (not retained).

    Implements the service's ``StatusSink`` (``await sink.publish(status_dict)``).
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

    async def publish(self, status: Mapping[str, Any] | StatusMessage) -> None:
        """Validate and publish; InputError if malformed, BrokerError if not delivered."""
        payload = encode_status(status)
        await self._publisher.publish(self.topic, payload, retain=self._retain)
        self.n_published += 1

    async def publish_event(self, event: TargetEvent) -> None:
        await self._publisher.publish(self.events_topic, encode_event(event), retain=False)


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
