"""COMMAND_LONG exchanges: one at a time, re-sent until the COMMAND_ACK or the deadline."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import time_left
from gcs_tracker.service.adapters.mavlink.messages import RESULT_NAMES, VehicleState

Count = Callable[..., None]  # LinkCounters increments by name


class CommandExchange:
    """Sends COMMAND_LONG and matches the autopilot's COMMAND_ACK to it.

    Parameters
    ----------
    mav : pymavlink ``MAVLink`` encoder of the link
    state : VehicleState
        The link's view of the vehicle (its target ids and last STATUSTEXT).
    send : callable
        The link's ``send(msg) -> bool`` (False when there is nowhere to send yet).
    count : callable
        Adds to the link's counters (``commands_sent=1``, ...).
    attempt_wall_s : float
        Wall seconds between attempts (the ``confirmation`` field counts them).
    """

    def __init__(
        self, mav: Any, state: VehicleState, send: Callable[[Any], bool], count: Count,
        attempt_wall_s: float,
    ) -> None:  # fmt: skip
        self._mav = mav
        self._state = state
        self._send = send
        self._count = count
        self._attempt_wall_s = attempt_wall_s
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._lock = asyncio.Lock()

    def busy(self) -> bool:
        """A command exchange is in progress (sent, not yet answered)."""
        return self._lock.locked()

    async def wait_idle(self, grace_s: float) -> None:
        """Up to ``grace_s`` for the exchange in progress to end."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(grace_s), self._lock:
                pass

    def fail_pending(self, reason: str) -> None:
        """Fail every exchange waiting for its ACK (the link is closing)."""
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(LinkError(reason))

    async def run(
        self,
        command: int,
        params: tuple[float, ...],
        deadline: float,
        what: str,
        tolerate: tuple[int, ...] = (),
    ) -> int:
        """COMMAND_LONG, re-sent every attempt period until ACK or deadline.

        Returns the MAV_RESULT: ACCEPTED, or one of ``tolerate``; any other result
        raises LinkError naming it (and the vehicle's STATUSTEXT, if it just sent one).
        """
        if self._state.target is None:
            raise LinkError(f"{what}: not connected to an autopilot")
        refusal = self._state.unsupported_autopilot()
        if refusal is not None:
            raise LinkError(f"{what}: {refusal}")
        p = (*params, *(0.0,) * (7 - len(params)))
        loop = asyncio.get_running_loop()
        async with self._lock:
            attempt, in_progress = 0, False
            fut: asyncio.Future[Any] = loop.create_future()
            self._pending[command] = fut
            try:
                while True:
                    left = time_left(deadline)
                    if left <= 0.0:
                        self._count(commands_failed=1)
                        state = "IN_PROGRESS" if in_progress else f"no COMMAND_ACK ({attempt} sent)"
                        raise LinkError(f"{what}: timed out, {state}")
                    if not in_progress:
                        msg = self._mav.command_long_encode(
                            *self._state.target, command, min(attempt, 255), *p
                        )
                        self._send(msg)
                        self._count(commands_sent=1, command_retries=int(attempt > 0))
                        attempt += 1
                    done, _ = await asyncio.wait({fut}, timeout=min(self._attempt_wall_s, left))
                    if not done:
                        continue
                    ack = fut.result()
                    if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                        in_progress = True
                        fut = loop.create_future()
                        self._pending[command] = fut
                        continue
                    if ack.result == mavlink2.MAV_RESULT_ACCEPTED or ack.result in tolerate:
                        return int(ack.result)
                    self._count(commands_failed=1)
                    raise LinkError(f"{what}: refused, {self.refusal(ack.result)}")
            finally:
                self._pending.pop(command, None)

    def refusal(self, result: int) -> str:
        """The MAV_RESULT's name, and what the vehicle just said (STATUSTEXT) if anything."""
        text = str(RESULT_NAMES.get(result, f"MAV_RESULT {result}"))
        said = self._state.status_text
        if said is not None and time.monotonic() - said[0] < 2.0:
            text += f" (vehicle says: {said[1]!r})"
        return text

    def on_ack(self, msg: Any, ours: tuple[int, int]) -> bool:
        """Hand a COMMAND_ACK to its exchange; False if it answers nothing we sent.

        ``ours`` is our (system, component). An ACK whose target system or component is
        another's (0 is a broadcast, as from a MAVLink 1 autopilot), or from another
        system than our autopilot, is ignored (and counts as answered, so it is not
        reported): a ground station on the same link cannot take our ACKs.
        """
        target = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if target[0] not in (0, ours[0]) or target[1] not in (0, ours[1]):
            return True  # an answer to another ground station
        if self._state.target is None or msg.get_srcSystem() != self._state.target[0]:
            return True
        fut = self._pending.get(msg.command)
        if fut is not None and not fut.done():
            fut.set_result(msg)
        return fut is not None
