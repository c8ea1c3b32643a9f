"""MAVLink gimbal protocol v2 for the simulated gimbal: the manager in the autopilot.

As PX4 with a gimbal on its own outputs (``MNT_MODE_OUT`` AUX), the gimbal manager runs
in the autopilot component and acts as the gimbal device too: GIMBAL_MANAGER_INFORMATION
names ``gimbal_device_id`` 1 (the protocol's id for a non-MAVLink gimbal, 1..6), and the
autopilot component itself sends GIMBAL_DEVICE_ATTITUDE_STATUS with that id.

Served here (``mavlink_commands.py`` hands them over):

* MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE (1001): param1/param2 primary control
  (:meth:`gimbal.Gimbal.configure`), param3/param4 secondary control (recorded and
  reported, not used), param7 gimbal device id (0 all, or 1).
* MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (1000): param1 pitch deg (positive up), param2 yaw
  deg (positive right), param3/param4 pitch/yaw rate deg/s (NaN: none), param5
  GIMBAL_MANAGER_FLAGS, param7 gimbal device id; DENIED unless from the primary controller.
* REQUEST_MESSAGE for GIMBAL_MANAGER_INFORMATION (280), GIMBAL_MANAGER_STATUS (281),
  GIMBAL_DEVICE_INFORMATION (283: the manager answers for the device it is, as the
  protocol asks of a manager with device id 1..6) and GIMBAL_DEVICE_ATTITUDE_STATUS (285).

Streamed (simulated time): GIMBAL_DEVICE_ATTITUDE_STATUS at 10 Hz, GIMBAL_MANAGER_STATUS
at 5 Hz (the rates the protocol suggests), both changeable by SET_MESSAGE_INTERVAL.

GIMBAL_DEVICE_ATTITUDE_STATUS carries the quaternion in the vehicle frame (flag
YAW_IN_VEHICLE_FRAME: roll and pitch from the horizon, yaw from the heading), or in the
earth frame when yaw is locked (YAW_IN_EARTH_FRAME: yaw from north); ``delta_yaw`` is
the vehicle's heading, so ``q_earth = q_delta_yaw * q_vehicle``; angular velocity in
rad/s in the same frame (x 0: roll is held level).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.autopilot import Autopilot, CommandResult, Outcome
from sim_vehicle.gimbal import Gimbal, GimbalOutcome, GimbalResult

CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
CMD_DO_GIMBAL_MANAGER_CONFIGURE = 1001
COMMANDS = frozenset({CMD_DO_GIMBAL_MANAGER_PITCHYAW, CMD_DO_GIMBAL_MANAGER_CONFIGURE})

MSG_ID_MANAGER_INFORMATION = 280
MSG_ID_MANAGER_STATUS = 281
MSG_ID_DEVICE_INFORMATION = 283
MSG_ID_DEVICE_ATTITUDE_STATUS = 285
#: default stream intervals, simulated s
MESSAGES = frozenset(
    {
        MSG_ID_MANAGER_INFORMATION,
        MSG_ID_MANAGER_STATUS,
        MSG_ID_DEVICE_INFORMATION,
        MSG_ID_DEVICE_ATTITUDE_STATUS,
    }
)
STREAM_INTERVALS_S: dict[int, float | None] = {
    MSG_ID_DEVICE_ATTITUDE_STATUS: 0.1,
    MSG_ID_MANAGER_STATUS: 0.2,
}

GIMBAL_DEVICE_ID = 1  # a non-MAVLink gimbal: the manager is the device

_CAP_FLAGS = (
    mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_NEUTRAL
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_ROLL_LOCK
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_FOLLOW
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
    | mavlink.GIMBAL_MANAGER_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME
)


class GimbalManager:
    """Encodes the gimbal's messages and decodes its commands.

    Parameters
    ----------
    gimbal : Gimbal
    mav : pymavlink ``MAVLink`` encoder of the vehicle (its ids are the manager's).
    ap : Autopilot
        The vehicle the gimbal is mounted on (its attitude and clock).
    """

    def __init__(self, gimbal: Gimbal, mav: mavlink.MAVLink, ap: Autopilot) -> None:
        self.gimbal = gimbal
        self.mav = mav
        self.ap = ap

    def step(self) -> None:
        """Advance the gimbal by one physics tick, against the vehicle's new attitude."""
        s = self.ap.state
        dt_s = self.ap.params.physics_dt_s
        self.gimbal.tick(dt_s, float(s.pitch_rad[0]), float(s.yaw_rad[0]))

    # -------------------------------------------------------------- commands
    def command(self, msg: Any, command: int, params: tuple[float, ...]) -> Outcome:
        """A gimbal manager command (``command`` in :data:`COMMANDS`) in ``msg``, params 1..7.

        A refusal carries its reason (the handler sends it as STATUSTEXT).
        """
        sender = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        device = params[6]
        if not (math.isfinite(device) and device in (0.0, float(GIMBAL_DEVICE_ID))):
            why = f"Gimbal device {device!r} unknown (0 or {GIMBAL_DEVICE_ID})"
            return Outcome(CommandResult.DENIED, why)
        done = self._command(sender, command, params)
        return Outcome(CommandResult(int(done.result)), done.reason)

    def _command(
        self, sender: tuple[int, int], command: int, params: tuple[float, ...]
    ) -> GimbalOutcome:
        g = self.gimbal
        if command == CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            outcome = g.configure(sender, params[0], params[1])
            s3, s4 = params[2], params[3]
            if outcome.result is GimbalResult.ACCEPTED and all(
                math.isfinite(v) and 0 <= v <= 255 and v == round(v) for v in (s3, s4)
            ):
                g.secondary = (int(s3), int(s4))
            return outcome
        return g.pitch_yaw(sender, *params[:5])

    # -------------------------------------------------------------- messages
    def build(self, msg_id: int) -> Any:
        """One of the gimbal's messages (:data:`MSG_ID_*`), now."""
        g, mav = self.gimbal, self.mav
        time_boot_ms = round(self.ap.t_s * 1000.0)
        if msg_id == MSG_ID_MANAGER_INFORMATION:
            p = g.params
            return mav.gimbal_manager_information_encode(
                time_boot_ms, _CAP_FLAGS, GIMBAL_DEVICE_ID, 0.0, 0.0,
                math.radians(p.pitch_min_deg), math.radians(p.pitch_max_deg),
                math.radians(-p.yaw_range_deg / 2), math.radians(p.yaw_range_deg / 2),
            )  # fmt: skip
        if msg_id == MSG_ID_DEVICE_INFORMATION:
            p = g.params
            return mav.gimbal_device_information_encode(
                time_boot_ms, b"sim-vehicle", b"rate-limited 2-axis", b"", 0, 0, 0,
                _CAP_FLAGS & 0xFFFF, 0, 0.0, 0.0,
                math.radians(p.pitch_min_deg), math.radians(p.pitch_max_deg),
                math.radians(-p.yaw_range_deg / 2), math.radians(p.yaw_range_deg / 2),
                GIMBAL_DEVICE_ID,
            )  # fmt: skip
        if msg_id == MSG_ID_MANAGER_STATUS:
            return mav.gimbal_manager_status_encode(
                time_boot_ms, g.device_flags(), GIMBAL_DEVICE_ID, *g.primary, *g.secondary
            )
        if msg_id == MSG_ID_DEVICE_ATTITUDE_STATUS:
            earth = g.yaw_locked
            q = g.quaternion_earth() if earth else g.quaternion_vehicle()
            return mav.gimbal_device_attitude_status_encode(
                0, 0, time_boot_ms, g.device_flags(), list(q),
                0.0, math.radians(g.pitch_rate_deg_s), math.radians(g.yaw_rate_deg_s)
                + (g.delta_yaw_rate_rad_s if earth else 0.0),
                0, g.delta_yaw_rad, g.delta_yaw_rate_rad_s, GIMBAL_DEVICE_ID,
            )  # fmt: skip
        raise KeyError(msg_id)

    def truth(self) -> dict[str, Any]:
        """Truth-log fields: the camera's actual attitude (earth frame) and who controls it."""
        g = self.gimbal
        return {
            "gimbal_q": [round(v, 7) for v in g.quaternion_earth()],
            "gimbal_pitch_deg": round(g.pitch_deg, 4),
            "gimbal_yaw_deg": round(g.yaw_deg, 4),
            "gimbal_primary": list(g.primary),
        }
