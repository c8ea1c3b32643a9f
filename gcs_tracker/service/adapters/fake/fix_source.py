"""The in-memory :class:`ports.FixSource` the tests use in place of MQTT."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from gcs_tracker.service.ports import RawMessage


class MemoryFixSource:
    """In-memory :class:`FixSource` for tests: ``put`` messages, ``close`` to end;
    ``lose_broker`` and ``restore_broker`` play a lost and returning broker."""

    def __init__(self) -> None:
        self._queue: asyncio.Queue[RawMessage | None] = asyncio.Queue()
        self._up = asyncio.Event()
        self._up.set()
        self._down = asyncio.Event()

    def lose_broker(self) -> None:
        self._up.clear()
        self._down.set()

    def restore_broker(self) -> None:
        self._down.clear()
        self._up.set()

    def put(self, topic: str, payload: bytes | str) -> None:
        data = payload.encode() if isinstance(payload, str) else payload
        self._queue.put_nowait(RawMessage(topic, data))

    def close(self) -> None:
        """End :meth:`messages` after the messages already queued."""
        self._queue.put_nowait(None)

    async def wait_connected(self) -> None:
        """In memory there is no broker to refuse the source: at once, unless lost."""
        await self._up.wait()

    async def wait_disconnected(self) -> None:
        """Once :meth:`lose_broker` is called."""
        await self._down.wait()

    async def messages(self) -> AsyncIterator[RawMessage]:
        while (item := await self._queue.get()) is not None:
            yield item
