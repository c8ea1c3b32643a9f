"""The ``supervisor`` task: waits for a stop request and ends the task group.

A stop is requested by a signal handler, lost telemetry, a failed handshake, a stalled
tracker, the end of the fix source or the configured duration
(:meth:`app.state.ServiceState.request_stop`); the first reason is the exit code. The
request queues the ``tracking_stopped`` event; the supervisor lets the events task
publish it for at most ``EVENT_FLUSH_S`` (wall) before it ends the group, so a broker
that is slow or gone delays the hold or landing by no more than that.
"""

from __future__ import annotations

from gcs_tracker.service.app.state import ServiceState

EVENT_FLUSH_S = 0.25  # wall s the queued events get to go out before the group ends


class StopService(Exception):
    """Raised by the supervisor to end the task group (and so cancel every task)."""


async def run_supervisor(state: ServiceState, flush_s: float = EVENT_FLUSH_S) -> None:
    """Raise :class:`StopService` once a stop is requested (and the events are out)."""
    await state.stop_requested.wait()
    await state.events.drained(flush_s)
    raise StopService
