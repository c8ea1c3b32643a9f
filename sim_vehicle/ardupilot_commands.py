"""Incoming MAVLink -> :class:`ArduCopter` calls, as ArduCopter reads them.

The transport, trust, acknowledgement and stream parts are the PX4 handler's
(:class:`sim_vehicle.mavlink_commands.CommandHandler`); what ArduCopter reads differently:

* DO_SET_MODE: param1 base_mode with CUSTOM_MODE_ENABLED, param2 the mode *number*
  (SET_MODE: ``custom_mode`` is the number). A flown mode is ACCEPTED, a known ArduCopter
  mode the simulator does not fly UNSUPPORTED, anything else FAILED.
* NAV_TAKEOFF (COMMAND_LONG): param7 is the altitude above home, not AMSL (as for
  DO_REPOSITION). NAV_RETURN_TO_LAUNCH and DO_REPOSITION go to the shared handler, which
  calls :class:`ArduCopter`'s ``command_return`` (RTL) and ``command_reposition`` (GUIDED).
* COMPONENT_ARM_DISARM: param2 2989 forces arming, 21196 forces disarming.
* SET_ATTITUDE_TARGET (``GCS_MAVLINK_Copter::handle_message_set_attitude_target``): the
  throttle may not be ignored, the quaternion must be unit length within 1e-3 unless the
  attitude is ignored, the body rates are all given or all ignored; otherwise the target
  is dropped and GUIDED holds where it is (``mode_guided.init``). Thrust is read as a
  climb rate (clamped 0..1; 0.5 level) unless GUID_OPTIONS bit 3 is set (clamped -1..1).
* HEARTBEAT from SYSID_MYGCS feeds the GCS failsafe.
* Parameters: ArduCopter's (``arducopter_params.py``), each PARAM_VALUE with its own type.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20.common import MAVLink_message as Message

from sim_vehicle.arducopter import ArduCopter
from sim_vehicle.arducopter_modes import COPTER_MODE_NUMBERS, copter_mode
from sim_vehicle.arducopter_params import SPECS
from sim_vehicle.attitude_math import quaternion_to_euler
from sim_vehicle.autopilot import AttitudeSetpoint, CommandResult, Outcome
from sim_vehicle.mavlink_commands import (
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    FORCE_ARM_DISARM_MAGIC,
    MASK_ATTITUDE_IGNORE,
    MASK_THROTTLE_IGNORE,
    CommandHandler,
    _Param,
)
from sim_vehicle.px4_modes import MODE_FLAG_CUSTOM_MODE_ENABLED

FORCE_ARM_MAGIC = 2989  # AP_Arming: param2 of an arm command that skips the checks
_RATE_MASK = 7  # the three body-rate ignore bits


class ArduPilotCommandHandler(CommandHandler):
    """:class:`CommandHandler` for an :class:`ArduCopter` (see module doc)."""

    def __init__(self, ap: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(ap, *args, **kwargs)
        if not isinstance(ap, ArduCopter):
            raise TypeError("ArduPilotCommandHandler needs an ArduCopter")
        self.copter: ArduCopter = ap
        self._types = {spec.name: spec.param_type for spec in SPECS}
        self._params = [_copter_param(ap, spec.name) for spec in SPECS]

    def handle(self, msg: Any) -> list[Message]:
        if msg.get_type() == "HEARTBEAT" and self.trusts(msg.get_srcSystem()):
            self.copter.gcs_heartbeat(msg.get_srcSystem())
        return super().handle(msg)

    def _param_value(self, index: int) -> Message:
        prm = self._params[index]
        return self.mav.param_value_encode(
            prm.name.encode("ascii"), float(prm.get()), self._types[prm.name],
            len(self._params), index,
        )  # fmt: skip

    def _command_long(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
        takeoff_rel = None if math.isnan(msg.param7) else float(msg.param7)  # above home
        where = (msg.param5, msg.param6)  # degrees
        return self._command(msg, int(msg.command), (*params, msg.param7), takeoff_rel, where)

    def _command(
        self,
        msg: Any,
        command: int,
        params: tuple[float, ...],
        takeoff_rel_m: float | None,
        where_deg: tuple[float, float] = (math.nan, math.nan),
    ) -> list[Message]:
        ap = self.copter
        p1, p2 = params[0], params[1]
        if command == CMD_COMPONENT_ARM_DISARM:
            if p1 not in (0.0, 1.0):
                outcome = self._refuse(CommandResult.DENIED, f"Arm/disarm: param1 {p1!r}")
            else:
                magic = FORCE_ARM_MAGIC if p1 == 1.0 else FORCE_ARM_DISARM_MAGIC
                outcome = ap.command_arm(p1 == 1.0, force=math.isfinite(p2) and round(p2) == magic)
        elif command == CMD_NAV_TAKEOFF:
            outcome = ap.command_takeoff(takeoff_rel_m)
        elif command == CMD_NAV_LAND:
            outcome = ap.command_land()
        elif command == CMD_DO_SET_MODE:
            outcome = self._set_copter_mode(p1, p2)
        else:
            return super()._command(msg, command, params, takeoff_rel_m, where_deg)
        return self._ack(msg, command, outcome)

    def _set_copter_mode(self, base_mode: float, number: float) -> Outcome:
        if not (math.isfinite(base_mode) and math.isfinite(number) and number == int(number)):
            return self._refuse(CommandResult.DENIED, "Set mode: non-finite parameters")
        if not int(base_mode) & MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._refuse(CommandResult.UNSUPPORTED, "Set mode: custom modes only")
        mode = copter_mode(int(number))
        if mode is None:
            name = COPTER_MODE_NUMBERS.get(int(number))
            if name is None:
                return self._refuse(CommandResult.FAILED, f"Mode change to {int(number)} failed")
            return self._refuse(CommandResult.UNSUPPORTED, f"Mode {name} unsupported in sim")
        return self.copter.command_set_mode(mode)

    def _set_mode_msg(self, msg: Any) -> list[Message]:
        if msg.target_system not in (0, self.system_id):
            self._count("rx_not_for_us")
            return []
        outcome = self._set_copter_mode(float(msg.base_mode), float(msg.custom_mode))
        return self._ack(msg, CMD_DO_SET_MODE, outcome)

    def _set_attitude_target(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        self._count("rx_setpoints")
        ap = self.copter
        if not ap.mode.in_guided:
            self._count("setpoint_ignored_not_guided")
            return []
        mask = int(msg.type_mask)
        rates_ignored = mask & _RATE_MASK
        if mask & MASK_THROTTLE_IGNORE or rates_ignored not in (0, _RATE_MASK):
            self._count("setpoint_rejected_ill_defined")
            ap.guided_init()
            return []
        rates = (
            None
            if rates_ignored
            else (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
        )
        if mask & MASK_ATTITUDE_IGNORE:
            if rates is None:
                self._count("setpoint_rejected_no_attitude_no_rates")
                ap.guided_init()
                return []
            sp = AttitudeSetpoint(None, None, None, None, rates)
        else:
            q = tuple(float(v) for v in msg.q)
            norm = math.sqrt(sum(v * v for v in q)) if all(map(math.isfinite, q)) else math.nan
            if not abs(norm - 1.0) <= 1e-3:  # Quaternion::is_unit_length
                self._count("setpoint_rejected_bad_quaternion")
                ap.guided_init()
                return []
            roll, pitch, yaw = quaternion_to_euler(q)  # type: ignore[arg-type]
            sp = AttitudeSetpoint(roll, pitch, yaw, None)
        thrust = float(msg.thrust)
        use_thrust = ap.copter.thrust_as_thrust
        if use_thrust:
            value = min(max(thrust, -1.0), 1.0)
        else:
            t = min(max(thrust, 0.0), 1.0) if math.isfinite(thrust) else thrust
            c = ap.copter
            value = (t - 0.5) * 2.0 * (c.climb_max_m_s if t > 0.5 else c.descent_max_m_s)
        ap.guided_attitude(sp, value, use_thrust)
        return []


def _copter_param(ap: ArduCopter, name: str) -> _Param:
    values = ap.copter

    def get() -> float:
        return values[name]

    def put(value: float) -> bool:
        return values.set(name, value)

    return _Param(name, get, put)
