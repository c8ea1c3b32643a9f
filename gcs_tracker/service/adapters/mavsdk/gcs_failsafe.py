"""The GCS failsafe check of the MAVSDK link (``domain/gcs_failsafe.py``), before command.

The same check as the pymavlink link's, through MAVSDK's Param plugin (read only):
FS_GCS_ENABLE and SYSID_MYGCS with ``get_param_int``, FS_GCS_TIMEOUT (a REAL32, which
``get_param_int`` refuses as WRONG_TYPE) with ``get_param_float``. MAVSDK asks one name at
a time, so on ArduPilot 4.7, which has no SYSID_MYGCS, MAV_GCS_SYSID and MAV_GCS_SYSID_HI
are read after MAVSDK gave SYSID_MYGCS up (its own timeout, about 3 s). Each request goes
through the link's ``call`` and is bounded by the caller's deadline. The link checks at
``connect`` (a refusal there, before any command) and again before command if that refused.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from typing import Any

from mavsdk.asyncio.plugins.param import ParamAsync

from gcs_tracker.errors import FailsafeUncoveredError, LinkError
from gcs_tracker.service.adapters.aio.link_signal import time_left
from gcs_tracker.service.adapters.mavsdk.config import MavsdkLinkConfig
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions
from gcs_tracker.service.domain.gcs_failsafe import (
    ENABLE,
    RISK_ACCEPTED,
    SYSID_HI,
    SYSID_NAMES,
    TIMEOUT,
    GcsFailsafeParams,
    GcsFailsafePolicy,
    check,
    refusal,
)

log = logging.getLogger(__name__)

Call = Callable[[str, Callable[[], Awaitable[Any]], float], Awaitable[Any]]
READ_TIMEOUT_S = 5.0


async def check_gcs_failsafe(
    call: Call, param: Any, conv: AutopilotConventions, policy: GcsFailsafePolicy,
    own_sysid: int, deadline: float,
) -> GcsFailsafeParams | None:  # fmt: skip
    """The vehicle's GCS failsafe, if it covers the tracker (None: not checked).

    Raises
    ------
    FailsafeUncoveredError
        When it does not, or its parameters cannot be read: the vehicle is not flown.
    """
    if not conv.gcs_failsafe_check:
        return None
    if policy.accept_risk:
        log.warning(RISK_ACCEPTED, conv.label)
        return None

    async def read(key: str, as_float: bool = False) -> float:
        what = f"read {key}"
        left_s = time_left(deadline)
        if left_s <= 0.0:
            raise LinkError(f"{what}: no time left before the deadline")
        get = param.get_param_float if as_float else param.get_param_int
        return float(await call(what, lambda: get(key), min(READ_TIMEOUT_S, left_s)))

    try:
        values = {ENABLE: await read(ENABLE), TIMEOUT: await read(TIMEOUT, as_float=True)}
        try:
            values[SYSID_NAMES[0]] = await read(SYSID_NAMES[0])
        except LinkError as first:
            try:
                values[SYSID_NAMES[1]] = await read(SYSID_NAMES[1])
            except LinkError:
                raise first from None
            values[SYSID_HI] = await read(SYSID_HI)
    except LinkError as exc:
        why = f"its parameters could not be read: {exc}"
        raise FailsafeUncoveredError(why, refusal(why, own_sysid)) from exc
    fs = check(values, own_sysid, policy)
    log.info("%s: GCS failsafe %s (FS_GCS_ENABLE %d) %g s after the last HEARTBEAT of %s",
             conv.label, fs.action, fs.enable, fs.timeout_s, fs.watched_text())  # fmt: skip
    return fs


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
