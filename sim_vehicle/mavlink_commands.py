"""Incoming MAVLink messages -> autopilot calls -> replies (ACKs, requested messages).

Transport-free: :meth:`CommandHandler.handle` takes a decoded pymavlink message and
returns the messages to send back. Every COMMAND_LONG / COMMAND_INT / SET_MODE
addressed to this vehicle gets exactly one COMMAND_ACK (ACCEPTED, TEMPORARILY_REJECTED,
DENIED or UNSUPPORTED); a refusal also yields a STATUSTEXT with the reason, as PX4 does.
Messages addressed to another system or component are ignored (and counted).

Trust: with a set of trusted system ids, a command (COMMAND_LONG, COMMAND_INT,
SET_MODE, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*, PARAM_SET) from any other system
is not obeyed: a COMMAND_LONG / COMMAND_INT / SET_MODE addressed to us gets COMMAND_ACK
DENIED, the rest are dropped, and each is counted (``rx_untrusted_<kind>``). Without the
set everyone is trusted, as PX4 without signing (with signing on, the endpoint has
already refused whatever was not signed with the key).

Commands served: COMPONENT_ARM_DISARM (400; force = param2 21196), NAV_TAKEOFF (22;
param7 AMSL altitude, NaN = MIS_TAKEOFF_ALT), NAV_LAND (21; lands where it is),
NAV_RETURN_TO_LAUNCH (20), DO_REPOSITION (192; lat/lon/alt as NAV_TAKEOFF's altitude,
NaN = where it is; hold there), REQUEST_PROTOCOL_VERSION (519),
DO_SET_MODE (176; PX4 custom main/sub mode in param2/param3), REQUEST_MESSAGE (512),
SET_MESSAGE_INTERVAL (511; simulated microseconds), GET_MESSAGE_INTERVAL (510),
REQUEST_AUTOPILOT_CAPABILITIES (520). Anything else: UNSUPPORTED. The mission protocol
(mission, fence and rally lists, all empty) is :mod:`mission_server`'s.

SET_ATTITUDE_TARGET type_mask: bit 0/1/2 ignore body roll/pitch/yaw rate, bit 6 ignore
throttle (keep the last thrust), bit 7 ignore attitude (rate-only: the body rates are
integrated into the commanded attitude). Bit 5 (thrust_body) is refused. The quaternion
must be finite with a norm within 0.1 of 1 (it is then normalised).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sim_vehicle.attitude_math import quaternion_to_euler
from sim_vehicle.autopilot import (
    AttitudeSetpoint,
    Autopilot,
    CommandResult,
    Outcome,
    SetpointOutcome,
)
from sim_vehicle.errors import ParamError
from sim_vehicle.geo import Home
from sim_vehicle.mission_server import MESSAGES as MISSION_MESSAGES
from sim_vehicle.mission_server import EmptyMissionServer
from sim_vehicle.protocol_version import CMD_REQUEST_PROTOCOL_VERSION, protocol_version
from sim_vehicle.px4_modes import (
    MODE_FLAG_CUSTOM_MODE_ENABLED,
    decode_custom_mode,
    mode_from_main_sub,
)
from sim_vehicle.stream_schedule import StreamSchedule
from sim_vehicle.telemetry import REQUESTABLE

CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_DO_REPOSITION = 192
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
FORCE_ARM_DISARM_MAGIC = 21196

MASK_ROLL_RATE_IGNORE = 1
MASK_PITCH_RATE_IGNORE = 2
MASK_YAW_RATE_IGNORE = 4
MASK_THRUST_BODY_SET = 32
MASK_THROTTLE_IGNORE = 64
MASK_ATTITUDE_IGNORE = 128

FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_RELATIVE_ALT_INT = 6

# what makes the vehicle act: only obeyed from trusted systems
COMMAND_KINDS = frozenset(
    {
        "COMMAND_LONG",
        "COMMAND_INT",
        "SET_MODE",
        "SET_ATTITUDE_TARGET",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "PARAM_SET",
        "MISSION_COUNT",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
    }
)

PARAM_TYPE_REAL32 = 9
SEVERITY_WARNING = 4


@dataclass(frozen=True)
class _Param:
    name: str
    get: Callable[[], float]
    set: Callable[[float], bool]  # False: the value is refused (outside its range)


class CommandHandler:
    """Decodes commands and setpoints for one :class:`Autopilot`.

    Parameters
    ----------
    ap, home : the vehicle and its NED origin.
    mav : pymavlink ``MAVLink`` used to encode replies (its srcSystem is this vehicle).
    schedule : the telemetry StreamSchedule that SET_MESSAGE_INTERVAL edits.
    counters : dict updated in place (``rx_*``, ``cmd_*``, ``setpoint_*`` keys).
    """

    def __init__(
        self,
        ap: Autopilot,
        home: Home,
        mav: mavlink.MAVLink,
        schedule: StreamSchedule,
        counters: dict[str, int],
        component_id: int = 1,
        trusted_sysids: frozenset[int] | None = None,
    ) -> None:
        self.ap = ap
        self.home = home
        self.mav = mav
        self.schedule = schedule
        self.counters = counters
        self.system_id = int(mav.srcSystem)
        self.component_id = component_id
        self.trusted_sysids = trusted_sysids
        self._notices: list[str] = []
        self._missions = EmptyMissionServer(mav, counters)
        self._params = [
            _Param("MIS_TAKEOFF_ALT", lambda: ap.takeoff_alt_m, ap.set_takeoff_altitude),
            # PX4 has no read-only parameters: each is settable within its metadata range
            self._settable("COM_OF_LOSS_T", "offboard_loss_timeout_s", 0.0, 60.0),
            self._settable("COM_DISARM_LAND", "landed_disarm_s", 0.0, 20.0),
            self._settable("COM_DISARM_PRFLT", "preflight_disarm_s", -1.0, 20.0),
            self._settable("MPC_LAND_SPEED", "land_speed_m_s", 0.6, 4.0),
            self._settable("SIM_FS_LAND_T", "failsafe_land_after_s", 0.0, 600.0),
        ]

    def _settable(self, name: str, field: str, lo: float, hi: float) -> _Param:
        """A parameter backed by an AutopilotParams field, settable in (lo, hi]."""
        ap = self.ap

        def set_value(value: float) -> bool:
            if not (math.isfinite(value) and lo < value <= hi):
                return False
            try:
                ap.params = dataclasses.replace(ap.params, **{field: value})  # type: ignore[arg-type]
            except ParamError:
                return False
            return True

        return _Param(name, lambda: float(getattr(ap.params, field)), set_value)

    # ----------------------------------------------------------------- helpers
    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = ts in (0, self.system_id) and tc in (0, self.component_id)
        if not ok:
            self._count("rx_not_for_us")
        return ok

    def _text(self, text: str) -> Message:
        return self.mav.statustext_encode(SEVERITY_WARNING, text[:50].encode("ascii", "replace"))

    def _ack(
        self, msg: Any, command: int, outcome: Outcome, extra: list[Message] | None = None
    ) -> list[Message]:
        self._count(f"cmd_{command}_{outcome.result.name.lower()}")
        ack = self.mav.command_ack_encode(
            command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        # Autopilot refusals announce themselves (drained as STATUSTEXT by the endpoint);
        # refusals decided here are announced here.
        notices = [self._text(t) for t in self._notices]
        self._notices.clear()
        return [ack, *notices, *(extra or [])]

    def _refuse(self, result: CommandResult, reason: str) -> Outcome:
        self._notices.append(reason)
        return Outcome(result, reason)

    # ---------------------------------------------------------------- dispatch
    def handle(self, msg: Any) -> list[Message]:
        """Replies to one decoded message (possibly none)."""
        kind = msg.get_type()
        if kind in COMMAND_KINDS and not self.trusts(msg.get_srcSystem()):
            return self._untrusted(msg, kind)
        handler = {
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode_msg,
            "SET_ATTITUDE_TARGET": self._set_attitude_target,
            "PARAM_REQUEST_LIST": self._param_request_list,
            "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set,
            "TIMESYNC": self._timesync,
        }.get(kind)
        if handler is not None:
            return handler(msg)
        if kind in MISSION_MESSAGES:
            return self._missions.handle(msg) if self._for_us(msg) else []
        if kind == "HEARTBEAT":
            self._count("rx_heartbeat")
        elif kind.startswith("SET_POSITION_TARGET"):
            self._count("rx_position_target_unsupported")
            if self.counters["rx_position_target_unsupported"] == 1:
                return [self._text("Position setpoints unsupported: use attitude")]
        else:
            self._count(f"rx_unhandled_{kind.lower()}")
        return []

    def trusts(self, system_id: int) -> bool:
        """Whether commands from ``system_id`` are obeyed."""
        return self.trusted_sysids is None or system_id in self.trusted_sysids

    def _untrusted(self, msg: Any, kind: str) -> list[Message]:
        self._count(f"rx_untrusted_{kind.lower()}")
        if kind in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE") and self._for_us(msg):
            command = CMD_DO_SET_MODE if kind == "SET_MODE" else int(msg.command)
            reason = f"Command from system {msg.get_srcSystem()} refused: not trusted"
            return self._ack(msg, command, self._refuse(CommandResult.DENIED, reason))
        return []

    def _command_long(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        takeoff_rel = None if math.isnan(msg.param7) else msg.param7 - self.home.alt_amsl_m
        where = (msg.param5, msg.param6)  # degrees
        return self._command(msg, int(msg.command), params, takeoff_rel, where)

    def _command_int(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        if math.isnan(msg.z):
            takeoff_rel = None
        elif msg.frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            takeoff_rel = float(msg.z)
        else:
            takeoff_rel = msg.z - self.home.alt_amsl_m
        unset = (0, 2**31 - 1)  # degE7 meaning "not given" (0: MAVSDK, INT32_MAX: the spec)
        where = (
            math.nan if msg.x in unset else msg.x * 1e-7,
            math.nan if msg.y in unset else msg.y * 1e-7,
        )
        return self._command(msg, int(msg.command), params, takeoff_rel, where)

    def _command(
        self,
        msg: Any,
        command: int,
        params: tuple[float, ...],
        takeoff_rel_m: float | None,
        where_deg: tuple[float, float] = (math.nan, math.nan),
    ) -> list[Message]:
        ap = self.ap
        p1, p2, p3 = params[0], params[1], params[2]
        extra: list[Message] = []
        if command == CMD_COMPONENT_ARM_DISARM:
            if p1 not in (0.0, 1.0):
                outcome = self._refuse(
                    CommandResult.DENIED, f"Arm/disarm: param1 {p1!r} not 0 or 1"
                )
            else:
                outcome = ap.command_arm(
                    p1 == 1.0, force=math.isfinite(p2) and round(p2) == FORCE_ARM_DISARM_MAGIC
                )
        elif command == CMD_NAV_TAKEOFF:
            outcome = ap.command_takeoff(takeoff_rel_m)
        elif command == CMD_NAV_LAND:
            outcome = ap.command_land()
        elif command == CMD_NAV_RETURN_TO_LAUNCH:
            outcome = ap.command_return()
        elif command == CMD_DO_REPOSITION:
            outcome = ap.command_reposition(self._reposition_target(where_deg, takeoff_rel_m))
        elif command == CMD_REQUEST_PROTOCOL_VERSION:
            outcome = Outcome(CommandResult.ACCEPTED)
            extra = [protocol_version(self.mav, ap, self.home)]
        elif command == CMD_DO_SET_MODE:
            outcome = self._set_mode(p1, p2, p3)
        elif command in (CMD_REQUEST_MESSAGE, CMD_SET_MESSAGE_INTERVAL, CMD_GET_MESSAGE_INTERVAL):
            outcome, extra = self._message_command(command, p1, p2)
        elif command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            outcome = Outcome(CommandResult.ACCEPTED)
            extra = [REQUESTABLE[mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION](self.mav, ap, self.home)]
        else:
            outcome = self._refuse(CommandResult.UNSUPPORTED, f"Command {command} unsupported")
        return self._ack(msg, command, outcome, extra)

    def _reposition_target(
        self, where_deg: tuple[float, float], alt_rel_m: float | None
    ) -> tuple[float, float, float]:
        """NED target of DO_REPOSITION; NaN latitude/longitude/altitude: where it is."""
        n, e, d = (float(v) for v in self.ap.state.pos_ned_m[0])
        lat, lon = where_deg
        if math.isfinite(lat) and math.isfinite(lon):
            n, e = self.home.to_north_east(lat, lon)
        return n, e, d if alt_rel_m is None else -alt_rel_m

    def _set_mode(self, base_mode: float, main: float, sub: float) -> Outcome:
        if not all(math.isfinite(v) for v in (base_mode, main, sub)):
            return self._refuse(CommandResult.DENIED, "Set mode: non-finite parameters")
        if not int(base_mode) & MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._refuse(CommandResult.UNSUPPORTED, "Set mode: only PX4 custom modes")
        mode = mode_from_main_sub(int(main), int(sub))
        if mode is None:
            return self._refuse(
                CommandResult.UNSUPPORTED, f"Mode {int(main)}/{int(sub)} unsupported in sim"
            )
        return self.ap.command_set_mode(mode)

    def _set_mode_msg(self, msg: Any) -> list[Message]:
        if msg.target_system not in (0, self.system_id):
            self._count("rx_not_for_us")
            return []
        main, sub = decode_custom_mode(int(msg.custom_mode))
        outcome = self._set_mode(float(msg.base_mode), float(main), float(sub))
        return self._ack(msg, CMD_DO_SET_MODE, outcome)

    def _message_command(self, command: int, p1: float, p2: float) -> tuple[Outcome, list[Message]]:
        if not (math.isfinite(p1) and p1 == int(p1) and p1 >= 0):
            return self._refuse(CommandResult.DENIED, f"Message id {p1!r} invalid"), []
        msg_id = int(p1)
        now = self.ap.t_s
        if command == CMD_REQUEST_MESSAGE:
            builder = REQUESTABLE.get(msg_id)
            if builder is None:
                return self._refuse(CommandResult.UNSUPPORTED, f"Message {msg_id} unavailable"), []
            return Outcome(CommandResult.ACCEPTED), [builder(self.mav, self.ap, self.home)]
        if command == CMD_GET_MESSAGE_INTERVAL:
            if msg_id in self.schedule:
                iv = self.schedule.interval_s(msg_id)
                us = -1 if iv is None else round(iv * 1e6)
            else:
                us = 0  # "not available"
            return Outcome(CommandResult.ACCEPTED), [self.mav.message_interval_encode(msg_id, us)]
        if msg_id not in self.schedule:
            return self._refuse(CommandResult.UNSUPPORTED, f"Message {msg_id} cannot stream"), []
        if not (math.isfinite(p2) and p2 >= -1.0):
            return self._refuse(CommandResult.DENIED, f"Interval {p2!r} us invalid"), []
        self.schedule.set_interval_us(msg_id, p2, now)
        return Outcome(CommandResult.ACCEPTED), []

    # -------------------------------------------------------------- setpoints
    def _set_attitude_target(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        self._count("rx_setpoints")  # every trusted setpoint for us, applied or not
        mask = int(msg.type_mask)
        if mask & MASK_THRUST_BODY_SET:
            self._count("setpoint_thrust_body_unsupported")
            if self.counters["setpoint_thrust_body_unsupported"] == 1:
                return [self._text("SET_ATTITUDE_TARGET thrust_body unsupported")]
            return []
        thrust = None if mask & MASK_THROTTLE_IGNORE else float(msg.thrust)
        if mask & MASK_ATTITUDE_IGNORE:
            rates = (
                0.0 if mask & MASK_ROLL_RATE_IGNORE else float(msg.body_roll_rate),
                0.0 if mask & MASK_PITCH_RATE_IGNORE else float(msg.body_pitch_rate),
                0.0 if mask & MASK_YAW_RATE_IGNORE else float(msg.body_yaw_rate),
            )
            if mask & (MASK_ROLL_RATE_IGNORE | MASK_PITCH_RATE_IGNORE | MASK_YAW_RATE_IGNORE) == 7:
                self._count("setpoint_rejected_no_attitude_no_rates")
                return []
            sp = AttitudeSetpoint(None, None, None, thrust, rates)
        else:
            q = tuple(float(v) for v in msg.q)
            norm = (
                math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else math.nan
            )
            if not (abs(norm - 1.0) < 0.1):
                self._count("setpoint_rejected_bad_quaternion")
                return []
            w, x, y, z = (v / norm for v in q)
            roll, pitch, yaw = quaternion_to_euler((w, x, y, z))
            sp = AttitudeSetpoint(roll, pitch, yaw, thrust)
        outcome = self.ap.attitude_target(sp)
        if outcome is SetpointOutcome.REJECTED_INVALID:
            self._count("setpoint_rejected_invalid_values")
        return []

    # ------------------------------------------------------------- parameters
    def _param_value(self, index: int) -> Message:
        prm = self._params[index]
        return self.mav.param_value_encode(
            prm.name.encode("ascii"), float(prm.get()), PARAM_TYPE_REAL32, len(self._params), index
        )

    def _param_request_list(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        return [self._param_value(i) for i in range(len(self._params))]

    def _find_param(self, name: str) -> int | None:
        for i, prm in enumerate(self._params):
            if prm.name == name:
                return i
        return None

    def _param_request_read(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        index = msg.param_index if msg.param_index >= 0 else self._find_param(msg.param_id)
        if index is None or not 0 <= index < len(self._params):
            self._count("param_unknown")
            return []
        return [self._param_value(index)]

    def _param_set(self, msg: Any) -> list[Message]:
        if not self._for_us(msg):
            return []
        index = self._find_param(msg.param_id)
        if index is None:
            self._count("param_unknown")
            return [self._text(f"Unknown parameter {msg.param_id}")]
        prm = self._params[index]
        if not prm.set(float(msg.param_value)):
            self._count("param_rejected")
            return [
                self._param_value(index),
                self._text(f"{prm.name}: value {msg.param_value:g} refused"),
            ]
        self._count("param_set")
        return [self._param_value(index)]

    def _timesync(self, msg: Any) -> list[Message]:
        if msg.tc1 != 0:  # a reply to someone else's request
            return []
        return [self.mav.timesync_encode(round(self.ap.t_s * 1e9), msg.ts1)]
