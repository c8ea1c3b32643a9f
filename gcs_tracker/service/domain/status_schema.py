"""The status document on MQTT ``gcs-tracker/status``.

:class:`StatusMessage` is the schema of the JSON the service publishes (retained, so a
dashboard that connects late sees the latest at once): targets (active, stale, dropped,
rejected with reasons), desired and actual altitude, the predicted in-frame share,
counters, and the vehicle's mode and armed flag; targets in conflict (two inconsistent
streams of fixes under one id) with the reason and the evidence counts.
:func:`encode_status` validates a status dict against it (non-finite numbers become
``null``). Events (``EVENTS_TOPIC``) are :mod:`gcs_tracker.service.domain.service_event`.
The MQTT publication is
:mod:`gcs_tracker.service.adapters.mqtt.status_sink`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from gcs_tracker.errors import InputError

log = logging.getLogger(__name__)

STATUS_TOPIC = "gcs-tracker/status"
EVENTS_TOPIC = "gcs-tracker/events"


class TargetStatus(BaseModel):
    """One target as the status reports it."""

    model_config = ConfigDict(extra="allow", frozen=True)

    id: str
    state: Literal["active", "stale", "dropped", "rejected", "conflict"]
    age_s: float | None = None  # receiver time minus the GPS time of its newest fix
    reason: str | None = None  # why it is stale/dropped/rejected/in conflict
    # a target in conflict also carries "counts": {evidence kind: count} (an extra key)


class StatusMessage(BaseModel):
    """Version 1 of the ``gcs-tracker/status`` document (see docs/MQTT.md).

    Extra keys are allowed and passed through, so the service can add counters without
    breaking readers; the keys below are guaranteed.
    """

    model_config = ConfigDict(extra="allow", frozen=True, ser_json_inf_nan="null")

    version: Literal[1] = 1
    t_s: float  # receiver time, Unix seconds
    tracking: bool = False  # the vehicle is under attitude control by the tracker
    # why no target is followed: waiting_for_fix, broker_lost, no_active_target; or None
    holding: str | None = None
    mode: str | None = None  # autopilot flight mode, None before telemetry
    armed: bool | None = None
    targets: list[TargetStatus] = Field(default_factory=list)
    stale: list[str] = Field(default_factory=list)
    dropped: list[str] = Field(default_factory=list)
    rejected: dict[str, str | None] = Field(default_factory=dict)  # id -> reason
    conflict: dict[str, str | None] = Field(default_factory=dict)  # id -> reason
    desired_alt_m: float | None = None  # the planner's z~ (eq. 2.8)
    actual_alt_m: float | None = None
    predicted_in_frame_share: Annotated[float, Field(ge=0.0, le=1.0)] | None = None
    intake: dict[str, int] = Field(default_factory=dict)  # received / accepted / rejected
    fix_rejections: dict[str, int] = Field(default_factory=dict)  # per reason code
    last_rejection: tuple[str, str] | None = None  # (reason, message)
    service: dict[str, float] = Field(default_factory=dict)
    # rtt_ms, one_way_delay_ms, telemetry_age_ms (wall ms, null where unmeasured), degraded
    link: dict[str, float | str | None] = Field(default_factory=dict)


def encode_status(status: Mapping[str, Any] | StatusMessage) -> bytes:
    """Validate and serialise a status document; :class:`InputError` if it is malformed."""
    try:
        msg = status if isinstance(status, StatusMessage) else StatusMessage.model_validate(status)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()[:5]
        )
        raise InputError(f"status document is malformed: {problems}") from None
    return msg.model_dump_json().encode()
