"""MAVSDK's requests, each run in a worker thread: timed, counted, followed to their end.

MAVSDK's asyncio binding runs a request (arm, set_attitude, remove_connection, ...) in
the event loop's default executor, and a request cannot be interrupted: one that timed
out here runs on in its thread. A request still running when MAVSDK is destroyed never
returns, and its thread (so the loop's shutdown, and the process's exit) blocks for ever.
So :class:`MavsdkRequests` keeps every request until it has ended, and
:meth:`MavsdkRequests.drain` readies a MAVSDK instance for ``destroy``: requests still
running get a grace period to end as they would; then the connection is removed (not one
more message reaches the vehicle, and MAVSDK fails what is left itself, in about 2 s) and
they get a drain period more. Every wait is bounded.

The caller's own cancellation always propagates: the timeout is ``asyncio.timeout``, not
``asyncio.wait_for``, which on Python 3.11 returns the request's result instead of raising
when the cancel arrives as the request completes. That swallowed cancel was the MAVSDK
battery-return hang: the setpoint task (a request at 20-50 Hz) survived the service's
stop, its task group waited for it for ever, the vehicle flew on in OFFBOARD until PX4's
critical battery failsafe returned it, and the return was never commanded.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from mavsdk.asyncio import MavsdkError

from gcs_tracker.errors import LinkError

log = logging.getLogger(__name__)
T = TypeVar("T")

UNDESTROYED: list[Any] = []  # MAVSDK instances a request still ran in at close: kept


class MavsdkRequests:
    """The requests of one link (see module doc); ``count(**increments)`` counts them."""

    def __init__(self, count: Callable[..., None]) -> None:
        self._count = count
        self.in_flight: set[asyncio.Future[Any]] = set()
        self.cut: asyncio.Task[None] | None = None  # removing the connection, once started

    async def call(
        self,
        what: str,
        fn: Callable[[], Awaitable[T]],
        timeout_s: float,
        *,
        command: bool = True,
    ) -> T:
        """Run one MAVSDK request with a timeout; any failure is a LinkError saying ``what``.

        The request is kept in ``in_flight`` until it has really ended (after a timeout
        it runs on). ``command=False`` (a setpoint, the connection) is not counted in
        ``commands_sent``; every failure is counted in ``commands_failed``.
        """
        if command:
            self._count(commands_sent=1)
        task: asyncio.Future[T] = asyncio.ensure_future(fn())
        self.in_flight.add(task)
        task.add_done_callback(self.in_flight.discard)
        try:  # not asyncio.wait_for: on 3.11 it can swallow our own cancel (module doc)
            async with asyncio.timeout(max(timeout_s, 0.0)):
                return await asyncio.shield(task)
        except TimeoutError as exc:
            self._count(commands_failed=1)
            raise LinkError(f"{what}: timed out after {timeout_s:.1f} s") from exc
        except MavsdkError as exc:
            self._count(commands_failed=1)
            raise LinkError(f"{what}: refused, {exc}") from exc
        except Exception as exc:  # what the C side raises besides MavsdkError
            self._count(commands_failed=1)
            raise LinkError(f"{what}: failed, {type(exc).__name__}: {exc}") from exc

    def cut_connection(self, mavsdk: Any, connection: Any, timeout_s: float) -> None:
        """Start removing the connection (once): MAVSDK's own re-send of the last
        setpoint ends with it. A request like any other, bounded by ``timeout_s``."""
        if self.cut is None:
            remove = self._remove(mavsdk, connection, timeout_s)
            self.cut = asyncio.get_running_loop().create_task(remove, name="mavsdk-cut")

    async def _remove(self, mavsdk: Any, connection: Any, timeout_s: float) -> None:
        try:
            remove = lambda: mavsdk.remove_connection(connection)  # noqa: E731
            await self.call("remove the connection", remove, timeout_s, command=False)
        except LinkError as exc:  # whatever the C side raised: the setpoints are what counts
            log.error("could not remove the MAVSDK connection: %s", exc)
        else:
            log.warning("MAVSDK connection removed: nothing more is sent to the vehicle")

    async def drain(
        self, mavsdk: Any, connection_of: Callable[[], Any], grace_s: float, drain_s: float
    ) -> bool:
        """Grace, the connection removed, drain (module doc); True if nothing runs now,
        so that MAVSDK may be destroyed. ``connection_of()`` is read after the grace (a
        connection whose late opening ended in it is removed as well)."""
        if self.in_flight:
            await asyncio.wait(set(self.in_flight), timeout=grace_s)
        if mavsdk is not None and (connection := connection_of()) is not None:
            self.cut_connection(mavsdk, connection, drain_s)
            assert self.cut is not None
            await asyncio.wait([self.cut], timeout=drain_s)
        if self.in_flight:
            await asyncio.wait(set(self.in_flight), timeout=drain_s)
        return not self.in_flight and (self.cut is None or self.cut.done())
