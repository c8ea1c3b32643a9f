"""The snapshot board: the newest view document and one bounded queue per page.

:meth:`SnapshotBoard.offer` (the service's ``ui-snapshot`` task) never waits: it keeps the
document as the newest and puts it in every subscriber's queue; a subscriber whose queue
is full (a page, or its connection, that does not keep up) is dropped, so no reader can
hold back the service or make the board grow. A dropped page reconnects by itself and
starts again from the newest document.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from gcs_tracker.errors import ConfigError

DEFAULT_QUEUE_DOCS = 8  # documents a subscriber may lag behind (0.8 s at 10 Hz)
DEFAULT_MAX_SUBSCRIBERS = 16


class BoardFullError(ConfigError):
    """Too many pages are subscribed: a new one is refused (``code`` ``ui_full``)."""

    code = "ui_full"


@dataclass(eq=False)
class Subscriber:
    """One page's queue; ``None`` in it ends the stream (dropped or closing)."""

    queue: asyncio.Queue[bytes | None]
    dropped: bool = False


@dataclass
class BoardCounters:
    """What the board has done (reported by the server's ``/stats``)."""

    offered: int = 0
    subscribed: int = 0
    dropped_slow: int = 0
    refused_full: int = 0


@dataclass
class SnapshotBoard:
    """Newest document and bounded per-page queues (see the module docstring)."""

    queue_docs: int = DEFAULT_QUEUE_DOCS
    max_subscribers: int = DEFAULT_MAX_SUBSCRIBERS
    latest: bytes | None = None
    counters: BoardCounters = field(default_factory=BoardCounters)
    _subs: set[Subscriber] = field(default_factory=set)

    def __post_init__(self) -> None:
        if self.queue_docs < 1 or self.max_subscribers < 1:
            raise ConfigError("the snapshot board needs queue_docs >= 1 and max_subscribers >= 1")

    @property
    def n_subscribers(self) -> int:
        return len(self._subs)

    def offer(self, document: bytes) -> None:
        """The newest document, to every subscriber; a full queue drops its page."""
        self.latest = document
        self.counters.offered += 1
        for sub in list(self._subs):
            if sub.queue.full():
                self._drop(sub)
                self.counters.dropped_slow += 1
            else:
                sub.queue.put_nowait(document)

    def subscribe(self) -> Subscriber:
        """A new page's queue, starting with the newest document (BoardFullError if full)."""
        if len(self._subs) >= self.max_subscribers:
            self.counters.refused_full += 1
            raise BoardFullError(f"the page server has {len(self._subs)} pages open already")
        sub = Subscriber(asyncio.Queue(maxsize=self.queue_docs))
        if self.latest is not None:
            sub.queue.put_nowait(self.latest)
        self._subs.add(sub)
        self.counters.subscribed += 1
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self._subs.discard(sub)

    def _drop(self, sub: Subscriber) -> None:
        self._subs.discard(sub)
        sub.dropped = True
        while not sub.queue.empty():
            sub.queue.get_nowait()
        sub.queue.put_nowait(None)

    def close(self) -> None:
        """End every page's stream (the server is stopping)."""
        for sub in list(self._subs):
            self._drop(sub)
