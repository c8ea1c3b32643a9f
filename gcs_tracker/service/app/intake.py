"""The ``mqtt-intake`` task: admitted fixes and target events into the tracker's queue.

:class:`app.fix_intake.FixIntake` parses and gates the raw messages; this task takes
what it admits. A fix is turned into the local ENU frame (the geodetic origin is the
vehicle's home, the first fix, or a fixed point) and queued as an :class:`AddFix` for
the control task's next step; stale targets are queued as :class:`MarkStale` (they
leave the framing), dropped and conflicting ones as :class:`DropTarget` (forgotten by
the tracker; a conflicting one is never followed again, see ``domain/fix_gate.py``),
each of these
transitions, and a target becoming active (first seen, or back), is logged, shown in the
status and emitted as a service event. The gate measures its radius from the
geodetic origin, or before there is one from the vehicle's home. The tracker itself
is only ever touched by the stepper's worker, so the event loop never waits for
numerics.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator

import numpy as np

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.errors import InputError
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.app.state import ServiceState, TargetStateName
from gcs_tracker.service.app.tracker_worker import AddFix, DropTarget, MarkStale
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import EventKind, FixGate, TargetEvent
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.service_event import ServiceEventKind
from gcs_tracker.service.ports import FixSource, RawMessage

log = logging.getLogger(__name__)

#: a gate event that takes a target out of the framing -> (the tracker's operation, the
#: status state, the service event, the log's words)
_Leaving = tuple[type[MarkStale] | type[DropTarget], TargetStateName, ServiceEventKind, str]
_LEAVING: dict[EventKind, _Leaving] = {
    EventKind.STALE: (MarkStale, "stale", ServiceEventKind.STALE, "stale"),
    EventKind.DROPPED: (DropTarget, "dropped", ServiceEventKind.DROPPED,
                        "dropped from the framing"),
    EventKind.CONFLICT: (DropTarget, "conflict", ServiceEventKind.CONFLICT,
                         "in conflict, out of the framing"),
}  # fmt: skip


class YieldingSource:
    """A fix source that lets the event loop run between messages.

    A burst (50 targets' fixes of one epoch) would otherwise be handled in one go,
    and the setpoint grid's next send would wait for all of it.
    """

    def __init__(self, source: FixSource) -> None:
        self._source = source

    async def wait_connected(self) -> None:
        await self._source.wait_connected()

    async def wait_disconnected(self) -> None:
        await self._source.wait_disconnected()

    async def messages(self) -> AsyncIterator[RawMessage]:
        async for message in self._source.messages():
            yield message
            await asyncio.sleep(0)


class IntakeTask:
    """Owns the :class:`FixIntake` and feeds the shared state from it."""

    def __init__(
        self, state: ServiceState, source: FixSource, gate: FixGate, clock: ScaledClock
    ) -> None:
        self.state = state
        self._source = source
        self.intake = FixIntake(
            YieldingSource(source),
            gate,
            self.ingest,
            on_event=self.on_target_event,
            clock=clock.now_s,
            reference=self.reference,
            log_interval_s=state.config.log_interval_s,
            topics=state.config.fix_topics,
            max_payload_bytes=state.config.max_payload_bytes,
            max_owntracks_payload_bytes=state.config.max_owntracks_payload_bytes,
        )

    def reference(self) -> tuple[float, float] | None:
        """Where the gate's radius is measured from: the origin, else the vehicle's home."""
        st = self.state
        point = st.origin
        if point is None and st.telemetry is not None:
            point = st.telemetry.home
        return None if point is None else (point.lat_deg, point.lon_deg)

    async def run(self) -> None:
        await self.intake.run()
        log.error("the fix source ended")
        self.state.request_stop(ExitReason.INTAKE_FAILED)

    async def watch_broker(self) -> None:
        """``broker_up`` once the broker has accepted the source (the take-off waits);
        then a hold each time its connection is lost, until it is back."""
        await self._source.wait_connected()
        log.info("MQTT broker accepted the connection")
        self.state.broker_up.set()
        while True:
            await self._source.wait_disconnected()
            self.hold_for_broker()
            await self._source.wait_connected()
            self.state.broker_lost = False
            log.warning("MQTT broker back: targets are framed again as their fixes arrive")
            self.state.emit(ServiceEventKind.RESUMED, reason="broker_back")

    def hold_for_broker(self) -> None:
        """The broker is lost: no fix can arrive, so every active target is stale at once
        and the tracker holds the vehicle where it is (rather than fly the predictions
        until the gate's ``stale_after_s``); the status and a ``holding`` event say why."""
        st = self.state
        st.broker_lost = True
        active = sorted(st.targets.active_ids())
        log.warning("MQTT broker lost: holding where the vehicle is (%d targets stale)",
                    len(active))  # fmt: skip
        st.emit(ServiceEventKind.HOLDING, reason="broker_lost", n_targets=len(active))
        for tid in active:
            st.pending.append(MarkStale(tid))
            st.targets.state[tid] = "stale"
            st.targets.reasons[tid] = "broker lost"
            st.emit(ServiceEventKind.STALE, tid, "broker lost",
                    last_fix_t_s=st.targets.last_fix_t_s.get(tid))  # fmt: skip

    def ingest(self, fix: TargetFix) -> None:
        """An admitted fix into the tracker queue (raises InputError: counted by the intake)."""
        st = self.state
        if st.origin is None and st.config.origin_mode == "first_fix":
            st.origin = GeoOrigin(fix.lat_deg, fix.lon_deg)
            log.info("geodetic origin: the first fix (of %s) %s", fix.target_id, st.origin)
        if st.origin is None:
            raise InputError("no geodetic origin yet (waiting for the vehicle's home)")
        east, north, _ = geodetic_to_enu(st.origin, fix.lat_deg, fix.lon_deg)
        tid = fix.target_id
        st.pending.append(
            AddFix(tid, fix.t_s, np.array([east, north]), fix.speed_m_s, fix.course_rad)
        )
        previous = st.targets.state.get(tid)
        is_new = previous is None  # then more may be coming: wait for quiet
        if previous not in ("rejected", "active"):  # first seen, or back: framed again
            st.targets.state[tid] = "active"
            st.targets.reasons.pop(tid, None)
            st.emit(ServiceEventKind.ACTIVE, tid, previous=previous, last_fix_t_s=fix.t_s)
        st.targets.last_fix_t_s[tid] = fix.t_s
        st.latency.rx_pending.append(time.perf_counter())
        st.targets.changed_t_s.pop(tid, None)
        st.epoch.note(tid, fix.t_s, is_new)
        st.fix_admitted.set()
        for observer in st.fix_observers:
            observer(fix)
        st.new_fix.set()

    def on_target_event(self, event: TargetEvent) -> None:
        """Stale targets leave the framing; dropped and conflicting ones are forgotten.

        Each transition arrives here once, in order, and is emitted as one service
        event (``stale``, ``dropped``, ``conflict``) for ``gcs-tracker/events``.
        """
        leave = _LEAVING.get(event.kind)
        if leave is None:
            return
        op, state, kind, what = leave
        st, tid = self.state, event.target_id
        if event.kind is EventKind.STALE and st.targets.state.get(tid) == "stale":
            return  # already out of the framing (the broker was lost): said once
        if event.kind is EventKind.CONFLICT:
            reason = event.reason or "two inconsistent streams"
        else:
            reason = f"no fix for {event.t_s - event.last_fix_t_s:.1f} s"
        st.pending.append(op(tid))
        st.targets.state[tid] = state
        st.targets.reasons[tid] = reason
        log.warning("target %s %s: %s", tid, what, reason)
        st.emit(kind, tid, reason, last_fix_t_s=event.last_fix_t_s)
        if event.kind is not EventKind.STALE:
            st.targets.changed_t_s[tid] = event.t_s  # leaves the status status_forget_s later
