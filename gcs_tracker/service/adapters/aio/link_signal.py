"""How the vehicle adapters wait: for a condition on their state, with a timeout.

Every adapter (:mod:`mavlink_link`, :mod:`mavsdk_link`, :mod:`fake_link`) folds what
the vehicle sends into its own state and then calls :meth:`ChangeSignal.notify`; a
command waits with :meth:`ChangeSignal.wait_until` for the state it expects (armed, a
mode, an altitude, a new snapshot). Each notify sets the current ``asyncio.Event`` and
puts a fresh one in its place, so a waiter that took the event before the change is
woken exactly once and re-reads the state: no lost wake-up, no polling.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Generic, TypeVar

from gcs_tracker.errors import LinkError

T = TypeVar("T")


def deadline_after(timeout_s: float) -> float:
    """The ``time.monotonic()`` at which a wait of ``timeout_s`` wall seconds ends."""
    return time.monotonic() + timeout_s


def time_left(deadline: float) -> float:
    """Wall seconds left until ``deadline`` (negative once it has passed)."""
    return deadline - time.monotonic()


class ChangeSignal:
    """Wakes every waiter when the adapter's state changes.

    Parameters
    ----------
    closed : callable returning bool
        True once the link is closed: a waiter then gives up with a :class:`LinkError`.
    """

    def __init__(self, closed: Callable[[], bool]) -> None:
        self._closed = closed
        self._event = asyncio.Event()

    def notify(self) -> None:
        """The state changed (or the link closed): wake every waiter once."""
        event, self._event = self._event, asyncio.Event()
        event.set()

    async def changed(self) -> None:
        """Return at the next :meth:`notify` (no timeout of its own)."""
        await self._event.wait()

    async def wait_until(
        self, pred: Callable[[], bool], timeout_s: float, what: Callable[[], str]
    ) -> None:
        """Return once ``pred()`` holds, re-checked after every change.

        Parameters
        ----------
        pred : callable returning bool
        timeout_s : float
            Wall seconds; ``math.inf`` waits for ever.
        what : callable returning str
            The failure message (step and reason), built when it is needed.

        Raises
        ------
        LinkError
            ``what()`` once ``timeout_s`` has passed; ``"<what()>: the link was closed"``
            once the link is closed.
        """
        deadline = deadline_after(timeout_s)
        while not pred():
            if self._closed():
                raise LinkError(f"{what()}: the link was closed")
            left = time_left(deadline)
            if left <= 0.0:
                raise LinkError(what())
            event = self._event
            # asyncio.timeout, not wait_for: on 3.11 wait_for may swallow a cancel
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(None if math.isinf(left) else left):
                    await event.wait()


class LatestValue(Generic[T]):
    """The latest of a stream of readings, and a wait for the next one.

    The reading is state like any other: the adapter that :meth:`put` s one then calls
    :meth:`ChangeSignal.notify`, as it does for every change.

    Parameters
    ----------
    changes : ChangeSignal
        The adapter's signal, which :meth:`next` waits on.
    missing : str
        The failure message of :meth:`next`, before `` in <timeout> s``.
    """

    def __init__(self, changes: ChangeSignal, missing: str) -> None:
        self._changes = changes
        self._missing = missing
        self.value: T | None = None
        self._count = 0  # readings taken (next waits for this to move)

    def put(self, value: T) -> None:
        """A new reading."""
        self.value = value
        self._count += 1

    async def next(self, timeout_s: float) -> T:
        """The first reading put after this call; a :class:`LinkError` after ``timeout_s``."""
        n = self._count
        await self._changes.wait_until(
            lambda: self._count != n,
            timeout_s,
            lambda: f"{self._missing} in {timeout_s:.1f} s",
        )
        assert self.value is not None  # the count only moves with a reading
        return self.value


async def until_closed(
    next_item: Callable[[float], Awaitable[T]], closed: Callable[[], bool]
) -> AsyncIterator[T]:
    """``await next_item(math.inf)`` again and again; ends quietly once the link is closed.

    An adapter's ``telemetry()`` iterator: a :class:`LinkError` raised because the link
    was closed ends the iteration, any other is raised.
    """
    while not closed():
        try:
            yield await next_item(math.inf)
        except LinkError:
            if closed():
                return
            raise
