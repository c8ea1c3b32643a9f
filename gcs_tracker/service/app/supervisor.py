"""The ``supervisor`` task: waits for a stop request and ends the task group.

A stop is requested by a signal handler, lost telemetry, a failed handshake, a stalled
tracker, the end of the fix source or the configured duration
(:meth:`app.state.ServiceState.request_stop`); the first reason is the exit code.
"""

from __future__ import annotations

from gcs_tracker.service.app.state import ServiceState


class StopService(Exception):
    """Raised by the supervisor to end the task group (and so cancel every task)."""


async def run_supervisor(state: ServiceState) -> None:
    """Raise :class:`StopService` once a stop is requested."""
    await state.stop_requested.wait()
    raise StopService
