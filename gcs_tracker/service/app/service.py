"""The real-time service: one ``asyncio.TaskGroup`` of named tasks.

Tasks (all in one group, so one failure stops them all and nothing is left running):

``mqtt-intake``
    raw MQTT messages parsed and gated (:class:`intake.FixIntake`: GPS-time order,
    staleness on the scaled clock) into ``Tracker.add_fix``; stale targets leave the
    framing (``mark_stale``), dropped ones are forgotten (``drop``), both logged.
``telemetry``
    the vehicle's telemetry into the latest :class:`VehicleTelemetry`; a silence longer
    than ``telemetry_timeout_s`` stops the service (exit code ``TELEMETRY_LOST``). While
    our commands are flown (OFFBOARD) it updates the hover-thrust estimate
    (:mod:`service.hover_thrust`), with which ``control`` maps T to thrust01.
``vehicle``
    the handshake (HEARTBEAT, arm, take off to the start altitude, stream setpoints,
    switch to attitude control), then nothing: the control loop flies. The companion
    HEARTBEAT at 1 Hz is sent by the link itself from ``connect`` on (ports.py).
``control``
    ``Tracker.step`` at the MPC rate (10 Hz) with the latest telemetry converted to the
    paper frame by :mod:`gcs_tracker.frames`; it also steps at once on a new fix so that a
    fix reaches the vehicle without waiting for the next tick.
``setpoints``
    SET_ATTITUDE_TARGET at a steady rate (20-50 Hz) from the latest command, on a
    deadline grid (``t0 + k / rate``, never drifting); a fresh command is sent at once.
``status``
    the status document (targets, stale/dropped/rejected ones with reasons, desired and
    actual altitude, predicted in-frame share, counters) to a :class:`StatusSink`.
``supervisor``
    waits for a stop request (signal, lost telemetry, duration) and ends the group.

After the group ends the vehicle is left hovering (AUTO.LOITER) or landing: the stop
command is sent only after every task has finished, so never in the middle of a command.
All durations are in the scaled clock (``--speed``): every peer runs the same clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from gcs_tracker import frames
from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.core.tracker import VehicleObservation
from gcs_tracker.errors import BrokerError, InputError, LinkError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.domain.control_grid import ControlGrid
from gcs_tracker.service.domain.fix_gate import EventKind, FixGate, TargetEvent
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.hover_thrust import HoverThrustConfig, HoverThrustEstimator
from gcs_tracker.service.adapters.mqtt.fix_source import FixIntake, FixSource, RawMessage
from gcs_tracker.service.ports import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    VehicleLink,
    VehicleTelemetry,
)
from gcs_tracker.service.app.tracker_worker import Stepper, ThreadStepper

log = logging.getLogger(__name__)

FIX_QUIET_S = 0.004  # an epoch's fixes are in: all active targets', none for this long ...
FIX_COALESCE_MAX_S = 0.015  # ... or this long after the first (wall s)
GRID_OFFSET_S = 0.005  # control grid: this long (wall s) after the scaled clock's dt ticks
GPS_EPOCH_S = 1.0  # receivers fix on the GPS second (1 Hz)
LOCK_MARGIN_S = 0.008  # wall s the grid leaves for an epoch's arrival jitter (steps ~1 % long)


class ExitReason(enum.IntEnum):
    """Why the service stopped; the value is the process exit code."""

    STOPPED = 0  # signal or requested stop: vehicle left hovering or landing
    HANDSHAKE_FAILED = 3  # no heartbeat, or arm / take-off / mode switch refused
    TELEMETRY_LOST = 4  # no telemetry for telemetry_timeout_s
    LINK_FAILED = 5  # the vehicle link raised while flying
    INTAKE_FAILED = 6  # the fix source ended or failed
    TRACKER_STALLED = 7  # no fresh command for max_command_age_s: setpoints stopped, held


@dataclass(frozen=True)
class ScaledClock:
    """A wall clock run ``speed`` times faster, shared by every peer.

    ``now_s() = anchor_s + speed * (time.time() - anchor_s)``: with the same anchor, every
    process (replayer, tracker) agrees on the scaled time; at ``speed == 1`` it is Unix time.
    """

    speed: float = 1.0
    anchor_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ValueError(f"speed must be a finite number > 0, got {self.speed!r}")

    def now_s(self) -> float:
        """Scaled time now (seconds since the Unix epoch, scaled about the anchor)."""
        return self.anchor_s + self.speed * (time.time() - self.anchor_s)

    def wall_s(self, duration_s: float) -> float:
        """The wall-clock length of a scaled duration."""
        return duration_s / self.speed

    async def sleep(self, duration_s: float) -> None:
        """Sleep for a scaled duration."""
        await asyncio.sleep(max(0.0, duration_s) / self.speed)


@dataclass(frozen=True)
class ServiceConfig:
    """Rates, timeouts and the handshake; durations in scaled seconds."""

    setpoint_rate_hz: float = 50.0
    control_rate_hz: float = 10.0
    status_rate_hz: float = 1.0
    start_alt_m: float = 30.0
    heartbeat_timeout_s: float = 10.0
    takeoff_timeout_s: float = 60.0
    command_timeout_s: float = 5.0
    telemetry_timeout_s: float = 3.0
    on_exit: str = "hold"  # "hold" (AUTO.LOITER) or "land"
    origin_mode: str = "home"  # "home" (the vehicle's), "first_fix" or "fixed" (origin)
    origin: GeoOrigin | None = None  # the fixed origin (origin_mode "fixed")
    max_duration_s: float | None = None  # stop (cleanly) after this long tracking
    # A command older than this is never re-sent: the stream stops and the vehicle is held
    # (a hung or failing tracker must not leave the vehicle flying its last attitude).
    max_command_age_s: float = (
        1.0  # as the autopilot's own offboard-loss timeout (PX4 COM_OF_LOSS_T)
    )
    # MAVLink thrust01 that hovers: T -> hover01 * (1 + T) (frames); with an estimator
    # config it is only the start value of the in-flight estimate (gcs_tracker/service/domain/hover_thrust.py)
    hover_thrust01: float = frames.HOVER_THRUST01
    hover_estimator: HoverThrustConfig | None = None  # None: fly hover_thrust01 as set

    def __post_init__(self) -> None:
        if not 20.0 <= self.setpoint_rate_hz <= 50.0:
            raise ValueError(f"setpoint_rate_hz must be in [20, 50], got {self.setpoint_rate_hz}")
        for name in ("control_rate_hz", "status_rate_hz", "start_alt_m", "max_command_age_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.on_exit not in ("hold", "land"):
            raise ValueError(f"on_exit must be 'hold' or 'land', got {self.on_exit!r}")
        if self.origin_mode not in ("home", "first_fix", "fixed"):
            raise ValueError(f"origin_mode must be home, first_fix or fixed: {self.origin_mode!r}")
        if (self.origin_mode == "fixed") != (self.origin is not None):
            raise ValueError("origin_mode 'fixed' needs an origin, and only it uses one")
        if not frames.HOVER_THRUST01_MIN <= self.hover_thrust01 <= frames.HOVER_THRUST01_MAX:
            raise ValueError(f"hover_thrust01 must be in [0.1, 0.9], got {self.hover_thrust01!r}")
        if self.hover_estimator is not None and (
            self.hover_estimator.initial01 != self.hover_thrust01
        ):
            raise ValueError("hover_estimator.initial01 must be hover_thrust01")


# ---------------------------------------------------------------- ports this module uses


class StatusSink(Protocol):
    """Where status documents go (MQTT ``gcs-tracker/status`` in the service)."""

    async def publish(self, status: dict[str, Any]) -> None: ...


# ---------------------------------------------------------------------- the service


class _Stop(Exception):
    """Raised by the supervisor to end the task group."""


@dataclass
class ServiceCounters:
    steps: int = 0
    step_errors: int = 0
    setpoints_sent: int = 0
    setpoint_errors: int = 0
    stale_commands: int = 0  # setpoint slots skipped because the command was too old
    fresh_setpoints: int = 0
    telemetry_msgs: int = 0
    tracker_refusals: int = 0
    step_wall_s: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))


@dataclass
class _TargetBook:
    """What the status reports per target: state and why (stale, dropped, rejected)."""

    last_fix_t_s: dict[str, float] = field(default_factory=dict)
    state: dict[str, str] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)


class _YieldingSource:
    """A fix source that lets the event loop run between messages.

    A burst (50 targets' fixes of one epoch) would otherwise be handled in one go,
    and the setpoint grid's next send would wait for all of it.
    """

    def __init__(self, source: FixSource) -> None:
        self._source = source

    async def messages(self) -> AsyncIterator[RawMessage]:
        async for message in self._source.messages():
            yield message
            await asyncio.sleep(0)


class TrackerService:
    """The service's state and tasks; :meth:`run` returns the :class:`ExitReason`.

    Parameters
    ----------
    tracker : core.tracker.Tracker
        The pure tracking core (``add_fix``, ``mark_stale``, ``drop``, ``step``).
    link : ports.VehicleLink
        The vehicle (pymavlink, MAVSDK, or the in-memory fake). The link sends the
        companion HEARTBEAT at 1 Hz itself once connected.
    source : intake.FixSource
        Raw MQTT messages (``MqttFixSource``) or ``MemoryFixSource`` in tests.
    gate : fix_gate.FixGate
        Per-target ordering by GPS time and staleness, on the scaled clock.
    status : StatusSink
        Receives the status document at ``status_rate_hz``.
    config : ServiceConfig
    clock : ScaledClock
    stepper : tracker_worker.Stepper, optional
        Where the tracker runs: by default ``tracker`` in a worker thread; the service
        passes a :class:`tracker_worker.ProcessStepper` (``tracker`` is then unused).
    """

    def __init__(
        self,
        tracker: Any,
        link: VehicleLink,
        source: FixSource,
        gate: FixGate,
        status: StatusSink,
        config: ServiceConfig,
        clock: ScaledClock,
        stepper: Stepper | None = None,
    ) -> None:
        self.tracker = tracker
        self.stepper: Stepper = ThreadStepper(tracker) if stepper is None else stepper
        self.link = link
        self.status_sink = status
        self.config = config
        self.clock = clock
        self.intake = FixIntake(
            _YieldingSource(source),
            gate,
            self._ingest,
            on_event=self._on_target_event,
            clock=clock.now_s,
        )
        self.counters = ServiceCounters()
        self.targets = _TargetBook()
        self.origin: GeoOrigin | None = config.origin
        self._origin_is_home = False
        self.telemetry: VehicleTelemetry | None = None
        self.last_output: Any = None
        self.exit_reason: ExitReason | None = None
        self.tracking = False  # True once the vehicle is in attitude-control mode
        self.airborne = False  # True once we armed it (so the exit must hold or land)
        self._stop_requested = asyncio.Event()
        self._link_up = asyncio.Event()
        self._telemetry_seen = asyncio.Event()
        self._new_fix = asyncio.Event()
        self._new_command = asyncio.Event()
        self.hover: HoverThrustEstimator | None = (
            None if config.hover_estimator is None else HoverThrustEstimator(config.hover_estimator)
        )
        self._command: tuple[float, float, float] = frames.paper_to_mavlink_attitude_hover(
            0.0, 0.0, 0.0, config.hover_thrust01
        )
        self._command_t = -math.inf  # loop time the command was made (or tracking began)
        self._pending: list[tuple[str, str, tuple[Any, ...]]] = []  # tracker ops, in order
        self.setpoint_lateness_s: deque[float] = deque(maxlen=100_000)  # grid sends (jitter)
        self.fix_to_setpoint_s: deque[float] = deque(maxlen=100_000)  # latency, wall seconds
        self.fix_observers: list[Callable[[TargetFix], None]] = []  # e.g. a benchmark's
        self._epoch_t_s = -math.inf  # GPS time of the current epoch's first fix
        self._epoch_ids: set[str] = set()  # targets that sent their fix of this epoch
        self._epoch_has_new = False  # ... and whether one of them was new
        self._rx_pending: list[float] = []  # perf_counter() receipt of fixes not yet stepped
        self._rx_in_command: list[float] = []  # ... stepped, their command not yet sent

    # ------------------------------------------------------------------ public API

    @property
    def hover_thrust01(self) -> float:
        """The thrust01 the commands map T = 0 to: the estimate, or the configured value."""
        return self.config.hover_thrust01 if self.hover is None else self.hover.estimate01

    def request_stop(self, reason: ExitReason = ExitReason.STOPPED) -> None:
        """Ask the service to stop (signal handlers call this); the first reason wins."""
        if self.exit_reason is None:
            self.exit_reason = reason
        self._stop_requested.set()

    async def run(self) -> ExitReason:
        """Run every task in one TaskGroup, then leave the vehicle hovering or landing."""
        try:
            await self.stepper.start()
        except LinkError as exc:
            log.error("the tracker could not start: %s", exc)
            return ExitReason.LINK_FAILED
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._supervisor(), name="supervisor")
                tg.create_task(self._telemetry_task(), name="telemetry")
                tg.create_task(self._intake_task(), name="mqtt-intake")
                tg.create_task(self._vehicle_task(), name="vehicle")
                tg.create_task(self._control_task(), name="control")
                tg.create_task(self._setpoint_task(), name="setpoints")
                tg.create_task(self._status_task(), name="status")
        except* _Stop:
            pass
        except* LinkError as eg:
            log.error("vehicle link failed: %s", eg.exceptions[0])
            self.request_stop(ExitReason.LINK_FAILED)
        except* BrokerError as eg:
            log.error("MQTT broker lost: %s", eg.exceptions[0])
            self.request_stop(ExitReason.INTAKE_FAILED)
        reason = self.exit_reason if self.exit_reason is not None else ExitReason.STOPPED
        await self._leave_vehicle_safe()
        await self.stepper.close()
        log.info("service stopped: %s (exit code %d)", reason.name, int(reason))
        return reason

    # ------------------------------------------------------------------ tasks

    async def _supervisor(self) -> None:
        await self._stop_requested.wait()
        raise _Stop

    async def _telemetry_task(self) -> None:
        await self._link_up.wait()  # the handshake times the connection itself
        timeout_wall_s = self.clock.wall_s(self.config.telemetry_timeout_s)
        it = aiter(self.link.telemetry())
        while True:
            try:
                async with asyncio.timeout(timeout_wall_s):
                    snap = await anext(it)
            except (TimeoutError, StopAsyncIteration):
                log.error("no telemetry for %.1f s: stopping", self.config.telemetry_timeout_s)
                self.request_stop(ExitReason.TELEMETRY_LOST)
                return
            self.telemetry = snap
            self.counters.telemetry_msgs += 1
            if self.hover is not None:  # only while it flies our commands
                if self.tracking and snap.mode == MODE_OFFBOARD:
                    self.hover.update(
                        snap.t_s, snap.vel_ned_m_s[2], snap.roll_rad, snap.pitch_rad,
                        self._command[2],
                    )  # fmt: skip
                else:
                    self.hover.restart()
            self._telemetry_seen.set()

    async def _intake_task(self) -> None:
        await self.intake.run()
        log.error("the fix source ended")
        self.request_stop(ExitReason.INTAKE_FAILED)

    def _ingest(self, fix: TargetFix) -> None:
        """An admitted fix into the tracker (raises InputError: counted by the intake)."""
        if self.origin is None and self.config.origin_mode == "first_fix":
            self.origin = GeoOrigin(fix.lat_deg, fix.lon_deg)
            log.info("geodetic origin: the first fix (of %s) %s", fix.target_id, self.origin)
        if self.origin is None:
            raise InputError("no geodetic origin yet (waiting for the vehicle's home)")
        pos = geodetic_to_enu(self.origin, fix.lat_deg, fix.lon_deg)[:2]
        # applied by the control worker just before its next step (the tracker is only
        # ever touched by that one thread, so the event loop never waits for numerics)
        args = (fix.t_s, pos, fix.speed_m_s, fix.course_rad)
        self._pending.append(("add_fix", fix.target_id, args))
        tid = fix.target_id
        is_new = tid not in self.targets.state  # then more may be coming: wait for quiet
        if self.targets.state.get(tid) != "rejected":
            self.targets.state[tid] = "active"
            self.targets.reasons.pop(tid, None)
        self.targets.last_fix_t_s[tid] = fix.t_s
        self._rx_pending.append(time.perf_counter())
        if fix.t_s > self._epoch_t_s + 0.5 * GPS_EPOCH_S:  # the first fix of a new epoch
            self._epoch_t_s = fix.t_s
            self._epoch_ids = set()
            self._epoch_has_new = False
        self._epoch_ids.add(tid)
        self._epoch_has_new |= is_new
        for observer in self.fix_observers:
            observer(fix)
        self._new_fix.set()

    def _on_target_event(self, event: TargetEvent) -> None:
        """Stale targets leave the framing; dropped ones are forgotten (and say so)."""
        tid = event.target_id
        silent_s = event.t_s - event.last_fix_t_s
        if event.kind is EventKind.STALE:
            self._pending.append(("mark_stale", tid, ()))
            self.targets.state[tid] = "stale"
            self.targets.reasons[tid] = f"no fix for {silent_s:.1f} s"
            log.warning("target %s stale: no fix for %.1f s", tid, silent_s)
        elif event.kind is EventKind.DROPPED:
            self._pending.append(("drop", tid, ()))
            self.targets.state[tid] = "dropped"
            self.targets.reasons[tid] = f"no fix for {silent_s:.1f} s"
            log.warning("target %s dropped from the framing: no fix for %.1f s", tid, silent_s)

    async def _vehicle_task(self) -> None:
        """The handshake; any failure stops the service with HANDSHAKE_FAILED."""
        c = self.config
        wall = self.clock.wall_s
        try:
            await self.link.connect(timeout_s=wall(c.heartbeat_timeout_s))
            self._link_up.set()
            async with asyncio.timeout(wall(c.heartbeat_timeout_s)):
                await self._telemetry_seen.wait()
            if c.origin_mode == "home":
                self.origin = await self._wait_for(lambda t: t.home, c.heartbeat_timeout_s)
                self._origin_is_home = True
                log.info("geodetic origin: the vehicle's home %s", self.origin)
            telem = self.telemetry
            if telem is not None and telem.armed and telem.height_m > 0.9 * c.start_alt_m:
                log.info("vehicle already airborne at %.1f m", telem.height_m)
                self.airborne = True
            else:
                await self.link.arm(timeout_s=wall(c.command_timeout_s))
                self.airborne = True
                await self.link.takeoff(c.start_alt_m, timeout_s=wall(c.takeoff_timeout_s))
            # PX4 needs a setpoint stream before OFFBOARD: the link streams level hover
            await self.link.start_attitude_control(
                *self._command, timeout_s=wall(c.command_timeout_s)
            )
        except (LinkError, TimeoutError) as exc:
            log.error("vehicle handshake failed: %s", exc or type(exc).__name__)
            self.request_stop(ExitReason.HANDSHAKE_FAILED)
            return
        if self.origin is not None:  # steps can start now: the level hover command ages
            self._command_t = asyncio.get_running_loop().time()
        self.tracking = True
        log.info("tracking: attitude control (%s) engaged", MODE_OFFBOARD)
        if c.max_duration_s is not None:
            await self.clock.sleep(c.max_duration_s)
            log.info("tracked for %.1f s: stopping", c.max_duration_s)
            self.request_stop(ExitReason.STOPPED)

    async def _wait_for(self, pick: Callable[[VehicleTelemetry], Any], timeout_s: float) -> Any:
        """Poll the telemetry until ``pick(telemetry)`` is truthy; scaled timeout."""
        async with asyncio.timeout(self.clock.wall_s(timeout_s)):
            while True:
                if self.telemetry is not None and (value := pick(self.telemetry)):
                    return value
                await self.clock.sleep(0.05)

    def observation(self, telem: VehicleTelemetry, t_s: float) -> VehicleObservation:
        """Telemetry (MAVLink: NED, aerospace) -> the core's observation (ENU, paper frame)."""
        if self.origin is None:
            raise InputError("no geodetic origin yet")
        if math.isfinite(telem.lat_deg) and math.isfinite(telem.lon_deg):
            east, north, _ = geodetic_to_enu(self.origin, telem.lat_deg, telem.lon_deg)
        elif self._origin_is_home:  # the local NED origin is home
            east, north, _ = frames.ned_to_enu(telem.pos_ned_m)
        else:
            raise InputError("no global position yet and the origin is not the vehicle's home")
        pos = np.array([east, north, telem.height_m])
        vel = frames.ned_to_enu(telem.vel_ned_m_s)
        phi, theta, _ = frames.mavlink_to_paper_attitude(telem.roll_rad, telem.pitch_rad, 0.5)
        return VehicleObservation(t_s=t_s, pos_m=pos, vel_m_s=vel, phi_rad=phi, theta_rad=theta)

    async def _control_task(self) -> None:
        """Tracker.step on a 10 Hz deadline grid, phase-locked to the GPS fix epochs.

        The schedule is :class:`control_grid.ControlGrid` (see there): a fix epoch that
        finds the last step at least ``dt / 2`` old is stepped on at once, once the rest
        of the epoch is in (a fix from every active target, or none for
        ``FIX_QUIET_S``, at most ``FIX_COALESCE_MAX_S``); the grid runs
        ``LOCK_MARGIN_S / 10`` slow per tick after an epoch so the lock holds. It starts
        ``GRID_OFFSET_S`` after a multiple of ``dt`` of the scaled clock, just after the
        fixes of receivers on the GPS second arrive, so even the first epoch finds it
        locked.
        """
        loop = asyncio.get_running_loop()
        dt_s = 1.0 / self.config.control_rate_hz
        to_boundary_s = dt_s - self.clock.now_s() % dt_s
        grid = ControlGrid(
            period_s=self.clock.wall_s(dt_s),
            next_t=loop.time() + self.clock.wall_s(to_boundary_s) + GRID_OFFSET_S,
            margin_s=min(LOCK_MARGIN_S, 0.25 * self.clock.wall_s(dt_s)),
            ticks_per_epoch=max(1, round(GPS_EPOCH_S / dt_s)),
        )
        while True:
            woke_on_fix = False
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout_at(grid.next_t):
                    await self._new_fix.wait()
                    woke_on_fix = True
            if woke_on_fix:
                await self._coalesce_epoch(loop)
                if not grid.fix(loop.time()):
                    continue  # too soon after a step: at dt / 2 after it
            else:
                grid.tick(loop.time())
            await self._step()

    def _epoch_complete(self) -> bool:
        """Every active target has sent its fix of the current GPS epoch."""
        if self._epoch_has_new:  # a target we did not know: others may be new too
            return False
        active = {t for t, state in self.targets.state.items() if state == "active"}
        return active <= self._epoch_ids

    async def _coalesce_epoch(self, loop: asyncio.AbstractEventLoop) -> None:
        """Wait until the fixes of one GPS epoch are in: every active target's, or none
        for ``FIX_QUIET_S``, or ``FIX_COALESCE_MAX_S`` after the first."""
        until = loop.time() + FIX_COALESCE_MAX_S
        while True:
            self._new_fix.clear()
            left = min(FIX_QUIET_S, until - loop.time())
            if left <= 0 or self._epoch_complete():
                return
            try:
                async with asyncio.timeout(left):
                    await self._new_fix.wait()
            except TimeoutError:
                return

    async def _step(self) -> None:
        """Queued fixes/staleness into the tracker, then one Tracker.step, off the loop.

        The numerics (tens of ms with many particles) run in the stepper's worker thread
        or process, so the setpoint stream and the telemetry keep their timing.
        """
        obs = None
        if self.tracking and self.telemetry is not None and self.origin is not None:
            try:
                obs = self.observation(self.telemetry, self.clock.now_s())
            except InputError as exc:
                self.counters.step_errors += 1
                log.warning("no observation for the step: %s", exc)
        if obs is None and not self._pending:
            return
        ops, self._pending = self._pending, []
        rx, self._rx_pending = self._rx_pending, []
        t0 = time.perf_counter()
        out, refusals, error = await self.stepper.step(ops, obs)
        self.counters.step_wall_s.append(time.perf_counter() - t0)
        for text in refusals:
            self.counters.tracker_refusals += 1
            log.warning("refused by the tracker: %s", text)
        if error is not None:
            self.counters.step_errors += 1
            log.warning("tracker step failed: %s", error)
        if out is None:
            self._rx_pending[:0] = rx  # not stepped: they count from their receipt still
            return
        self._rx_in_command += rx
        self.counters.steps += 1
        self.last_output = out
        cmd = out.command
        self._command = frames.paper_to_mavlink_attitude_hover(
            float(cmd.phi_rad), float(cmd.theta_rad), float(cmd.thrust), self.hover_thrust01
        )
        self._command_t = asyncio.get_running_loop().time()
        for decision in getattr(out, "rejections", ()) or ():
            self._note_rejection(decision)
        self._new_command.set()

    def _note_rejection(self, decision: Any) -> None:
        tid = getattr(decision, "target_id", None)
        if tid is None or self.targets.state.get(tid) == "rejected":
            return
        reason = str(getattr(decision, "reason", "rejected"))
        self.targets.state[tid] = "rejected"
        self.targets.reasons[tid] = reason
        log.warning("target %s rejected: %s", tid, reason)

    async def _setpoint_task(self) -> None:
        """SET_ATTITUDE_TARGET on a deadline grid t0 + k * period (no drift); fresh at once."""
        loop = asyncio.get_running_loop()
        period = self.clock.wall_s(1.0 / self.config.setpoint_rate_hz)
        max_age = self.clock.wall_s(self.config.max_command_age_s)
        deadline = loop.time()
        while True:
            fresh = False
            try:
                async with asyncio.timeout_at(deadline):
                    await self._new_command.wait()
                fresh = True
            except TimeoutError:
                pass
            self._new_command.clear()
            now = loop.time()
            if not fresh:
                self.setpoint_lateness_s.append(now - deadline)
                deadline += period
                if now > deadline:  # fell behind: skip the missed slots, never burst
                    deadline += period * math.ceil((now - deadline) / period)
            if not self.tracking:
                continue
            # (until the first step can run -- origin "first_fix" before any fix -- the
            # level hover command of the handshake is streamed, as the stream began)
            if self._command_t > -math.inf and now - self._command_t > max_age:
                # the tracker produced nothing fresh (hung worker, every step failing):
                # never keep flying a stale attitude; stop the stream and hold
                self.counters.stale_commands += 1
                if self.exit_reason is None:
                    log.error(
                        "no fresh command for %.2f s (limit %.2f s): setpoints stopped, holding",
                        self.clock.speed * (now - self._command_t),
                        self.config.max_command_age_s,
                    )
                self.request_stop(ExitReason.TRACKER_STALLED)
                continue
            try:
                await self.link.send_attitude(*self._command)
            except InputError as exc:  # the link refuses an out-of-range setpoint
                self.counters.setpoint_errors += 1
                log.error("setpoint not sent: %s", exc)
                continue
            self.counters.setpoints_sent += 1
            self.counters.fresh_setpoints += fresh
            if self._rx_in_command:  # the first send carrying those fixes' command
                sent = time.perf_counter()
                self.fix_to_setpoint_s.extend(sent - t for t in self._rx_in_command)
                self._rx_in_command.clear()

    async def _status_task(self) -> None:
        while True:
            await self.clock.sleep(1.0 / self.config.status_rate_hz)
            try:
                # a sink may swallow our cancel (aiomqtt publish on 3.11): never loop on
                await cancel_safe(self.status_sink.publish(self.status()))
            except BrokerError as exc:  # the intake reconnects; status waits for it
                log.debug("status not published: %s", exc)
            except InputError as exc:  # a malformed document is a bug: say so, carry on
                log.error("status not published: %s", exc)

    def status(self) -> dict[str, Any]:
        """The status document published on ``gcs-tracker/status`` (JSON-ready)."""
        now_s = self.clock.now_s()
        out = self.last_output
        telem = self.telemetry
        targets = [
            {
                "id": tid,
                "state": self.targets.state.get(tid, "active"),
                "age_s": round(now_s - t_fix, 3),
                "reason": self.targets.reasons.get(tid),
            }
            for tid, t_fix in sorted(self.targets.last_fix_t_s.items())
        ]
        z_plan = getattr(out, "z_plan_m", None)
        share = getattr(out, "predicted_in_frame", None)
        c = self.counters
        return {
            "version": 1,
            "t_s": now_s,
            "tracking": self.tracking,
            "mode": None if telem is None else telem.mode,
            "armed": None if telem is None else telem.armed,
            "targets": targets,
            "stale": [t["id"] for t in targets if t["state"] == "stale"],
            "dropped": [t["id"] for t in targets if t["state"] == "dropped"],
            "rejected": {t["id"]: t["reason"] for t in targets if t["state"] == "rejected"},
            "desired_alt_m": _finite_or_none(z_plan),
            "actual_alt_m": None if telem is None else _finite_or_none(telem.height_m),
            "predicted_in_frame_share": _finite_or_none(share),
            "hover_thrust01": round(self.hover_thrust01, 4),
            "hover_thrust": None if self.hover is None else dict(self.hover.counters),
            "intake": dict(self.intake.counters),
            "fix_rejections": dict(self.intake.rejections),
            "last_rejection": self.intake.last_rejection,
            "service": {
                "steps": c.steps,
                "step_errors": c.step_errors,
                "tracker_refusals": c.tracker_refusals,
                "step_ms_p50": _percentile_ms(c.step_wall_s, 50),
                "step_ms_max": _percentile_ms(c.step_wall_s, 100),
                "setpoints_sent": c.setpoints_sent,
                "stale_commands": c.stale_commands,
                "telemetry_msgs": c.telemetry_msgs,
            },
        }

    async def _leave_vehicle_safe(self) -> None:
        """After every task has ended: hold or land (best effort if the link is gone)."""
        if not self.airborne:
            return
        wall_timeout = self.clock.wall_s(self.config.command_timeout_s)
        try:
            if self.config.on_exit == "land":
                await self.link.land(timeout_s=wall_timeout)
            else:
                await self.link.hold(timeout_s=wall_timeout)
            log.info(
                "vehicle left in %s", MODE_LAND if self.config.on_exit == "land" else MODE_HOLD
            )
        except (LinkError, TimeoutError) as exc:
            log.error(
                "could not %s (%s); the autopilot's setpoint-loss failsafe takes over",
                self.config.on_exit,
                exc or type(exc).__name__,
            )


def _finite_or_none(value: Any) -> float | None:
    """A finite float, or None (JSON has no NaN)."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _percentile_ms(values: deque[float], q: float) -> float:
    """A percentile of wall durations in ms (0.0 when there are none)."""
    return float(np.percentile(np.asarray(values), q) * 1e3) if values else 0.0
