"""An asyncio event loop on virtual time, for tests of a schedule (not of a machine).

:class:`VirtualTimeLoop` is a real selector event loop (sockets, queues, tasks, timeouts
all work) whose clock only moves when every task is waiting: then it jumps to the
next timer instead of sleeping. A schedule computed from ``loop.time()`` (deadline
grids, coalescing windows, timeouts) runs exactly as designed, whatever the load of
the machine. Nothing may run in other threads: their work would take no virtual time.

:class:`LoopClock` is the service's :class:`ScaledClock` read from that loop, so the
scaled (GPS) time of fixes and the loop's deadlines agree.
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Coroutine
from dataclasses import dataclass
from typing import Any, TypeVar

from gcs_tracker.clock import ScaledClock

T = TypeVar("T")


class _VirtualSelector(selectors.DefaultSelector):  # type: ignore[misc,valid-type]
    """Polls for I/O without blocking; a wait for a timer jumps the virtual clock."""

    def __init__(self) -> None:
        super().__init__()
        self.now_s = 0.0

    def select(self, timeout: float | None = None) -> list[Any]:
        events = super().select(0)
        if events or timeout == 0:
            return events
        if timeout is None:
            raise RuntimeError("virtual-time loop: every task waits and no timer is due")
        self.now_s += timeout
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop whose ``time()`` is virtual (see the module docstring)."""

    def __init__(self) -> None:
        self._virtual = _VirtualSelector()
        super().__init__(self._virtual)

    def time(self) -> float:
        return self._virtual.now_s


def run_virtual(coro: Coroutine[Any, Any, T]) -> T:
    """Run ``coro`` to completion on a fresh :class:`VirtualTimeLoop`."""
    loop = VirtualTimeLoop()
    try:
        return loop.run_until_complete(coro)
    finally:
        loop.close()


@dataclass(frozen=True)
class LoopClock(ScaledClock):
    """Scaled time ``anchor_s + speed * loop.time()`` of the running (virtual) loop."""

    anchor_s: float = 1_700_000_000.0  # the GPS-ish time at virtual 0

    def now_s(self) -> float:
        return self.anchor_s + self.speed * asyncio.get_running_loop().time()
