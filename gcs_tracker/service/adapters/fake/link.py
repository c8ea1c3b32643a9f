"""An in-memory :class:`ports.VehicleLink` for unit tests of the service: no sockets.

The fake is a small PX4-like vehicle: modes AUTO.LOITER (hold), AUTO.TAKEOFF, OFFBOARD,
AUTO.LAND, arming, and a simple first-order response in OFFBOARD (MAVLink conventions,
NED; the linear model of docs/MODEL.md with accelerations in m/s^2)::

    roll'  = (roll_c  - roll)  / tau_att         pitch' = (pitch_c - pitch) / tau_att
    T'     = (T_c - T) / tau_T,  T = 2 thrust01 - 1 (thrust-to-weight 2: 0.5 hovers)
    v_n'   = -g pitch - c_d v_n                  v_e'   =  g roll  - c_d v_e
    v_d'   = -g T     - c_dz v_d

Attitude and thrust use the exact first-order update over a step; the velocities and
positions the semi-implicit Euler update. In AUTO.LOITER the velocity decays with
``hold_tau_s``; AUTO.TAKEOFF climbs at ``climb_speed_m_s`` then switches to AUTO.LOITER;
AUTO.LAND descends at ``land_speed_m_s``, touches down and disarms. OFFBOARD without a
setpoint for ``offboard_loss_s`` (vehicle time) falls back to AUTO.LOITER, like PX4.

Time: with ``speed=None`` the vehicle advances only when told: :meth:`step`, one
``dt_s`` per :meth:`next_telemetry` call, and as needed inside ``takeoff``; tests are
deterministic and instant, and :meth:`telemetry` yields exactly the stepped snapshots.
With a number, a background task steps it every ``dt_s / speed`` wall seconds, like a
real link.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import ConfigError, InputError, LinkError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait
from gcs_tracker.service.adapters.aio.link_signal import ChangeSignal
from gcs_tracker.service.ports import (
    COMMAND_TIMEOUT_S,
    CONNECT_TIMEOUT_S,
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    MODE_RTL,
    MODE_TAKEOFF,
    TAKEOFF_TIMEOUT_S,
    TELEMETRY_TIMEOUT_S,
    ClosingContext,
    LinkCounters,
    VehicleTelemetry,
    check_attitude_setpoint,
    check_takeoff_altitude,
    takeoff_tolerance_m,
)

G_M_S2 = 9.80665


@dataclass(frozen=True)
class FakeVehicleParams:
    """The fake vehicle's response (vehicle seconds, SI units)."""

    dt_s: float = 0.05
    attitude_tau_s: float = 0.2  # tau_phi = 5 1/s (docs/MODEL.md)
    thrust_tau_s: float = 0.5  # tau_T = 2 1/s
    drag_1_s: float = G_M_S2 * math.tan(math.radians(45.0)) / 22.0  # c_d' (eq. 3.2, in SI)
    drag_z_1_s: float = 1.0
    hold_tau_s: float = 1.0
    climb_speed_m_s: float = 3.0
    land_speed_m_s: float = 1.0
    offboard_loss_s: float = 1.0  # PX4 COM_OF_LOSS_T
    home: GeoOrigin = field(default_factory=lambda: GeoOrigin(47.397742, 8.545594, 488.0))

    def __post_init__(self) -> None:
        for name in ("dt_s", "attitude_tau_s", "thrust_tau_s", "hold_tau_s", "offboard_loss_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"FakeVehicleParams.{name} must be finite and > 0, got {v!r}")


@dataclass(frozen=True)
class FakeLinkFaults:
    """Failures to inject: which steps the vehicle refuses, silence, no heartbeat."""

    no_heartbeat: bool = False
    refuse: frozenset[str] = frozenset()  # of "arm", "takeoff", "offboard", "hold", "land"
    telemetry_stops_after_s: float | None = None  # vehicle time


class FakeLink(ClosingContext):
    """:class:`ports.VehicleLink` in memory (see module doc).

    Parameters
    ----------
    params : FakeVehicleParams, optional
    faults : FakeLinkFaults, optional
    speed : float or None
        None: step on demand (deterministic); a number: step in the background at
        ``speed`` times real time.
    """

    def __init__(
        self,
        params: FakeVehicleParams | None = None,
        faults: FakeLinkFaults | None = None,
        speed: float | None = None,
    ) -> None:
        if speed is not None and not (math.isfinite(speed) and speed > 0.0):
            raise ConfigError(f"FakeLink speed must be None or > 0, got {speed!r}")
        self.params = params or FakeVehicleParams()
        self.faults = faults or FakeLinkFaults()
        self.speed = speed
        self.t_s = 0.0
        self.pos_ned_m = [0.0, 0.0, 0.0]
        self.vel_ned_m_s = [0.0, 0.0, 0.0]
        self.roll_rad = self.pitch_rad = 0.0
        self.thrust = 0.0  # paper T: 0 hovers
        self.armed = False
        self.mode = MODE_HOLD
        self._cmd = (0.0, 0.0, 0.5)
        self._cmd_t_s = -math.inf
        self._takeoff_alt_m = 0.0
        self._setpoints: list[tuple[float, float, float, float]] = []
        self._n = LinkCounters()
        self._connected = self._closed = False
        self._snapshot: VehicleTelemetry | None = None
        self._changes = ChangeSignal(lambda: self._closed)  # notified after every step
        self._stepper: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------ the port

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        if self._closed:
            raise LinkError("connect: the link is closed")
        if self.faults.no_heartbeat:
            await asyncio.sleep(min(timeout_s, 0.01))
            raise LinkError(f"connect: no HEARTBEAT from an autopilot in {timeout_s} s")
        self._connected = True
        self._snapshot = self._make_snapshot()
        if self.speed is not None and self._stepper is None:
            self._stepper = asyncio.create_task(self._step_loop(), name="fake-vehicle")

    async def close(self) -> None:
        self._closed = True
        if self._stepper is not None:
            await cancel_and_wait(self._stepper)
        self._changes.notify()

    def latest_telemetry(self) -> VehicleTelemetry | None:
        return self._snapshot

    async def next_telemetry(self, timeout_s: float = TELEMETRY_TIMEOUT_S) -> VehicleTelemetry:
        self._require_connected("telemetry")
        if self.speed is None:
            if not self._silent():
                self.step()
                return self._snapshot  # type: ignore[return-value]
            await asyncio.sleep(min(timeout_s, 0.01))
            raise LinkError(f"telemetry: nothing new in {timeout_s} s")
        snap = self._snapshot
        await self._wait(lambda: self._snapshot is not snap, timeout_s, "telemetry: nothing new")
        return self._snapshot  # type: ignore[return-value]

    async def telemetry(self) -> AsyncIterator[VehicleTelemetry]:
        """Each new snapshot. With ``speed=None`` it only waits for the test's ``step``
        calls (it never steps the vehicle itself, so it cannot run ahead). Ends on close."""
        while not self._closed:
            snap = self._snapshot
            await self._changes.changed()
            if self._closed:
                return
            if self._snapshot is not None and self._snapshot is not snap:
                yield self._snapshot

    def counters(self) -> LinkCounters:
        return self._n

    def round_trip_s(self) -> float | None:
        return None  # the fake has no link to time

    async def arm(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._command("arm")
        if self.mode == MODE_LAND:
            self._refuse("arm", "not in AUTO.LAND")
        self.armed = True

    async def takeoff(self, alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> None:
        check_takeoff_altitude(alt_m)
        self._command("takeoff")
        if not self.armed:
            self._refuse("takeoff", "MAV_RESULT_TEMPORARILY_REJECTED (disarmed)")
        self._takeoff_alt_m = alt_m
        self.mode = MODE_TAKEOFF
        tol_m = takeoff_tolerance_m(alt_m)
        await self._wait(
            lambda: -self.pos_ned_m[2] >= alt_m - tol_m and self.mode != MODE_TAKEOFF,
            timeout_s,
            "takeoff",
        )

    async def start_attitude_control(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        thrust01: float = 0.5,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> None:
        await self.send_attitude(roll_rad, pitch_rad, thrust01)
        await self.set_mode_attitude_control(timeout_s)

    async def set_mode_attitude_control(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._command("offboard")
        if self.t_s - self._cmd_t_s > self.params.offboard_loss_s:
            self._refuse("offboard", "no attitude setpoints streaming")
        self.mode = MODE_OFFBOARD

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        try:
            check_attitude_setpoint(roll_rad, pitch_rad, thrust01)
        except InputError:
            self._count(setpoints_rejected=1)
            raise
        self._require_connected("send_attitude")
        self._cmd, self._cmd_t_s = (roll_rad, pitch_rad, thrust01), self.t_s
        self._setpoints.append((self.t_s, roll_rad, pitch_rad, thrust01))
        self._count(setpoints_sent=1)

    async def hold(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._command("hold")
        self.mode = MODE_HOLD

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._command("land")
        self.mode = MODE_LAND

    async def return_to_launch(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self._command("return_to_launch")
        self.mode = MODE_RTL

    # ------------------------------------------------------------------ for tests

    @property
    def sent_setpoints(self) -> tuple[tuple[float, float, float, float], ...]:
        """Every accepted setpoint as (vehicle t_s, roll_rad, pitch_rad, thrust01)."""
        return tuple(self._setpoints)

    def step(self, n: int = 1) -> None:
        """Advance the vehicle by ``n`` steps of ``dt_s`` and publish a snapshot."""
        for _ in range(n):
            self._advance(self.params.dt_s)
        self._snapshot = self._make_snapshot()
        self._count(telemetry_updates=1)
        self._changes.notify()

    # ------------------------------------------------------------------ the vehicle

    def _advance(self, dt: float) -> None:
        p = self.params
        self.t_s += dt
        vel, pos = self.vel_ned_m_s, self.pos_ned_m
        if self.mode == MODE_OFFBOARD and self.t_s - self._cmd_t_s > p.offboard_loss_s:
            self.mode = MODE_HOLD  # PX4: setpoint loss failsafe
        roll_c, pitch_c, t_c = 0.0, 0.0, 0.0
        if self.mode == MODE_OFFBOARD and self.armed:
            roll_c, pitch_c, thrust01 = self._cmd
            t_c = 2.0 * thrust01 - 1.0
        a_att = math.exp(-dt / p.attitude_tau_s)
        self.roll_rad = roll_c + (self.roll_rad - roll_c) * a_att
        self.pitch_rad = pitch_c + (self.pitch_rad - pitch_c) * a_att
        self.thrust = t_c + (self.thrust - t_c) * math.exp(-dt / p.thrust_tau_s)
        if not self.armed:
            vel[:] = [0.0, 0.0, 0.0]
            return
        if self.mode == MODE_OFFBOARD:
            acc = (
                -G_M_S2 * self.pitch_rad - p.drag_1_s * vel[0],
                G_M_S2 * self.roll_rad - p.drag_1_s * vel[1],
                -G_M_S2 * self.thrust - p.drag_z_1_s * vel[2],
            )
            for i in range(3):
                vel[i] += acc[i] * dt
        elif self.mode == MODE_TAKEOFF:
            vel[:] = [0.0, 0.0, -p.climb_speed_m_s]
        elif self.mode == MODE_LAND:
            vel[:] = [0.0, 0.0, p.land_speed_m_s]
        else:  # hold: brake to a stop
            decay = math.exp(-dt / p.hold_tau_s)
            vel[:] = [v * decay for v in vel]
        for i in range(3):
            pos[i] += vel[i] * dt
        if self.mode == MODE_TAKEOFF and -pos[2] >= self._takeoff_alt_m:
            pos[2], vel[2] = -self._takeoff_alt_m, 0.0
            self.mode = MODE_HOLD
        if pos[2] >= 0.0:  # the ground
            pos[2] = 0.0
            vel[:] = [0.0, 0.0, 0.0]
            if self.mode == MODE_LAND:
                self.armed = False

    def _make_snapshot(self) -> VehicleTelemetry:
        n, e, d = self.pos_ned_m
        lat, lon, _ = enu_to_geodetic(self.params.home, [e, n, -d])
        return VehicleTelemetry(
            t_s=self.t_s,
            pos_ned_m=(n, e, d),
            vel_ned_m_s=(self.vel_ned_m_s[0], self.vel_ned_m_s[1], self.vel_ned_m_s[2]),
            roll_rad=self.roll_rad,
            pitch_rad=self.pitch_rad,
            yaw_rad=0.0,
            lat_deg=float(lat),
            lon_deg=float(lon),
            alt_m=-d,
            armed=self.armed,
            mode=self.mode,
            received_monotonic_s=time.monotonic(),
            home=self.params.home,
        )

    # ------------------------------------------------------------------ plumbing

    def _silent(self) -> bool:
        stop = self.faults.telemetry_stops_after_s
        return stop is not None and self.t_s >= stop

    async def _step_loop(self) -> None:
        assert self.speed is not None
        while True:
            await asyncio.sleep(self.params.dt_s / self.speed)
            if not self._silent():
                self.step()

    async def _wait(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        if self.speed is None:  # on demand: timeout_s counts vehicle seconds
            for _ in range(int(timeout_s / self.params.dt_s) + 1):
                if pred():
                    return
                if self._silent():
                    break
                self.step()
            if not pred():
                raise LinkError(f"{what}: not done in {timeout_s} s")
            return
        try:
            async with asyncio.timeout(timeout_s):
                while not pred():
                    if self._closed:
                        raise LinkError(f"{what}: the link was closed")
                    await self._changes.changed()
        except TimeoutError as exc:
            raise LinkError(f"{what}: not done in {timeout_s} s") from exc

    def _require_connected(self, what: str) -> None:
        if self._closed:
            raise LinkError(f"{what}: the link was closed")
        if not self._connected:
            raise LinkError(f"{what}: not connected to an autopilot")

    def _command(self, step: str) -> None:
        self._require_connected(step)
        self._count(commands_sent=1)
        if step in self.faults.refuse:
            self._refuse(step, "MAV_RESULT_DENIED (fault injected)")

    def _refuse(self, step: str, reason: str) -> None:
        self._count(commands_failed=1)
        raise LinkError(f"{step}: refused, {reason}")

    def _count(self, **increments: int) -> None:
        self._n = self._n.plus(**increments)
