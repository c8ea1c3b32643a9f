"""The real-time service: one ``asyncio.TaskGroup`` of named tasks.

Tasks (all in one group, so one failure stops them all and nothing is left running):

``mqtt-intake``
    target fixes from a :class:`FixSource` into ``Tracker.add_fix`` (GPS time stamps).
``telemetry``
    the vehicle's telemetry into the latest :class:`VehicleTelemetry`; a silence longer
    than ``telemetry_timeout_s`` stops the service (exit code ``TELEMETRY_LOST``).
``vehicle``
    the handshake (heartbeat, arm, take off to the start altitude, stream setpoints,
    switch to attitude control), then nothing: the control loop flies.
``control``
    ``Tracker.step`` at the MPC rate (10 Hz) with the latest telemetry converted to the
    paper frame by :mod:`gcs_tracker.frames`; it also steps at once on a new fix so that a
    fix reaches the vehicle without waiting for the next tick.
``setpoints``
    SET_ATTITUDE_TARGET at a steady rate (20-50 Hz) from the latest command, on a
    deadline grid (``t0 + k / rate``, never drifting); a fresh command is sent at once.
``heartbeat``
    the companion's HEARTBEAT at 1 Hz.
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
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from gcs_tracker import frames
from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.errors import InputError, LinkError

log = logging.getLogger(__name__)


class ExitReason(enum.IntEnum):
    """Why the service stopped; the value is the process exit code."""

    STOPPED = 0  # signal or requested stop: vehicle left hovering or landing
    HANDSHAKE_FAILED = 3  # no heartbeat, or arm / take-off / mode switch refused
    TELEMETRY_LOST = 4  # no telemetry for telemetry_timeout_s
    LINK_FAILED = 5  # the vehicle link raised while flying
    INTAKE_FAILED = 6  # the fix source ended or failed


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
    heartbeat_rate_hz: float = 1.0
    status_rate_hz: float = 1.0
    start_alt_m: float = 30.0
    heartbeat_timeout_s: float = 10.0
    takeoff_timeout_s: float = 60.0
    telemetry_timeout_s: float = 3.0
    stale_after_s: float = 5.0
    drop_after_s: float = 20.0
    pre_offboard_stream_s: float = 1.0
    on_exit: str = "hold"  # "hold" (AUTO.LOITER) or "land"
    origin: GeoOrigin | None = None  # None: the vehicle's home position
    max_duration_s: float | None = None  # stop (cleanly) after this long tracking

    def __post_init__(self) -> None:
        if not 20.0 <= self.setpoint_rate_hz <= 50.0:
            raise ValueError(f"setpoint_rate_hz must be in [20, 50], got {self.setpoint_rate_hz}")
        for name in ("control_rate_hz", "heartbeat_rate_hz", "status_rate_hz", "start_alt_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.on_exit not in ("hold", "land"):
            raise ValueError(f"on_exit must be 'hold' or 'land', got {self.on_exit!r}")
        if not 0.0 < self.stale_after_s < self.drop_after_s:
            raise ValueError("need 0 < stale_after_s < drop_after_s")


# ---------------------------------------------------------------- ports this module uses


class Fix(Protocol):
    """One validated target fix (GPS time stamp, degrees as the GPS gives them)."""

    @property
    def target_id(self) -> str: ...
    @property
    def t_s(self) -> float: ...
    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def speed_m_s(self) -> float | None: ...
    @property
    def course_rad(self) -> float | None: ...


class FixSource(Protocol):
    """Yields validated fixes (the MQTT intake in the service, a list in tests)."""

    def fixes(self) -> AsyncIterator[Fix]: ...


class StatusSink(Protocol):
    async def publish(self, status: dict[str, Any]) -> None: ...


class VehicleTelemetry(Protocol):
    """The latest vehicle state as MAVLink reports it (NED, aerospace attitude)."""

    @property
    def armed(self) -> bool: ...
    @property
    def mode(self) -> str: ...
    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def rel_alt_m(self) -> float: ...
    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]: ...
    @property
    def roll_rad(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...
    @property
    def home(self) -> GeoOrigin | None: ...


class VehicleLink(Protocol):
    """What the service needs of a vehicle link (pymavlink, MAVSDK or the fake)."""

    async def wait_heartbeat(self, timeout_s: float) -> None: ...
    def telemetry(self) -> AsyncIterator[VehicleTelemetry]: ...
    async def arm(self) -> None: ...
    async def takeoff(self, alt_m: float) -> None: ...
    async def set_mode(self, mode: str) -> None: ...
    async def send_attitude_target(
        self, roll_rad: float, pitch_rad: float, yaw_rad: float, thrust01: float
    ) -> None: ...
    async def send_heartbeat(self) -> None: ...


MODE_ATTITUDE = "OFFBOARD"
MODE_HOLD = "AUTO.LOITER"
MODE_LAND = "AUTO.LAND"


# ---------------------------------------------------------------------- the service


class _Stop(Exception):
    """Raised by the supervisor to end the task group."""


@dataclass
class _TargetBook:
    """Per-target last fix time and state (active / stale / dropped / rejected)."""

    last_fix_t_s: dict[str, float] = field(default_factory=dict)
    state: dict[str, str] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)


@dataclass
class ServiceCounters:
    fixes_in: int = 0
    fixes_rejected: int = 0
    steps: int = 0
    step_errors: int = 0
    setpoints_sent: int = 0
    telemetry_msgs: int = 0
    reject_reasons: dict[str, int] = field(default_factory=dict)


class TrackerService:
    """The service's state and tasks; :meth:`run` returns the :class:`ExitReason`.

    Parameters
    ----------
    tracker : object with ``add_fix``, ``mark_stale``, ``drop``, ``step`` (core/tracker.py)
    link : VehicleLink
    fixes : FixSource
    status : StatusSink
    config : ServiceConfig
    params : TrackerParams (camera, altitude ceiling, for the status)
    clock : ScaledClock
    """

    def __init__(
        self,
        tracker: Any,
        link: VehicleLink,
        fixes: FixSource,
        status: StatusSink,
        config: ServiceConfig,
        params: TrackerParams,
        clock: ScaledClock,
    ) -> None:
        self.tracker = tracker
        self.link = link
        self.fix_source = fixes
        self.status_sink = status
        self.config = config
        self.params = params
        self.clock = clock
        self.counters = ServiceCounters()
        self.targets = _TargetBook()
        self.origin: GeoOrigin | None = config.origin
        self.telemetry: VehicleTelemetry | None = None
        self.last_output: Any = None
        self.exit_reason: ExitReason | None = None
        self.tracking = False  # True once the vehicle is in attitude-control mode
        self.airborne = False  # True once we armed it
        self._stop_requested = asyncio.Event()
        self._telemetry_seen = asyncio.Event()
        self._new_fix = asyncio.Event()
        self._new_command = asyncio.Event()
        self._streaming = False
        self._command: tuple[float, float, float] = frames.paper_to_mavlink_attitude(0.0, 0.0, 0.0)
        self._phi_theta_c = (0.0, 0.0)
        self.setpoint_lateness_s: list[float] = []  # wall lateness of grid sends (jitter)
        self.on_setpoint: Any = None  # optional callback(wall_t, fresh: bool) for benchmarks

    # ------------------------------------------------------------------ public API

    def request_stop(self, reason: ExitReason = ExitReason.STOPPED) -> None:
        """Ask the service to stop (signal handlers call this); the first reason wins."""
        if self.exit_reason is None:
            self.exit_reason = reason
        self._stop_requested.set()

    async def run(self) -> ExitReason:
        """Run every task in one TaskGroup, then leave the vehicle hovering or landing."""
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._supervisor(), name="supervisor")
                tg.create_task(self._telemetry_task(), name="telemetry")
                tg.create_task(self._intake_task(), name="mqtt-intake")
                tg.create_task(self._vehicle_task(), name="vehicle")
                tg.create_task(self._control_task(), name="control")
                tg.create_task(self._setpoint_task(), name="setpoints")
                tg.create_task(self._heartbeat_task(), name="heartbeat")
                tg.create_task(self._status_task(), name="status")
        except* _Stop:
            pass
        except* LinkError as eg:
            log.error("vehicle link failed: %s", eg.exceptions[0])
            self.request_stop(ExitReason.LINK_FAILED)
        reason = self.exit_reason if self.exit_reason is not None else ExitReason.STOPPED
        await self._leave_vehicle_safe(reason)
        log.info("service stopped: %s (exit code %d)", reason.name, int(reason))
        return reason

    # ------------------------------------------------------------------ tasks

    async def _supervisor(self) -> None:
        await self._stop_requested.wait()
        raise _Stop

    async def _telemetry_task(self) -> None:
        timeout_wall_s = self.clock.wall_s(self.config.telemetry_timeout_s)
        it = aiter(self.link.telemetry())
        while True:
            try:
                async with asyncio.timeout(timeout_wall_s):
                    snap = await anext(it)
            except TimeoutError:
                log.error("no telemetry for %.1f s: stopping", self.config.telemetry_timeout_s)
                self.request_stop(ExitReason.TELEMETRY_LOST)
                return
            except StopAsyncIteration:
                self.request_stop(ExitReason.TELEMETRY_LOST)
                return
            self.telemetry = snap
            self.counters.telemetry_msgs += 1
            self._telemetry_seen.set()

    async def _intake_task(self) -> None:
        async for fix in self.fix_source.fixes():
            self._ingest(fix)
        log.error("fix source ended")
        self.request_stop(ExitReason.INTAKE_FAILED)

    def _ingest(self, fix: Fix) -> None:
        """One fix into the tracker; a bad one is counted and changes nothing."""
        self.counters.fixes_in += 1
        if self.origin is None:
            self._count_reject("no_origin", fix, "no geodetic origin yet")
            return
        try:
            pos = geodetic_to_enu(self.origin, fix.lat_deg, fix.lon_deg)[:2]
            self.tracker.add_fix(
                fix.target_id, fix.t_s, pos, speed_m_s=fix.speed_m_s, cog_rad=fix.course_rad
            )
        except (InputError, ValueError) as exc:
            self._count_reject("tracker", fix, str(exc))
            return
        tid = fix.target_id
        if self.targets.state.get(tid) in ("stale", "dropped"):
            log.info("target %s is back", tid)
        if self.targets.state.get(tid) != "rejected":
            self.targets.state[tid] = "active"
            self.targets.reasons.pop(tid, None)
        self.targets.last_fix_t_s[tid] = fix.t_s
        self._new_fix.set()

    def _count_reject(self, code: str, fix: Fix, text: str) -> None:
        self.counters.fixes_rejected += 1
        self.counters.reject_reasons[code] = self.counters.reject_reasons.get(code, 0) + 1
        log.warning("fix from %s rejected (%s): %s", fix.target_id, code, text)

    async def _vehicle_task(self) -> None:
        """The handshake; any failure stops the service with HANDSHAKE_FAILED."""
        c = self.config
        try:
            await self.link.wait_heartbeat(self.clock.wall_s(c.heartbeat_timeout_s))
            async with asyncio.timeout(self.clock.wall_s(c.heartbeat_timeout_s)):
                await self._telemetry_seen.wait()
            if self.origin is None:
                self.origin = await self._wait_for(lambda t: t.home, c.heartbeat_timeout_s)
                log.info("geodetic origin: the vehicle's home %s", self.origin)
            telem = self.telemetry
            if telem is not None and telem.armed and telem.rel_alt_m > 0.9 * c.start_alt_m:
                log.info("vehicle already airborne at %.1f m", telem.rel_alt_m)
            else:
                await self.link.arm()
                self.airborne = True
                await self.link.takeoff(c.start_alt_m)
                await self._wait_for(
                    lambda t: t.rel_alt_m >= 0.9 * c.start_alt_m or None, c.takeoff_timeout_s
                )
            self.airborne = True
            self._streaming = True  # hover setpoints before the switch (PX4 needs a stream)
            await self.clock.sleep(c.pre_offboard_stream_s)
            await self.link.set_mode(MODE_ATTITUDE)
        except (LinkError, TimeoutError) as exc:
            log.error("vehicle handshake failed: %s", exc or type(exc).__name__)
            self.request_stop(ExitReason.HANDSHAKE_FAILED)
            return
        self.tracking = True
        log.info("tracking: attitude control (%s) engaged", MODE_ATTITUDE)
        if c.max_duration_s is not None:
            await self.clock.sleep(c.max_duration_s)
            self.request_stop(ExitReason.STOPPED)

    async def _wait_for(self, pick: Any, timeout_s: float) -> Any:
        """Poll the telemetry until ``pick(telemetry)`` is truthy; scaled timeout."""
        async with asyncio.timeout(self.clock.wall_s(timeout_s)):
            while True:
                if self.telemetry is not None:
                    value = pick(self.telemetry)
                    if value:
                        return value
                await self.clock.sleep(0.05)

    def observation(self, telem: VehicleTelemetry, t_s: float) -> Any:
        """Telemetry (MAVLink: NED, aerospace) -> the core's VehicleObservation (ENU, paper)."""
        from gcs_tracker.core.tracker import VehicleObservation

        if self.origin is None:
            raise LinkError("no geodetic origin: neither configured nor a home position")
        east, north, _ = geodetic_to_enu(self.origin, telem.lat_deg, telem.lon_deg)
        pos = np.array([east, north, telem.rel_alt_m])
        vel = frames.ned_to_enu(telem.vel_ned_m_s)
        phi, theta, _ = frames.mavlink_to_paper_attitude(telem.roll_rad, telem.pitch_rad, 0.5)
        return VehicleObservation(t_s=t_s, pos_m=pos, vel_m_s=vel, phi_rad=phi, theta_rad=theta)

    async def _control_task(self) -> None:
        """Tracker.step at the MPC rate on a deadline grid, and at once on a new fix."""
        loop = asyncio.get_running_loop()
        period = self.clock.wall_s(1.0 / self.config.control_rate_hz)
        next_t = loop.time()
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout_at(next_t):
                    await self._new_fix.wait()
            self._new_fix.clear()
            if loop.time() >= next_t:
                next_t += period * max(1, math.floor((loop.time() - next_t) / period) + 1)
            if not self.tracking or self.telemetry is None:
                continue
            now_s = self.clock.now_s()
            self._update_staleness(now_s)
            try:
                out = self.tracker.step(self.observation(self.telemetry, now_s))
            except (InputError, ValueError) as exc:
                self.counters.step_errors += 1
                log.warning("tracker step failed: %s", exc)
                continue
            self.counters.steps += 1
            self.last_output = out
            cmd = out.command
            self._command = frames.paper_to_mavlink_attitude(
                float(cmd.phi_rad), float(cmd.theta_rad), float(cmd.thrust)
            )
            for decision in getattr(out, "rejections", ()) or ():
                self._note_rejection(decision)
            self._new_command.set()

    def _note_rejection(self, decision: Any) -> None:
        tid = getattr(decision, "target_id", None)
        if tid is None:
            return
        if self.targets.state.get(tid) != "rejected":
            reason = str(getattr(decision, "reason", "rejected"))
            self.targets.state[tid] = "rejected"
            self.targets.reasons[tid] = reason
            log.warning("target %s rejected: %s", tid, reason)

    def _update_staleness(self, now_s: float) -> None:
        """Mark silent targets stale, then drop them from the framing (and say so)."""
        c = self.config
        for tid, t_fix in self.targets.last_fix_t_s.items():
            state = self.targets.state.get(tid)
            silent_s = now_s - t_fix
            if state == "active" and silent_s > c.stale_after_s:
                self.tracker.mark_stale(tid)
                self.targets.state[tid] = "stale"
                self.targets.reasons[tid] = f"silent for {silent_s:.1f} s"
                log.warning("target %s stale: no fix for %.1f s", tid, silent_s)
            elif state == "stale" and silent_s > c.drop_after_s:
                self.tracker.drop(tid)
                self.targets.state[tid] = "dropped"
                self.targets.reasons[tid] = f"silent for {silent_s:.1f} s"
                log.warning("target %s dropped from the framing: no fix for %.1f s", tid, silent_s)

    async def _setpoint_task(self) -> None:
        """SET_ATTITUDE_TARGET on a deadline grid t0 + k * period (no drift); fresh now."""
        loop = asyncio.get_running_loop()
        period = self.clock.wall_s(1.0 / self.config.setpoint_rate_hz)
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
                if len(self.setpoint_lateness_s) > 100_000:
                    del self.setpoint_lateness_s[:50_000]
                deadline += period
                if now - deadline > period:  # fell behind: skip, never burst
                    deadline += period * math.floor((now - deadline) / period)
            if not self._streaming:
                continue
            roll, pitch, thrust01 = self._command
            await self.link.send_attitude_target(roll, pitch, 0.0, thrust01)
            self.counters.setpoints_sent += 1
            if self.on_setpoint is not None:
                self.on_setpoint(now, fresh)

    async def _heartbeat_task(self) -> None:
        while True:
            await self.link.send_heartbeat()
            await self.clock.sleep(1.0 / self.config.heartbeat_rate_hz)

    async def _status_task(self) -> None:
        while True:
            await self.clock.sleep(1.0 / self.config.status_rate_hz)
            await self.status_sink.publish(self.status())

    def status(self) -> dict[str, Any]:
        """The status document published on ``gcs-tracker/status``."""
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
        plan = getattr(out, "plan", None)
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
            "desired_alt_m": None if plan is None else float(np.asarray(plan.z_m)),
            "actual_alt_m": None if telem is None else float(telem.rel_alt_m),
            "predicted_in_frame_share": None if share is None else float(share),
            "counters": {
                "fixes_in": c.fixes_in,
                "fixes_rejected": c.fixes_rejected,
                "reject_reasons": dict(c.reject_reasons),
                "steps": c.steps,
                "step_errors": c.step_errors,
                "setpoints_sent": c.setpoints_sent,
                "telemetry_msgs": c.telemetry_msgs,
            },
        }

    async def _leave_vehicle_safe(self, reason: ExitReason) -> None:
        """After every task has ended: hold or land (best effort if the link is gone)."""
        if not self.airborne:
            return
        mode = MODE_LAND if self.config.on_exit == "land" else MODE_HOLD
        try:
            async with asyncio.timeout(self.clock.wall_s(5.0) + 1.0):
                await self.link.set_mode(mode)
            log.info("vehicle left in %s", mode)
        except (LinkError, TimeoutError) as exc:
            log.error(
                "could not switch to %s (%s); the autopilot's setpoint-loss failsafe takes over",
                mode,
                exc or type(exc).__name__,
            )
