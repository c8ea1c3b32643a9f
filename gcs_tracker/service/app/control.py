"""The ``control`` task: ``Tracker.step`` at the MPC rate, phase-locked to the fix epochs.

Each step hands the queued operations and the vehicle observation (the latest telemetry
in the paper's frame, by :mod:`gcs_tracker.frames`) to the stepper, off the event loop,
and turns the output into the MAVLink attitude command the setpoint task streams. The
schedule is :class:`domain.control_grid.ControlGrid`: 10 Hz on a deadline grid, and a
step at once on a new GPS epoch (once its fixes are in) so that a fix reaches the
vehicle without waiting for the next tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import replace

import numpy as np

from gcs_tracker import frames
from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import geodetic_to_enu
from gcs_tracker.core.tracker import TrackerRejection, VehicleObservation
from gcs_tracker.errors import InputError
from gcs_tracker.service.app.link_health import degraded_reason, step_delays
from gcs_tracker.service.app.state import GPS_EPOCH_S, ServiceState
from gcs_tracker.service.app.tracker_worker import Stepper
from gcs_tracker.service.domain.control_grid import ControlGrid
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.service_event import ServiceEventKind
from gcs_tracker.service.ports import VehicleTelemetry

log = logging.getLogger(__name__)

FIX_QUIET_S = 0.004  # an epoch's fixes are in: all active targets', none for this long ...
FIX_COALESCE_MAX_S = 0.015  # ... or this long after the first (wall s)
GRID_OFFSET_S = 0.005  # control grid: this long (wall s) after the scaled clock's dt ticks
LOCK_MARGIN_S = 0.008  # wall s the grid leaves for an epoch's arrival jitter (steps ~1 % long)


def observation(state: ServiceState, telem: VehicleTelemetry, t_s: float) -> VehicleObservation:
    """Telemetry (MAVLink: NED, aerospace) -> the core's observation (ENU, paper frame)."""
    if state.origin is None:
        raise InputError("no geodetic origin yet")
    if math.isfinite(telem.lat_deg) and math.isfinite(telem.lon_deg):
        east, north, _ = geodetic_to_enu(state.origin, telem.lat_deg, telem.lon_deg)
    elif state.origin_is_home:  # the local NED origin is home
        east, north, _ = frames.ned_to_enu(telem.pos_ned_m)
    else:
        raise InputError("no global position yet and the origin is not the vehicle's home")
    pos = np.array([east, north, telem.height_m])
    vel = frames.ned_to_enu(telem.vel_ned_m_s)
    phi, theta, _ = frames.mavlink_to_paper_attitude(telem.roll_rad, telem.pitch_rad, 0.5)
    return VehicleObservation(t_s=t_s, pos_m=pos, vel_m_s=vel, phi_rad=phi, theta_rad=theta)


def make_grid(clock: ScaledClock, control_rate_hz: float, loop_now: float) -> ControlGrid:
    """The control grid: ``GRID_OFFSET_S`` after the scaled clock's next multiple of dt."""
    dt_s = 1.0 / control_rate_hz
    to_boundary_s = dt_s - clock.now_s() % dt_s
    return ControlGrid(
        period_s=clock.wall_s(dt_s),
        next_t=loop_now + clock.wall_s(to_boundary_s) + GRID_OFFSET_S,
        margin_s=min(LOCK_MARGIN_S, 0.25 * clock.wall_s(dt_s)),
        ticks_per_epoch=max(1, round(GPS_EPOCH_S / dt_s)),
    )


class ControlTask:
    """Steps the tracker on the grid and keeps the latest command in the state."""

    def __init__(self, state: ServiceState, stepper: Stepper, clock: ScaledClock) -> None:
        self.state = state
        self.stepper = stepper
        self.clock = clock

    async def run(self) -> None:
        """Tracker.step on a 10 Hz deadline grid, phase-locked to the GPS fix epochs.

        A fix epoch that finds the last step at least ``dt / 2`` old is stepped on at
        once, once the rest of the epoch is in (a fix from every active target, or none
        for ``FIX_QUIET_S``, at most ``FIX_COALESCE_MAX_S``); the grid runs
        ``LOCK_MARGIN_S / 10`` slow per tick after an epoch so the lock holds. It starts
        ``GRID_OFFSET_S`` after a multiple of ``dt`` of the scaled clock, just after the
        fixes of receivers on the GPS second arrive, so even the first epoch finds it
        locked.
        """
        loop = asyncio.get_running_loop()
        grid = make_grid(self.clock, self.state.config.control_rate_hz, loop.time())
        new_fix = self.state.new_fix
        while True:
            woke_on_fix = False
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout_at(grid.next_t):
                    await new_fix.wait()
                    woke_on_fix = True
            if woke_on_fix:
                await self.coalesce_epoch(loop)
                if not grid.fix(loop.time()):
                    continue  # too soon after a step: at dt / 2 after it
            else:
                grid.tick(loop.time())
            await self.step()

    async def coalesce_epoch(self, loop: asyncio.AbstractEventLoop) -> None:
        """Wait until the fixes of one GPS epoch are in: every active target's, or none
        for ``FIX_QUIET_S``, or ``FIX_COALESCE_MAX_S`` after the first."""
        st = self.state
        until = loop.time() + FIX_COALESCE_MAX_S
        while True:
            st.new_fix.clear()
            left = min(FIX_QUIET_S, until - loop.time())
            if left <= 0 or st.epoch.complete(st.targets.active_ids()):
                return
            try:
                async with asyncio.timeout(left):
                    await st.new_fix.wait()
            except TimeoutError:
                return

    async def step(self) -> None:
        """Queued fixes/staleness into the tracker, then one Tracker.step, off the loop.

        The numerics (tens of ms with many particles) run in the stepper's worker thread
        or process, so the setpoint stream and the telemetry keep their timing.
        """
        st = self.state
        if st.tracking and self.link_degraded():
            return
        obs = None
        if st.tracking and st.telemetry is not None and st.origin is not None:
            try:
                obs = observation(st, st.telemetry, self.clock.now_s())
                if st.config.delay_compensation:
                    age_s, delay_s = step_delays(st.link, time.monotonic(), self.clock.speed)
                    obs = replace(obs, obs_age_s=age_s, cmd_delay_s=delay_s)
            except InputError as exc:
                st.counters.step_errors += 1
                log.warning("no observation for the step: %s", exc)
        if obs is None and not st.pending:
            return
        ops, st.pending = st.pending, []
        rx, st.latency.rx_pending = st.latency.rx_pending, []
        t0 = time.perf_counter()
        result = await self.stepper.step(ops, obs)
        st.counters.step_wall_s.append(time.perf_counter() - t0)
        for text in result.refusals:
            st.counters.tracker_refusals += 1
            log.warning("refused by the tracker: %s", text)
        if result.error is not None:
            st.counters.step_errors += 1
            log.warning("tracker step failed: %s", result.error)
        out = result.output
        if out is None:
            st.latency.rx_pending[:0] = rx  # not stepped: they count from their receipt still
            return
        st.latency.rx_in_command += rx
        st.counters.steps += 1
        st.last_output = out
        cmd = out.command
        st.command = frames.paper_to_mavlink_attitude_hover(
            float(cmd.phi_rad), float(cmd.theta_rad), float(cmd.thrust), st.hover_thrust01
        )
        st.command_t = asyncio.get_running_loop().time()
        for rejection in out.rejections:
            self.note_rejection(rejection)
        st.new_command.set()

    def link_degraded(self) -> bool:
        """Beyond the link's limits: say why (status, event) and stop (the exit holds)."""
        st, cfg = self.state, self.state.config
        why = degraded_reason(
            st.link, time.monotonic(), self.clock.speed, cfg.max_delay_s, cfg.max_telemetry_age_s
        )
        if why is None:
            return False
        if st.link.degraded is None:
            st.link.degraded = why
            log.error("link degraded: %s: stopping, the vehicle is held", why)
            st.emit(ServiceEventKind.LINK_DEGRADED, reason=why)
            st.request_stop(ExitReason.LINK_DEGRADED)
        return True

    def note_rejection(self, rejection: TrackerRejection) -> None:
        """A target the core rejected is reported (status and one event, with its reason)."""
        tid = rejection.target_id
        targets = self.state.targets
        if targets.state.get(tid) == "rejected":
            return
        targets.state[tid] = "rejected"
        targets.reasons[tid] = rejection.reason
        log.warning("target %s rejected: %s", tid, rejection.reason)
        self.state.emit(ServiceEventKind.REJECTED, tid, rejection.reason)
