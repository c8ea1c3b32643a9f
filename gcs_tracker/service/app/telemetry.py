"""The ``telemetry`` task: the vehicle's telemetry into the shared state.

A silence longer than ``telemetry_timeout_s`` (scaled) stops the service with
``TELEMETRY_LOST``. While our commands are flown (the firmware's control mode: PX4
OFFBOARD, ArduCopter GUIDED / GUIDED_NOGPS; ``domain/autopilot_conventions.py``) each
sample updates the hover-thrust estimate (:mod:`gcs_tracker.service.domain.hover_thrust`),
with which the control task maps the paper's T to MAVLink thrust01; in any other mode it restarts.

Command authority: while tracking, a snapshot that is not armed and in a control mode means
someone or something else took command (a pilot, another ground station, a failsafe):
tracking ends at once (``ServiceState.lose_command``, exit ``COMMAND_LOST``) and the
service commands nothing more.

Battery: while tracking, a reported charge below ``return_below_battery_share`` stops the
service with ``BATTERY_LOW``, which hands the vehicle back with a return (the firmware's
return mode: PX4 AUTO.RTL, ArduCopter RTL).
"""

from __future__ import annotations

import asyncio
import logging
import time

from gcs_tracker.clock import ScaledClock
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.autopilot_conventions import conventions
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.ports import VehicleLink

log = logging.getLogger(__name__)


async def run_telemetry(state: ServiceState, link: VehicleLink, clock: ScaledClock) -> None:
    """Follow the link's telemetry until it falls silent (then request the stop)."""
    await state.link_up.wait()  # the handshake times the connection itself
    timeout_s = state.config.telemetry_timeout_s
    timeout_wall_s = clock.wall_s(timeout_s)
    it = aiter(link.telemetry())
    while True:
        try:
            async with asyncio.timeout(timeout_wall_s):
                snap = await anext(it)
        except (TimeoutError, StopAsyncIteration):
            log.error("no telemetry for %.1f s: stopping", timeout_s)
            state.request_stop(ExitReason.TELEMETRY_LOST)
            return
        state.telemetry = snap
        state.link.telemetry_rx_t = time.monotonic()
        state.link.rtt_s = link.round_trip_s()
        state.counters.telemetry_msgs += 1
        in_control = conventions(snap.autopilot).in_control(snap.armed, snap.mode)
        if state.tracking and not in_control:
            reason = "disarmed" if not snap.armed else f"mode {snap.mode}"
            log.error("command lost (%s): setpoints stopped, not taking command back", reason)
            state.lose_command(reason)
        share = state.config.return_below_battery_share
        if state.tracking and snap.battery_remaining_frac < share:  # NaN: not reported
            log.warning(
                "battery at %.0f %% < %.0f %%: stopping, returning to launch",
                100.0 * snap.battery_remaining_frac,
                100.0 * share,
            )
            state.request_stop(ExitReason.BATTERY_LOW)
        if state.hover is not None:  # only while it flies our commands
            if state.tracking and in_control:
                state.hover.update(
                    snap.t_s, snap.vel_ned_m_s[2], snap.roll_rad, snap.pitch_rad,
                    state.command[2],
                )  # fmt: skip
            else:
                state.hover.restart()
        state.telemetry_seen.set()
