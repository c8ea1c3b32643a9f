"""What the service's tasks share: one event loop, so plain fields and asyncio events.

Each task module reads and writes :class:`ServiceState`; who writes what:

* intake (``app/intake.py``): ``pending`` ops, ``targets``, ``epoch``, ``rx_pending``,
  ``origin`` (origin mode ``first_fix``), ``new_fix``, ``broker_up``, ``fix_admitted``,
  ``broker_lost`` (while the connection is down: every target is stale, the vehicle holds);
* telemetry (``app/telemetry.py``): ``telemetry``, ``link``, ``hover``, ``telemetry_seen``;
* vehicle (``app/vehicle.py``): ``origin`` (mode ``home``), ``airborne``, ``tracking``,
  ``link_up``, ``command_t`` (when tracking begins);
* telemetry and setpoints: :meth:`ServiceState.lose_command` (``tracking`` back to
  False, ``tracking_reason``, ``command_lost``) when the vehicle leaves our control;
* control (``app/control.py``): ``command``, ``command_t``, ``last_output``,
  ``targets`` (rejections), ``new_command``;
* setpoints (``app/setpoints.py``): the setpoint counters and latencies;
* any task: :meth:`ServiceState.request_stop`, which the supervisor waits for, and
  :meth:`ServiceState.emit` into ``events`` (published by the events task,
  ``app/events.py``). Setting ``tracking`` to True emits ``tracking_started``; the first
  stop request emits ``tracking_stopped`` with the exit reason.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from gcs_tracker import frames
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.core.tracker import TrackerOutput
from gcs_tracker.service.app.events import EventQueue
from gcs_tracker.service.app.link_health import LinkHealth
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.tracker_worker import TrackerOp
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.gimbal_report import GimbalReport
from gcs_tracker.service.domain.hover_thrust import HoverThrustEstimator
from gcs_tracker.service.domain.service_event import DetailValue, ServiceEvent, ServiceEventKind
from gcs_tracker.service.ports import VehicleTelemetry

TargetStateName = Literal["active", "stale", "dropped", "rejected", "conflict"]
GPS_EPOCH_S = 1.0  # receivers fix on the GPS second (1 Hz)


@dataclass
class ServiceCounters:
    """Counts the status document reports (``service``), and the step durations."""

    steps: int = 0
    step_errors: int = 0
    setpoints_sent: int = 0
    setpoint_errors: int = 0
    stale_commands: int = 0  # setpoint slots skipped because the command was too old
    fresh_setpoints: int = 0
    telemetry_msgs: int = 0
    tracker_refusals: int = 0
    step_wall_s: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))


@dataclass
class TargetBook:
    """What the status reports per target: state and why (stale, dropped, rejected)."""

    last_fix_t_s: dict[str, float] = field(default_factory=dict)
    state: dict[str, TargetStateName] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)
    changed_t_s: dict[str, float] = field(default_factory=dict)  # dropped/conflict since

    def active_ids(self) -> set[str]:
        return {tid for tid, state in self.state.items() if state == "active"}

    def forget_before(self, t_s: float) -> None:
        """Remove the dropped and conflicting targets that became so before ``t_s``."""
        for tid in [k for k, t in self.changed_t_s.items() if t < t_s]:
            for book in (self.last_fix_t_s, self.state, self.reasons, self.changed_t_s):
                book.pop(tid, None)


@dataclass
class FixEpoch:
    """The GPS epoch being received: its first fix's time and who has sent theirs."""

    t_s: float = -math.inf  # GPS time of the current epoch's first fix
    ids: set[str] = field(default_factory=set)  # targets that sent their fix of this epoch
    has_new: bool = False  # ... and whether one of them was new

    def note(self, target_id: str, t_s: float, is_new: bool) -> None:
        """A fix at GPS time ``t_s``: a new epoch if over half an epoch after the first."""
        if t_s > self.t_s + 0.5 * GPS_EPOCH_S:
            self.t_s = t_s
            self.ids = set()
            self.has_new = False
        self.ids.add(target_id)
        self.has_new |= is_new

    def complete(self, active_ids: set[str]) -> bool:
        """Every active target has sent its fix of this epoch (and none was new)."""
        if self.has_new:  # a target we did not know: others may be new too
            return False
        return active_ids <= self.ids


@dataclass
class LatencyBook:
    """Fix receipt to first setpoint sent (wall s), and the setpoint grid's lateness."""

    rx_pending: list[float] = field(default_factory=list)  # perf_counter() receipts, unstepped
    rx_in_command: list[float] = field(default_factory=list)  # stepped, command not yet sent
    fix_to_setpoint_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    setpoint_lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))


class ServiceState:
    """The state the tasks share; created by :class:`app.service.TrackerService`.

    ``now_s`` is the service's clock (scaled, Unix seconds): the time of its events.
    """

    def __init__(self, config: ServiceConfig, now_s: Callable[[], float] = time.time) -> None:
        self.config = config
        self.now_s = now_s
        self.events = EventQueue()
        self.counters = ServiceCounters()
        self.targets = TargetBook()
        self.epoch = FixEpoch()
        self.latency = LatencyBook()
        self.origin: GeoOrigin | None = config.origin
        self.origin_is_home = False
        self.telemetry: VehicleTelemetry | None = None
        self.link = LinkHealth()  # telemetry task: round trip and snapshot arrival
        self.last_output: TrackerOutput | None = None
        self.exit_reason: ExitReason | None = None
        self._tracking = False  # True while the vehicle flies our attitude setpoints
        self.tracking_reason: str | None = None  # why tracking ended, when it did
        self.command_lost: str | None = None  # set once the vehicle left our control
        self.airborne = False  # True once we armed it (so the exit must hold or land)
        self.stop_requested = asyncio.Event()
        self.link_up = asyncio.Event()
        self.broker_up = asyncio.Event()  # the broker accepted the fix source (intake)
        self.telemetry_seen = asyncio.Event()
        self.new_fix = asyncio.Event()
        self.fix_admitted = asyncio.Event()  # set at the first admitted fix, never cleared
        self.broker_lost = False  # the broker's connection is down (intake): holding
        self.new_command = asyncio.Event()
        self.hover: HoverThrustEstimator | None = (
            None if config.hover_estimator is None else HoverThrustEstimator(config.hover_estimator)
        )
        # the MAVLink (roll, pitch, thrust01) streamed; level hover until the first step
        self.command: tuple[float, float, float] = frames.paper_to_mavlink_attitude_hover(
            0.0, 0.0, 0.0, config.hover_thrust01
        )
        self.command_t = -math.inf  # loop time the command was made (or tracking began)
        self.pending: list[TrackerOp] = []  # tracker operations for the next step, in order
        self.fix_observers: list[Callable[[TargetFix], None]] = []  # e.g. a benchmark's
        self.gimbal = GimbalReport()  # the camera gimbal's pointing (app/gimbal_pointing.py)
        self.gimbal_found = asyncio.Event()  # arming waits for it (cleared when one is required)
        self.gimbal_found.set()

    @property
    def tracking(self) -> bool:
        """The vehicle is under the tracker's attitude control (PX4 OFFBOARD, ArduCopter GUIDED)."""
        return self._tracking

    @tracking.setter
    def tracking(self, on: bool) -> None:
        if on and not self._tracking:
            self.emit(ServiceEventKind.TRACKING_STARTED, on_exit=self.config.on_exit)
        self._tracking = on

    @property
    def holding(self) -> str | None:
        """Why the vehicle follows no target, or None when it does.

        ``waiting_for_fix`` (no admitted fix yet: nothing is armed or commanded),
        ``broker_lost`` (the MQTT connection is down: held where it was) or
        ``no_active_target`` (every target stale, dropped, rejected or in conflict).
        """
        if not self.fix_admitted.is_set():
            return "waiting_for_fix"
        if self.broker_lost:
            return "broker_lost"
        if not self.targets.active_ids():
            return "no_active_target"
        return None

    def emit(
        self,
        kind: ServiceEventKind,
        target_id: str | None = None,
        reason: str | None = None,
        **details: DetailValue,
    ) -> None:
        """Queue one event, stamped now (never waits; see :class:`app.events.EventQueue`)."""
        self.events.emit(ServiceEvent(kind, self.now_s(), target_id, reason, details))

    @property
    def hover_thrust01(self) -> float:
        """The thrust01 the commands map T = 0 to: the estimate, or the configured value."""
        return self.config.hover_thrust01 if self.hover is None else self.hover.estimate01

    def lose_command(self, reason: str) -> None:
        """The vehicle left our control: stop tracking and stop with ``COMMAND_LOST``.

        Nothing is commanded on this path (someone else has command), also when a stop
        was requested already for another reason (``command_lost`` is kept either way).
        """
        if not self.tracking:
            return
        self.command_lost = reason
        self.tracking_reason = f"command lost: {reason}"
        self.request_stop(ExitReason.COMMAND_LOST)  # its event says it was tracking
        self.tracking = False

    def request_stop(self, reason: ExitReason = ExitReason.STOPPED) -> None:
        """Ask the service to stop; the first reason wins (and is the one event)."""
        if self.exit_reason is None:
            self.exit_reason = reason
            self.emit(
                ServiceEventKind.TRACKING_STOPPED,
                reason=reason.name,
                exit_code=int(reason),
                was_tracking=self._tracking,
                tracking_reason=self.tracking_reason,
                on_exit=self.exit_action() if self.airborne else None,
            )
        self.stop_requested.set()

    def exit_action(self) -> str:
        """What the vehicle is commanded on the way out: ``"rtl"`` after BATTERY_LOW,
        else ``mavlink.on_exit`` (``"hold"`` or ``"land"``)."""
        return "rtl" if self.exit_reason is ExitReason.BATTERY_LOW else self.config.on_exit
