"""The vehicle link over MAVSDK 4 (the native binding, ``mavsdk.asyncio``): a second backend.

Same port as :mod:`mavlink_link`, with MAVSDK doing the MAVLink: ``Mavsdk`` with our
identity (``Configuration.create_manual``: by default the companion 1:191, as the
pymavlink link), ``add_any_connection`` and ``first_autopilot``; then the
per-system plugins ``TelemetryAsync`` (attitude, position/velocity NED, global position,
home, armed, flight mode, battery), ``ActionAsync`` (arm, takeoff, hold, land, return to
launch) and ``OffboardAsync`` (attitude setpoints; MAVSDK re-sends the latest at 20 Hz);
``link.gimbal`` is the camera gimbal through MAVSDK's Gimbal plugin (``gimbal.py``).

Differences from the pymavlink link, by MAVSDK's design:

* ``takeoff`` sets the PX4 parameter MIS_TAKEOFF_ALT (``set_takeoff_altitude``: PARAM_SET
  as REAL32, confirmed by the PARAM_VALUE echo), then sends MAV_CMD_NAV_TAKEOFF with a NaN
  altitude; so the vehicle must implement the parameter protocol and, as PX4 does, climb
  to the parameter's current value (sim-vehicle does; its ``--takeoff-alt`` is only the
  value at boot). On ArduPilot MAVSDK keeps the altitude itself, switches to GUIDED and
  sends it in param7 (above home).
* MAVSDK keeps streaming the last setpoint until offboard is stopped: the setpoint-age
  guard of the pymavlink link does not exist here (the service's own setpoint task and
  PX4's failsafe remain).
* Garbled packets are dropped inside MAVSDK, unseen: ``bad_packets`` stays 0.
* ``hold`` leaves offboard with ``Offboard.stop`` (PX4 then holds), else ``Action.hold``
  (ArduPilot always; MAVSDK 4 commands BRAKE there); ``return_to_launch`` stops PX4's
  offboard first, then ``Action.return_to_launch`` (AUTO.RTL; ArduCopter RTL).
* No MAVLink 2 signing: the settings refuse a signing key with this backend.
* PX4 and ArduPilot are flown (``System.autopilot_type()``; conventions in
  ``domain/autopilot_conventions.py``), anything else fails ``connect``. MAVSDK speaks
  ArduPilot's modes itself (Offboard = GUIDED, Hold = LOITER); at ``connect`` its Param
  plugin checks the GCS failsafe (``gcs_failsafe.py``: ``connect`` fails if it would not
  catch the tracker's death), and before arming or the first setpoint it sets and
  confirms GUID_OPTIONS bit 3, and reads ATC_ANGLE_BOOST, or the vehicle is not flown
  (``thrust_convention.py``). MAVSDK reports BRAKE
  and LOITER alike (``"LOITER|BRAKE"``) and GUIDED_NOGPS as ``"UNKNOWN"`` (leaving GUIDED
  for it counts as a loss of command, the safe side).
* Command authority as in the pymavlink link (``domain/command_authority.py``): when the
  vehicle leaves OFFBOARD or disarms without our asking, ``send_attitude``, ``hold``,
  ``land`` and ``return_to_launch`` raise ``CommandLostError`` and nothing more is sent
  by us; our own hand-back lets go of command before it is sent (``stand_down``).
  MAVSDK's own 20 Hz re-send of the last setpoint cannot be stopped with
  ``Offboard.stop`` (that commands HOLD, taking command back), and MAVSDK would go on
  with it a few HEARTBEATs after the vehicle left OFFBOARD (after a disarm in OFFBOARD,
  until it is destroyed); so the link removes its MAVSDK connection at once
  (``remove_connection``): nothing more leaves, and the service, stopping with
  COMMAND_LOST, commands nothing anyway.

Bounded: every MAVSDK request runs with a timeout (a LinkError) and is followed to its
end (``requests.py``), and ``close`` never destroys MAVSDK under a request still running
in its worker thread (that request would never return, nor the loop's shutdown). An opening
that outlives ``connect`` is awaited again by a retry, never doubled, and close removes it.

Addresses: one parse (``domain.link_address``) translated to MAVSDK's URLs
(:func:`mavsdk_url`): ``udpin:``/``udp:`` -> ``udpin://``, ``udpout:`` -> ``udpout://``,
``tcp:`` -> ``tcpout://``, ``tcpin:`` -> ``tcpin://``, serial -> ``serial://DEV:BAUD``
(MAVSDK 4 speaks all of them). Timeouts are wall-clock seconds.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Any, TypeVar

from mavsdk.asyncio import Autopilot, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from gcs_tracker.errors import CommandLostError, InputError, LinkError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait
from gcs_tracker.service.adapters.aio.link_signal import (
    ChangeSignal,
    deadline_after,
    time_left,
    until_closed,
)
from gcs_tracker.service.adapters.mavsdk.config import MavsdkLinkConfig
from gcs_tracker.service.adapters.mavsdk.gcs_failsafe import FailsafeGate
from gcs_tracker.service.adapters.mavsdk.gimbal import MavsdkGimbal
from gcs_tracker.service.adapters.mavsdk.requests import UNDESTROYED, MavsdkRequests
from gcs_tracker.service.adapters.mavsdk.telemetry_state import (
    COPTER_HOLD,
    MavsdkTelemetry,
    consume,
)
from gcs_tracker.service.adapters.mavsdk.thrust_convention import NOT_READY, prepare_with_plugin
from gcs_tracker.service.domain.autopilot_conventions import (
    ARDUPILOT,
    PX4,
    AutopilotConventions,
)
from gcs_tracker.service.domain.command_authority import CommandAuthority
from gcs_tracker.service.domain.link_address import (
    LinkAddress,
    SerialAddress,
    parse_link_address,
)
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
T = TypeVar("T")
__all__ = ["MavsdkLink", "MavsdkLinkConfig", "mavsdk_url"]


def mavsdk_url(address: LinkAddress) -> str:
    """Our parsed address -> MAVSDK's connection URL (the same meaning, MAVSDK's spelling).

    >>> mavsdk_url(parse_link_address("udpin:127.0.0.1:14540"))
    'udpin://127.0.0.1:14540'
    >>> mavsdk_url(parse_link_address("tcp:127.0.0.1:5760"))
    'tcpout://127.0.0.1:5760'
    >>> mavsdk_url(parse_link_address("/dev/ttyAMA0:921600"))
    'serial:///dev/ttyAMA0:921600'
    """
    if isinstance(address, SerialAddress):
        return f"serial://{address.device}:{address.baud}"
    host = f"[{address.host}]" if ":" in address.host else address.host
    scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}
    return f"{scheme[address.kind]}://{host}:{address.port}"


class MavsdkLink(ClosingContext):
    """:class:`ports.VehicleLink` over MAVSDK (see module doc)."""

    def __init__(self, address: str | LinkAddress, config: MavsdkLinkConfig | None = None):
        self.address = address if isinstance(address, LinkAddress) else parse_link_address(address)
        self.config = config or MavsdkLinkConfig()
        self._mavsdk: Any = None
        self._telemetry: Any = None
        self._action: Any = None
        self._offboard: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = self._closing = False
        self._n = LinkCounters()
        self._tm = MavsdkTelemetry(self._on_vehicle_state)  # the updates folded together
        self._changes = ChangeSignal(lambda: self._closed)  # notified after every update
        self._streaming = False
        self._requests = MavsdkRequests(self._count)  # every MAVSDK request, to its end
        self._call = self._requests.call
        self._in_flight = self._requests.in_flight
        self._refusal: str | None = None  # why this autopilot is not flown
        self._authority = CommandAuthority(self._on_command_lost, PX4.control_modes)
        self.conventions: AutopilotConventions = PX4
        self._system: Any = None  # for the Param plugin, made only while it is needed
        self._thrust_ready = self._angle_boost = False  # ArduCopter: thrust as thrust, boosted
        self._failsafe = FailsafeGate(self._call, self._in_flight, self.config)  # ArduCopter
        self._connection: Any = None  # MAVSDK's handle of the one connection
        self._adding: asyncio.Future[Any] | None = None  # add_any_connection, while it runs
        self._url = mavsdk_url(self.address)
        ours = (self.config.source_system, self.config.source_component)
        self.gimbal = MavsdkGimbal(self._call, self._changes, ours)  # ports.GimbalControl

    # ------------------------------------------------------------------ lifecycle

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        if self._closed:
            raise LinkError("connect: the link is closed")
        if self._mavsdk is None:
            c = self.config
            cfg = Configuration.create_manual(c.source_system, c.source_component, True)
            self._mavsdk = Mavsdk(cfg)
        deadline = deadline_after(timeout_s)
        if self._connection is None:
            if self._adding is None:  # one opening at a time: a retry awaits the pending one
                adding = asyncio.ensure_future(self._mavsdk.add_any_connection(self._url))
                adding.add_done_callback(self._on_added)
                self._adding = adding
            pending = self._adding
            what = f"connect: MAVSDK cannot open {self.address}"
            await self._call(what, lambda: pending, timeout_s, command=False)
        system = await self._mavsdk.first_autopilot(timeout_s=max(time_left(deadline), 0.0))
        if system is None:
            raise LinkError(
                f"connect: no HEARTBEAT from an autopilot at {self.address} in {timeout_s} s"
            )
        kind = await self._call(
            "connect: autopilot type", system.autopilot_type, time_left(deadline), command=False
        )
        known = {Autopilot.PX4: PX4, Autopilot.ARDUPILOT: ARDUPILOT}
        if kind not in known:
            self._refusal = (
                f"the autopilot is {getattr(kind, 'name', kind)}, not PX4 or ArduPilot: only "
                "their modes and commands are implemented, so it is neither armed nor commanded"
            )
            raise LinkError(f"connect: {self._refusal}")
        self.conventions = conv = known[kind]
        self._tm.autopilot = conv.name
        self._authority.use(conv.control_modes)
        self._thrust_ready = conv.thrust_option is None
        self._failsafe.ok = not conv.gcs_failsafe_check  # PX4: its own failsafe covers us
        self._system = system
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self.gimbal.attach(system)  # gimbal.py: MAVSDK's Gimbal plugin
        t = self._telemetry
        for name, gen, handler in (
            ("attitude", t.subscribe_attitude_euler, self._tm.on_attitude),
            ("pos-vel", t.subscribe_position_velocity_ned, self._tm.on_position_velocity),
            ("position", t.subscribe_position, self._tm.on_position),
            ("home", t.subscribe_home, self._tm.on_home),
            ("armed", t.subscribe_armed, self._tm.on_armed),
            ("mode", t.subscribe_flight_mode, self._tm.on_mode),
            ("battery", t.subscribe_battery, self._tm.on_battery),
        ):
            feed = self._consume(gen, handler)
            self._tasks.append(asyncio.create_task(feed, name=f"mavsdk-{name}"))
        await self._failsafe.check(self._plugin(system), conv, deadline_after(timeout_s))

    async def close(self) -> None:
        """Stop the subscriptions and destroy MAVSDK. Idempotent, and bounded.

        MAVSDK is never destroyed under a request still running in its worker thread
        (``requests.py``: grace, the connection removed, drain); if one still runs after
        that, it is logged and its MAVSDK kept, undestroyed and without a connection.
        """
        if self._closed:
            return
        c, self._closing = self.config, True
        drained = await self._requests.drain(
            self._mavsdk, lambda: self._connection, c.close_grace_s, c.close_drain_s
        )
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            await cancel_and_wait(task)
        await self.gimbal.detach()
        if self._mavsdk is not None and drained:
            self._mavsdk.destroy()
        elif self._mavsdk is not None:
            log.error("MAVSDK requests still running at close: MAVSDK kept, undestroyed")
            UNDESTROYED.append(self._mavsdk)
        self._changes.notify()

    # ------------------------------------------------------------------ telemetry

    def latest_telemetry(self) -> VehicleTelemetry | None:
        return self._tm.snapshot

    async def next_telemetry(self, timeout_s: float = TELEMETRY_TIMEOUT_S) -> VehicleTelemetry:
        seq = self._tm.seq
        await self._changes.wait_until(
            lambda: self._tm.seq != seq, timeout_s, lambda: "telemetry: nothing new"
        )
        assert self._tm.snapshot is not None
        return self._tm.snapshot

    def telemetry(self) -> AsyncIterator[VehicleTelemetry]:
        """Each new snapshot; a slow consumer skips to the newest. Ends when closed."""
        return until_closed(self.next_telemetry, lambda: self._closed)

    def counters(self) -> LinkCounters:
        return self._n

    def round_trip_s(self) -> float | None:
        return None  # MAVSDK does not expose its TIMESYNC round trip

    # ------------------------------------------------------------------ commands

    async def arm(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        deadline = deadline_after(timeout_s)
        await self._prepare_thrust(deadline)
        await self._call("arm", self._plugin(self._action).arm, timeout_s)
        await self._changes.wait_until(
            lambda: self._tm.armed, time_left(deadline), lambda: "arm: not armed"
        )

    async def takeoff(self, alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> None:
        check_takeoff_altitude(alt_m)
        deadline = deadline_after(timeout_s)
        action = self._plugin(self._action)
        await self._call(
            "takeoff altitude",
            lambda: action.set_takeoff_altitude(float(alt_m)),
            timeout_s,
        )
        await self._call(f"takeoff to {alt_m:.1f} m", action.takeoff, time_left(deadline))
        cfg = self.config
        tol_m = takeoff_tolerance_m(alt_m, cfg.takeoff_tolerance_m, cfg.takeoff_tolerance_frac)
        await self._changes.wait_until(
            lambda: self._tm.snapshot is not None and self._tm.snapshot.height_m >= alt_m - tol_m,
            time_left(deadline),
            lambda: f"takeoff: {alt_m:.1f} m not reached in {timeout_s} s",
        )

    async def start_attitude_control(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        thrust01: float = 0.5,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> None:
        deadline = deadline_after(timeout_s)
        await self._prepare_thrust(deadline)  # before the first setpoint (already airborne)
        await self.send_attitude(roll_rad, pitch_rad, thrust01)
        await asyncio.sleep(self.config.prestream_s / self.config.speed)  # PX4 wants a stream
        await self.set_mode_attitude_control(time_left(deadline))

    async def set_mode_attitude_control(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        if not self._streaming:
            raise LinkError("OFFBOARD: no setpoint stream (send_attitude first)")
        deadline = deadline_after(timeout_s)
        conv = self.conventions
        what = f"switch to {conv.control_mode}"
        await self._call(what, self._plugin(self._offboard).start, timeout_s)
        await self._wait_mode(conv.control_mode, deadline)
        self._authority.taken(self._tm.armed, self._tm.mode)

    @property
    def command_lost(self) -> str | None:
        """Why the vehicle left our control after we took it (None while it has not)."""
        return self._authority.lost

    def _on_vehicle_state(self, published: bool) -> None:
        """After each update: count a new snapshot, check who has command."""
        if published:
            self._count(telemetry_updates=1)
        self._authority.check(self._tm.armed, self._tm.mode)

    def _on_added(self, adding: asyncio.Future[Any]) -> None:
        """The connection's opening ended (maybe after connect timed out): keep its handle
        for close to remove; one that ends once close has begun is removed at once."""
        self._adding = None
        if adding.cancelled() or adding.exception() is not None:
            return
        self._connection = adding.result()
        if self._closing:
            self._requests.cut_connection(self._mavsdk, self._connection, self.config.close_drain_s)

    def _on_command_lost(self, reason: str) -> None:
        log.warning("command lost (%s): no more setpoints; not taking command back", reason)
        if self._connection is not None and self._mavsdk is not None:
            self._requests.cut_connection(self._mavsdk, self._connection, self.config.close_drain_s)

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        try:
            check_attitude_setpoint(roll_rad, pitch_rad, thrust01)
        except InputError:
            self._count(setpoints_rejected=1)
            raise
        if self._authority.lost is not None:
            raise CommandLostError(self._authority.lost)
        if not self._thrust_ready:
            raise LinkError(NOT_READY)
        thrust = self.conventions.sent_thrust(thrust01, roll_rad, pitch_rad, self._angle_boost)
        sp = Attitude(math.degrees(roll_rad), math.degrees(pitch_rad), 0.0, float(thrust))
        # counted at hand-over and never taken back: the shielded call runs on when our
        # wait is cancelled, and a call that fails is counted again in commands_failed
        self._count(setpoints_sent=1)
        await self._call(
            "send_attitude", lambda: self._plugin(self._offboard).set_attitude(sp), 1.0,
            command=False,
        )  # fmt: skip
        self._streaming = True

    async def hold(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._authority.stand_down()  # ours from here (CommandLostError once lost)
        deadline = deadline_after(timeout_s)
        conv = self.conventions
        if conv.prestream and self._streaming and self._tm.mode == conv.control_mode:
            what = f"stop {conv.control_mode} (hold)"
            await self._call(what, self._plugin(self._offboard).stop, timeout_s)
        else:
            await self._call("hold", self._plugin(self._action).hold, timeout_s)
        self._streaming = False
        await self._wait_mode(COPTER_HOLD if conv is ARDUPILOT else conv.hold_mode, deadline)

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._authority.stand_down()  # ours from here (CommandLostError once lost)
        deadline = deadline_after(timeout_s)
        await self._call("land", self._plugin(self._action).land, timeout_s)
        await self._wait_mode(self.conventions.land_mode, deadline)

    async def return_to_launch(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._authority.stand_down()  # ours from here (CommandLostError once lost)
        deadline = deadline_after(timeout_s)
        conv = self.conventions
        if conv.prestream and self._streaming and self._tm.mode == conv.control_mode:
            what = f"stop {conv.control_mode} (return)"  # ends MAVSDK's setpoint thread
            await self._call(what, self._plugin(self._offboard).stop, timeout_s)
            self._streaming = False
        rtl = self._plugin(self._action).return_to_launch
        await self._call("return to launch", rtl, time_left(deadline))
        await self._wait_mode(conv.rtl_mode, deadline)

    # ------------------------------------------------------------------ internals

    async def _prepare_thrust(self, deadline: float) -> None:
        """ArduCopter: GCS failsafe, GUID_OPTIONS bit 3 confirmed, ATC_ANGLE_BOOST; or refuse."""
        await self._failsafe.check(self._plugin(self._system), self.conventions, deadline)
        if not self._thrust_ready:  # a Param plugin only for this (a PX4 vehicle never gets one)
            self._angle_boost = await prepare_with_plugin(
                self._call, self._plugin(self._system), self._in_flight, self.conventions, deadline
            )
            self._thrust_ready = True

    def _plugin(self, plugin: Any) -> Any:
        if self._refusal is not None:
            raise LinkError(self._refusal)
        if plugin is None or self._closed:
            raise LinkError("not connected to an autopilot" if not self._closed else "link closed")
        return plugin

    async def _wait_mode(self, mode: str, deadline: float) -> None:
        await self._changes.wait_until(
            lambda: self._tm.mode == mode,
            time_left(deadline),
            lambda: f"switch to {mode}: accepted but the vehicle reports {self._tm.mode}",
        )

    def _consume(self, subscribe: Any, on: Callable[[Any], None]) -> Coroutine[Any, Any, None]:
        return consume(subscribe, on, lambda: self._count(bad_packets=1), self._changes.notify)

    def _count(self, **increments: int) -> None:
        self._n = self._n.plus(**increments)
