"""The internal value of one target fix, :class:`TargetFix` (SI units, radians; no pydantic).

Every fix source ends here: the MQTT payloads of :mod:`fix_schema` and MAVLink
FOLLOW_TARGET (:mod:`follow_target`). It refuses, with :class:`RejectReason` codes,
an invalid id and any non-finite or out-of-range value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from gcs_tracker.errors import FixRejectedError
from gcs_tracker.service.domain.fix_topics import ID_CHARS_LIMIT, is_target_id
from gcs_tracker.service.domain.reject_reason import RejectReason, quote

MAX_SPEED_M_S = 150.0  # anything faster is not a ground target
MAX_ACCURACY_M = 100_000.0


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
