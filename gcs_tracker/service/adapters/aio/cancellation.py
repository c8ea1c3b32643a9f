"""Awaiting other code without losing the current task's cancellation.

A task that swallows its cancellation never ends, and an ``asyncio.TaskGroup`` waits for
it for ever: the service's shutdown then hangs with the vehicle still in OFFBOARD.
Two ways it happens, both guarded here:

* Python 3.11's ``asyncio.wait_for`` returns the inner result instead of raising when
  the cancel arrives in the loop iteration where the inner future completes (fixed in
  3.12). aiomqtt's ``publish`` waits for its confirmation with ``wait_for``, so a
  status publication that completes as the service stops can eat the stop's cancel.
  :func:`cancel_safe` re-raises it.
* ``with suppress(CancelledError): await child`` after ``child.cancel()`` also swallows
  a cancel of the *current* task that arrives while it waits for the child.
  :func:`cancel_and_wait` does not.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

T = TypeVar("T")


def _cancels_requested() -> int:
    task = asyncio.current_task()
    return 0 if task is None else task.cancelling()


async def cancel_safe(aw: Awaitable[T]) -> T:
    """``await aw``, raising ``CancelledError`` if it returned despite a cancel of us.

    A cancel requested of the current task while ``aw`` ran (``Task.cancelling()`` grew)
    that ``aw`` did not raise is raised here, so the caller's loop cannot go on. An
    enclosing ``asyncio.timeout`` still turns its own cancel into ``TimeoutError``.
    """
    before = _cancels_requested()
    result = await aw
    if _cancels_requested() > before:
        raise asyncio.CancelledError("cancelled while awaiting (the awaited code ignored it)")
    return result


async def cancel_and_wait(task: asyncio.Task[object]) -> None:
    """Cancel ``task`` and wait until it has finished; our own cancel still propagates.

    An exception ``task`` ended with (other than its cancellation) is raised, as
    ``await task`` would. If the current task is cancelled meanwhile, ``CancelledError``
    is raised at once (``task`` has been asked to stop already).
    """
    task.cancel()
    await cancel_safe(asyncio.wait([task]))  # asyncio.wait never raises task's exception
    if not task.cancelled() and (exc := task.exception()) is not None:
        raise exc
