"""The parameter protocol, as far as the link needs it: read one value, set one and confirm.

PARAM_REQUEST_READ (by name) is answered with PARAM_VALUE; PARAM_SET is answered with the
PARAM_VALUE the vehicle then holds, which is the confirmation (a refused set echoes the old
value). Each request is re-sent every attempt period until its answer or the deadline.
Values travel as floats: ArduPilot casts its integer parameters (PARAM_FLOAT capability).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import ChangeSignal, time_left
from gcs_tracker.service.adapters.mavlink.messages import VehicleState
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions

log = logging.getLogger(__name__)

PARAM_TYPE_INT32 = 6  # MAV_PARAM_TYPE_INT32


class ParamExchange:
    """Reads and sets parameters of the link's target (waits in wall seconds)."""

    def __init__(
        self, mav: Any, state: VehicleState, send: Callable[[Any], bool], changes: ChangeSignal,
        count: Callable[..., None], attempt_wall_s: float, closed: Callable[[], bool],
    ) -> None:  # fmt: skip
        self._mav = mav
        self._state = state
        self._send = send
        self._changes = changes
        self._count = count
        self._attempt_wall_s = attempt_wall_s
        self._closed = closed

    async def _exchange(
        self, names: tuple[str, ...], make: Callable[[str], Any], deadline: float, what: str
    ) -> tuple[str, float]:
        """Send ``make(name)`` for each name every attempt until one of them is answered."""
        target = self._state.target
        if target is None:
            raise LinkError(f"{what}: not connected to an autopilot")
        for name in names:
            self._state.params.pop(name, None)
        attempt = 0
        while True:
            left = time_left(deadline)
            if left <= 0.0:
                self._count(commands_failed=1)
                raise LinkError(f"{what}: no PARAM_VALUE for {' or '.join(names)} ({attempt} sent)")
            for name in names:
                self._send(make(name))
            self._count(commands_sent=1, command_retries=int(attempt > 0))
            attempt += 1
            try:
                await self._changes.wait_until(
                    lambda: any(name in self._state.params for name in names),
                    min(self._attempt_wall_s, left),
                    lambda: f"{what}: no answer",
                )
            except LinkError:
                if self._closed():
                    raise
                continue
            name = next(name for name in names if name in self._state.params)
            return name, self._state.params[name]

    async def read(self, name: str, deadline: float) -> float:
        """The value of parameter ``name``."""
        return (await self.read_first((name,), deadline))[1]

    async def read_first(self, names: tuple[str, ...], deadline: float) -> tuple[str, float]:
        """(name, value) of whichever of ``names`` the vehicle answers first.

        For a parameter renamed between firmware versions: a vehicle answers no
        PARAM_REQUEST_READ for a name it does not have, so all are asked at once.
        """
        target = self._state.target or (0, 0)
        return await self._exchange(
            names,
            lambda name: self._mav.param_request_read_encode(*target, name.encode("ascii"), -1),
            deadline,
            f"read parameter {' or '.join(names)}",
        )

    async def set(self, name: str, value: float, param_type: int, deadline: float) -> float:
        """Set ``name`` to ``value``; returns the value the vehicle confirmed holding."""
        target = self._state.target or (0, 0)
        return (
            await self._exchange(
                (name,),
                lambda _: self._mav.param_set_encode(
                    *target, name.encode("ascii"), float(value), param_type
                ),
                deadline,
                f"set parameter {name}",
            )
        )[1]


async def ensure_bit(params: ParamExchange, name: str, bit: int, deadline: float) -> None:
    """Parameter ``name`` has ``bit`` set afterwards (read, set if needed, confirm).

    Raises
    ------
    LinkError
        When the vehicle does not answer, or its confirmed value lacks the bit.
    """
    value = await params.read(name, deadline)
    if int(value) & bit:
        return
    confirmed = await params.set(name, float(int(value) | bit), PARAM_TYPE_INT32, deadline)
    if not int(confirmed) & bit:
        number = bit.bit_length() - 1
        raise LinkError(f"set {name}: the vehicle kept {confirmed:g} (bit {number} unset)")


async def prepare_thrust(
    params: ParamExchange, conv: AutopilotConventions, deadline: float
) -> bool:
    """Make the firmware read SET_ATTITUDE_TARGET.thrust as thrust; True if it boosts it.

    For a firmware with a ``thrust_option`` (ArduCopter: GUID_OPTIONS bit 3) the bit is set
    and confirmed, and the ``angle_boost_param`` read (1: the firmware divides the thrust
    by cos(tilt), so the link multiplies by it). Nothing is sent for PX4.

    Raises
    ------
    LinkError
        When the vehicle cannot be made to read thrust as thrust: it is then not flown.
    """
    if conv.thrust_option is None:
        return False
    name, bit = conv.thrust_option
    try:
        await ensure_bit(params, name, bit, deadline)
        boost = False
        if conv.angle_boost_param is not None:
            boost = int(await params.read(conv.angle_boost_param, deadline)) == 1
    except LinkError as exc:
        raise LinkError(
            f"{conv.label}: cannot make SET_ATTITUDE_TARGET thrust mean thrust "
            f"({name} bit {bit.bit_length() - 1}), so it is not flown: {exc}"
        ) from exc
    log.info("%s: %s has mask %d (thrust is thrust); angle boost %s", conv.label, name, bit,
             "compensated" if boost else "off")  # fmt: skip
    return boost
