"""Service events: one value per state change an operator needs to hear of at once.

A :class:`ServiceEvent` is what the service publishes on ``gcs-tracker/events`` (QoS 1,
not retained; docs/MQTT.md): a target going ``stale``, ``dropped``, ``active`` (first
seen, or back after stale or dropped) or ``rejected`` by the core, and the service's own
``tracking_started`` and ``tracking_stopped`` (with the exit reason), ``holding`` (the
broker was lost: every target stale, the vehicle held where it is) and ``resumed``. The status
document says where things stand; an event says what just changed, once.

The encoding (:func:`encode_event`) is one JSON object of six keys whatever the kind::

    {"version": 1, "kind": "stale", "t_s": 1700000000.5, "target_id": "alice",
     "reason": "no fix for 5.0 s", "details": {"last_fix_t_s": 1699999995.5}}

New kinds extend :class:`ServiceEventKind` without changing the format: readers must
ignore kinds they do not know. ``details`` holds flat, kind-specific scalars.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from types import MappingProxyType

from gcs_tracker.errors import InputError

EVENT_VERSION = 1

DetailValue = str | int | float | bool | None


class ServiceEventKind(StrEnum):
    """What changed; the value is the ``kind`` on the wire."""

    TRACKING_STARTED = "tracking_started"  # the vehicle is under the tracker's control
    TRACKING_STOPPED = "tracking_stopped"  # the service stops; reason: the ExitReason name
    ACTIVE = "active"  # a target is framed: first seen, or back after stale / dropped
    STALE = "stale"  # a target fell silent: kept, out of the framing
    DROPPED = "dropped"  # a target silent for long: forgotten
    REJECTED = "rejected"  # the core's rejection removed a target (reason: why)
    CONFLICT = "conflict"  # two inconsistent streams under one id: never followed again
    LINK_DEGRADED = "link_degraded"  # link delay or telemetry age beyond its limit (why)
    HOLDING = "holding"  # the vehicle holds where it is (reason: broker_lost)
    RESUMED = "resumed"  # the hold's cause is gone (the broker is back); fixes reframe


TARGET_KINDS = frozenset(
    {
        ServiceEventKind.ACTIVE,
        ServiceEventKind.STALE,
        ServiceEventKind.DROPPED,
        ServiceEventKind.REJECTED,
        ServiceEventKind.CONFLICT,
    }
)


@dataclass(frozen=True)
class ServiceEvent:
    """One state change.

    Parameters
    ----------
    kind : ServiceEventKind
    t_s : float
        Receiver time of the change (the service's scaled clock, Unix seconds).
    target_id : str or None
        The target it concerns; None exactly for service-level kinds.
    reason : str or None
        Why, in words (``"no fix for 5.0 s"``, the core's rejection reason, the exit
        reason's name).
    details : mapping of str to scalar
        Kind-specific facts (``last_fix_t_s``, ``previous``, ``exit_code``, ...);
        stored read-only.

    Raises
    ------
    InputError
        For a non-finite ``t_s``, a target kind without a target id (or a service kind
        with one), or a detail that is not a flat scalar.
    """

    kind: ServiceEventKind
    t_s: float
    target_id: str | None = None
    reason: str | None = None
    details: Mapping[str, DetailValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_s):
            raise InputError(f"event t_s must be finite, got {self.t_s!r}")
        if (self.kind in TARGET_KINDS) != (self.target_id is not None):
            raise InputError(
                f"a {self.kind} event "
                + ("needs a target id" if self.kind in TARGET_KINDS else "has no target id")
            )
        for key, value in self.details.items():
            if not isinstance(key, str) or not isinstance(value, DetailValue):
                raise InputError(f"event detail {key!r}: {value!r} is not a flat scalar")
        object.__setattr__(self, "details", MappingProxyType(dict(self.details)))


def _json_scalar(value: DetailValue) -> DetailValue:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN
    return value


def event_document(event: ServiceEvent) -> dict[str, object]:
    """The JSON-ready document of one event (non-finite details become ``None``)."""
    return {
        "version": EVENT_VERSION,
        "kind": event.kind.value,
        "t_s": event.t_s,
        "target_id": event.target_id,
        "reason": event.reason,
        "details": {k: _json_scalar(v) for k, v in event.details.items()},
    }


def encode_event(event: ServiceEvent) -> bytes:
    """The payload on ``gcs-tracker/events``: :func:`event_document` as compact JSON."""
    return json.dumps(event_document(event), separators=(",", ":"), allow_nan=False).encode()
