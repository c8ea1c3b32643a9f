"""The vehicle link over MAVSDK 4 (the native binding, ``mavsdk.asyncio``): a second backend.

Same port as :mod:`mavlink_link`, with MAVSDK doing the MAVLink: ``Mavsdk`` with a
ground-station configuration, ``add_any_connection`` and ``first_autopilot``; then the
per-system plugins ``TelemetryAsync`` (attitude, position/velocity NED, global position,
home, armed, flight mode, battery), ``ActionAsync`` (arm, takeoff, hold, land) and
``OffboardAsync`` (attitude setpoints; MAVSDK re-sends the latest at 20 Hz itself).

Differences from the pymavlink link, by MAVSDK's design:

* ``takeoff`` sets the PX4 parameter MIS_TAKEOFF_ALT (``set_takeoff_altitude``: PARAM_SET
  as REAL32, confirmed by the PARAM_VALUE echo), then sends MAV_CMD_NAV_TAKEOFF with a NaN
  altitude; so the vehicle must implement the parameter protocol and, as PX4 does, climb
  to the parameter's current value (sim-vehicle does; its ``--takeoff-alt`` is only the
  value at boot).
* MAVSDK keeps streaming the last setpoint until offboard is stopped: the setpoint-age
  guard of the pymavlink link does not exist here (the service's own setpoint task and
  PX4's failsafe remain).
* Garbled packets are dropped inside MAVSDK, unseen: ``bad_packets`` stays 0.
* ``hold`` leaves offboard with ``Offboard.stop`` (PX4 then holds), else ``Action.hold``.

Addresses: ``udp:H:P``/``udpout:H:P`` become MAVSDK's ``udpout://H:P`` and
``udpin:H:P`` its ``udpin://H:P``. Timeouts are wall-clock seconds.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import ConfigError, InputError, LinkError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait
from gcs_tracker.service.adapters.aio.link_signal import (
    ChangeSignal,
    deadline_after,
    time_left,
    until_closed,
)
from gcs_tracker.service.ports import (
    COMMAND_TIMEOUT_S,
    CONNECT_TIMEOUT_S,
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    TAKEOFF_TIMEOUT_S,
    TAKEOFF_TOLERANCE_FRAC,
    TAKEOFF_TOLERANCE_M,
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
T = TypeVar("T")

# MAVSDK's FlightMode names -> PX4's mode names (as mavlink_link reports them).
_MODE_NAMES = {
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "FOLLOW_ME": "AUTO.FOLLOW_TARGET",
}


def px4_mode_from_mavsdk(mode_name: str) -> str:
    """``FlightMode.HOLD.name`` -> ``"AUTO.LOITER"``; unchanged for OFFBOARD, POSCTL, ..."""
    return _MODE_NAMES.get(mode_name, mode_name)


def mavsdk_url(address: LinkAddress) -> str:
    """Our address -> MAVSDK's connection URL (``udpout://H:P`` or ``udpin://H:P``)."""
    return f"udp{address.direction}://{address.host}:{address.port}"


@dataclass(frozen=True)
class MavsdkLinkConfig:
    """Timing in vehicle seconds, divided by ``speed`` for a faster-than-real-time vehicle."""

    speed: float = 1.0
    prestream_s: float = 1.0
    takeoff_tolerance_m: float = TAKEOFF_TOLERANCE_M
    takeoff_tolerance_frac: float = TAKEOFF_TOLERANCE_FRAC

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ConfigError(f"link speed must be finite and > 0, got {self.speed!r}")
        if not (math.isfinite(self.prestream_s) and self.prestream_s > 0.0):
            raise ConfigError("MavsdkLinkConfig.prestream_s must be finite and > 0")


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
        self._closed = False
        self._n = LinkCounters()
        self._att: tuple[float, float, float, float] | None = None  # t_s, roll, pitch, yaw
        self._pv: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        self._gpos: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self._home: GeoOrigin | None = None
        self._armed = False
        self._mode = "UNKNOWN"
        self._battery_frac = math.nan
        self._snapshot: VehicleTelemetry | None = None
        self._seq = 0
        self._changes = ChangeSignal(lambda: self._closed)  # notified after every update
        self._streaming = False
        self._in_flight: set[asyncio.Future[Any]] = set()

    # ------------------------------------------------------------------ lifecycle

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        if self._closed:
            raise LinkError("connect: the link is closed")
        if self._mavsdk is None:
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            self._mavsdk = Mavsdk(cfg)
            try:
                await self._mavsdk.add_any_connection(mavsdk_url(self.address))
            except Exception as exc:  # MavsdkConnectionError and whatever the C side raises
                raise LinkError(f"connect: MAVSDK cannot open {self.address}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise LinkError(
                f"connect: no HEARTBEAT from an autopilot at {self.address} in {timeout_s} s"
            )
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        t = self._telemetry
        for name, gen, handler in (
            ("attitude", t.subscribe_attitude_euler, self._on_attitude),
            ("pos-vel", t.subscribe_position_velocity_ned, self._on_position_velocity),
            ("position", t.subscribe_position, self._on_position),
            ("home", t.subscribe_home, self._on_home),
            ("armed", t.subscribe_armed, self._on_armed),
            ("mode", t.subscribe_flight_mode, self._on_mode),
            ("battery", t.subscribe_battery, self._on_battery),
        ):
            self._tasks.append(
                asyncio.create_task(self._consume(gen, handler), name=f"mavsdk-{name}")
            )

    async def close(self) -> None:
        """Stop the subscriptions and destroy MAVSDK. Idempotent.

        Requests still running (a command MAVSDK is retrying) get up to 5 s to end first:
        destroying MAVSDK under them is unsafe, and it would leave the vehicle mid-command.
        """
        if self._closed:
            return
        if self._in_flight:
            await asyncio.wait(set(self._in_flight), timeout=5.0)
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            await cancel_and_wait(task)
        if self._mavsdk is not None:
            self._mavsdk.destroy()
        self._changes.notify()

    # ------------------------------------------------------------------ telemetry

    def latest_telemetry(self) -> VehicleTelemetry | None:
        return self._snapshot

    async def next_telemetry(self, timeout_s: float = TELEMETRY_TIMEOUT_S) -> VehicleTelemetry:
        seq = self._seq
        await self._changes.wait_until(
            lambda: self._seq != seq, timeout_s, lambda: "telemetry: nothing new"
        )
        assert self._snapshot is not None
        return self._snapshot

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
        await self._call("arm", self._plugin(self._action).arm, timeout_s)
        await self._changes.wait_until(
            lambda: self._armed, time_left(deadline), lambda: "arm: not armed"
        )

    async def takeoff(self, alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> None:
        check_takeoff_altitude(alt_m)
        deadline = deadline_after(timeout_s)
        action = self._plugin(self._action)
        await self._call(
            "takeoff altitude (MIS_TAKEOFF_ALT)",
            lambda: action.set_takeoff_altitude(float(alt_m)),
            timeout_s,
        )
        await self._call(f"takeoff to {alt_m:.1f} m", action.takeoff, time_left(deadline))
        cfg = self.config
        tol_m = takeoff_tolerance_m(alt_m, cfg.takeoff_tolerance_m, cfg.takeoff_tolerance_frac)
        await self._changes.wait_until(
            lambda: self._snapshot is not None and self._snapshot.height_m >= alt_m - tol_m,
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
        await self.send_attitude(roll_rad, pitch_rad, thrust01)
        await asyncio.sleep(self.config.prestream_s / self.config.speed)  # PX4 wants a stream
        await self.set_mode_attitude_control(time_left(deadline))

    async def set_mode_attitude_control(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        if not self._streaming:
            raise LinkError("OFFBOARD: no setpoint stream (send_attitude first)")
        deadline = deadline_after(timeout_s)
        await self._call("switch to OFFBOARD", self._plugin(self._offboard).start, timeout_s)
        await self._wait_mode(MODE_OFFBOARD, deadline)

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        try:
            check_attitude_setpoint(roll_rad, pitch_rad, thrust01)
        except InputError:
            self._count(setpoints_rejected=1)
            raise
        sp = Attitude(math.degrees(roll_rad), math.degrees(pitch_rad), 0.0, float(thrust01))
        await self._call(
            "send_attitude",
            lambda: self._plugin(self._offboard).set_attitude(sp),
            1.0,
            command=False,
        )
        self._streaming = True
        self._count(setpoints_sent=1)

    async def hold(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        deadline = deadline_after(timeout_s)
        if self._streaming and self._mode == MODE_OFFBOARD:
            await self._call("stop OFFBOARD (hold)", self._plugin(self._offboard).stop, timeout_s)
        else:
            await self._call("hold", self._plugin(self._action).hold, timeout_s)
        self._streaming = False
        await self._wait_mode(MODE_HOLD, deadline)

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        deadline = deadline_after(timeout_s)
        await self._call("land", self._plugin(self._action).land, timeout_s)
        await self._wait_mode(MODE_LAND, deadline)

    # ------------------------------------------------------------------ internals

    def _plugin(self, plugin: Any) -> Any:
        if plugin is None or self._closed:
            raise LinkError("not connected to an autopilot" if not self._closed else "link closed")
        return plugin

    async def _call(
        self,
        what: str,
        fn: Callable[[], Awaitable[T]],
        timeout_s: float,
        *,
        command: bool = True,
    ) -> T:
        """Run one MAVSDK request with a timeout. The request itself runs on in a worker
        thread after a timeout (it cannot be interrupted), so it is kept in ``_in_flight``
        for ``close`` to wait for before MAVSDK is destroyed under it. ``command=False``
        (a setpoint) is not counted in ``commands_sent``."""
        if command:
            self._count(commands_sent=1)
        task: asyncio.Future[T] = asyncio.ensure_future(fn())
        self._in_flight.add(task)
        task.add_done_callback(self._in_flight.discard)
        try:
            return await asyncio.wait_for(asyncio.shield(task), max(timeout_s, 0.0))
        except TimeoutError as exc:
            self._count(commands_failed=1)
            raise LinkError(f"{what}: timed out after {timeout_s:.1f} s") from exc
        except MavsdkError as exc:
            self._count(commands_failed=1)
            raise LinkError(f"{what}: refused, {exc}") from exc

    async def _wait_mode(self, mode: str, deadline: float) -> None:
        await self._changes.wait_until(
            lambda: self._mode == mode,
            time_left(deadline),
            lambda: f"switch to {mode}: accepted but the vehicle reports {self._mode}",
        )

    async def _consume(
        self, subscribe: Callable[[], AsyncIterator[Any]], on: Callable[[Any], None]
    ) -> None:
        try:
            async for item in subscribe():
                try:
                    on(item)
                except (InputError, ValueError, TypeError, AttributeError) as exc:
                    self._count(bad_packets=1)
                    log.debug("MAVSDK update skipped: %s", exc)
                self._changes.notify()
        except MavsdkError as exc:  # a subscription died: say so, the others go on
            log.error("MAVSDK subscription %s ended: %s", getattr(subscribe, "__name__", "?"), exc)

    def _on_attitude(self, e: Any) -> None:
        vals = (math.radians(e.roll_deg), math.radians(e.pitch_deg), math.radians(e.yaw_deg))
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"attitude not finite: {vals}")
        self._att = (e.timestamp_us * 1e-6, *vals)
        self._publish()

    def _on_position_velocity(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        pos = (float(p.north_m), float(p.east_m), float(p.down_m))
        vel = (float(v.north_m_s), float(v.east_m_s), float(v.down_m_s))
        if not all(math.isfinite(x) for x in (*pos, *vel)):
            raise InputError(f"position/velocity not finite: {pos}, {vel}")
        self._pv = (pos, vel)
        self._publish()

    def _on_position(self, p: Any) -> None:
        lat, lon = float(p.latitude_deg), float(p.longitude_deg)
        rel = float(p.relative_altitude_m)
        # checked before it is kept (NaN: unknown, as VehicleTelemetry allows): a stored
        # bad position would make every later snapshot fail
        ok_lat = math.isnan(lat) or -90.0 <= lat <= 90.0
        ok_lon = math.isnan(lon) or -180.0 <= lon <= 180.0
        if not (ok_lat and ok_lon and not math.isinf(rel)):
            raise InputError(f"position out of range: lat {lat}, lon {lon}, relative alt {rel}")
        self._gpos = (lat, lon, rel)
        self._publish()

    def _on_home(self, h: Any) -> None:
        self._home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)

    def _on_armed(self, armed: Any) -> None:
        self._armed = bool(armed)
        self._publish()

    def _on_mode(self, mode: Any) -> None:
        self._mode = px4_mode_from_mavsdk(mode.name)
        self._publish()

    def _on_battery(self, b: Any) -> None:
        pct = float(b.remaining_percent)
        self._battery_frac = pct / 100.0 if math.isfinite(pct) and 0 <= pct <= 100 else math.nan

    def _publish(self) -> None:
        if self._att is None or self._pv is None:
            return
        lat, lon, rel = self._gpos
        self._snapshot = VehicleTelemetry(
            t_s=self._att[0],
            pos_ned_m=self._pv[0],
            vel_ned_m_s=self._pv[1],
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
        self._seq += 1
        self._count(telemetry_updates=1)

    def _count(self, **increments: int) -> None:
        self._n = self._n.plus(**increments)
