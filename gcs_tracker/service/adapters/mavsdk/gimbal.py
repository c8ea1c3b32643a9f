"""The camera gimbal through MAVSDK's Gimbal plugin (gimbal protocol v2), for the MAVSDK link.

:class:`MavsdkGimbal` is :class:`ports.GimbalControl` over ``GimbalAsync``. What MAVSDK
(4.x, ``src/mavsdk/plugins/gimbal/gimbal_impl.cpp``) does on the wire:

* discovery: on every HEARTBEAT of a component of the vehicle's system it requests
  GIMBAL_MANAGER_INFORMATION from that component (then GIMBAL_DEVICE_INFORMATION, going
  on without it after a few tries); ``gimbal_list`` then holds the manager;
* ``take_control(PRIMARY)``: MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE with our own ids (as
  primary and secondary); ``release_control``: the same with -3 (release);
* ``set_angles(..., SendMode.ONCE)``: MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW with
  ROLL_LOCK | PITCH_LOCK (``GimbalMode.YAW_FOLLOW``: yaw from the heading), as the
  pymavlink adapter sends it; MAVSDK retries it until its COMMAND_ACK;
* ``subscribe_attitude``: GIMBAL_DEVICE_ATTITUDE_STATUS, with the frames resolved by the
  same flag rules and turned to north by ATTITUDE's yaw (``quaternion_north``);
* ``subscribe_control_status``: GIMBAL_MANAGER_STATUS's primary controller.

MAVSDK names the gimbal by its own 1-based ``gimbal_id`` (its list index), not the
protocol's device id; the info returned keeps the device id, the pitch range is unknown
to MAVSDK (NaN).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from mavsdk.asyncio.plugins.gimbal import ControlMode, GimbalAsync, GimbalMode, SendMode

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import ChangeSignal, LatestValue
from gcs_tracker.service.domain.gimbal_report import GimbalAttitude, GimbalManagerInfo

log = logging.getLogger(__name__)

Call = Callable[..., Awaitable[Any]]  # the link's _call(what, fn, timeout_s)


class MavsdkGimbal:
    """:class:`ports.GimbalControl` through MAVSDK (see module doc).

    Parameters
    ----------
    call : the link's request runner (timeout, MavsdkError -> LinkError, in-flight set)
    changes : the link's change signal
    ours : (int, int)
        Our system and component id.
    """

    def __init__(self, call: Call, changes: ChangeSignal, ours: tuple[int, int]) -> None:
        self._call = call
        self._changes = changes
        self._ours = ours
        self._plugin: Any = None
        self._gimbal_id: int | None = None
        self._info: GimbalManagerInfo | None = None
        self._primary: tuple[int, int] | None = None
        self._attitude: LatestValue[GimbalAttitude] = LatestValue(
            changes, "gimbal: no attitude from MAVSDK"
        )
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def ours(self) -> tuple[int, int]:
        return self._ours

    def attach(self, system: Any) -> None:
        """Create the plugin on the connected system and follow its streams."""
        self._plugin = GimbalAsync(system)
        for name, gen, on in (
            ("gimbal-list", self._plugin.subscribe_gimbal_list, self._on_list),
            ("gimbal-control", self._plugin.subscribe_control_status, self._on_control),
            ("gimbal-attitude", self._plugin.subscribe_attitude, self._on_attitude),
        ):
            self._tasks.append(asyncio.create_task(self._follow(gen, on), name=f"mavsdk-{name}"))

    async def detach(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()

    async def _follow(self, subscribe: Callable[[], AsyncIterator[Any]], on: Any) -> None:
        try:
            async for item in subscribe():
                try:
                    on(item)
                except (ValueError, TypeError, AttributeError) as exc:
                    log.debug("MAVSDK gimbal update skipped: %s", exc)
                self._changes.notify()
        except Exception as exc:  # MavsdkError and whatever the C side raises
            log.error("MAVSDK gimbal subscription ended: %s", exc)

    def _on_list(self, gimbal_list: Any) -> None:
        items = list(gimbal_list.gimbals)
        if items and self._gimbal_id is None:
            item = items[0]
            self._gimbal_id = int(item.gimbal_id)
            self._info = GimbalManagerInfo(int(item.gimbal_device_id), math.nan, math.nan)

    def _on_control(self, status: Any) -> None:
        if self._gimbal_id is None or int(status.gimbal_id) == self._gimbal_id:
            self._primary = (int(status.sysid_primary_control), int(status.compid_primary_control))

    def _on_attitude(self, att: Any) -> None:
        if self._gimbal_id is not None and int(att.gimbal_id) != self._gimbal_id:
            return
        qn = att.quaternion_north
        q = (float(qn.w), float(qn.x), float(qn.y), float(qn.z))
        self._attitude.put(
            GimbalAttitude(
                float(att.timestamp_us) * 1e-6,
                float(att.euler_angle_forward.pitch_deg),
                float(att.euler_angle_north.yaw_deg),
                q if all(math.isfinite(v) for v in q) else None,
            )
        )

    # ------------------------------------------------------------------ the port
    async def discover(self, timeout_s: float) -> GimbalManagerInfo | None:
        if self._plugin is None:
            raise LinkError("gimbal: not connected to an autopilot")
        with contextlib.suppress(LinkError):
            await self._changes.wait_until(
                lambda: self._info is not None, timeout_s, lambda: "gimbal discovery"
            )
        return self._info

    def primary_control(self) -> tuple[int, int] | None:
        return self._primary

    def attitude(self) -> GimbalAttitude | None:
        return self._attitude.value

    async def next_attitude(self, timeout_s: float) -> GimbalAttitude:
        return await self._attitude.next(timeout_s)

    def _id(self) -> int:
        if self._gimbal_id is None or self._plugin is None:
            raise LinkError("gimbal: none discovered")
        return self._gimbal_id

    async def take_control(self, timeout_s: float) -> None:
        gid = self._id()
        await self._call(
            "gimbal: take primary control",
            lambda: self._plugin.take_control(gid, ControlMode.PRIMARY),
            timeout_s,
        )

    async def point(self, pitch_deg: float, yaw_deg: float, timeout_s: float) -> float:
        gid = self._id()
        t0 = time.monotonic()
        await self._call(
            f"gimbal: pitch {pitch_deg:g} deg",
            lambda: self._plugin.set_angles(
                gid, 0.0, pitch_deg, yaw_deg, GimbalMode.YAW_FOLLOW, SendMode.ONCE
            ),
            timeout_s,
        )
        return time.monotonic() - t0

    async def release(self, timeout_s: float) -> None:
        gid = self._id()
        await self._call(
            "gimbal: release primary control", lambda: self._plugin.release_control(gid), timeout_s
        )
