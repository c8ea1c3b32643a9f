"""MAVLink FOLLOW_TARGET (common message #144) read as a target fix (no I/O, no clock).

A target carrying a MAVLink tracker (MAVSDK's follow-me plugin, QGroundControl's
follow-me, a hand-held GPS tracker) streams FOLLOW_TARGET, about once a second, from its
own system and component id. The fields this module reads:

``timestamp``
    ms since the *sender's* boot (not a Unix time);
``est_capabilities``
    which fields are valid: bit 0 position, bit 1 velocity, bit 2 acceleration, bit 3
    attitude and rates;
``lat``, ``lon``
    WGS84 in degE7 (int32); ``alt`` m above mean sea level (NaN: unknown, as MAVSDK sends
    it when the application gave none);
``vel``
    m/s north, east, down (read only when bit 1 is set); ``position_cov[0]``, the
    horizontal accuracy (eph, m; NaN: unknown).

Acceleration, attitude, rates and ``custom_state`` are not used. A report becomes a
:class:`target_fix.TargetFix` through :meth:`FollowTargetReader.read`, which refuses,
each with its own :class:`RejectReason`: a sender not in the table (``unknown_sender``),
one sending faster than ``max_rate_hz`` (``too_frequent``), a report without a valid
position (``no_position``), and non-finite or out-of-range values (``nan``,
``out_of_range``, from :class:`TargetFix` itself). The gate then judges the fix like any
MQTT one (order, age, plausibility, conflict).

Time: the sender's boot-relative stamps are put on the receiver's clock by
:class:`SenderClock`: at a sender's first report its offset is the arrival time minus the
stamp; a report that arrives sooner than the offset implies (less delay) lowers it, by at
most ``max_step_s`` a report. A restart (the sender rebooted: its ms since boot start
again near 0) anchors the offset anew, but only when two reports agree on it: the first
is a restart candidate if its stamp went back, the sender had been silent (no advancing
stamp) for ``restart_silence_s``, and the stamp is no larger than that silence plus
``restart_margin_s`` (a sender that rebooted while silent cannot have been up longer);
the next report confirms it if its stamp advances from the candidate's, is still below
the old stream's, and implies the same offset within ``restart_margin_s``. Until then
the candidate is timed on the old offset, so it lies in the past and is not admitted,
and it leaves the old offset, the old stamps and the silence untouched. So the
differences between a sender's fix times are its own, and a stamp from the past (a
replayed packet) stays in the past, where the gate refuses it (``from_past``,
``out_of_order``). An attacker who replays two consecutive early packets of a stream
with their spacing intact after a silence still passes for a restart; MAVLink signing
(``signing_key_file``) is the defence against replay.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.domain.fix_topics import is_target_id
from gcs_tracker.service.domain.reject_reason import RejectReason
from gcs_tracker.service.domain.target_fix import TargetFix, TargetKind

EST_POS = 1 << 0
EST_VEL = 1 << 1
EST_ACCEL = 1 << 2
EST_ATT_RATES = 1 << 3

DEGE7 = 1e-7

Sender = tuple[int, int]  # (system id, component id)

_ENTRY_RE = re.compile(r"^\s*(\d{1,3})\s*/\s*(\d{1,3})\s*=\s*(\S+)\s*$")


def sender_text(sender: Sender) -> str:
    """``"201/190"``: how a sender is written in the settings and in messages."""
    return f"{sender[0]}/{sender[1]}"


@dataclass(frozen=True)
class FollowTargetReport:
    """The fields of one FOLLOW_TARGET the tracker reads, as received (module doc)."""

    sender: Sender
    timestamp_ms: int
    est_capabilities: int
    lat_e7: int
    lon_e7: int
    alt_m: float
    vel_ned_m_s: tuple[float, float, float]
    eph_m: float = math.nan


def parse_senders(entries: Iterable[str]) -> dict[Sender, str]:
    """``["201/190=t0", ...]`` -> ``{(201, 190): "t0"}``.

    Raises
    ------
    ConfigError
        For an entry that is not ``SYSTEM/COMPONENT=ID`` (system 1..255, component
        0..255, a valid target id), or a sender or an id listed twice.
    """
    table: dict[Sender, str] = {}
    for entry in entries:
        m = _ENTRY_RE.match(entry)
        if m is None:
            raise ConfigError(f"follow_target sender {entry!r}: want SYSTEM/COMPONENT=TARGET_ID")
        sender = (int(m.group(1)), int(m.group(2)))
        tid = m.group(3)
        if not (1 <= sender[0] <= 255 and 0 <= sender[1] <= 255):
            raise ConfigError(f"follow_target sender {entry!r}: system 1..255, component 0..255")
        if not is_target_id(tid):
            raise ConfigError(f"follow_target sender {entry!r}: {tid!r} is not a valid target id")
        if sender in table or tid in table.values():
            raise ConfigError(f"follow_target sender {entry!r}: sender or id listed twice")
        table[sender] = tid
    return table


@dataclass
class _Stream:
    offset_s: float
    last_stamp_ms: int
    last_arrival_s: float
    candidate: tuple[int, float] | None = None  # a restart to confirm: (stamp ms, offset s)


@dataclass
class SenderClock:
    """Sender boot-time stamps on the receiver's clock (see the module doc)."""

    max_step_s: float = 0.5
    restart_silence_s: float = 2.0
    restart_margin_s: float = 1.0
    restarts: int = 0
    _streams: dict[Sender, _Stream] = field(default_factory=dict)

    def fix_time_s(self, sender: Sender, stamp_ms: int, now_s: float) -> float:
        """The receiver-clock time of a report stamped ``stamp_ms`` arriving at ``now_s``."""
        stamp_s = stamp_ms / 1000.0
        arrival_offset_s = now_s - stamp_s
        st = self._streams.get(sender)
        if st is None:
            st = self._streams[sender] = _Stream(arrival_offset_s, stamp_ms, now_s)
            return stamp_s + st.offset_s
        candidate, st.candidate = st.candidate, None
        if stamp_ms < st.last_stamp_ms:
            if candidate is not None and self._confirms(candidate, stamp_ms, arrival_offset_s):
                self.restarts += 1
                st.offset_s = min(candidate[1], arrival_offset_s)
                st.last_stamp_ms, st.last_arrival_s = stamp_ms, now_s
            elif (
                now_s - st.last_arrival_s >= self.restart_silence_s
                and stamp_s <= now_s - st.last_arrival_s + self.restart_margin_s
            ):
                st.candidate = (stamp_ms, arrival_offset_s)
            return stamp_s + st.offset_s
        if arrival_offset_s < st.offset_s:
            st.offset_s = max(arrival_offset_s, st.offset_s - self.max_step_s)
        st.last_stamp_ms = stamp_ms
        st.last_arrival_s = max(st.last_arrival_s, now_s)
        return stamp_s + st.offset_s

    def _confirms(self, candidate: tuple[int, float], stamp_ms: int, offset_s: float) -> bool:
        """Whether a report confirms the restart ``candidate`` (module doc)."""
        cand_stamp_ms, cand_offset_s = candidate
        return stamp_ms > cand_stamp_ms and abs(offset_s - cand_offset_s) <= self.restart_margin_s


@dataclass(frozen=True)
class FollowTargetPolicy:
    """Who may send, how often, and what the targets are (``kind`` sets their speed
    limit in the gate; None: ``targets.max_speed_m_s``)."""

    senders: Mapping[Sender, str]
    max_rate_hz: float = 20.0
    kind: TargetKind | None = None
    max_step_s: float = 0.5
    restart_silence_s: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_rate_hz) and self.max_rate_hz > 0):
            raise ConfigError(f"follow_target.max_rate_hz must be > 0, got {self.max_rate_hz!r}")
        for name in ("max_step_s", "restart_silence_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ConfigError(f"follow_target {name} must be finite and >= 0")


class FollowTargetReader:
    """Reports to fixes under a :class:`FollowTargetPolicy` (see the module doc)."""

    def __init__(self, policy: FollowTargetPolicy) -> None:
        self.policy = policy
        self.clock = SenderClock(policy.max_step_s, policy.restart_silence_s)
        self._last_pass_s: dict[Sender, float] = {}

    def target_id(self, sender: Sender) -> str:
        """The configured id of ``sender``; ``unknown_sender`` if it is not listed."""
        tid = self.policy.senders.get(sender)
        if tid is None:
            raise FixRejectedError(
                RejectReason.UNKNOWN_SENDER,
                f"FOLLOW_TARGET from {sender_text(sender)}, a sender not in follow_target.senders",
            )
        return tid

    def read(self, report: FollowTargetReport, now_s: float) -> TargetFix:
        """The fix ``report`` (arrived at receiver time ``now_s``) carries, or raise.

        Raises
        ------
        FixRejectedError
            ``unknown_sender``, ``too_frequent``, ``no_position``, ``nan``,
            ``out_of_range`` (module doc). A refused report changes nothing but the
            sender's clock (a refused report still says when its sender spoke).
        """
        sender = report.sender
        tid = self.target_id(sender)
        last_s = self._last_pass_s.get(sender)
        min_gap_s = 1.0 / self.policy.max_rate_hz
        if last_s is not None and now_s - last_s < min_gap_s:
            raise FixRejectedError(
                RejectReason.TOO_FREQUENT,
                f"FOLLOW_TARGET from {sender_text(sender)} {now_s - last_s:.3f} s after the "
                f"last one (at most {self.policy.max_rate_hz:g} Hz)",
            )
        t_s = self.clock.fix_time_s(sender, report.timestamp_ms, now_s)
        if not report.est_capabilities & EST_POS:
            raise FixRejectedError(
                RejectReason.NO_POSITION,
                f"FOLLOW_TARGET from {sender_text(sender)}: est_capabilities "
                f"{report.est_capabilities:#04x} has no valid position (bit 0)",
            )
        speed_m_s = course_rad = None
        if report.est_capabilities & EST_VEL:
            north, east, _ = report.vel_ned_m_s
            if not (math.isfinite(north) and math.isfinite(east)):
                raise FixRejectedError(
                    RejectReason.NAN,
                    f"FOLLOW_TARGET from {sender_text(sender)}: velocity flagged valid but "
                    f"not finite ({north!r}, {east!r})",
                )
            speed_m_s = math.hypot(north, east)
            course_rad = math.atan2(east, north) % (2.0 * math.pi)
        alt_m = 0.0 if math.isnan(report.alt_m) else report.alt_m
        eph = report.eph_m
        fix = TargetFix(
            target_id=tid,
            t_s=t_s,
            lat_deg=report.lat_e7 * DEGE7,
            lon_deg=report.lon_e7 * DEGE7,
            alt_m=alt_m,
            speed_m_s=speed_m_s,
            course_rad=course_rad,
            accuracy_m=eph if math.isfinite(eph) else None,
            kind=self.policy.kind,
        )
        self._last_pass_s[sender] = now_s  # only a report that passes takes the rate slot
        return fix
