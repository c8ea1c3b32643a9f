"""What an autopilot's MAVLink messages mean, without sockets: the half of the link that
can be tested synchronously.

* the firmware and its flight modes from the HEARTBEAT (``autopilot_modes.py``: PX4's
  ``px4_mode_name`` / ``px4_custom_mode``, ArduCopter's mode numbers);
* PARAM_VALUE answers, kept by name (``VehicleState.params``);
* the attitude quaternion of SET_ATTITUDE_TARGET (``euler_to_quaternion``);
* :class:`DatagramDecoder`: one UDP datagram -> MAVLink 2 messages (pymavlink's parser,
  robust mode), with every undecodable byte run, bad CRC or truncated packet reported;
* :class:`VehicleState`: received messages folded into :class:`ports.VehicleTelemetry`
  snapshots, unit conversions included (degE7 -> deg, mm -> m, ms -> s). A message with
  impossible values raises ``InputError`` and leaves the state as it was.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import InputError
from gcs_tracker.service.adapters.mavlink.autopilot_modes import (
    identify,
    mode_name,
    px4_custom_mode,
    px4_mode_name,
)
from gcs_tracker.service.adapters.mavlink.timesync import RttEstimator, monotonic_ns
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions
from gcs_tracker.service.ports import VehicleTelemetry

# SET_ATTITUDE_TARGET: ignore the three body rates, use the quaternion and the thrust.
ATTITUDE_TYPE_MASK = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
RESULT_NAMES: Mapping[int, str] = {k: e.name for k, e in mavlink2.enums["MAV_RESULT"].items()}
COMMAND_NAMES: Mapping[int, str] = {k: e.name for k, e in mavlink2.enums["MAV_CMD"].items()}
__all__ = ["px4_custom_mode", "px4_mode_name"]  # re-exported: the PX4 mode codec
_NOT_AN_AUTOPILOT = (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)


def euler_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> list[float]:
    """Aerospace (Z-Y-X) Euler angles -> unit quaternion ``[w, x, y, z]`` (MAVLink order)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


class DatagramDecoder:
    """Received bytes -> messages, with pymavlink's robust parser.

    UDP carries whole packets (``stream=False``), so a packet cut at the end of a
    datagram is dropped (and reported) rather than glued to the next datagram's bytes.
    TCP and serial carry a byte stream (``stream=True``): a frame split across reads is
    kept until the rest arrives.
    """

    def __init__(self, mav: Any, stream: bool = False) -> None:
        self._mav = mav
        self._mav.robust_parsing = True
        self._stream = stream

    def decode(self, data: bytes) -> tuple[list[Any], list[str]]:
        """(good messages, reasons for each bad piece)."""
        bad: list[str] = []
        try:
            parsed = self._mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink may raise anything on garbage: never propagate
            parsed, bad = [], [f"undecodable datagram: {exc}"]
            self._reset()
        if self._mav.buf_len() > 0 and not self._stream:
            self._reset()
            bad.append("truncated packet")
        good = []
        for msg in parsed:
            if msg.get_type() == "BAD_DATA":
                bad.append(str(getattr(msg, "reason", "bad data")))
            else:
                good.append(msg)
        return good, bad

    def _reset(self) -> None:
        self._mav.buf, self._mav.buf_index = bytearray(), 0
        self._mav.expected_length = mavlink2.HEADER_LEN_V1 + 2


class VehicleState:
    """Telemetry of one autopilot assembled from its messages.

    The first HEARTBEAT of an autopilot (not a GCS or companion) picks the target
    system; messages from other systems are ignored. ``handle`` returns True when the
    message was used. A snapshot exists once ATTITUDE and LOCAL_POSITION_NED arrived;
    ``seq`` counts snapshots.
    """

    def __init__(self) -> None:
        self.target: tuple[int, int] | None = None
        self.autopilot: int | None = None  # HEARTBEAT.autopilot (MAV_AUTOPILOT) of the target
        self.conventions: AutopilotConventions | None = None  # its firmware's, once known
        self._refusal: str | None = None  # why its firmware is not flown
        self.params: dict[str, float] = {}  # PARAM_VALUE answers by name
        self.armed = False
        self.mode = "UNKNOWN"
        self.home: GeoOrigin | None = None
        self.battery_frac = math.nan
        self.status_text: tuple[float, str] | None = None  # (monotonic s, text)
        self.heartbeats = 0
        self.snapshot: VehicleTelemetry | None = None
        self.seq = 0
        self.rtt = RttEstimator()  # TIMESYNC answers of the target (timesync.py)
        self._att: tuple[int, float, float, float] | None = None  # t_ms, roll, pitch, yaw
        self._lpos: tuple[int, tuple[float, float, float], tuple[float, float, float]] | None = None
        self._gpos: tuple[int, float, float, float, float] | None = None  # t_ms lat lon rel amsl

    def unsupported_autopilot(self) -> str | None:
        """Why the target's firmware is not flown (``autopilot_modes.identify``), or None."""
        if self._refusal is None:
            return None
        return f"the autopilot {self.target} is {self._refusal}"

    @property
    def home_amsl_m(self) -> float | None:
        """Home altitude AMSL: HOME_POSITION, else GLOBAL_POSITION_INT alt - relative_alt."""
        if self.home is not None:
            return self.home.alt_m
        if self._gpos is not None:
            return self._gpos[4] - self._gpos[3]
        return None

    def handle(self, msg: Any) -> bool:
        """Fold one message in. Raises InputError (state unchanged) for impossible values."""
        kind = msg.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is None:
            return False
        if kind != "HEARTBEAT" and (self.target is None or msg.get_srcSystem() != self.target[0]):
            return False
        try:
            return handler(self, msg)
        except (ValueError, OverflowError, TypeError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"{kind}: {exc}") from exc

    def _heartbeat(self, msg: Any) -> bool:
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or msg.type in _NOT_AN_AUTOPILOT:
            return False
        if self.target is None:
            self.target = (msg.get_srcSystem(), msg.get_srcComponent())
        elif msg.get_srcSystem() != self.target[0]:
            return False
        if self.autopilot is None:
            self.autopilot = int(msg.autopilot)
            self.conventions, self._refusal = identify(self.autopilot, int(msg.type))
        self.heartbeats += 1
        self.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        custom = msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self.mode = mode_name(self.conventions, msg.custom_mode) if custom else "UNKNOWN"
        self._publish()
        return True

    def _attitude(self, msg: Any) -> bool:
        vals = (msg.roll, msg.pitch, msg.yaw)
        _require_finite("ATTITUDE", vals)
        if not (
            abs(msg.roll) <= _PI_F32 and abs(msg.pitch) <= _PI_F32 / 2 and abs(msg.yaw) <= _PI_F32
        ):
            raise InputError(f"ATTITUDE angles {vals} outside [-pi, pi] (pitch [-pi/2, pi/2])")
        self._att = (msg.time_boot_ms, *vals)
        self._publish()
        return True

    def _local_position(self, msg: Any) -> bool:
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        _require_finite("LOCAL_POSITION_NED", vals)
        if (
            max(map(abs, vals[:3])) > MAX_LOCAL_POSITION_M
            or max(map(abs, vals[3:])) > MAX_SPEED_M_S
        ):
            raise InputError(
                f"LOCAL_POSITION_NED {vals} beyond {MAX_LOCAL_POSITION_M} m or {MAX_SPEED_M_S} m/s"
            )
        self._lpos = (msg.time_boot_ms, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        self._publish()
        return True

    def _global_position(self, msg: Any) -> bool:
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7  # degE7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise InputError(f"GLOBAL_POSITION_INT: lat/lon {lat}, {lon} out of range")
        self._gpos = (msg.time_boot_ms, lat, lon, msg.relative_alt * 1e-3, msg.alt * 1e-3)  # mm
        self._publish()
        return True

    def _sys_status(self, msg: Any) -> bool:
        pct = msg.battery_remaining  # -1: not reported
        self.battery_frac = math.nan if pct < 0 else min(pct, 100) / 100.0
        return True

    def _home_position(self, msg: Any) -> bool:
        self.home = GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        return True

    def _status_text(self, msg: Any) -> bool:
        text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
        self.status_text = (time.monotonic(), text)
        return True

    def _param_value(self, msg: Any) -> bool:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else str(msg.param_id)
        _require_finite("PARAM_VALUE", (msg.param_value,))
        self.params[name] = float(msg.param_value)  # ArduPilot casts integers to float
        return True

    def _timesync(self, msg: Any) -> bool:
        return self.rtt.on_answer(msg.tc1, msg.ts1, monotonic_ns())

    _HANDLERS: ClassVar[Mapping[str, Callable[[VehicleState, Any], bool]]] = {
        "HEARTBEAT": _heartbeat,
        "TIMESYNC": _timesync,
        "ATTITUDE": _attitude,
        "LOCAL_POSITION_NED": _local_position,
        "GLOBAL_POSITION_INT": _global_position,
        "SYS_STATUS": _sys_status,
        "HOME_POSITION": _home_position,
        "STATUSTEXT": _status_text,
        "PARAM_VALUE": _param_value,
    }

    def _publish(self) -> None:
        if self._att is None or self._lpos is None:
            return
        g = self._gpos
        t_ms = max(self._att[0], self._lpos[0], g[0] if g else 0)
        lat, lon, rel = (g[1], g[2], g[3]) if g else (math.nan, math.nan, math.nan)
        self.snapshot = VehicleTelemetry(
            t_s=t_ms * 1e-3,
            pos_ned_m=self._lpos[1],
            vel_ned_m_s=self._lpos[2],
            roll_rad=self._att[1],
            pitch_rad=self._att[2],
            yaw_rad=self._att[3],
            lat_deg=lat,
            lon_deg=lon,
            alt_m=rel,
            armed=self.armed,
            mode=self.mode,
            received_monotonic_s=time.monotonic(),
            battery_remaining_frac=self.battery_frac,
            home=self.home,
            autopilot="px4" if self.conventions is None else self.conventions.name,
        )
        self.seq += 1


#: pi as ATTITUDE carries it (float32 rounds it up), with a float32 step to spare
_PI_F32 = math.pi + 1e-6
#: further from the local origin than this, or faster, is no vehicle (impossible values)
MAX_LOCAL_POSITION_M = 1e7
MAX_SPEED_M_S = 1e3


def _require_finite(kind: str, values: tuple[float, ...]) -> None:
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{kind} carries non-finite values {values}")
