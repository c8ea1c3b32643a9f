"""An in-memory :class:`ports.StatusSink`: records status documents and events.

For unit tests of the service: ``docs`` and ``events`` hold what was published, in
order. Setting ``broker_up = False`` makes every publication raise
:class:`gcs_tracker.errors.BrokerError`, as the MQTT sink does while the broker is away.
"""

from __future__ import annotations

from typing import Any

from gcs_tracker.errors import BrokerError
from gcs_tracker.service.domain.service_event import ServiceEvent, encode_event
from gcs_tracker.service.domain.status_schema import encode_status


class MemoryStatusSink:
    """Keeps what the service publishes; validates it as the MQTT sink does."""

    def __init__(self) -> None:
        self.docs: list[dict[str, Any]] = []
        self.events: list[ServiceEvent] = []
        self.broker_up = True
        self.n_refused = 0  # publications refused while the broker was "down"

    def _check_broker(self) -> None:
        if not self.broker_up:
            self.n_refused += 1
            raise BrokerError("not connected to the (in-memory) broker")

    async def publish(self, status: dict[str, Any]) -> None:
        self._check_broker()
        encode_status(status)  # InputError if malformed, as on MQTT
        self.docs.append(status)

    async def publish_event(self, event: ServiceEvent) -> None:
        self._check_broker()
        encode_event(event)
        self.events.append(event)
