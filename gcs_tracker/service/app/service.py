"""The real-time service: one ``asyncio.TaskGroup`` of named tasks over a shared state.

Tasks (all in one group, so one failure stops them all and nothing is left running),
one module each:

``mqtt-intake`` (``app/intake.py``)
    raw MQTT messages parsed and gated (:class:`app.fix_intake.FixIntake`: GPS-time
    order, staleness on the scaled clock) into the tracker's queue; stale targets leave
    the framing, dropped ones are forgotten, both logged.
``follow-target-intake`` (``app/intake.py``), when a FOLLOW_TARGET source is configured
    the MAVLink fixes (``adapters/mavlink/follow_target.py``) through the same intake
    and gate as MQTT's.
``telemetry`` (``app/telemetry.py``)
    the vehicle's telemetry, a silence watchdog (``TELEMETRY_LOST``) and the in-flight
    hover-thrust estimate.
``broker-up`` (``app/intake.py``)
    sets ``broker_up`` once the broker has accepted the fix source's credentials; then,
    each time the connection is lost, every target is made stale at once (the vehicle
    holds where it is) until it is back.
``vehicle`` (``app/vehicle.py``)
    the handshake (HEARTBEAT, wait for ``broker_up`` and the first admitted fix, arm,
    take off, stream setpoints, attitude control); a broker that refuses the credentials
    ends the service (``BROKER_REFUSED``) before anything is armed.
``control`` (``app/control.py``)
    ``Tracker.step`` at the MPC rate (10 Hz), phase-locked to the GPS fix epochs, off
    the event loop (``app/tracker_worker.py``).
``setpoints`` (``app/setpoints.py``)
    SET_ATTITUDE_TARGET at a steady rate (20-50 Hz) from the latest command; a command
    older than ``max_command_age_s`` is never sent (``TRACKER_STALLED``).
``status`` (``app/status.py``)
    the status document to a :class:`ports.StatusSink`.
``events`` (``app/events.py``)
    service events (targets stale, dropped, active, rejected; tracking started and
    stopped) from a bounded queue to the same sink, in order.
``ui-snapshot`` and ``ui-server`` (``app/view.py``), when a page is configured
    the view document for the operator's page at its own rate, offered to a
    :class:`ports.ViewSink` that never waits, and the page's server; a failing page
    server is logged and leaves the other tasks flying.
``supervisor`` (``app/supervisor.py``)
    waits for a stop request (signal, lost telemetry, duration), gives the events
    task a moment to publish ``tracking_stopped``, and ends the group.

After the group ends the vehicle is left hovering (AUTO.LOITER) or landing: the stop
command is sent only after every task has finished, so never in the middle of a command.
All durations are in the scaled clock (``--speed``): every peer runs the same clock.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.core.tracker import TrackerOutput
from gcs_tracker.errors import BrokerError, BrokerRefusedError, ConfigError, LinkError
from gcs_tracker.service.app.control import ControlTask
from gcs_tracker.service.app.events import run_events
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.app.gimbal_pointing import release_gimbal, run_gimbal
from gcs_tracker.service.app.intake import IntakeTask
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.setpoints import run_setpoints
from gcs_tracker.service.app.state import ServiceCounters, ServiceState
from gcs_tracker.service.app.status import run_status, status_document
from gcs_tracker.service.app.supervisor import StopService, run_supervisor
from gcs_tracker.service.app.telemetry import run_telemetry
from gcs_tracker.service.app.tracker_worker import SteppableTracker, Stepper, ThreadStepper
from gcs_tracker.service.app.vehicle import leave_vehicle_safe, run_handshake
from gcs_tracker.service.app.view import ViewConfig, ViewRecorder, run_page_server, run_view
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.gimbal_report import GimbalPointingConfig, GimbalState
from gcs_tracker.service.domain.hover_thrust import HoverThrustEstimator
from gcs_tracker.service.ports import (
    FixSource,
    GimbalControl,
    StatusSink,
    VehicleLink,
    VehicleTelemetry,
    ViewSink,
)

log = logging.getLogger(__name__)


class TrackerService:
    """Wires the tasks over one :class:`ServiceState`; :meth:`run` returns the ExitReason.

    Parameters
    ----------
    tracker : SteppableTracker or None
        The pure tracking core (``core.tracker.Tracker``), stepped in a worker thread;
        None when ``stepper`` builds its own (the service's ``ProcessStepper``).
    link : ports.VehicleLink
        The vehicle (pymavlink, MAVSDK, or the in-memory fake). The link sends the
        companion HEARTBEAT at 1 Hz itself once connected.
    source : ports.FixSource
        Raw MQTT messages (``MqttFixSource``) or ``MemoryFixSource`` in tests.
    gate : domain.fix_gate.FixGate
        Per-target ordering by GPS time and staleness, on the scaled clock.
    status : ports.StatusSink
        Receives the status document at ``status_rate_hz`` and every service event.
    config : ServiceConfig
    clock : ScaledClock
    stepper : tracker_worker.Stepper, optional
        Where the tracker runs (by default ``tracker`` in a worker thread).
    view : ports.ViewSink, optional
        The operator's page (``adapters.web.server.PageServer``); None: no page.
    view_config : app.view.ViewConfig, optional
        What the page shows and how often (the camera, the limits, the rate).
    more_sources : mapping of str to ports.FixSource, optional
        Further fix sources by task name (``{"follow-target-intake": FollowTargetSource}``),
        each consumed by a task of its own through the same intake and gate.
    gimbal : (ports.GimbalControl or None, GimbalPointingConfig), optional
        Point the camera gimbal (``app/gimbal_pointing.py``); a None control (a backend
        without one) is reported as ``unsupported``. Default: not commanded.
    """

    def __init__(
        self,
        tracker: SteppableTracker | None,
        link: VehicleLink,
        source: FixSource,
        gate: FixGate,
        status: StatusSink,
        config: ServiceConfig,
        clock: ScaledClock,
        stepper: Stepper | None = None,
        view: ViewSink | None = None,
        view_config: ViewConfig | None = None,
        more_sources: Mapping[str, FixSource] | None = None,
        gimbal: tuple[GimbalControl | None, GimbalPointingConfig] | None = None,
    ) -> None:
        if stepper is None:
            if tracker is None:
                raise ConfigError("TrackerService needs a tracker or a stepper")
            stepper = ThreadStepper(tracker)
        self.tracker = tracker
        self.stepper: Stepper = stepper
        self.link = link
        self.status_sink = status
        self.config = config
        self.clock = clock
        self.state = ServiceState(config, clock.now_s)
        self.gimbal = gimbal
        if gimbal is not None and gimbal[1].control == "require":
            self.state.gimbal_found.clear()  # no arming before the gimbal manager answers
        self._intake = IntakeTask(self.state, source, gate, clock)
        self._more_sources = dict(more_sources or {})
        self._control = ControlTask(self.state, self.stepper, clock)
        self.view = view
        self.view_recorder = (
            None
            if view is None
            else ViewRecorder(self.state, self.intake, view_config or ViewConfig())
        )

    # ------------------------------------------------------------ what callers read

    @property
    def intake(self) -> FixIntake:
        return self._intake.intake

    @property
    def counters(self) -> ServiceCounters:
        return self.state.counters

    @property
    def tracking(self) -> bool:
        return self.state.tracking

    @property
    def origin(self) -> GeoOrigin | None:
        return self.state.origin

    @property
    def telemetry(self) -> VehicleTelemetry | None:
        return self.state.telemetry

    @property
    def last_output(self) -> TrackerOutput | None:
        return self.state.last_output

    @property
    def exit_reason(self) -> ExitReason | None:
        return self.state.exit_reason

    @property
    def hover(self) -> HoverThrustEstimator | None:
        return self.state.hover

    @property
    def hover_thrust01(self) -> float:
        """The thrust01 the commands map T = 0 to: the estimate, or the configured value."""
        return self.state.hover_thrust01

    @property
    def setpoint_lateness_s(self) -> deque[float]:
        """Each grid send's lateness behind its deadline (wall s): the stream's jitter."""
        return self.state.latency.setpoint_lateness_s

    @property
    def fix_to_setpoint_s(self) -> deque[float]:
        """Per fix: receipt to the first setpoint carrying its command (wall s)."""
        return self.state.latency.fix_to_setpoint_s

    @property
    def fix_observers(self) -> list[Callable[[TargetFix], None]]:
        """Called with each admitted fix (a benchmark records its receipt)."""
        return self.state.fix_observers

    def status(self) -> dict[str, Any]:
        """The status document published on ``gcs-tracker/status`` (JSON-ready)."""
        return status_document(self.state, self.intake, self.clock.now_s())

    # ------------------------------------------------------------------ running

    async def _run_gimbal(self, gimbal: GimbalControl | None, config: GimbalPointingConfig) -> None:
        if gimbal is not None:
            await run_gimbal(self.state, gimbal, config, self.state.gimbal, self.clock)
            return
        text = "this link has no gimbal control"
        self.state.gimbal.enter(GimbalState.UNSUPPORTED, text)
        if config.control == "require":
            log.error("gimbal: %s and camera.gimbal_control = require: stopping", text)
            self.state.request_stop(ExitReason.HANDSHAKE_FAILED)
        else:
            log.warning("gimbal: %s; flying with nadir assumed, not known", text)

    def request_stop(self, reason: ExitReason = ExitReason.STOPPED) -> None:
        """Ask the service to stop (signal handlers call this); the first reason wins."""
        self.state.request_stop(reason)

    async def run(self) -> ExitReason:
        """Run every task in one TaskGroup, then leave the vehicle hovering or landing."""
        try:
            await self.stepper.start()
        except LinkError as exc:
            log.error("the tracker could not start: %s", exc)
            return ExitReason.LINK_FAILED
        st, link, clock = self.state, self.link, self.clock
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(run_supervisor(st), name="supervisor")
                tg.create_task(run_telemetry(st, link, clock), name="telemetry")
                tg.create_task(self._intake.run(), name="mqtt-intake")
                tg.create_task(self._intake.watch_broker(), name="broker-up")
                for name, more in self._more_sources.items():
                    tg.create_task(self._intake.run_source(more, name), name=name)
                tg.create_task(run_handshake(st, link, clock), name="vehicle")
                tg.create_task(self._control.run(), name="control")
                tg.create_task(run_setpoints(st, link, clock), name="setpoints")
                tg.create_task(run_status(st, self.intake, self.status_sink, clock), name="status")
                tg.create_task(run_events(st.events, self.status_sink), name="events")
                if self.gimbal is not None:
                    tg.create_task(self._run_gimbal(*self.gimbal), name="gimbal")
                if self.view is not None and self.view_recorder is not None:
                    tg.create_task(
                        run_view(self.view_recorder, self.view, clock.now_s), name="ui-snapshot"
                    )
                    tg.create_task(run_page_server(self.view), name="ui-server")
        except* StopService:
            pass
        except* BrokerRefusedError as eg:
            log.error("MQTT broker refused the credentials: %s", eg.exceptions[0])
            st.request_stop(ExitReason.BROKER_REFUSED)
        except* LinkError as eg:
            log.error("vehicle link failed: %s", eg.exceptions[0])
            st.request_stop(ExitReason.LINK_FAILED)
        except* BrokerError as eg:
            log.error("MQTT broker lost: %s", eg.exceptions[0])
            st.request_stop(ExitReason.INTAKE_FAILED)
        reason = st.exit_reason if st.exit_reason is not None else ExitReason.STOPPED
        await leave_vehicle_safe(st, link, clock)
        if self.gimbal is not None and self.gimbal[0] is not None:
            await release_gimbal(self.gimbal[0], st.gimbal, clock, self.config.command_timeout_s)
        await self.stepper.close()
        log.info("service stopped: %s (exit code %d)", reason.name, int(reason))
        return reason
