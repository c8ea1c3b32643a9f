"""The ``setpoints`` task: SET_ATTITUDE_TARGET at a steady rate from the latest command.

On a deadline grid ``t0 + k / rate`` (20-50 Hz, never drifting, missed slots skipped
rather than burst); a fresh command is sent at once. A command older than
``max_command_age_s`` (scaled) is never sent: the stream stops and the service stops
with ``TRACKER_STALLED``, so the vehicle is held rather than left flying a stale
attitude. If the link says command was lost (``CommandLostError``), tracking ends
(``COMMAND_LOST``) and nothing more is sent. A link that swallows the task's cancel
(Python 3.11's ``asyncio.wait_for`` can) cannot keep it alive after the service's stop:
``cancel_safe`` raises it again.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import CommandLostError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.ports import VehicleLink

log = logging.getLogger(__name__)


async def run_setpoints(state: ServiceState, link: VehicleLink, clock: ScaledClock) -> None:
    """SET_ATTITUDE_TARGET on a deadline grid t0 + k * period (no drift); fresh at once."""
    loop = asyncio.get_running_loop()
    counters, latency = state.counters, state.latency
    period = clock.wall_s(1.0 / state.config.setpoint_rate_hz)
    max_age = clock.wall_s(state.config.max_command_age_s)
    deadline = loop.time()
    while True:
        fresh = False
        try:
            async with asyncio.timeout_at(deadline):
                await state.new_command.wait()
            fresh = True
        except TimeoutError:
            pass
        state.new_command.clear()
        now = loop.time()
        if not fresh:
            latency.setpoint_lateness_s.append(now - deadline)
            deadline += period
            if now > deadline:  # fell behind: skip the missed slots, never burst
                deadline += period * math.ceil((now - deadline) / period)
        if not state.tracking:
            continue
        # (until the first step can run -- origin "first_fix" before any fix -- the
        # level hover command of the handshake is streamed, as the stream began)
        if state.command_t > -math.inf and now - state.command_t > max_age:
            # the tracker produced nothing fresh (hung worker, every step failing):
            # never keep flying a stale attitude; stop the stream and hold
            counters.stale_commands += 1
            if state.exit_reason is None:
                log.error(
                    "no fresh command for %.2f s (limit %.2f s): setpoints stopped, holding",
                    clock.speed * (now - state.command_t),
                    state.config.max_command_age_s,
                )
            state.request_stop(ExitReason.TRACKER_STALLED)
            continue
        try:
            await cancel_safe(link.send_attitude(*state.command))  # a lost cancel: re-raised
        except CommandLostError as exc:  # the link saw it first: same path as telemetry
            log.error("%s: setpoints stopped, not taking command back", exc)
            state.lose_command(exc.reason)
            continue
        except InputError as exc:  # the link refuses an out-of-range setpoint
            counters.setpoint_errors += 1
            log.error("setpoint not sent: %s", exc)
            continue
        counters.setpoints_sent += 1
        counters.fresh_setpoints += fresh
        if latency.rx_in_command:  # the first send carrying those fixes' command
            sent = time.perf_counter()
            latency.fix_to_setpoint_s.extend(sent - t for t in latency.rx_in_command)
            latency.rx_in_command.clear()
