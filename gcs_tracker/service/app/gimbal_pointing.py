"""The ``gimbal`` task: point the gimbaled camera at nadir, watch it, hand it back.

The core's gimbaled camera model assumes a stabilised camera looking straight down; this
task makes a real gimbal do so through its gimbal manager (MAVLink gimbal protocol v2),
following the protocol's cooperative rules:

1. Once the link is up: MAV_CMD_REQUEST_MESSAGE for GIMBAL_MANAGER_INFORMATION. No
   answer within ``discovery_timeout_s``: ``absent``, logged; with ``control = require``
   the handshake fails (HANDSHAKE_FAILED; it does not arm before a manager answered,
   ``state.gimbal_found``), else the flight goes on, nadir assumed.
2. GIMBAL_MANAGER_STATUS says who is in primary control: someone else (not nobody, not
   us) leaves the gimbal alone (``held_by_other``; the tracker never fights a pilot).
3. MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE to take primary control, then
   MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW to the configured pitch (-90) with roll and pitch
   locked to the horizon, yaw 0 from the heading; each waits for its COMMAND_ACK.
   A refusal: ``refused``, logged, the flight goes on.
4. GIMBAL_DEVICE_ATTITUDE_STATUS is watched: within ``tolerance_deg`` of the pitch is
   ``at_nadir`` (the time from the ACK, in the vehicle's own status time, is reported);
   not there within ``nadir_timeout_s``: ``not_at_nadir``, a warning, and the flight
   goes on (the operator is told the camera model's assumption does not hold; stopping
   would not point the camera either). The bound is the vehicle's time (status
   ``time_boot_ms``), not the host's. Later drift beyond the tolerance is reported
   the same way, and another controller taking primary control is ``taken_over``.
5. When the service ends, :func:`release_gimbal` hands primary control back (if held).

The pitch seen is in the status document (``gimbal``) throughout.
"""

from __future__ import annotations

import asyncio
import logging

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import LinkError
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.gimbal_report import (
    GimbalAttitude,
    GimbalPointingConfig,
    GimbalReport,
    GimbalState,
)
from gcs_tracker.service.ports import GimbalControl

log = logging.getLogger(__name__)

NOBODY = (0, 0)


async def run_gimbal(
    state: ServiceState,
    gimbal: GimbalControl,
    config: GimbalPointingConfig,
    report: GimbalReport,
    clock: ScaledClock,
) -> None:
    """Steps 1-4 of the module doc; returns when pointing is settled or abandoned.

    Never raises for the gimbal's sake: every outcome is a state of ``report``.
    """
    wall = clock.wall_s
    await state.link_up.wait()
    report.enter(GimbalState.DISCOVERING)
    info = await gimbal.discover(wall(config.discovery_timeout_s))
    if info is None:
        text = f"no gimbal manager answered in {config.discovery_timeout_s:g} s"
        report.enter(GimbalState.ABSENT, text)
        if config.control == "require":
            log.error("gimbal: %s and camera.gimbal_control = require: stopping", text)
            state.request_stop(ExitReason.HANDSHAKE_FAILED)
        else:
            log.warning("gimbal: %s; flying with nadir assumed, not known", text)
        return
    log.info("gimbal manager found: device %d", info.device_id)
    state.gimbal_found.set()  # with control = require, arming may go on now
    await asyncio.sleep(0)  # let a GIMBAL_MANAGER_STATUS that came with it be read
    held = gimbal.primary_control()
    report.primary = held
    if held is not None and held not in (NOBODY, gimbal.ours):
        text = f"primary control held by {held[0]}/{held[1]}: not taken"
        report.enter(GimbalState.HELD_BY_OTHER, text)
        log.warning("gimbal: %s; flying with nadir assumed, not known", text)
        return
    report.enter(GimbalState.COMMANDING)
    timeout = wall(state.config.command_timeout_s)
    try:
        await gimbal.take_control(timeout)
        report.in_control = True
        report.ack_wall_s = await gimbal.point(config.pitch_deg, 0.0, timeout)
    except LinkError as exc:
        report.enter(GimbalState.REFUSED, str(exc))
        log.warning("gimbal: %s; flying with nadir assumed, not known", exc)
        return
    acked = gimbal.attitude()
    report.enter(GimbalState.SLEWING, f"PITCHYAW {config.pitch_deg:g} deg accepted")
    ack_ms = report.ack_wall_s * 1e3
    log.info("gimbal: PITCHYAW %g deg accepted in %.0f ms", config.pitch_deg, ack_ms)
    await _watch(gimbal, config, report, clock, None if acked is None else acked.t_s)


def _at_pitch(att: GimbalAttitude, config: GimbalPointingConfig) -> bool:
    return abs(att.pitch_deg - config.pitch_deg) <= config.tolerance_deg


async def _watch(
    gimbal: GimbalControl,
    config: GimbalPointingConfig,
    report: GimbalReport,
    clock: ScaledClock,
    acked_t_s: float | None,
) -> None:
    """Follow the attitude status: reaching the pitch, missing the bound, drifting, takeover.

    The bound is vehicle time (the statuses' own ``time_boot_ms`` since the last status
    before the ACK), so a slowed vehicle or host does not make a slew look late; a gimbal
    that sends no status for the bound (scaled time) is reported as well.
    """
    start_t_s = acked_t_s
    bound_s = config.nadir_timeout_s
    while True:
        slewing = report.state is GimbalState.SLEWING
        try:
            att: GimbalAttitude | None = await gimbal.next_attitude(
                clock.wall_s(bound_s if slewing else 1.0)
            )
        except LinkError:  # no status in time, or the link closed
            if slewing:
                text = f"no GIMBAL_DEVICE_ATTITUDE_STATUS for {bound_s:g} s"
                report.enter(GimbalState.NOT_AT_NADIR, text)
                log.warning("gimbal: %s; flying on, its pitch is unknown", text)
            await asyncio.sleep(clock.wall_s(0.05))
            att = None
        held = gimbal.primary_control()
        if held is not None:
            report.primary = held
        if held is not None and held not in (NOBODY, gimbal.ours):
            report.enter(GimbalState.TAKEN_OVER, f"primary control taken by {held[0]}/{held[1]}")
            log.warning("gimbal: %s: not taking it back", report.detail)
            return
        if att is None:
            continue
        start_t_s = att.t_s if start_t_s is None else start_t_s
        report.pitch_deg = att.pitch_deg
        there = _at_pitch(att, config)
        if there and report.state is not GimbalState.AT_NADIR:
            if report.nadir_after_s is None:
                report.nadir_after_s = att.t_s - start_t_s
            report.enter(GimbalState.AT_NADIR, "")
            log.info(
                "gimbal at %.1f deg, %.2f s after the ACK", att.pitch_deg, report.nadir_after_s
            )
        elif not there and slewing and att.t_s - start_t_s >= bound_s:
            text = (
                f"not within {config.tolerance_deg:g} deg of {config.pitch_deg:g} deg after "
                f"{bound_s:g} s (pitch {att.pitch_deg:.1f} deg)"
            )
            report.enter(GimbalState.NOT_AT_NADIR, text)
            log.warning("gimbal: %s; flying on, the camera is not where the model assumes", text)
        elif not there and report.state is GimbalState.AT_NADIR:
            report.enter(GimbalState.NOT_AT_NADIR, f"drifted to {att.pitch_deg:.1f} deg")
            log.warning("gimbal: %s", report.detail)


async def release_gimbal(
    gimbal: GimbalControl, report: GimbalReport, clock: ScaledClock, timeout_s: float
) -> None:
    """Hand primary control back when the service ends, if we took it (best effort)."""
    if not report.in_control or report.state is GimbalState.TAKEN_OVER:
        return
    if gimbal.primary_control() not in (None, gimbal.ours):
        return  # someone else holds it now: theirs to keep
    try:
        await gimbal.release(clock.wall_s(timeout_s))
    except LinkError as exc:
        log.warning("gimbal: could not release control: %s", exc)
        return
    report.enter(GimbalState.RELEASED, "primary control released")
    log.info("gimbal: primary control released")
