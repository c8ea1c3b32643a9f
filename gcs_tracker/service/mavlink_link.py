"""The vehicle link over MAVLink 2 and UDP, with pymavlink's codec (PX4 conventions).

The socket is an asyncio datagram endpoint, so nothing blocks the event loop and no
thread is needed; pymavlink's ``common`` MAVLink 2 dialect packs and parses the bytes
(CRC, framing). The v20 dialect module is imported directly, which fixes MAVLink 2
whatever ``MAVLINK20`` says (that variable only steers ``mavutil``, not used here).

Addresses are typed as users type them (``ports.parse_link_address``):
``--link udp:127.0.0.1:14550`` means the vehicle listens at 127.0.0.1:14550 and we send
to it; ``udpin:HOST:PORT`` means we listen and the vehicle sends to us.

Received: HEARTBEAT (armed flag, PX4 custom mode), ATTITUDE, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, SYS_STATUS, HOME_POSITION, COMMAND_ACK, STATUSTEXT. A datagram that
does not decode, fails its CRC or carries impossible values is counted in
``LinkCounters.bad_packets`` and skipped; it changes no state.

Sent: the companion HEARTBEAT at 1 Hz; COMMAND_LONG (arm, take-off, land, set mode),
re-sent with an incremented ``confirmation`` until a COMMAND_ACK arrives;
SET_ATTITUDE_TARGET (quaternion from roll/pitch, yaw 0; body rates ignored; thrust 0..1).

Timing: ``timeout_s`` arguments are wall-clock seconds. The periods in
:class:`MavlinkLinkConfig` are vehicle seconds and divided by ``speed`` (a simulated
vehicle run ``--speed N`` times faster than real time) so that the vehicle sees the
same setpoint and heartbeat rates whatever the speed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any, ClassVar, Literal, Self

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import ConfigError, InputError, LinkError
from gcs_tracker.service.ports import (
    COMMAND_TIMEOUT_S,
    CONNECT_TIMEOUT_S,
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    TAKEOFF_TIMEOUT_S,
    TELEMETRY_TIMEOUT_S,
    LinkAddress,
    LinkCounters,
    VehicleTelemetry,
    parse_link_address,
)

log = logging.getLogger(__name__)

# SET_ATTITUDE_TARGET: ignore the three body rates, use the quaternion and the thrust.
ATTITUDE_TYPE_MASK = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
_NOT_AN_AUTOPILOT = (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)
_RESULT_NAMES = {k: e.name for k, e in mavlink2.enums["MAV_RESULT"].items()}
_COMMAND_NAMES = {k: e.name for k, e in mavlink2.enums["MAV_CMD"].items()}


# PX4 custom_mode: bits 16-23 main mode, bits 24-31 sub mode (px4_custom_mode.h).
_PX4_MAIN = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
_PX4_AUTO_SUB = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
}


def px4_mode_name(custom_mode: int) -> str:
    """HEARTBEAT.custom_mode of PX4 -> ``"OFFBOARD"``, ``"AUTO.LOITER"``, ... or ``"UNKNOWN"``."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = _PX4_MAIN.get(main)
    if name is None:
        return "UNKNOWN"
    if name == "AUTO":
        return f"AUTO.{_PX4_AUTO_SUB[sub]}" if sub in _PX4_AUTO_SUB else "UNKNOWN"
    return name


def px4_custom_mode(name: str) -> tuple[int, int]:
    """``"AUTO.LOITER"`` -> (main mode, sub mode) for MAV_CMD_DO_SET_MODE param2/param3.

    Raises
    ------
    LinkError
        For a name this table does not know.
    """
    main_name, _, sub_name = name.partition(".")
    mains = {v: k for k, v in _PX4_MAIN.items()}
    subs = {v: k for k, v in _PX4_AUTO_SUB.items()}
    if (
        main_name not in mains
        or (main_name == "AUTO") != bool(sub_name)
        or (sub_name and sub_name not in subs)
    ):
        raise LinkError(f"unknown PX4 mode {name!r}")
    return mains[main_name], subs.get(sub_name, 0)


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


@dataclass(frozen=True)
class MavlinkLinkConfig:
    """Identity and timing of the link (periods in vehicle seconds, see module doc)."""

    source_system: int = 255
    source_component: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER
    companion_type: Literal["gcs", "onboard"] = "gcs"
    speed: float = 1.0
    heartbeat_period_s: float = 1.0
    setpoint_period_s: float = 0.05
    setpoint_hold_s: float = 0.5
    prestream_s: float = 1.0
    command_attempt_s: float = 1.0
    takeoff_tolerance_m: float = 0.5
    takeoff_tolerance_frac: float = 0.05

    def __post_init__(self) -> None:
        if not (1 <= self.source_system <= 255 and 0 <= self.source_component <= 255):
            raise ConfigError("MAVLink source system must be 1..255, component 0..255")
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ConfigError(f"link speed must be finite and > 0, got {self.speed!r}")
        for name in (
            "heartbeat_period_s",
            "setpoint_period_s",
            "setpoint_hold_s",
            "prestream_s",
            "command_attempt_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"MavlinkLinkConfig.{name} must be finite and > 0")

    def wall_s(self, vehicle_s: float) -> float:
        """A vehicle-time interval in wall-clock seconds."""
        return vehicle_s / self.speed


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._link._on_socket_error(exc)


class MavlinkLink:
    """:class:`ports.VehicleLink` over MAVLink 2 / UDP with pymavlink.

    Parameters
    ----------
    address : str or LinkAddress
        ``udp:HOST:PORT`` (= ``udpout``: send to the vehicle there) or ``udpin:HOST:PORT``.
    config : MavlinkLinkConfig, optional
    """

    def __init__(self, address: str | LinkAddress, config: MavlinkLinkConfig | None = None):
        self.address = address if isinstance(address, LinkAddress) else parse_link_address(address)
        self.config = config or MavlinkLinkConfig()
        self._mav = mavlink2.MAVLink(None, self.config.source_system, self.config.source_component)
        self._mav.robust_parsing = True
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[Any, ...] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = False
        self._t0 = time.monotonic()
        self._n = LinkCounters()
        # target autopilot, learnt from its first HEARTBEAT
        self._target: tuple[int, int] | None = None
        # state assembled from the messages; published as VehicleTelemetry snapshots
        self._armed = False
        self._mode = "UNKNOWN"
        self._att: tuple[int, float, float, float] | None = None  # t_ms, roll, pitch, yaw
        self._lpos: tuple[int, tuple[float, float, float], tuple[float, float, float]] | None = None
        self._gpos: tuple[int, float, float, float, float] | None = (
            None  # t_ms, lat, lon, rel, amsl
        )
        self._battery_frac = math.nan
        self._home: GeoOrigin | None = None
        self._status_text: tuple[float, str] | None = None
        self._snapshot: VehicleTelemetry | None = None
        self._snapshot_seq = 0
        self._tick = asyncio.Event()  # swapped after every handled message
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._command_lock = asyncio.Lock()
        self._setpoint: tuple[float, float, float] | None = None
        self._setpoint_set_at = -math.inf
        self._setpoint_sent_at = -math.inf
        self._stale = False
        self._streaming = False

    # ------------------------------------------------------------------ lifecycle

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Open the socket, start the companion HEARTBEAT, wait for an autopilot's."""
        if self._closed:
            raise LinkError("connect: the link is closed")
        if self._transport is None:
            loop = asyncio.get_running_loop()
            a = self.address
            try:
                if a.direction == "out":
                    transport, _ = await loop.create_datagram_endpoint(
                        lambda: _Datagrams(self), remote_addr=(a.host, a.port)
                    )
                else:
                    transport, _ = await loop.create_datagram_endpoint(
                        lambda: _Datagrams(self), local_addr=(a.host, a.port)
                    )
            except OSError as exc:
                raise LinkError(f"connect: cannot open UDP socket for {a}: {exc}") from exc
            self._transport = transport
            self._tasks.append(asyncio.create_task(self._heartbeat_loop(), name="mav-heartbeat"))
        await self._wait_until(
            lambda: self._target is not None,
            timeout_s,
            lambda: f"connect: no HEARTBEAT from an autopilot at {self.address} in {timeout_s} s",
        )
        log.info("autopilot %s found at %s", self._target, self.address)

    async def close(self) -> None:
        """Stop the tasks, fail pending commands, close the socket. Idempotent."""
        if self._closed:
            return
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(LinkError("the link was closed"))
        if self._transport is not None:
            self._transport.close()
        self._wake()

    # ------------------------------------------------------------------ telemetry

    def latest_telemetry(self) -> VehicleTelemetry | None:
        return self._snapshot

    async def next_telemetry(self, timeout_s: float = TELEMETRY_TIMEOUT_S) -> VehicleTelemetry:
        seq = self._snapshot_seq
        await self._wait_until(
            lambda: self._snapshot_seq != seq,
            timeout_s,
            lambda: f"telemetry: nothing new from {self.address} in {timeout_s} s",
        )
        assert self._snapshot is not None  # seq only moves with a snapshot
        return self._snapshot

    async def telemetry(self) -> AsyncIterator[VehicleTelemetry]:
        """Each new snapshot; a slow consumer skips to the newest. Ends when closed."""
        while not self._closed:
            try:
                yield await self.next_telemetry(math.inf)
            except LinkError:
                if self._closed:
                    return
                raise

    def counters(self) -> LinkCounters:
        return self._n

    @property
    def target(self) -> tuple[int, int] | None:
        """(system id, component id) of the autopilot, once its HEARTBEAT was seen."""
        return self._target

    # ------------------------------------------------------------------ commands

    async def arm(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        deadline = self._deadline(timeout_s)
        await self._command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), deadline, "arm")
        await self._wait_until(
            lambda: self._armed,
            self._left(deadline),
            lambda: "arm: accepted but HEARTBEAT not armed",
        )

    async def takeoff(self, alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home; returns once it is reached.

        PX4 takes param7 as an AMSL altitude, so the home altitude is needed: from
        HOME_POSITION, else from GLOBAL_POSITION_INT (alt - relative_alt).
        """
        if not (math.isfinite(alt_m) and alt_m > 0.0):
            raise InputError(f"takeoff altitude must be finite and > 0 m, got {alt_m!r}")
        deadline = self._deadline(timeout_s)
        if self._home is not None:
            home_amsl_m = self._home.alt_m
        elif self._gpos is not None:
            home_amsl_m = self._gpos[4] - self._gpos[3]
        else:
            raise LinkError("takeoff: no HOME_POSITION or GLOBAL_POSITION_INT yet (home altitude)")
        nan = math.nan
        await self._command(
            mavlink2.MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, nan, nan, nan, home_amsl_m + alt_m),
            deadline,
            f"takeoff to {alt_m:.1f} m",
        )
        tol_m = max(self.config.takeoff_tolerance_m, self.config.takeoff_tolerance_frac * alt_m)

        def reached() -> bool:
            snap = self._snapshot
            return snap is not None and snap.height_m >= alt_m - tol_m

        await self._wait_until(
            reached,
            self._left(deadline),
            lambda: (
                f"takeoff: {alt_m:.1f} m not reached in {timeout_s} s "
                f"(height {self._height_text()})"
            ),
        )

    async def start_attitude_control(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        thrust01: float = 0.5,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> None:
        """Stream this setpoint for ``prestream_s`` (PX4 needs a stream), then OFFBOARD."""
        deadline = self._deadline(timeout_s)
        period = self.config.wall_s(self.config.setpoint_period_s)
        n = max(1, math.ceil(self.config.prestream_s / self.config.setpoint_period_s))
        for _ in range(n):
            await self.send_attitude(roll_rad, pitch_rad, thrust01)
            await asyncio.sleep(period)
        await self.set_mode_attitude_control(self._left(deadline))

    async def set_mode_attitude_control(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        if not self._streaming:
            raise LinkError("OFFBOARD: no setpoint stream (send_attitude first)")
        await self._set_mode(MODE_OFFBOARD, self._deadline(timeout_s))

    async def hold(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        await self._set_mode(MODE_HOLD, self._deadline(timeout_s))
        self._stop_stream()

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        deadline = self._deadline(timeout_s)
        nan = math.nan
        try:
            await self._command(
                mavlink2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan), deadline, "land"
            )
        except LinkError as exc:
            if "UNSUPPORTED" not in str(exc):
                raise
            await self._set_mode(MODE_LAND, deadline)
        await self._wait_until(
            lambda: self._mode == MODE_LAND,
            self._left(deadline),
            lambda: f"land: accepted but HEARTBEAT shows {self._mode}",
        )
        self._stop_stream()

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        """SET_ATTITUDE_TARGET now, and keep it streaming for ``setpoint_hold_s``."""
        if not all(math.isfinite(v) for v in (roll_rad, pitch_rad, thrust01)) or not (
            abs(roll_rad) < 0.5 * math.pi and abs(pitch_rad) < 0.5 * math.pi and 0 <= thrust01 <= 1
        ):
            self._count(setpoints_rejected=1)
            raise InputError(
                f"attitude setpoint out of range: roll {roll_rad!r} rad, pitch {pitch_rad!r} "
                f"rad (|.| < pi/2), thrust {thrust01!r} (0..1)"
            )
        if self._target is None:
            raise LinkError("send_attitude: not connected to an autopilot")
        self._setpoint = (roll_rad, pitch_rad, thrust01)
        self._setpoint_set_at = time.monotonic()
        self._stale = False
        self._send_setpoint()
        if not self._streaming:
            self._streaming = True
            self._tasks.append(asyncio.create_task(self._setpoint_loop(), name="mav-setpoints"))

    # ------------------------------------------------------------------ internals: sending

    def _send(self, msg: Any) -> bool:
        if self._transport is None or self._transport.is_closing():
            return False
        if self.address.direction == "in" and self._peer is None:
            return False  # the vehicle has not spoken yet: nowhere to send
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        if self.address.direction == "in":
            self._transport.sendto(buf, self._peer)
        else:
            self._transport.sendto(buf)
        return True

    def _send_setpoint(self) -> None:
        assert self._setpoint is not None and self._target is not None
        roll, pitch, thrust01 = self._setpoint
        t_ms = int(1000.0 * (time.monotonic() - self._t0)) & 0xFFFFFFFF
        msg = self._mav.set_attitude_target_encode(
            t_ms,
            *self._target,
            ATTITUDE_TYPE_MASK,
            euler_to_quaternion(roll, pitch, 0.0),
            0.0,
            0.0,
            0.0,
            thrust01,
        )
        if self._send(msg):
            self._setpoint_sent_at = time.monotonic()
            self._count(setpoints_sent=1)

    def _stop_stream(self) -> None:
        self._setpoint = None
        self._streaming = False

    async def _setpoint_loop(self) -> None:
        cfg = self.config
        period, hold = cfg.wall_s(cfg.setpoint_period_s), cfg.wall_s(cfg.setpoint_hold_s)
        while self._streaming:
            await asyncio.sleep(period)
            now = time.monotonic()
            if self._setpoint is None or now - self._setpoint_sent_at < 0.9 * period:
                continue
            if now - self._setpoint_set_at > hold:
                if not self._stale:
                    self._stale = True
                    self._count(setpoints_stale=1)
                    log.warning("no new setpoint for %.2f s: keep-alive stream paused", hold)
                continue
            self._send_setpoint()

    async def _heartbeat_loop(self) -> None:
        kind = (
            mavlink2.MAV_TYPE_GCS
            if self.config.companion_type == "gcs"
            else (mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)
        )
        while True:
            msg = self._mav.heartbeat_encode(
                kind, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
            )
            if self._send(msg):
                self._count(heartbeats_sent=1)
            await asyncio.sleep(self.config.wall_s(self.config.heartbeat_period_s))

    async def _set_mode(self, name: str, deadline: float) -> None:
        main, sub = px4_custom_mode(name)
        await self._command(
            mavlink2.MAV_CMD_DO_SET_MODE,
            (float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)),
            deadline,
            f"switch to {name}",
        )
        await self._wait_until(
            lambda: self._mode == name,
            self._left(deadline),
            lambda: f"switch to {name}: accepted but HEARTBEAT shows {self._mode}",
        )

    async def _command(
        self, command: int, params: tuple[float, ...], deadline: float, what: str
    ) -> None:
        """COMMAND_LONG, re-sent every ``command_attempt_s`` until ACK or deadline."""
        if self._target is None:
            raise LinkError(f"{what}: not connected to an autopilot")
        p = (*params, *(0.0,) * (7 - len(params)))
        loop = asyncio.get_running_loop()
        attempt_s = self.config.wall_s(self.config.command_attempt_s)
        async with self._command_lock:
            attempt, in_progress = 0, False
            fut: asyncio.Future[Any] = loop.create_future()
            self._pending[command] = fut
            try:
                while True:
                    left = self._left(deadline)
                    if left <= 0.0:
                        self._count(commands_failed=1)
                        state = "IN_PROGRESS" if in_progress else f"no COMMAND_ACK ({attempt} sent)"
                        raise LinkError(f"{what}: timed out, {state}")
                    if not in_progress:
                        msg = self._mav.command_long_encode(
                            *self._target, command, min(attempt, 255), *p
                        )
                        self._send(msg)
                        self._count(commands_sent=1, command_retries=int(attempt > 0))
                        attempt += 1
                    done, _ = await asyncio.wait({fut}, timeout=min(attempt_s, left))
                    if not done:
                        continue
                    ack = fut.result()
                    if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                        in_progress = True
                        fut = loop.create_future()
                        self._pending[command] = fut
                        continue
                    if ack.result == mavlink2.MAV_RESULT_ACCEPTED:
                        return
                    self._count(commands_failed=1)
                    raise LinkError(f"{what}: refused, {self._refusal(ack.result)}")
            finally:
                self._pending.pop(command, None)

    def _refusal(self, result: int) -> str:
        text = str(_RESULT_NAMES.get(result, f"MAV_RESULT {result}"))
        if self._status_text is not None and time.monotonic() - self._status_text[0] < 2.0:
            text += f" (vehicle says: {self._status_text[1]!r})"
        return text

    # ------------------------------------------------------------------ internals: waiting

    def _deadline(self, timeout_s: float) -> float:
        return time.monotonic() + timeout_s

    def _left(self, deadline: float) -> float:
        return deadline - time.monotonic()

    def _wake(self) -> None:
        tick, self._tick = self._tick, asyncio.Event()
        tick.set()

    async def _wait_until(
        self, pred: Callable[[], bool], timeout_s: float, what: Callable[[], str]
    ) -> None:
        deadline = self._deadline(timeout_s)
        while not pred():
            if self._closed:
                raise LinkError(f"{what()}: the link was closed")
            left = self._left(deadline)
            if left <= 0.0:
                raise LinkError(what())
            tick = self._tick
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(tick.wait(), None if math.isinf(left) else left)

    def _height_text(self) -> str:
        snap = self._snapshot
        return "unknown" if snap is None else f"{snap.height_m:.1f} m"

    def _count(self, **increments: int) -> None:
        self._n = replace(self._n, **{k: getattr(self._n, k) + v for k, v in increments.items()})

    # ------------------------------------------------------------------ internals: receiving

    def _on_socket_error(self, exc: Exception) -> None:
        self._count(socket_errors=1)
        log.debug("UDP error on %s: %s", self.address, exc)

    def _on_datagram(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._count(packets_received=1)
        if self.address.direction == "in":
            self._peer = addr
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # a datagram must never take the link down
            msgs = []
            self._bad(f"undecodable datagram: {exc}")
        if self._mav.buf_len() > 0:  # a truncated packet: drop it, keep the next datagram clean
            self._mav.buf, self._mav.buf_index = bytearray(), 0
            self._mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            self._bad("truncated packet")
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self._bad(getattr(msg, "reason", "bad data"))
                continue
            handler = self._HANDLERS.get(kind)
            if handler is None:
                continue
            if kind != "HEARTBEAT" and (
                self._target is None or msg.get_srcSystem() != self._target[0]
            ):
                continue
            try:
                handler(self, msg)
            except (InputError, ValueError, OverflowError) as exc:
                self._bad(f"{kind}: {exc}")
        self._wake()

    def _bad(self, reason: str) -> None:
        self._count(bad_packets=1)
        log.debug("bad packet from %s: %s", self.address, reason)

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or msg.type in _NOT_AN_AUTOPILOT:
            return
        if self._target is None:
            self._target = (msg.get_srcSystem(), msg.get_srcComponent())
        elif msg.get_srcSystem() != self._target[0]:
            return
        self._count(heartbeats_received=1)
        self._armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        custom = msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self._mode = px4_mode_name(msg.custom_mode) if custom else "UNKNOWN"
        self._publish()

    def _on_attitude(self, msg: Any) -> None:
        vals = (msg.roll, msg.pitch, msg.yaw)
        _require_finite("ATTITUDE", vals)
        self._att = (msg.time_boot_ms, *vals)
        self._publish()

    def _on_local_position(self, msg: Any) -> None:
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        _require_finite("LOCAL_POSITION_NED", vals)
        self._lpos = (msg.time_boot_ms, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        self._publish()

    def _on_global_position(self, msg: Any) -> None:
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7  # degE7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise InputError(f"lat/lon {lat}, {lon} out of range")
        self._gpos = (msg.time_boot_ms, lat, lon, msg.relative_alt * 1e-3, msg.alt * 1e-3)  # mm
        self._publish()

    def _on_sys_status(self, msg: Any) -> None:
        pct = msg.battery_remaining  # -1: not reported
        self._battery_frac = math.nan if pct < 0 else min(pct, 100) / 100.0

    def _on_home_position(self, msg: Any) -> None:
        try:
            self._home = GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        except ValueError as exc:
            raise InputError(f"home position: {exc}") from exc

    def _on_command_ack(self, msg: Any) -> None:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.config.source_system):
            return  # an answer to another ground station
        fut = self._pending.get(msg.command)
        if fut is not None and not fut.done():
            fut.set_result(msg)
        elif fut is None:
            log.debug("unexpected COMMAND_ACK for %s", _COMMAND_NAMES.get(msg.command, msg.command))

    def _on_status_text(self, msg: Any) -> None:
        text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
        self._status_text = (time.monotonic(), text)
        log.info("vehicle: %s", text)

    _HANDLERS: ClassVar[Mapping[str, Callable[[MavlinkLink, Any], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "ATTITUDE": _on_attitude,
        "LOCAL_POSITION_NED": _on_local_position,
        "GLOBAL_POSITION_INT": _on_global_position,
        "SYS_STATUS": _on_sys_status,
        "HOME_POSITION": _on_home_position,
        "COMMAND_ACK": _on_command_ack,
        "STATUSTEXT": _on_status_text,
    }

    def _publish(self) -> None:
        if self._att is None or self._lpos is None:
            return
        t_ms = max(self._att[0], self._lpos[0], self._gpos[0] if self._gpos else 0)
        lat, lon, rel = (
            (self._gpos[1], self._gpos[2], self._gpos[3])
            if self._gpos
            else (
                math.nan,
                math.nan,
                math.nan,
            )
        )
        self._snapshot = VehicleTelemetry(
            t_s=t_ms * 1e-3,
            pos_ned_m=self._lpos[1],
            vel_ned_m_s=self._lpos[2],
            roll_rad=self._att[1],
            pitch_rad=self._att[2],
            yaw_rad=self._att[3],
            lat_deg=lat,
            lon_deg=lon,
            alt_m=rel,
            armed=self._armed,
            mode=self._mode,
            received_monotonic_s=time.monotonic(),
            battery_remaining_frac=self._battery_frac,
            home=self._home,
        )
        self._snapshot_seq += 1
        self._count(telemetry_updates=1)


def _require_finite(kind: str, values: tuple[float, ...]) -> None:
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{kind} carries non-finite values {values}")
