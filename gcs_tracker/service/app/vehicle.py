"""The ``vehicle`` task: the handshake, then the exit that leaves the vehicle safe.

Handshake: HEARTBEAT (for ArduCopter with its GCS failsafe checked: the link's
``connect`` refuses one that would not catch the tracker's death), telemetry, the
geodetic origin (origin mode ``home``), the MQTT broker's acceptance of the fix source
(``broker_up``: nothing is armed before it), the first admitted fix (``fix_admitted``: no
flight without targets; a vehicle already airborne is left in the autopilot's mode, its
hold), with ``camera.gimbal_control = require`` the gimbal manager's answer
(``gimbal_found``), arm, take off to the start altitude, stream setpoints, switch to
attitude control (PX4 OFFBOARD, ArduCopter GUIDED: the link follows the firmware's
conventions); then the control loop flies. The companion HEARTBEAT at 1 Hz is sent by the
link itself from ``connect`` on (ports.py). Any failure stops the service with
``HANDSHAKE_FAILED``. With ``max_duration_s`` the task then requests a clean stop.

:func:`leave_vehicle_safe` runs after every task of the group has ended: hold
(AUTO.LOITER; ArduCopter LOITER), land or, after ``BATTERY_LOW``, return, so the stop
command is never sent in the middle of a command. Once command was lost it commands
nothing, whatever the exit reason (a loss seen after a stop was requested for another
reason counts too, and so does one the link saw first: its hand-back commands raise
``CommandLostError`` unsent): whoever took command keeps it. The link itself lets go of
its command authority before it sends its own hand-back, so the mode change that follows
is never read as a loss.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import TypeVar

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import CommandLostError, LinkError
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions, conventions
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.ports import VehicleLink, VehicleTelemetry

log = logging.getLogger(__name__)

T = TypeVar("T")


async def wait_for_telemetry(
    state: ServiceState, clock: ScaledClock, pick: Callable[[VehicleTelemetry], T | None],
    timeout_s: float,
) -> T:  # fmt: skip
    """Poll the telemetry until ``pick(telemetry)`` is truthy; scaled timeout."""
    async with asyncio.timeout(clock.wall_s(timeout_s)):
        while True:
            if state.telemetry is not None and (value := pick(state.telemetry)):
                return value
            await clock.sleep(0.05)


async def run_handshake(state: ServiceState, link: VehicleLink, clock: ScaledClock) -> None:
    """The handshake; any failure stops the service with HANDSHAKE_FAILED."""
    c = state.config
    wall = clock.wall_s
    try:
        await link.connect(timeout_s=wall(c.heartbeat_timeout_s))
        state.link_up.set()
        async with asyncio.timeout(wall(c.heartbeat_timeout_s)):
            await state.telemetry_seen.wait()
        if c.origin_mode == "home":
            state.origin = await wait_for_telemetry(
                state, clock, lambda t: t.home, c.heartbeat_timeout_s
            )
            state.origin_is_home = True
            log.info("geodetic origin: the vehicle's home %s", state.origin)
        if not state.broker_up.is_set():  # a refusal ends the service (BROKER_REFUSED)
            log.info("waiting for the MQTT broker to accept the connection")
            await state.broker_up.wait()
        if not state.fix_admitted.is_set():  # no flight without targets (status: holding)
            log.info("waiting for the first admitted fix: nothing armed or commanded")
            await state.fix_admitted.wait()
        telem = state.telemetry
        if telem is not None and telem.armed and telem.height_m > 0.9 * c.start_alt_m:
            log.info("vehicle already airborne at %.1f m", telem.height_m)
            state.airborne = True
        else:
            await state.gimbal_found.wait()  # camera.gimbal_control = require: found first
            await link.arm(timeout_s=wall(c.command_timeout_s))
            state.airborne = True
            await link.takeoff(c.start_alt_m, timeout_s=wall(c.takeoff_timeout_s))
        # PX4 needs a setpoint stream before OFFBOARD: the link streams level hover
        await link.start_attitude_control(*state.command, timeout_s=wall(c.command_timeout_s))
    except (LinkError, TimeoutError) as exc:
        log.error("vehicle handshake failed: %s", exc or type(exc).__name__)
        state.request_stop(ExitReason.HANDSHAKE_FAILED)
        return
    if state.origin is not None:  # steps can start now: the level hover command ages
        state.command_t = asyncio.get_running_loop().time()
    state.tracking = True
    log.info("tracking: attitude control (%s) engaged", _conventions(state).control_mode)
    if c.max_duration_s is not None:
        await clock.sleep(c.max_duration_s)
        log.info("tracked for %.1f s: stopping", c.max_duration_s)
        state.request_stop(ExitReason.STOPPED)


async def leave_vehicle_safe(state: ServiceState, link: VehicleLink, clock: ScaledClock) -> None:
    """After every task has ended: hold or land (best effort if the link is gone)."""
    if not state.airborne:
        return
    on_exit = state.exit_action()
    if state.command_lost is not None:  # also when another stop (BATTERY_LOW) came first
        log.warning("command lost (%s): not commanding %s", state.command_lost, on_exit)
        return
    wall_timeout = clock.wall_s(state.config.command_timeout_s)
    try:
        if on_exit == "rtl":
            await link.return_to_launch(timeout_s=wall_timeout)
        elif on_exit == "land":
            await link.land(timeout_s=wall_timeout)
        else:
            await link.hold(timeout_s=wall_timeout)
        conv = _conventions(state)
        left = {"rtl": conv.rtl_mode, "land": conv.land_mode}.get(on_exit, conv.hold_mode)
        log.info("vehicle left in %s", left)
    except CommandLostError as exc:  # the link saw the loss first: it commanded nothing
        log.warning("%s: not commanding %s", exc, on_exit)
    except (LinkError, TimeoutError) as exc:
        log.error(
            "could not %s (%s); the autopilot's setpoint-loss failsafe takes over",
            on_exit,
            exc or type(exc).__name__,
        )


def _conventions(state: ServiceState) -> AutopilotConventions:
    """The firmware's conventions as the telemetry names them (PX4's before any)."""
    return conventions("px4" if state.telemetry is None else state.telemetry.autopilot)
