"""Per-target admission of fixes: trust, order, plausibility, conflict, staleness.

:class:`FixGate` decides which parsed fixes reach the tracker (no I/O, no clock: time
enters as ``now_s``, Unix seconds of the receiver's clock, so tests drive it with a
fake clock). In order, a fix is refused:

* ``not_allowed``: an allow-list (``allow``, glob patterns) is set and the id matches
  none of them; nothing is remembered of it, so a flood of unknown ids costs a counter;
* ``from_future`` (more than ``future_tolerance_s`` ahead of the receiver's clock) or
  ``from_past`` (older than ``max_age_s``);
* ``conflict``: the target is in conflict (below);
* ``duplicate`` (same GPS time as the newest accepted fix) or ``out_of_order`` (older:
  the estimator needs strictly increasing times);
* ``too_far``, ``kind_changed`` or ``implausible_speed``
  (:mod:`domain.fix_plausibility`, against the target's last *accepted* fix);
* for a new id: ``too_many_targets`` when ``max_targets`` are known (only admitted
  targets count), and without an allow-list ``unconfirmed``: the first fix of an
  unlisted id is held in a fixed-size :class:`domain.fix_candidates.CandidateTable`
  and the id is admitted only when a second, later, plausible fix confirms it (the
  held fix is then handed over first: :attr:`TargetEvent.first_fix`). A listed id is
  trusted from its first fix.

Conflict (:mod:`domain.target_conflict`): refusals that betray a second stream, or
accepted positions that jump back and forth, put the target in state ``conflict``: it
leaves the framing, every later fix of it is refused, and it stays so for the session
(or until ``release_after_s`` without any fix of it, if configured).

Staleness is measured on the receiver's clock from the arrival of the newest accepted
fix: a target silent for ``stale_after_s`` becomes *stale* (kept, but excluded from
framing), one silent for ``drop_after_s`` is *dropped* (forgotten; a later fix brings
it back as a new target). Every transition is a :class:`TargetEvent`, returned by
:meth:`FixGate.admit` and :meth:`FixGate.tick`; one caused by a refused fix (entering
conflict) waits in :meth:`FixGate.drain_events`.
"""

from __future__ import annotations

import math
import re
import secrets
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from fnmatch import translate

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.domain.fix_candidates import CandidateTable
from gcs_tracker.service.domain.fix_plausibility import (
    PlausibilityConfig,
    check_distance,
    check_speed,
    distance_m,
)
from gcs_tracker.service.domain.fix_schema import (
    ID_CHARS_LIMIT,
    MAX_ID_CHARS,
    RejectReason,
    TargetFix,
    TargetKind,
    quote,
)
from gcs_tracker.service.domain.target_conflict import (
    EVIDENCE_REASONS,
    REVERSAL,
    ConflictConfig,
    ConflictWatch,
    is_reversal,
)


@dataclass(frozen=True)
class GateConfig:
    """Admission, plausibility, conflict and staleness limits (receiver-clock seconds).

    ``allow`` is a tuple of glob patterns (``fnmatch``, case-sensitive: ``"walker-*"``);
    empty means any id, each confirmed by a second fix (``candidate_slots`` and
    ``candidate_ttl_s`` size that). ``("*",)`` trusts every id from its first fix.
    """

    future_tolerance_s: float = 0.5
    max_age_s: float = 30.0
    stale_after_s: float = 5.0
    drop_after_s: float = 60.0
    max_targets: int = 64
    max_id_chars: int = MAX_ID_CHARS  # applied by the parser (fix_schema.parse_fix)
    allow: tuple[str, ...] = ()
    candidate_slots: int = 16_384
    candidate_ttl_s: float = 5.0
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    conflict: ConflictConfig = field(default_factory=ConflictConfig)

    def __post_init__(self) -> None:
        for name in ("future_tolerance_s", "max_age_s", "stale_after_s", "drop_after_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0, got {value!r}")
        # past both, or a dropped target could come back with a fix older than one it had
        for what, floor_s, txt in (
            ("stale_after_s", self.stale_after_s, f"{self.stale_after_s}"),
            ("max_age_s + future_tolerance_s", self.max_age_s + self.future_tolerance_s,
             f"{self.max_age_s} + {self.future_tolerance_s}"),
        ):  # fmt: skip
            if not self.drop_after_s > floor_s:
                raise ConfigError(f"drop_after_s ({self.drop_after_s}) must exceed {what} ({txt})")
        if self.max_targets < 1:
            raise ConfigError(f"max_targets must be >= 1, got {self.max_targets}")
        if not 1 <= self.max_id_chars <= ID_CHARS_LIMIT:
            raise ConfigError(f"max_id_chars must be in [1, {ID_CHARS_LIMIT}]: {self.max_id_chars}")
        if any(not isinstance(p, str) or not p for p in self.allow):
            raise ConfigError(f"allow patterns must be non-empty strings, got {self.allow!r}")


class TargetState(StrEnum):
    ACTIVE = "active"
    STALE = "stale"
    CONFLICT = "conflict"


class EventKind(StrEnum):
    NEW = "new"  # first accepted fix of a target (or first after it was dropped)
    STALE = "stale"  # silent for stale_after_s: exclude from framing
    RECOVERED = "recovered"  # a stale target sent a good fix again
    DROPPED = "dropped"  # silent for drop_after_s (or a released conflict): forgotten
    CONFLICT = "conflict"  # two inconsistent streams: out of the framing, fixes refused


@dataclass(frozen=True)
class TargetEvent:
    """A change of a target's state, at receiver time ``t_s``.

    ``first_fix`` (``new`` of an unlisted id only) is the held fix the confirming one
    followed: hand it to the tracker before the confirming fix. ``reason`` says why
    (``conflict``: the evidence counts).
    """

    t_s: float
    target_id: str
    kind: EventKind
    last_fix_t_s: float  # GPS time of the target's newest accepted fix
    first_fix: TargetFix | None = None
    reason: str | None = None


@dataclass(frozen=True)
class TargetRecord:
    """What the gate knows of one target (``prev_*``: the accepted fix before the last)."""

    state: TargetState
    last_fix_t_s: float  # GPS time of the newest accepted fix
    last_arrival_s: float  # receiver time it arrived
    n_accepted: int
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    kind: TargetKind | None = None
    prev_lat_deg: float = math.nan
    prev_lon_deg: float = math.nan
    last_seen_s: float = -math.inf  # receiver time of its latest fix, accepted or not


class FixGate:
    """Admits fixes of trusted, consistent targets in GPS-time order; tracks staleness.

    Parameters
    ----------
    config : GateConfig
        Limits; see the module docstring.
    salt : int, optional
        Salt of the candidate table's hash (random by default; tests fix it).

    Examples
    --------
    >>> gate = FixGate(GateConfig(allow=("t*",)))
    >>> fix = TargetFix("t1", t_s=100.0, lat_deg=47.0, lon_deg=8.0)
    >>> gate.admit(fix, now_s=100.5) == [TargetEvent(100.5, "t1", EventKind.NEW, 100.0)]
    True
    >>> gate.tick(now_s=106.0)[0].kind
    <EventKind.STALE: 'stale'>
    """

    def __init__(self, config: GateConfig, salt: int | None = None) -> None:
        self.config = config
        self._targets: dict[str, TargetRecord] = {}
        self._rejections: Counter[str] = Counter()
        self._accepted = 0
        self._allow = (
            re.compile("|".join(f"(?:{translate(p)})" for p in config.allow))
            if config.allow
            else None
        )
        self._candidates = CandidateTable(
            config.candidate_slots,
            config.candidate_ttl_s,
            secrets.randbits(64) if salt is None else salt,
        )
        self._watch = ConflictWatch(config.conflict)
        self._outbox: list[TargetEvent] = []

    @property
    def targets(self) -> Mapping[str, TargetRecord]:
        """Known (active, stale or conflicting) targets; a read-only view."""
        return dict(self._targets)

    @property
    def rejections(self) -> Mapping[str, int]:
        """Rejection counts per reason code (including those recorded by :meth:`count`)."""
        return dict(self._rejections)

    @property
    def n_accepted(self) -> int:
        return self._accepted

    def ids(self, state: TargetState) -> list[str]:
        """Sorted ids of the targets in ``state``."""
        return sorted(k for k, r in self._targets.items() if r.state is state)

    def conflict_counts(self, target_id: str) -> Mapping[str, int]:
        """The evidence that put (or is putting) ``target_id`` in conflict, by kind."""
        return self._watch.counts(target_id)

    def is_listed(self, target_id: str) -> bool:
        """The allow-list names ``target_id`` (False when there is none)."""
        return self._allow is not None and self._allow.fullmatch(target_id) is not None

    def check_allowed(self, target_id: str) -> None:
        """Refuse (``not_allowed``, counted) an id the allow-list does not name.

        The intake asks this from the topic alone, before it parses the payload, so an
        unknown id costs a topic split and a pattern match.
        """
        if self._allow is not None and self._allow.fullmatch(target_id) is None:
            self._rejections[RejectReason.NOT_ALLOWED] += 1
            raise FixRejectedError(
                RejectReason.NOT_ALLOWED, f"target id {quote(target_id)} is not on the allow-list"
            )

    def count(self, reason: str) -> None:
        """Count a rejection decided elsewhere (e.g. a parse error) under ``reason``."""
        self._rejections[str(reason)] += 1

    def drain_events(self) -> list[TargetEvent]:
        """Events caused by refused fixes (a target entering conflict), once each."""
        events, self._outbox = self._outbox, []
        return events

    def admit(
        self, fix: TargetFix, now_s: float, reference: tuple[float, float] | None = None
    ) -> list[TargetEvent]:
        """Accept ``fix`` arriving at receiver time ``now_s``, or raise.

        ``reference`` (lat, lon) is the point ``max_distance_m`` is measured from (none:
        no radius check). Returns the events this causes (``new``, ``recovered``, and
        any waiting in :meth:`drain_events`; usually none).

        Raises
        ------
        FixRejectedError
            With one of the reasons of the module docstring; the gate's state is
            unchanged except the counters, a held candidate and the conflict evidence.
        """
        try:
            events = self._admit(fix, now_s, reference)
        except FixRejectedError as exc:
            self._rejections[exc.reason] += 1
            raise
        return self.drain_events() + events

    def _admit(
        self, fix: TargetFix, now_s: float, reference: tuple[float, float] | None
    ) -> list[TargetEvent]:
        cfg = self.config
        tid = fix.target_id
        if self._allow is not None and self._allow.fullmatch(tid) is None:
            raise FixRejectedError(
                RejectReason.NOT_ALLOWED, f"target id {quote(tid)} is not on the allow-list"
            )
        ahead_s = fix.t_s - now_s
        if ahead_s > cfg.future_tolerance_s:
            self._evidence(tid, RejectReason.FROM_FUTURE, now_s)
            raise FixRejectedError(
                RejectReason.FROM_FUTURE,
                f"fix of {quote(tid)} is {ahead_s:.3f} s ahead of the receiver clock "
                f"(tolerance {cfg.future_tolerance_s} s)",
            )
        if -ahead_s > cfg.max_age_s:
            raise FixRejectedError(
                RejectReason.FROM_PAST,
                f"fix of {quote(tid)} is {-ahead_s:.3f} s old (limit {cfg.max_age_s} s)",
            )
        rec = self._targets.get(tid)
        if rec is None:
            return self._admit_new(fix, now_s, reference)
        rec = replace(rec, last_seen_s=max(now_s, rec.last_seen_s))
        self._targets[tid] = rec
        if rec.state is TargetState.CONFLICT:
            raise FixRejectedError(
                RejectReason.CONFLICT, f"target {quote(tid)} is in conflict: fix refused"
            )
        try:
            self._check_known(rec, fix, reference)
        except FixRejectedError as exc:
            self._evidence(tid, exc.reason, now_s)
            raise
        if is_reversal(
            distance_m(rec.prev_lat_deg, rec.prev_lon_deg, rec.lat_deg, rec.lon_deg),
            distance_m(rec.lat_deg, rec.lon_deg, fix.lat_deg, fix.lon_deg),
            distance_m(rec.prev_lat_deg, rec.prev_lon_deg, fix.lat_deg, fix.lon_deg),
            cfg.conflict.reversal_min_m,
        ) and self._evidence(tid, REVERSAL, now_s):
            raise FixRejectedError(
                RejectReason.CONFLICT,
                f"fix of {quote(tid)} jumps back towards its fix before last: two streams",
            )
        events = []
        if rec.state is TargetState.STALE:
            events.append(TargetEvent(now_s, tid, EventKind.RECOVERED, fix.t_s))
        self._targets[tid] = replace(
            rec,
            state=TargetState.ACTIVE,
            last_fix_t_s=fix.t_s,
            last_arrival_s=max(now_s, rec.last_arrival_s),
            n_accepted=rec.n_accepted + 1,
            prev_lat_deg=rec.lat_deg,
            prev_lon_deg=rec.lon_deg,
            lat_deg=fix.lat_deg,
            lon_deg=fix.lon_deg,
        )
        self._accepted += 1
        return events

    def _check_known(
        self, rec: TargetRecord, fix: TargetFix, reference: tuple[float, float] | None
    ) -> None:
        tid = fix.target_id
        if fix.t_s == rec.last_fix_t_s:
            raise FixRejectedError(
                RejectReason.DUPLICATE, f"fix of {quote(tid)} at t={fix.t_s!r} was already accepted"
            )
        if fix.t_s < rec.last_fix_t_s:
            raise FixRejectedError(
                RejectReason.OUT_OF_ORDER,
                f"fix of {quote(tid)} at t={fix.t_s!r} is older than the newest "
                f"accepted one (t={rec.last_fix_t_s!r})",
            )
        check_distance(self.config.plausibility, fix, reference)
        if fix.kind is not None and fix.kind is not rec.kind:
            raise FixRejectedError(
                RejectReason.KIND_CHANGED,
                f"fix of {quote(tid)} declares kind {fix.kind} but the target is "
                f"{rec.kind or 'undeclared'}",
            )
        check_speed(
            self.config.plausibility, fix, rec.last_fix_t_s, rec.lat_deg, rec.lon_deg, rec.kind
        )

    def _admit_new(
        self, fix: TargetFix, now_s: float, reference: tuple[float, float] | None
    ) -> list[TargetEvent]:
        cfg = self.config
        tid = fix.target_id
        check_distance(cfg.plausibility, fix, reference)
        held = None
        if self._allow is None:  # unlisted: a second fix must confirm the first
            held = self._candidates.held(tid, now_s)
            if held is None or fix.t_s <= held.t_s:
                if held is None:
                    self._candidates.hold(fix, now_s)
                raise FixRejectedError(
                    RejectReason.UNCONFIRMED,
                    f"first fix of {quote(tid)} held until a second one confirms it",
                )
            try:
                if fix.kind is not held.kind:
                    raise FixRejectedError(
                        RejectReason.KIND_CHANGED,
                        f"fix of {quote(tid)} declares another kind than its first",
                    )
                check_speed(cfg.plausibility, fix, held.t_s, held.lat_deg, held.lon_deg, fix.kind)
            except FixRejectedError:
                self._candidates.hold(fix, now_s)  # start again from this one
                raise
        if len(self._targets) >= cfg.max_targets:
            raise FixRejectedError(
                RejectReason.TOO_MANY_TARGETS,
                f"already tracking {len(self._targets)} targets; {quote(tid)} refused",
            )
        self._candidates.release(tid)
        self._watch.forget(tid)
        self._targets[tid] = TargetRecord(
            TargetState.ACTIVE,
            fix.t_s,
            now_s,
            1 if held is None else 2,
            lat_deg=fix.lat_deg,
            lon_deg=fix.lon_deg,
            kind=fix.kind,
            prev_lat_deg=math.nan if held is None else held.lat_deg,
            prev_lon_deg=math.nan if held is None else held.lon_deg,
            last_seen_s=now_s,
        )
        self._accepted += 1
        return [TargetEvent(now_s, tid, EventKind.NEW, fix.t_s, first_fix=held)]

    def _evidence(self, tid: str, evidence: str, now_s: float) -> bool:
        """Note evidence of a second stream of a known target; True if it is now in conflict."""
        rec = self._targets.get(tid)
        if rec is None or rec.state is TargetState.CONFLICT:
            return False
        if evidence != REVERSAL and evidence not in EVIDENCE_REASONS:
            return False
        if not self._watch.note(tid, evidence, now_s, rec.last_arrival_s):
            return False
        self._targets[tid] = replace(rec, state=TargetState.CONFLICT)
        counts = ", ".join(f"{n} {k}" for k, n in sorted(self._watch.counts(tid).items()))
        self._outbox.append(
            TargetEvent(
                now_s,
                tid,
                EventKind.CONFLICT,
                rec.last_fix_t_s,
                reason=f"two inconsistent streams ({counts})",
            )
        )
        return True

    def tick(self, now_s: float) -> list[TargetEvent]:
        """Apply staleness at receiver time ``now_s``; return the transitions, id order."""
        events = self.drain_events()
        release_s = self.config.conflict.release_after_s
        for target_id in sorted(self._targets):
            rec = self._targets[target_id]
            if rec.state is TargetState.CONFLICT:
                if release_s is not None and now_s - rec.last_seen_s >= release_s:
                    events.append(
                        TargetEvent(now_s, target_id, EventKind.DROPPED, rec.last_fix_t_s)
                    )
                    del self._targets[target_id]
                    self._watch.forget(target_id)
                continue
            silent_s = now_s - rec.last_arrival_s
            if silent_s >= self.config.drop_after_s:
                if rec.state is TargetState.ACTIVE:  # skipped straight past stale
                    events.append(TargetEvent(now_s, target_id, EventKind.STALE, rec.last_fix_t_s))
                events.append(TargetEvent(now_s, target_id, EventKind.DROPPED, rec.last_fix_t_s))
                del self._targets[target_id]
                self._watch.forget(target_id)
            elif silent_s >= self.config.stale_after_s and rec.state is TargetState.ACTIVE:
                self._targets[target_id] = replace(rec, state=TargetState.STALE)
                events.append(TargetEvent(now_s, target_id, EventKind.STALE, rec.last_fix_t_s))
        return events
