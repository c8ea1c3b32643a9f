"""The vehicle link to PX4 or ArduCopter over MAVLink 2 (UDP, TCP or serial), with pymavlink.

The socket or serial device is an asyncio transport (``transports.py``), so nothing
blocks the event loop and no thread is needed; pymavlink's ``common`` MAVLink 2 dialect
packs and parses the bytes (CRC, framing). The v20 dialect module is imported directly,
which fixes MAVLink 2 whatever ``MAVLINK20`` says (that variable only steers
``mavutil``, not used here).

Addresses are typed as the MAVLink tools write them (``domain.link_address``):
``--link udpin:127.0.0.1:14540`` (or ``udp:``) listens where PX4's offboard link sends,
``udpout:HOST:PORT`` sends to a vehicle listening there, ``tcp:HOST:PORT`` connects,
``tcpin:HOST:PORT`` listens for TCP, ``/dev/ttyAMA0:921600`` opens a serial port.

Received: HEARTBEAT (armed flag, custom mode, autopilot kind), ATTITUDE,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SYS_STATUS, HOME_POSITION, COMMAND_ACK,
STATUSTEXT, PARAM_VALUE, and the gimbal manager's messages (``gimbal.py``: ``link.gimbal``
is its GimbalControl). A datagram that does not decode, fails its CRC or carries
impossible values is counted in ``LinkCounters.bad_packets`` and skipped; it changes no
state.

Identity (``config.py``): by default a companion, 1:191, HEARTBEAT
MAV_TYPE_ONBOARD_CONTROLLER. A COMMAND_ACK is ours only if its target system and
component are ours (or 0, a broadcast) and it comes from our autopilot.

Firmware (``autopilot_modes.identify``, ``domain/autopilot_conventions.py``): the first
HEARTBEAT says whether the vehicle is PX4 or ArduPilot Copter, and every step follows its
conventions: mode numbers, the mode armed in (ArduCopter: GUIDED), NAV_TAKEOFF's altitude
(PX4 AMSL, ArduCopter above home), the control, hold and land modes. For ArduCopter the
link reads its GCS failsafe parameters at ``connect`` and takes no command unless that
failsafe would end a flight whose tracker died (``gcs_failsafe.py``); it sets GUID_OPTIONS
bit 3 (thrust read as thrust, not as a climb rate) by PARAM_SET and reads the
confirmation before arming or the first setpoint, and refuses to fly if the vehicle does
not confirm it; with ATC_ANGLE_BOOST = 1 it sends thrust x cos(roll) cos(pitch),
since ArduCopter divides by that itself. Any other firmware, or an ArduPilot that is no
Copter, fails ``connect`` with a LinkError saying so, and no command or setpoint is ever
sent to it.

Command authority (``domain/command_authority.py``): when the vehicle leaves the control
mode (OFFBOARD; ArduCopter GUIDED or GUIDED_NOGPS) or disarms
without our asking, the setpoint stream stops in the same datagram callback,
``command_lost`` says why, and ``send_attitude``, ``hold``, ``land`` and
``return_to_launch`` raise :class:`gcs_tracker.errors.CommandLostError` unsent; the link
never takes command back. Its own hand-back lets go of command before it is sent.

Flight log: with a :class:`tlog.TlogWriter` every message sent and every good message
received is appended to a ``.tlog``.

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
from gcs_tracker.service.adapters.mavlink.gimbal import MavlinkGimbal
from gcs_tracker.service.adapters.mavlink.messages import DatagramDecoder, VehicleState
from gcs_tracker.service.adapters.mavlink.parameters import ParamExchange
from gcs_tracker.service.adapters.mavlink.receiver import Receiver
from gcs_tracker.service.adapters.mavlink.setpoint_stream import SetpointStream
from gcs_tracker.service.adapters.mavlink.signing import signing_codec
from gcs_tracker.service.adapters.mavlink.tlog import TlogWriter
from gcs_tracker.service.adapters.mavlink.transports import open_transport, open_within
from gcs_tracker.service.domain.autopilot_conventions import PX4, AutopilotConventions
from gcs_tracker.service.domain.command_authority import CommandAuthority
from gcs_tracker.service.domain.link_address import LinkAddress, parse_link_address
from gcs_tracker.service.ports import (
    COMMAND_TIMEOUT_S,
    CONNECT_TIMEOUT_S,
    TAKEOFF_TIMEOUT_S,
    TELEMETRY_TIMEOUT_S,
    ClosingContext,
    LinkCounters,
    VehicleTelemetry,
    check_attitude_setpoint,
    check_takeoff_altitude,
    takeoff_tolerance_m,
)

log = logging.getLogger(__name__)

_HAND_BACK_PARAMS = (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)  # NAV_LAND / _RTL


class MavlinkLink(ClosingContext):
    """:class:`ports.VehicleLink` over MAVLink 2 / UDP with pymavlink.

    Parameters
    ----------
    address : str or LinkAddress
        A connection string (``domain.link_address``): ``udpin:HOST:PORT`` listens,
        ``udpout:HOST:PORT`` sends to the vehicle there, ``tcp:``/``tcpin:``, a serial port.
    config : MavlinkLinkConfig, optional
    tlog : TlogWriter, optional
        Records every message sent and received (``tlog.py``); the caller closes it.
    """

    def __init__(
        self,
        address: str | LinkAddress,
        config: MavlinkLinkConfig | None = None,
        tlog: TlogWriter | None = None,
    ):
        self.address = address if isinstance(address, LinkAddress) else parse_link_address(address)
        self.config = config or MavlinkLinkConfig()
        cfg = self.config
        ids = (cfg.source_system, cfg.source_component)
        self._signed = signing_codec(*ids, cfg.signing_key, cfg.signing_link_id)
        self._mav: Any = self._signed or mavlink2.MAVLink(None, *ids)
        self._io = open_transport(self.address, self._on_bytes, self._count)
        self._opened = False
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
        self._fw = Firmware(self._state, self._commands, params, self._changes, cfg)
        self._stream = SetpointStream(
            self._mav, self._state, self._send, self._count, self._t0,
            cfg.wall_s(cfg.setpoint_period_s), cfg.wall_s(cfg.setpoint_hold_s),
        )  # fmt: skip
        self._setpoint_task: asyncio.Task[None] | None = None
        self._receiver = Receiver(
            DatagramDecoder(self._mav, self._io.stream), self._state, self._commands,
            self._authority, self._signed, ids, self._count,
        )  # fmt: skip
        self._tlog = self._receiver.tlog = tlog
        self.gimbal = MavlinkGimbal(self._commands, self._state, self._changes, ids)
        self._receiver.gimbal = self.gimbal  # ports.GimbalControl (gimbal.py)

    # ------------------------------------------------------------------ lifecycle

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Open the link, start the companion HEARTBEAT, wait for an autopilot's HEARTBEAT,
        check an ArduCopter's GCS failsafe (``gcs_failsafe.py``): each within ``timeout_s``."""
        if self._closed:
            raise LinkError("connect: the link is closed")
        if not self._opened:
            await open_within(self._io, self.address, timeout_s)  # else a LinkError saying why
            self._opened = True
            self._tasks += companion_tasks(
                self._mav, self._send, self._count, self.config, self._state
            )
        await self._changes.wait_until(
            lambda: self._state.target is not None,
            timeout_s,
            lambda: f"connect: no HEARTBEAT from an autopilot at {self.address} in {timeout_s} s",
        )
        if (refusal := self._state.unsupported_autopilot()) is not None:
            raise LinkError(f"connect: {refusal}")
        conv = self.conventions
        self._authority.use(conv.control_modes)
        self._fw.connected()
        log.info("autopilot %s (%s) found at %s", self._state.target, conv.label, self.address)
        await self._fw.check_failsafe(deadline_after(timeout_s))  # ArduCopter: refuse now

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
        if self._opened:
            await self._io.close()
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
        await self._fw.prepare_command(deadline)  # before the first setpoint (airborne)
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
        self._authority.stand_down()  # the mode change that follows is ours (none if lost)
        await self._fw.set_mode(self.conventions.hold_mode, deadline_after(timeout_s))
        self._stream.stop()

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        await self._hand_back(
            mavlink2.MAV_CMD_NAV_LAND, self.conventions.land_mode, "land", timeout_s
        )

    async def return_to_launch(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        await self._hand_back(
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, self.conventions.rtl_mode, "RTL", timeout_s
        )

    async def _hand_back(self, command: int, mode: str, what: str, timeout_s: float) -> None:
        """The command, or the mode where it is unsupported; confirmed, then no stream."""
        self._authority.stand_down()  # the mode change that follows is ours (none if lost)
        deadline = deadline_after(timeout_s)
        unsupported = (mavlink2.MAV_RESULT_UNSUPPORTED,)
        result = await self._commands.run(command, _HAND_BACK_PARAMS, deadline, what, unsupported)
        if result in unsupported:  # no NAV_LAND / NAV_RETURN_TO_LAUNCH: switch to the mode
            await self._fw.set_mode(mode, deadline)
        await self._changes.wait_until(
            lambda: self._state.mode == mode,
            time_left(deadline),
            lambda: f"{what}: accepted but HEARTBEAT shows {self._state.mode}",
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
        if self._closed or not self._opened or not self._io.can_send():
            return False  # not open, or (listening) the vehicle has not spoken yet
        if self._signed is not None:
            self._signed.advance_clock()
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._io.send(buf)
        if self._tlog is not None:
            self._tlog.write(buf)
        return True

    # ------------------------------------------------------------------ internals: receiving

    def _count(self, **increments: int) -> None:
        self._n = self._n.plus(**increments)

    def _on_bytes(self, data: bytes) -> bool:
        self._count(packets_received=1)
        used = self._receiver.on_datagram(data)
        self._changes.notify()
        return used

    def _on_command_lost(self, reason: str) -> None:
        self._stream.stop()  # not one more setpoint from the keep-alive
        log.warning("command lost (%s): setpoints stopped; not taking command back", reason)
