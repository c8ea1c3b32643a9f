"""The vehicle link over MAVLink 2 and UDP, with pymavlink's codec (PX4 or ArduCopter).

The socket is an asyncio datagram endpoint, so nothing blocks the event loop and no
thread is needed; pymavlink's ``common`` MAVLink 2 dialect packs and parses the bytes
(CRC, framing). The v20 dialect module is imported directly, which fixes MAVLink 2
whatever ``MAVLINK20`` says (that variable only steers ``mavutil``, not used here).

Addresses are typed as users type them (``ports.parse_link_address``):
``--link udp:127.0.0.1:14550`` means the vehicle listens at 127.0.0.1:14550 and we send
to it; ``udpin:HOST:PORT`` means we listen and the vehicle sends to us.

Received: HEARTBEAT (armed flag, custom mode, autopilot kind), ATTITUDE,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SYS_STATUS, HOME_POSITION, COMMAND_ACK,
STATUSTEXT, PARAM_VALUE. A datagram that does not decode, fails its CRC or carries
impossible values is counted in ``LinkCounters.bad_packets`` and skipped.

Identity (``config.py``): by default a companion, 1:191, HEARTBEAT
MAV_TYPE_ONBOARD_CONTROLLER. A COMMAND_ACK is ours only if its target system and
component are ours (or 0, a broadcast) and it comes from our autopilot.

Firmware (``autopilot_modes.identify``, ``domain/autopilot_conventions.py``): the first
HEARTBEAT says whether the vehicle is PX4 or ArduPilot Copter, and every step follows its
conventions: mode numbers, the mode armed in (ArduCopter: GUIDED), NAV_TAKEOFF's altitude
(PX4 AMSL, ArduCopter above home), the control, hold and land modes. For ArduCopter the
link sets GUID_OPTIONS bit 3 (thrust read as thrust, not as a climb rate) by PARAM_SET and
reads the confirmation before arming or the first setpoint, and refuses to fly if the
vehicle does not confirm it; with ATC_ANGLE_BOOST = 1 it sends thrust x cos(roll) cos(pitch),
since ArduCopter divides by that itself. Any other firmware, or an ArduPilot that is no
Copter, fails ``connect`` with a LinkError saying so, and no command or setpoint is ever
sent to it.

Command authority (``domain/command_authority.py``): when the vehicle leaves the control
mode (OFFBOARD; ArduCopter GUIDED or GUIDED_NOGPS) or disarms
without our asking, the setpoint stream stops in the same datagram callback,
``command_lost`` says why, and ``send_attitude`` raises
:class:`gcs_tracker.errors.CommandLostError`; the link never takes command back.

Signing: with ``config.signing_key`` every message sent is signed and every message
received must be signed with the same key (``signing.py``); refusals are counted.

Sent: the companion HEARTBEAT at 1 Hz; COMMAND_LONG (arm, take-off, land, set mode),
re-sent with an incremented ``confirmation`` until a COMMAND_ACK arrives;
SET_ATTITUDE_TARGET (quaternion from roll/pitch, yaw 0; body rates ignored; thrust 0..1).

The command exchange (``commands.py``) and the setpoint keep-alive
(``setpoint_stream.py``) are parts of their own; this module owns the socket, the
companion HEARTBEAT and the handshake steps.

Timing: ``timeout_s`` arguments are wall-clock seconds. The periods in
:class:`MavlinkLinkConfig` are vehicle seconds and divided by ``speed`` (a simulated
vehicle run ``--speed N`` times faster than real time) so that the vehicle sees the
same setpoint and heartbeat rates whatever the speed.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import AsyncIterator
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import CommandLostError, InputError, LinkError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait
from gcs_tracker.service.adapters.aio.link_signal import (
    ChangeSignal,
    deadline_after,
    time_left,
    until_closed,
)
from gcs_tracker.service.adapters.mavlink.commands import CommandExchange
from gcs_tracker.service.adapters.mavlink.companion import companion_tasks, height_text
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.firmware import Firmware
from gcs_tracker.service.adapters.mavlink.messages import DatagramDecoder, VehicleState
from gcs_tracker.service.adapters.mavlink.parameters import ParamExchange
from gcs_tracker.service.adapters.mavlink.receiver import Receiver
from gcs_tracker.service.adapters.mavlink.setpoint_stream import SetpointStream
from gcs_tracker.service.adapters.mavlink.signing import signing_codec
from gcs_tracker.service.domain.autopilot_conventions import PX4, AutopilotConventions
from gcs_tracker.service.domain.command_authority import CommandAuthority
from gcs_tracker.service.ports import (
    COMMAND_TIMEOUT_S,
    CONNECT_TIMEOUT_S,
    TAKEOFF_TIMEOUT_S,
    TELEMETRY_TIMEOUT_S,
    ClosingContext,
    LinkAddress,
    LinkCounters,
    VehicleTelemetry,
    check_attitude_setpoint,
    check_takeoff_altitude,
    parse_link_address,
    takeoff_tolerance_m,
)

log = logging.getLogger(__name__)


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._link._count(socket_errors=1)
        log.debug("UDP error on %s: %s", self._link.address, exc)


class MavlinkLink(ClosingContext):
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
        cfg = self.config
        ids = (cfg.source_system, cfg.source_component)
        self._signed = signing_codec(*ids, cfg.signing_key, cfg.signing_link_id)
        self._mav: Any = self._signed or mavlink2.MAVLink(None, *ids)
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[Any, ...] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = False
        self._t0 = time.monotonic()
        self._n = LinkCounters()
        self._state = VehicleState()  # telemetry assembled from the messages
        self._changes = ChangeSignal(lambda: self._closed)  # notified after every datagram
        self._authority = CommandAuthority(self._on_command_lost, PX4.control_modes)
        params = ParamExchange(
            self._mav, self._state, self._send, self._changes, self._count,
            cfg.wall_s(cfg.command_attempt_s), lambda: self._closed,
        )  # fmt: skip
        self._commands = CommandExchange(
            self._mav, self._state, self._send, self._count, cfg.wall_s(cfg.command_attempt_s)
        )
        self._fw = Firmware(self._state, self._commands, params, self._changes)
        self._stream = SetpointStream(
            self._mav, self._state, self._send, self._count, self._t0,
            cfg.wall_s(cfg.setpoint_period_s), cfg.wall_s(cfg.setpoint_hold_s),
        )  # fmt: skip
        self._setpoint_task: asyncio.Task[None] | None = None
        self._receiver = Receiver(
            DatagramDecoder(self._mav), self._state, self._commands, self._authority,
            self._signed, ids, self._count,
        )  # fmt: skip

    # ------------------------------------------------------------------ lifecycle

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Open the socket, start the companion HEARTBEAT, wait for an autopilot's."""
        if self._closed:
            raise LinkError("connect: the link is closed")
        if self._transport is None:
            loop = asyncio.get_running_loop()
            a = self.address
            out = a.direction == "out"
            try:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self),
                    local_addr=None if out else (a.host, a.port),
                    remote_addr=(a.host, a.port) if out else None,
                )
            except OSError as exc:
                raise LinkError(f"connect: cannot open UDP socket for {a}: {exc}") from exc
            self._transport = transport
            self._tasks += companion_tasks(
                self._mav, self._send, self._count, self.config, self._state
            )
        await self._changes.wait_until(
            lambda: self._state.target is not None,
            timeout_s,
            lambda: f"connect: no HEARTBEAT from an autopilot at {self.address} in {timeout_s} s",
        )
        refusal = self._state.unsupported_autopilot()
        if refusal is not None:
            raise LinkError(f"connect: {refusal}")
        conv = self.conventions
        self._authority.use(conv.control_modes)
        self._fw.connected()
        log.info("autopilot %s (%s) found at %s", self._state.target, conv.label, self.address)

    async def close(self) -> None:
        """Stop the tasks, fail pending commands, close the socket. Idempotent.

        A command exchange in progress (COMMAND_LONG sent, no ACK yet) is given up to two
        attempt periods to finish first, so that closing does not leave the vehicle
        mid-command.
        """
        if self._closed:
            return
        if self._commands.busy():
            await self._commands.wait_idle(self.config.wall_s(2.0 * self.config.command_attempt_s))
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            await cancel_and_wait(task)
        self._tasks.clear()
        self._setpoint_task = None
        self._commands.fail_pending("the link was closed")
        if self._transport is not None:
            self._transport.close()
        self._changes.notify()

    # ------------------------------------------------------------------ telemetry

    def latest_telemetry(self) -> VehicleTelemetry | None:
        return self._state.snapshot

    async def next_telemetry(self, timeout_s: float = TELEMETRY_TIMEOUT_S) -> VehicleTelemetry:
        seq = self._state.seq
        await self._changes.wait_until(
            lambda: self._state.seq != seq,
            timeout_s,
            lambda: f"telemetry: nothing new from {self.address} in {timeout_s} s",
        )
        assert self._state.snapshot is not None  # seq only moves with a snapshot
        return self._state.snapshot

    def telemetry(self) -> AsyncIterator[VehicleTelemetry]:
        """Each new snapshot; a slow consumer skips to the newest. Ends when closed."""
        return until_closed(self.next_telemetry, lambda: self._closed)

    def counters(self) -> LinkCounters:
        return self._n

    def round_trip_s(self) -> float | None:
        return self._state.rtt.rtt_s

    @property
    def command_lost(self) -> str | None:
        """Why the vehicle left our control after we took it (None while it has not)."""
        return self._authority.lost

    @property
    def conventions(self) -> AutopilotConventions:
        """The firmware's conventions (PX4's until a HEARTBEAT said otherwise)."""
        return self._fw.conventions

    @property
    def target(self) -> tuple[int, int] | None:
        """(system id, component id) of the autopilot, once its HEARTBEAT was seen."""
        return self._state.target

    # ------------------------------------------------------------------ commands

    async def arm(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Arm; for ArduCopter first the thrust convention, then GUIDED (the take-off mode)."""
        deadline = deadline_after(timeout_s)
        await self._fw.prepare_arming(deadline)
        await self._commands.run(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), deadline, "arm")
        await self._changes.wait_until(
            lambda: self._state.armed,
            time_left(deadline),
            lambda: "arm: accepted but HEARTBEAT not armed",
        )

    async def takeoff(self, alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home; returns once it is reached.

        PX4 takes param7 as an AMSL altitude, so the home altitude is needed: from
        HOME_POSITION, else from GLOBAL_POSITION_INT (alt - relative_alt). ArduCopter takes
        it as the altitude above home.
        """
        check_takeoff_altitude(alt_m)
        deadline = deadline_after(timeout_s)
        await self._commands.run(
            mavlink2.MAV_CMD_NAV_TAKEOFF, self._fw.takeoff_params(alt_m), deadline,
            f"takeoff to {alt_m:.1f} m",
        )  # fmt: skip
        cfg = self.config
        tol_m = takeoff_tolerance_m(alt_m, cfg.takeoff_tolerance_m, cfg.takeoff_tolerance_frac)

        def reached() -> bool:
            snap = self._state.snapshot
            return snap is not None and snap.height_m >= alt_m - tol_m

        await self._changes.wait_until(
            reached,
            time_left(deadline),
            lambda: (
                f"takeoff: {alt_m:.1f} m not reached in {timeout_s} s "
                f"(height {height_text(self._state.snapshot)})"
            ),
        )

    async def start_attitude_control(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        thrust01: float = 0.5,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> None:
        """Stream this setpoint for ``prestream_s`` (PX4 needs a stream), then OFFBOARD.

        The setpoint is refreshed (as if the caller sent it) until the switch is confirmed,
        so the stream cannot pause mid-switch; the ``setpoint_hold_s`` window for the
        caller's own setpoints starts when this returns.
        """
        deadline = deadline_after(timeout_s)
        period = self.config.wall_s(self.config.setpoint_period_s)
        await self._fw.prepare_thrust(deadline)  # before the first setpoint (already airborne)
        await self.send_attitude(roll_rad, pitch_rad, thrust01)  # validates, starts the stream

        async def refresh() -> None:
            while True:
                await asyncio.sleep(period)
                await self.send_attitude(roll_rad, pitch_rad, thrust01)

        refresher = asyncio.create_task(refresh(), name="mav-prestream")
        try:
            await asyncio.sleep(self.config.wall_s(self.config.prestream_s))
            await self.set_mode_attitude_control(time_left(deadline))
        finally:
            await cancel_and_wait(refresher)
        await self.send_attitude(roll_rad, pitch_rad, thrust01)

    async def set_mode_attitude_control(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        if not self._stream.streaming:
            raise LinkError("OFFBOARD: no setpoint stream (send_attitude first)")
        await self._fw.set_mode(self.conventions.control_mode, deadline_after(timeout_s))
        self._authority.taken(self._state.armed, self._state.mode)

    async def hold(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._authority.release()  # the mode change that follows is ours
        await self._fw.set_mode(self.conventions.hold_mode, deadline_after(timeout_s))
        self._stream.stop()

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._authority.release()
        deadline = deadline_after(timeout_s)
        nan = math.nan
        result = await self._commands.run(
            mavlink2.MAV_CMD_NAV_LAND,
            (0.0, 0.0, 0.0, nan, nan, nan, nan),
            deadline,
            "land",
            tolerate=(mavlink2.MAV_RESULT_UNSUPPORTED,),
        )
        land_mode = self.conventions.land_mode
        if result == mavlink2.MAV_RESULT_UNSUPPORTED:  # no NAV_LAND: switch to the land mode
            await self._fw.set_mode(land_mode, deadline)
        await self._changes.wait_until(
            lambda: self._state.mode == land_mode,
            time_left(deadline),
            lambda: f"land: accepted but HEARTBEAT shows {self._state.mode}",
        )
        self._stream.stop()

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        """SET_ATTITUDE_TARGET now, and keep it streaming for ``setpoint_hold_s``."""
        try:
            check_attitude_setpoint(roll_rad, pitch_rad, thrust01)
        except InputError:
            self._count(setpoints_rejected=1)
            raise
        if self._authority.lost is not None:
            raise CommandLostError(self._authority.lost)
        if self._state.target is None:
            raise LinkError("send_attitude: not connected to an autopilot")
        if (refusal := self._state.unsupported_autopilot()) is not None:
            raise LinkError(f"send_attitude: {refusal}")
        sent = self._fw.sent_thrust(thrust01, roll_rad, pitch_rad)
        self._stream.update(roll_rad, pitch_rad, sent)
        if self._setpoint_task is None or self._setpoint_task.done():
            self._setpoint_task = asyncio.create_task(self._stream.run(), name="mav-setpoints")
            self._tasks = [t for t in self._tasks if not t.done()] + [self._setpoint_task]

    # ------------------------------------------------------------------ internals: sending

    def _send(self, msg: Any) -> bool:
        if self._transport is None or self._transport.is_closing():
            return False
        if self.address.direction == "in" and self._peer is None:
            return False  # the vehicle has not spoken yet: nowhere to send
        if self._signed is not None:
            self._signed.advance_clock()
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        if self.address.direction == "in":
            self._transport.sendto(buf, self._peer)
        else:
            self._transport.sendto(buf)
        return True

    # ------------------------------------------------------------------ internals: receiving

    def _count(self, **increments: int) -> None:
        self._n = self._n.plus(**increments)

    def _on_datagram(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._count(packets_received=1)
        if self.address.direction == "in":
            self._peer = addr
        self._receiver.on_datagram(data)
        self._changes.notify()

    def _on_command_lost(self, reason: str) -> None:
        self._stream.stop()  # not one more setpoint from the keep-alive
        log.warning("command lost (%s): setpoints stopped; not taking command back", reason)
