"""Target fixes at the MQTT input edge: topics, wire formats, and the internal value.

This is the only module where pydantic touches a fix. Two wire formats are accepted and
both parse to one frozen internal value, :class:`TargetFix` (SI units, radians):

* the native, versioned payload on ``gcs-tracker/targets/{id}/fix``
  (:class:`FixPayloadV1`, strict types, unknown fields refused), and
* OwnTracks ``_type: "location"`` messages on ``owntracks/{user}/{device}``
  (:class:`OwnTracksLocation`), so a phone running OwnTracks can be a target with id
  ``"{user}/{device}"``. OwnTracks sends many optional fields; unknown ones (a POI's
  ``image`` among them) are ignored.

Which topic carries which format, and the id it names, is :mod:`fix_topics` (the
configured filters); why a message is refused is :mod:`reject_reason`.

Every refusal raises :class:`gcs_tracker.errors.FixRejectedError` with one of the
:class:`RejectReason` codes. Checks against the receiver's clock and against earlier
fixes (``from_future``, ``from_past``, ``duplicate``, ``out_of_order``) live in
:mod:`gcs_tracker.service.domain.fix_gate`; this module only judges one message on its own.
The payload format is documented in docs/MQTT.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, ValidationError, model_validator

from gcs_tracker.errors import FixRejectedError
from gcs_tracker.service.domain.fix_topics import (
    DEFAULT_TOPICS,
    FIX_TOPIC_FILTER,
    ID_CHARS_LIMIT,
    MAX_ID_CHARS,
    OWNTRACKS_TOPIC_FILTER,
    FixTopics,
    is_target_id,
)
from gcs_tracker.service.domain.reject_reason import QUOTE_CHARS, RejectReason, quote

__all__ = [
    "FIX_TOPIC_FILTER",
    "ID_CHARS_LIMIT",
    "MAX_ID_CHARS",
    "MAX_OWNTRACKS_PAYLOAD_BYTES",
    "MAX_PAYLOAD_BYTES",
    "OWNTRACKS_TOPIC_FILTER",
    "QUOTE_CHARS",
    "FixPayloadV1",
    "OwnTracksLocation",
    "RejectReason",
    "TargetFix",
    "TargetKind",
    "encode_fix",
    "fix_topic",
    "parse_fix",
    "quote",
]

MAX_PAYLOAD_BYTES = 4096  # a native fix is under 300 bytes
# An OwnTracks location is a few hundred bytes, but the iOS app may attach a POI photo
# thumbnail (base64 ``image``) of several kB; the limit leaves room for that and still
# bounds what one message can make the intake read (docs/MQTT.md, "Sizes").
MAX_OWNTRACKS_PAYLOAD_BYTES = 65_536
MAX_SPEED_M_S = 150.0  # anything faster is not a ground target
MAX_ACCURACY_M = 100_000.0
KMH_TO_M_S = 1000.0 / 3600.0


class TargetKind(StrEnum):
    """What a target declares it is (payload ``kind``); it sets its speed limit."""

    WALK = "walk"
    BIKE = "bike"
    CAR = "car"


@dataclass(frozen=True)
class TargetFix:
    """One GPS fix of one ground target, in SI units and radians.

    Attributes
    ----------
    target_id : str
        Target identity (``"alice"``; ``"user/device"`` for OwnTracks).
    t_s : float
        Time the fix was taken, seconds since the Unix epoch (UTC), from the target's
        GPS, not the arrival time.
    lat_deg, lon_deg : float
        WGS84 position in degrees.
    alt_m : float
        Height in metres; 0.0 when the sender gave none (the tracker uses the plane only).
    speed_m_s : float or None
        Ground speed, if the sender measured it.
    course_rad : float or None
        Course over ground, radians clockwise from north in [0, 2 pi), if measured.
    accuracy_m : float or None
        Horizontal accuracy radius, if reported.
    kind : TargetKind or None
        What the target declared it is (sets its speed limit), if it did.
    """

    target_id: str
    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    speed_m_s: float | None = None
    course_rad: float | None = None
    accuracy_m: float | None = None
    kind: TargetKind | None = None

    def __post_init__(self) -> None:
        if len(self.target_id) > ID_CHARS_LIMIT:
            raise FixRejectedError(
                RejectReason.ID_TOO_LONG,
                f"target id {quote(self.target_id)} exceeds {ID_CHARS_LIMIT} characters",
            )
        if not is_target_id(self.target_id):
            raise FixRejectedError(
                RejectReason.BAD_TOPIC, f"invalid target id {quote(self.target_id)}"
            )
        _check_finite_range("t_s", self.t_s, 0.0, 1e11)
        _check_finite_range("lat_deg", self.lat_deg, -90.0, 90.0)
        _check_finite_range("lon_deg", self.lon_deg, -180.0, 180.0)
        _check_finite_range("alt_m", self.alt_m, -1000.0, 100_000.0)
        if self.speed_m_s is not None:
            _check_finite_range("speed_m_s", self.speed_m_s, 0.0, MAX_SPEED_M_S)
        if self.course_rad is not None:
            _check_finite_range("course_rad", self.course_rad, 0.0, 2.0 * math.pi)
        if self.accuracy_m is not None:
            _check_finite_range("accuracy_m", self.accuracy_m, 0.0, MAX_ACCURACY_M)


def _check_finite_range(name: str, value: float, lo: float, hi: float) -> None:
    if not math.isfinite(value):
        raise FixRejectedError(RejectReason.NAN, f"{name} is not finite ({value!r})")
    if not lo <= value <= hi:
        raise FixRejectedError(RejectReason.OUT_OF_RANGE, f"{name}={value!r} not in [{lo}, {hi}]")


_Lat = Annotated[float, Field(ge=-90.0, le=90.0)]
_Lon = Annotated[float, Field(ge=-180.0, le=180.0)]
_Alt = Annotated[float, Field(ge=-1000.0, le=100_000.0)]


class FixPayloadV1(BaseModel):
    """Native fix payload, version 1 (JSON object on ``gcs-tracker/targets/{id}/fix``).

    Exactly one of ``t_gps_s`` (Unix seconds, UTC) and ``time`` (ISO 8601 with a zone)
    gives the GPS time of the fix. Types are strict (``"1.0"`` is not a number, ``true``
    is not a number), non-finite numbers and unknown fields are refused.
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    v: Literal[1]
    lat_deg: _Lat
    lon_deg: _Lon
    alt_m: _Alt | None = None
    t_gps_s: Annotated[float, Field(ge=0.0, le=1e11)] | None = None
    time: AwareDatetime | None = None
    speed_m_s: Annotated[float, Field(ge=0.0, le=MAX_SPEED_M_S)] | None = None
    course_deg: Annotated[float, Field(ge=0.0, le=360.0)] | None = None
    accuracy_m: Annotated[float, Field(ge=0.0, le=MAX_ACCURACY_M)] | None = None
    kind: TargetKind | None = None

    @model_validator(mode="after")
    def _one_time(self) -> FixPayloadV1:
        if (self.t_gps_s is None) == (self.time is None):
            raise ValueError("give exactly one of t_gps_s and time")
        return self

    def to_fix(self, target_id: str) -> TargetFix:
        """The internal value (degrees of course become radians in [0, 2 pi))."""
        t_s = self.t_gps_s if self.t_gps_s is not None else _epoch_s(self.time)
        course = None if self.course_deg is None else math.radians(self.course_deg % 360.0)
        return TargetFix(
            target_id=target_id,
            t_s=t_s,
            lat_deg=self.lat_deg,
            lon_deg=self.lon_deg,
            alt_m=0.0 if self.alt_m is None else self.alt_m,
            speed_m_s=self.speed_m_s,
            course_rad=course,
            accuracy_m=self.accuracy_m,
            kind=self.kind,
        )


def _epoch_s(time: AwareDatetime | None) -> float:
    if time is None:  # excluded by the model validator
        raise FixRejectedError(RejectReason.SCHEMA, "no time given")
    return time.timestamp()


class _OwnTracksType(BaseModel):
    """Just the discriminator, to ignore non-location OwnTracks messages with a reason."""

    model_config = ConfigDict(extra="ignore", strict=True)
    type_: str = Field(alias="_type")


class OwnTracksLocation(BaseModel):
    """OwnTracks ``_type: "location"`` message (the fields we use; others are ignored).

    ``tst`` is the fix time in Unix seconds, ``vel`` km/h, ``cog`` degrees, ``acc`` and
    ``alt`` metres. OwnTracks marks an unknown speed or course with a negative value
    (CoreLocation's -1); those become ``None``.
    """

    model_config = ConfigDict(extra="ignore", strict=True, frozen=True, allow_inf_nan=False)

    type_: Literal["location"] = Field(alias="_type")
    lat: _Lat
    lon: _Lon
    tst: Annotated[int, Field(ge=0, le=10**11)]
    alt: _Alt | None = None
    vel: Annotated[float, Field(le=MAX_SPEED_M_S / KMH_TO_M_S)] | None = None
    cog: Annotated[float, Field(le=360.0)] | None = None
    acc: Annotated[float, Field(ge=0.0, le=MAX_ACCURACY_M)] | None = None

    def to_fix(self, target_id: str) -> TargetFix:
        """The internal value: km/h to m/s, degrees to radians, negative = unknown."""
        speed = None if self.vel is None or self.vel < 0 else self.vel * KMH_TO_M_S
        course = None if self.cog is None or self.cog < 0 else math.radians(self.cog % 360.0)
        return TargetFix(
            target_id=target_id,
            t_s=float(self.tst),
            lat_deg=self.lat,
            lon_deg=self.lon,
            alt_m=0.0 if self.alt is None else self.alt,
            speed_m_s=speed,
            course_rad=course,
            accuracy_m=self.acc,
        )


# pydantic error type -> our reason code; anything else is "schema"
_ERROR_REASONS: dict[str, RejectReason] = {
    "json_invalid": RejectReason.MALFORMED_JSON,
    "json_type": RejectReason.MALFORMED_JSON,
    "extra_forbidden": RejectReason.UNKNOWN_FIELD,
    "finite_number": RejectReason.NAN,
    "greater_than": RejectReason.OUT_OF_RANGE,
    "greater_than_equal": RejectReason.OUT_OF_RANGE,
    "less_than": RejectReason.OUT_OF_RANGE,
    "less_than_equal": RejectReason.OUT_OF_RANGE,
}
# when several errors occur, report the most specific one
_PRIORITY = (
    RejectReason.MALFORMED_JSON,
    RejectReason.NAN,
    RejectReason.UNKNOWN_FIELD,
    RejectReason.OUT_OF_RANGE,
    RejectReason.SCHEMA,
)


def _rejection_from(exc: ValidationError, where: str) -> FixRejectedError:
    errors = exc.errors(include_url=False)
    reasons = {_ERROR_REASONS.get(e["type"], RejectReason.SCHEMA) for e in errors}
    reason = next(r for r in _PRIORITY if r in reasons)
    parts = []
    for e in errors[:5]:
        loc = ".".join(str(p) for p in e["loc"]) or "payload"
        parts.append(f"{loc}: {e['msg']}")
    return FixRejectedError(reason, f"{where}: " + "; ".join(parts))


def parse_fix(
    topic: str,
    payload: bytes,
    max_payload_bytes: int = MAX_PAYLOAD_BYTES,
    max_id_chars: int = MAX_ID_CHARS,
    *,
    topics: FixTopics = DEFAULT_TOPICS,
    max_owntracks_payload_bytes: int = MAX_OWNTRACKS_PAYLOAD_BYTES,
) -> TargetFix:
    """Parse one MQTT message into a :class:`TargetFix`.

    Parameters
    ----------
    topic : str
        The MQTT topic the message arrived on.
    payload : bytes
        The raw payload (UTF-8 JSON).
    max_payload_bytes : int
        Larger native payloads are refused unread (``too_large``).
    max_id_chars : int
        Longer target ids are refused (``id_too_long``).
    topics : FixTopics
        The configured topic filters (the topic names the target and its format).
    max_owntracks_payload_bytes : int
        Larger OwnTracks payloads are refused unread (``too_large``).

    Raises
    ------
    FixRejectedError
        With ``reason`` one of :class:`RejectReason` (never any other exception type).
    """
    target_id, kind = topics.match(topic, max_id_chars)
    limit = max_payload_bytes if kind == "native" else max_owntracks_payload_bytes
    if len(payload) > limit:
        raise FixRejectedError(
            RejectReason.TOO_LARGE, f"{kind} payload of {len(payload)} bytes exceeds {limit}"
        )
    if kind == "native":
        try:
            native = FixPayloadV1.model_validate_json(payload)
        except ValidationError as exc:
            raise _rejection_from(exc, f"fix for {quote(target_id)}") from None
        return native.to_fix(target_id)
    try:
        kind_only = _OwnTracksType.model_validate_json(payload)
    except ValidationError as exc:
        raise _rejection_from(exc, f"OwnTracks message from {quote(target_id)}") from None
    if kind_only.type_ != "location":
        raise FixRejectedError(
            RejectReason.IGNORED_TYPE, f"OwnTracks _type {kind_only.type_[:32]!r} is not a location"
        )
    try:
        location = OwnTracksLocation.model_validate_json(payload)
    except ValidationError as exc:
        raise _rejection_from(exc, f"OwnTracks location from {quote(target_id)}") from None
    return location.to_fix(target_id)


def fix_topic(target_id: str, topics: FixTopics = DEFAULT_TOPICS) -> str:
    """The native topic of a target (``gcs-tracker/targets/{id}/fix`` by default)."""
    return topics.native_topic(target_id)


def encode_fix(fix: TargetFix, topics: FixTopics = DEFAULT_TOPICS) -> tuple[str, bytes]:
    """Topic and native v1 payload for a fix (what a replay publisher sends).

    ``parse_fix(*encode_fix(f)) == f`` up to float rounding of the course.
    """
    body = FixPayloadV1(
        v=1,
        lat_deg=fix.lat_deg,
        lon_deg=fix.lon_deg,
        alt_m=fix.alt_m,
        t_gps_s=fix.t_s,
        speed_m_s=fix.speed_m_s,
        course_deg=None if fix.course_rad is None else math.degrees(fix.course_rad) % 360.0,
        accuracy_m=fix.accuracy_m,
        kind=fix.kind,
    )
    return fix_topic(fix.target_id, topics), body.model_dump_json(exclude_none=True).encode()
