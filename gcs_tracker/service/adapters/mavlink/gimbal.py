"""The camera gimbal over MAVLink gimbal protocol v2, through the link's command exchange.

:class:`MavlinkGimbal` is :class:`ports.GimbalControl` for :class:`link.MavlinkLink`: it
shares the link's COMMAND_LONG exchange (one command at a time, re-sent until its
COMMAND_ACK) and is handed the gimbal's messages by the receive path.

Protocol facts used (mavlink.io gimbal v2; PX4 ``src/modules/gimbal/input_mavlink.cpp``):

* Discovery: MAV_CMD_REQUEST_MESSAGE (512) for GIMBAL_MANAGER_INFORMATION (280), whose
  ``gimbal_device_id`` names the device (a component id, or 1..6 for a gimbal the manager
  drives itself); GIMBAL_MANAGER_STATUS (281) says who is in primary control.
* MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE (1001): param1/param2 system/component id of the
  primary controller (-3: release if we hold it), param3/param4 secondary (-1 unchanged),
  param7 the device id.
* MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (1000): param1 pitch deg (positive up), param2 yaw
  deg (positive right), param3/param4 rates deg/s (NaN: none), param5 GIMBAL_MANAGER_FLAGS
  (ROLL_LOCK | PITCH_LOCK: roll and pitch from the horizon; no YAW_LOCK: yaw from the
  heading), param7 the device id. A manager obeys only its primary controller.
* GIMBAL_DEVICE_ATTITUDE_STATUS (285): quaternion (w, x, y, z) in the vehicle frame
  (flag YAW_IN_VEHICLE_FRAME: the earth frame rotated by the heading) or the earth
  frame (YAW_IN_EARTH_FRAME); neither flag: YAW_LOCK means earth, else vehicle (the
  spec's rule for old devices). ``q_earth = q_delta_yaw * q_vehicle`` with ``delta_yaw``
  (the heading; if NaN, ATTITUDE's yaw). Roll and pitch are from the horizon in both.

A status whose quaternion is not finite or not of unit norm (within 0.1) raises
``InputError`` (the link counts it as a bad packet); one from another system, or for
another device than the manager's, is ignored.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import InputError, LinkError
from gcs_tracker.service.adapters.aio.link_signal import (
    ChangeSignal,
    LatestValue,
    deadline_after,
    time_left,
)
from gcs_tracker.service.adapters.mavlink.commands import CommandExchange
from gcs_tracker.service.adapters.mavlink.messages import VehicleState
from gcs_tracker.service.domain.gimbal_report import GimbalAttitude, GimbalManagerInfo

log = logging.getLogger(__name__)

MSG_MANAGER_INFORMATION = 280
MSG_MANAGER_STATUS = 281
RELEASE = -3.0
UNCHANGED = -1.0
NADIR_FLAGS = float(
    mavlink2.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | mavlink2.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
)
_VEHICLE_FRAME = mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
_EARTH_FRAME = mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
_YAW_LOCK = mavlink2.GIMBAL_DEVICE_FLAGS_YAW_LOCK

Quaternion = tuple[float, float, float, float]


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Hamilton product ``a * b`` of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def pitch_yaw_deg(q: Quaternion) -> tuple[float, float]:
    """Z-Y-X pitch and yaw (deg) of a unit quaternion.

    The pitch is ``atan2(sin, cos)`` rather than ``asin``: well conditioned at nadir,
    where a float32 quaternion's ``asin`` is off by some 0.02 deg.
    """
    w, x, y, z = q
    sin_p = 2.0 * (w * y - x * z)
    cos_p = math.hypot(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return math.degrees(math.atan2(sin_p, cos_p)), math.degrees(yaw)


def decode_attitude_status(msg: Any, vehicle_yaw_rad: float | None) -> GimbalAttitude:
    """GIMBAL_DEVICE_ATTITUDE_STATUS -> GimbalAttitude (InputError for a bad quaternion)."""
    q = tuple(float(v) for v in msg.q)
    norm = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else math.nan
    if not abs(norm - 1.0) < 0.1:
        raise InputError(f"GIMBAL_DEVICE_ATTITUDE_STATUS quaternion {q} is not a rotation")
    qn: Quaternion = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
    flags = int(msg.flags)
    earth = bool(flags & _EARTH_FRAME) or (not flags & _VEHICLE_FRAME and bool(flags & _YAW_LOCK))
    pitch_deg, yaw_deg = pitch_yaw_deg(qn)
    q_earth: Quaternion | None = qn
    if not earth:
        delta = float(getattr(msg, "delta_yaw", math.nan))
        heading = delta if math.isfinite(delta) and flags & _VEHICLE_FRAME else vehicle_yaw_rad
        if heading is None or not math.isfinite(heading):
            q_earth, yaw_deg = None, math.nan
        else:
            q_delta = (math.cos(heading / 2.0), 0.0, 0.0, math.sin(heading / 2.0))
            q_earth = quaternion_multiply(q_delta, qn)
            yaw_deg = pitch_yaw_deg(q_earth)[1]
    return GimbalAttitude(msg.time_boot_ms * 1e-3, pitch_deg, yaw_deg, q_earth)


class MavlinkGimbal:
    """:class:`ports.GimbalControl` over the link's command exchange (see module doc).

    Parameters
    ----------
    commands, state, changes : the link's command exchange, vehicle state, change signal
    ours : (int, int)
        Our system and component id (the primary controller we make ourselves).
    """

    def __init__(
        self, commands: CommandExchange, state: VehicleState, changes: ChangeSignal,
        ours: tuple[int, int],
    ) -> None:  # fmt: skip
        self._commands = commands
        self._state = state
        self._changes = changes
        self._ours = ours
        self._info: GimbalManagerInfo | None = None
        self._primary: tuple[int, int] | None = None
        self._attitude: LatestValue[GimbalAttitude] = LatestValue(
            changes, "gimbal: no GIMBAL_DEVICE_ATTITUDE_STATUS"
        )

    @property
    def ours(self) -> tuple[int, int]:
        return self._ours

    # ------------------------------------------------------------------ receiving
    def handle(self, msg: Any) -> bool:
        """Take a gimbal message of our autopilot's system; False for anything else."""
        kind = msg.get_type()
        if kind not in ("GIMBAL_MANAGER_INFORMATION", "GIMBAL_MANAGER_STATUS",
                        "GIMBAL_DEVICE_ATTITUDE_STATUS"):  # fmt: skip
            return False
        target = self._state.target
        if target is None or msg.get_srcSystem() != target[0]:
            return False
        if kind == "GIMBAL_MANAGER_INFORMATION":
            self._info = GimbalManagerInfo(
                int(msg.gimbal_device_id), math.degrees(msg.pitch_min),
                math.degrees(msg.pitch_max), int(msg.cap_flags),
            )  # fmt: skip
            return True
        info = self._info
        device = int(getattr(msg, "gimbal_device_id", 0))
        if (
            info is not None
            and device not in (0, info.device_id)
            and (msg.get_srcComponent() != info.device_id)
        ):
            return False  # another gimbal's
        if kind == "GIMBAL_MANAGER_STATUS":
            self._primary = (int(msg.primary_control_sysid), int(msg.primary_control_compid))
            return True
        snap = self._state.snapshot
        self._attitude.put(decode_attitude_status(msg, None if snap is None else snap.yaw_rad))
        return True

    def attitude(self) -> GimbalAttitude | None:
        return self._attitude.value

    def primary_control(self) -> tuple[int, int] | None:
        return self._primary

    async def next_attitude(self, timeout_s: float) -> GimbalAttitude:
        return await self._attitude.next(timeout_s)

    # ------------------------------------------------------------------ commands
    async def discover(self, timeout_s: float) -> GimbalManagerInfo | None:
        deadline = deadline_after(timeout_s)
        request = mavlink2.MAV_CMD_REQUEST_MESSAGE
        try:
            await self._commands.run(
                request, (float(MSG_MANAGER_INFORMATION),), deadline, "gimbal discovery"
            )
            await self._changes.wait_until(
                lambda: self._info is not None,
                time_left(deadline),
                lambda: "gimbal discovery: accepted, but no GIMBAL_MANAGER_INFORMATION",
            )
        except LinkError as exc:
            log.info("%s", exc)
            return None
        if self._primary is None:  # who is in control, before anything is taken
            try:
                await self._commands.run(
                    request, (float(MSG_MANAGER_STATUS),), deadline, "gimbal status",
                    (mavlink2.MAV_RESULT_UNSUPPORTED, mavlink2.MAV_RESULT_DENIED),
                )  # fmt: skip
                await self._changes.wait_until(
                    lambda: self._primary is not None, time_left(deadline), lambda: ""
                )
            except LinkError:
                pass  # unknown: the manager will refuse us if someone holds it
        return self._info

    def _device(self) -> float:
        return 0.0 if self._info is None else float(self._info.device_id)

    async def take_control(self, timeout_s: float) -> None:
        sysid, compid = self._ours
        params = (float(sysid), float(compid), UNCHANGED, UNCHANGED, 0.0, 0.0, self._device())
        await self._commands.run(
            mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, params, deadline_after(timeout_s),
            "gimbal: take primary control",
        )  # fmt: skip

    async def point(self, pitch_deg: float, yaw_deg: float, timeout_s: float) -> float:
        nan = math.nan
        params = (pitch_deg, yaw_deg, nan, nan, NADIR_FLAGS, 0.0, self._device())
        t0 = time.monotonic()
        await self._commands.run(
            mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, params, deadline_after(timeout_s),
            f"gimbal: pitch {pitch_deg:g} deg",
        )  # fmt: skip
        return time.monotonic() - t0

    async def release(self, timeout_s: float) -> None:
        params = (RELEASE, RELEASE, UNCHANGED, UNCHANGED, 0.0, 0.0, self._device())
        await self._commands.run(
            mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, params, deadline_after(timeout_s),
            "gimbal: release primary control",
        )  # fmt: skip
