"""The GCS failsafe parameters as the MAVSDK link reads them, for the check before command.

The decision is ``domain/gcs_failsafe.py``'s, as for the pymavlink link; this module reads
through MAVSDK's Param plugin (read only):
FS_GCS_ENABLE and SYSID_MYGCS with ``get_param_int``, FS_GCS_TIMEOUT (a REAL32, which
``get_param_int`` refuses as WRONG_TYPE) with ``get_param_float``. MAVSDK asks one name at
a time, so on ArduPilot 4.7, which has no SYSID_MYGCS, MAV_GCS_SYSID and MAV_GCS_SYSID_HI
are read after MAVSDK gave SYSID_MYGCS up (its own timeout, about 3 s). Each request goes
through the link's ``call`` and is bounded by the caller's deadline. The link checks at
``connect`` (a refusal there, before any command) and again before command if that refused.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

from mavsdk.asyncio.plugins.param import ParamAsync

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import time_left
from gcs_tracker.service.adapters.mavsdk.config import MavsdkLinkConfig
from gcs_tracker.service.domain import gcs_failsafe
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions
from gcs_tracker.service.domain.gcs_failsafe import GcsFailsafeParams, GcsFailsafePolicy

Call = Callable[[str, Callable[[], Awaitable[Any]], float], Awaitable[Any]]
READ_TIMEOUT_S = 5.0


async def check_gcs_failsafe(
    call: Call, param: Any, conv: AutopilotConventions, policy: GcsFailsafePolicy,
    own_sysid: int, deadline: float,
) -> GcsFailsafeParams | None:  # fmt: skip
    """:func:`gcs_failsafe.check_gcs_failsafe` with the parameters read by MAVSDK's Param
    plugin ``param`` through the link's ``call`` (each bounded by ``READ_TIMEOUT_S`` and
    ``deadline``): the parameters if they cover the tracker, None if not checked;
    FailsafeUncoveredError if they do not or cannot be read.
    """

    async def read(key: str, as_float: bool = False) -> float:
        what = f"read {key}"
        left_s = time_left(deadline)
        if left_s <= 0.0:
            raise LinkError(f"{what}: no time left before the deadline")
        get = param.get_param_float if as_float else param.get_param_int
        return float(await call(what, lambda: get(key), min(READ_TIMEOUT_S, left_s)))

    async def read_values() -> dict[str, float]:
        values = {
            gcs_failsafe.ENABLE: await read(gcs_failsafe.ENABLE),
            gcs_failsafe.TIMEOUT: await read(gcs_failsafe.TIMEOUT, as_float=True),
        }
        try:
            values[gcs_failsafe.SYSID_NAMES[0]] = await read(gcs_failsafe.SYSID_NAMES[0])
        except LinkError as first:
            try:
                values[gcs_failsafe.SYSID_NAMES[1]] = await read(gcs_failsafe.SYSID_NAMES[1])
            except LinkError:
                raise first from None
            values[gcs_failsafe.SYSID_HI] = await read(gcs_failsafe.SYSID_HI)
        return values

    return await gcs_failsafe.check_gcs_failsafe(read_values, conv, policy, own_sysid)


class FailsafeGate:
    """Whether the GCS failsafe lets the link take command (``ok``; the link sets it at
    ``connect``: True for a firmware that needs no check), and the check that makes it so:
    :func:`check_gcs_failsafe` through a Param plugin made for it (none without a check to
    make) and destroyed after it, unless a request of the link still runs in MAVSDK's thread.
    """

    def __init__(self, call: Call, in_flight: set[Any], config: MavsdkLinkConfig) -> None:
        self._call = call
        self._in_flight = in_flight
        self._config = config
        self.ok = False

    async def check(self, system: Any, conv: AutopilotConventions, deadline: float) -> None:
        """Refuse (FailsafeUncoveredError) unless the failsafe covers the tracker; once it
        has, nothing more is read."""
        if self.ok:
            return
        policy, own_sysid = self._config.gcs_failsafe, self._config.source_system
        param = None if policy.accept_risk else ParamAsync(system)
        try:
            await check_gcs_failsafe(self._call, param, conv, policy, own_sysid, deadline)
        finally:
            if param is not None and not self._in_flight:
                param.destroy()
        self.ok = True
