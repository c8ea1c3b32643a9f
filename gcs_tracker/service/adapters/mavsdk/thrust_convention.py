"""ArduCopter's thrust convention through MAVSDK's Param plugin.

ArduCopter reads SET_ATTITUDE_TARGET.thrust as a climb rate unless GUID_OPTIONS bit 3 is
set; :func:`prepare_thrust` reads the parameter, sets the bit if needed and reads it back
(the confirmation), then reads ATC_ANGLE_BOOST. Each request goes through the link's
``call(what, fn, timeout_s)``, which raises ``LinkError`` on refusal or timeout. Every
request is bounded by the caller's deadline (a read also by ``READ_TIMEOUT_S``), and none
is started once the deadline has passed (a ``LinkError``).
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable
from typing import Any

from mavsdk.asyncio.plugins.param import ParamAsync

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import time_left
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions

Call = Callable[[str, Callable[[], Awaitable[Any]], float], Awaitable[Any]]
READ_TIMEOUT_S = 5.0
NOT_READY = (
    "send_attitude: the vehicle would read the thrust as a climb rate "
    "(GUID_OPTIONS bit 3 not confirmed: arm or start_attitude_control first)"
)


async def prepare_with_plugin(
    call: Call, system: Any, in_flight: set[Any], conv: AutopilotConventions, deadline: float
) -> bool:
    """:func:`prepare_thrust` through a Param plugin made for it and destroyed after it
    (unless a request of the link is still running in MAVSDK's thread)."""
    param = ParamAsync(system)
    try:
        return await prepare_thrust(call, param, conv, deadline)
    finally:
        if not in_flight:
            param.destroy()


async def prepare_thrust(
    call: Call, param: Any, conv: AutopilotConventions, deadline: float
) -> bool:
    """Make the firmware read thrust as thrust; True if it boosts the thrust by 1/cos(tilt).

    Raises
    ------
    LinkError
        When the bit cannot be set and confirmed (the vehicle is then not flown).
    """
    if conv.thrust_option is None:
        return False
    name, bit = conv.thrust_option

    def bound(what: str, cap_s: float) -> float:
        left_s = time_left(deadline)
        if left_s <= 0.0:
            raise LinkError(f"{what}: no time left before the deadline")
        return min(cap_s, left_s)

    async def read(key: str) -> int:
        what = f"read {key}"
        timeout_s = bound(what, READ_TIMEOUT_S)
        return int(await call(what, lambda: param.get_param_int(key), timeout_s))

    try:
        value = await read(name)
        if not value & bit:
            new = value | bit
            what = f"set {name}"
            await call(what, lambda: param.set_param_int(name, new), bound(what, math.inf))
            value = await read(name)
        if not value & bit:
            number = bit.bit_length() - 1
            raise LinkError(f"the vehicle kept {name} = {value} (bit {number} unset)")
        boost = conv.angle_boost_param is not None and await read(conv.angle_boost_param) == 1
    except LinkError as exc:
        raise LinkError(
            f"{conv.label}: cannot make SET_ATTITUDE_TARGET thrust mean thrust "
            f"({name} bit {bit.bit_length() - 1}), so it is not flown: {exc}"
        ) from exc
    return boost
