"""The ``status`` task: the status document, at ``status_rate_hz``, to a StatusSink.

The document (schema: :class:`domain.status_schema.StatusMessage`) holds the targets
(active, stale, dropped, rejected, conflict with reasons; a conflict with its evidence
counts), desired and actual altitude, the predicted in-frame share, the hover-thrust
estimate and the counters. It stays small whatever arrives: dropped and conflicting
targets leave it ``status_forget_s`` after they became so, per-target strings are cut
to ``MAX_TEXT_CHARS``, and ids never exceed the gate's ``max_id_chars``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from typing import Any

import numpy as np

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import BrokerError, InputError
from gcs_tracker.service.adapters.aio.cancellation import cancel_safe
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.app.link_health import link_status
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.ports import StatusSink

log = logging.getLogger(__name__)

MAX_TEXT_CHARS = 160  # a reason or message in the status is cut to this length


def cut(text: str | None, limit: int = MAX_TEXT_CHARS) -> str | None:
    """``text`` cut to ``limit`` characters (ending in ``...`` when cut)."""
    if text is None or len(text) <= limit:
        return text
    return text[: limit - 3] + "..."


def finite_or_none(value: float | None) -> float | None:
    """A finite float, or None (JSON has no NaN)."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def percentile_ms(values: deque[float], q: float) -> float:
    """A percentile of wall durations in ms (0.0 when there are none)."""
    return float(np.percentile(np.asarray(values), q) * 1e3) if values else 0.0


def status_document(state: ServiceState, intake: FixIntake, now_s: float) -> dict[str, Any]:
    """The status document published on ``gcs-tracker/status`` (JSON-ready)."""
    out = state.last_output
    telem = state.telemetry
    book = state.targets
    forget_before_s = now_s - state.config.status_forget_s
    targets: list[dict[str, Any]] = []
    for tid, t_fix in sorted(book.last_fix_t_s.items()):
        if book.changed_t_s.get(tid, now_s) < forget_before_s:
            continue
        entry: dict[str, Any] = {
            "id": tid,
            "state": book.state.get(tid, "active"),
            "age_s": round(now_s - t_fix, 3),
            "reason": cut(book.reasons.get(tid)),
        }
        if entry["state"] == "conflict":
            entry["counts"] = dict(intake.gate.conflict_counts(tid))
        targets.append(entry)
    last = intake.last_rejection
    c = state.counters
    return {
        "version": 1,
        "t_s": now_s,
        "tracking": state.tracking,
        "tracking_reason": state.tracking_reason,
        "holding": state.holding,
        "mode": None if telem is None else telem.mode,
        "armed": None if telem is None else telem.armed,
        "targets": targets,
        "stale": [t["id"] for t in targets if t["state"] == "stale"],
        "dropped": [t["id"] for t in targets if t["state"] == "dropped"],
        "rejected": {t["id"]: t["reason"] for t in targets if t["state"] == "rejected"},
        "conflict": {t["id"]: t["reason"] for t in targets if t["state"] == "conflict"},
        "desired_alt_m": None if out is None else finite_or_none(out.z_plan_m),
        "actual_alt_m": None if telem is None else finite_or_none(telem.height_m),
        "battery_remaining_share": None
        if telem is None
        else finite_or_none(telem.battery_remaining_frac),
        "predicted_in_frame_share": None if out is None else finite_or_none(out.predicted_in_frame),
        "hover_thrust01": round(state.hover_thrust01, 4),
        "hover_thrust": None if state.hover is None else dict(state.hover.counters),
        "intake": dict(intake.counters),
        "fix_rejections": dict(intake.rejections),
        "last_rejection": None if last is None else (last[0], cut(last[1])),
        "events": state.events.counters(),
        "link": link_status(state.link, time.monotonic()),
        "service": {
            "steps": c.steps,
            "step_errors": c.step_errors,
            "tracker_refusals": c.tracker_refusals,
            "step_ms_p50": percentile_ms(c.step_wall_s, 50),
            "step_ms_max": percentile_ms(c.step_wall_s, 100),
            "setpoints_sent": c.setpoints_sent,
            "stale_commands": c.stale_commands,
            "telemetry_msgs": c.telemetry_msgs,
        },
    }


async def run_status(
    state: ServiceState, intake: FixIntake, sink: StatusSink, clock: ScaledClock
) -> None:
    """Publish the status document every ``1 / status_rate_hz`` scaled seconds."""
    while True:
        await clock.sleep(1.0 / state.config.status_rate_hz)
        state.targets.forget_before(clock.now_s() - state.config.status_forget_s)
        try:
            # a sink may swallow our cancel (aiomqtt publish on 3.11): never loop on
            await cancel_safe(sink.publish(status_document(state, intake, clock.now_s())))
        except BrokerError as exc:  # the intake reconnects; status waits for it
            log.debug("status not published: %s", exc)
        except InputError as exc:  # a malformed document is a bug: say so, carry on
            log.error("status not published: %s", exc)
