"""The in-memory :class:`ports.FixSource` the tests use in place of MQTT."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from gcs_tracker.service.ports import RawMessage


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

    async def wait_connected(self) -> None:
        """In memory there is no broker to refuse the source: at once."""

    async def messages(self) -> AsyncIterator[RawMessage]:
        while (item := await self._queue.get()) is not None:
            yield item
