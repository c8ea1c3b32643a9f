"""Per-target admission of fixes by GPS time, and target staleness (no I/O, no clock).

:class:`FixGate` decides which parsed fixes reach the tracker. Ordering uses the GPS
time of each fix (``TargetFix.t_s``), never the arrival order:

* a fix more than ``future_tolerance_s`` ahead of the receiver's clock is refused
  (``from_future``), one older than ``max_age_s`` is refused (``from_past``);
* a fix with the same GPS time as the newest accepted one is a ``duplicate``, an older
  one is ``out_of_order`` (the estimator needs strictly increasing times);
* at most ``max_targets`` targets are tracked (``too_many_targets``), so a flood of
  made-up ids cannot grow memory without bound.

Staleness is measured on the receiver's clock from the arrival of the newest accepted
fix: a target silent for ``stale_after_s`` becomes *stale* (kept, but excluded from
framing), one silent for ``drop_after_s`` is *dropped* (forgotten; a later fix brings
it back as a new target). Every transition is returned as a :class:`TargetEvent` for the
service to log, publish and apply to the tracker. Time enters as arguments (``now_s``,
Unix seconds), so tests drive the gate with a fake clock.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, replace
from enum import StrEnum

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.domain.fix_schema import RejectReason, TargetFix


@dataclass(frozen=True)
class GateConfig:
    """Admission and staleness limits, in seconds of the receiver's clock."""

    future_tolerance_s: float = 2.0
    max_age_s: float = 30.0
    stale_after_s: float = 5.0
    drop_after_s: float = 60.0
    max_targets: int = 64

    def __post_init__(self) -> None:
        for name in ("future_tolerance_s", "max_age_s", "stale_after_s", "drop_after_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0, got {value!r}")
        if not self.drop_after_s > self.stale_after_s:
            raise ConfigError(
                f"drop_after_s ({self.drop_after_s}) must exceed "
                f"stale_after_s ({self.stale_after_s})"
            )
        if self.max_targets < 1:
            raise ConfigError(f"max_targets must be >= 1, got {self.max_targets}")


class TargetState(StrEnum):
    ACTIVE = "active"
    STALE = "stale"


class EventKind(StrEnum):
    NEW = "new"  # first accepted fix of a target (or first after it was dropped)
    STALE = "stale"  # silent for stale_after_s: exclude from framing
    RECOVERED = "recovered"  # a stale target sent a good fix again
    DROPPED = "dropped"  # silent for drop_after_s: forgotten


@dataclass(frozen=True)
class TargetEvent:
    """A change of a target's state, at receiver time ``t_s``."""

    t_s: float
    target_id: str
    kind: EventKind
    last_fix_t_s: float  # GPS time of the target's newest accepted fix


@dataclass(frozen=True)
class TargetRecord:
    """What the gate knows of one target."""

    state: TargetState
    last_fix_t_s: float  # GPS time of the newest accepted fix
    last_arrival_s: float  # receiver time it arrived
    n_accepted: int


class FixGate:
    """Admits fixes in GPS-time order per target and tracks staleness.

    Parameters
    ----------
    config : GateConfig
        Tolerances; see the module docstring.

    Examples
    --------
    >>> gate = FixGate(GateConfig())
    >>> fix = TargetFix("t1", t_s=100.0, lat_deg=47.0, lon_deg=8.0)
    >>> gate.admit(fix, now_s=100.5) == [TargetEvent(100.5, "t1", EventKind.NEW, 100.0)]
    True
    >>> gate.tick(now_s=106.0)[0].kind
    <EventKind.STALE: 'stale'>
    """

    def __init__(self, config: GateConfig) -> None:
        self.config = config
        self._targets: dict[str, TargetRecord] = {}
        self._rejections: Counter[str] = Counter()
        self._accepted = 0

    @property
    def targets(self) -> Mapping[str, TargetRecord]:
        """Known (active or stale) targets; a read-only view."""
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

    def count(self, reason: str) -> None:
        """Count a rejection decided elsewhere (e.g. a parse error) under ``reason``."""
        self._rejections[str(reason)] += 1

    def admit(self, fix: TargetFix, now_s: float) -> list[TargetEvent]:
        """Accept ``fix`` arriving at receiver time ``now_s``, or raise.

        Returns the events this causes (``new`` or ``recovered``; usually none).

        Raises
        ------
        FixRejectedError
            ``from_future``, ``from_past``, ``duplicate``, ``out_of_order`` or
            ``too_many_targets``; the gate's state is unchanged except the counter.
        """
        try:
            return self._admit(fix, now_s)
        except FixRejectedError as exc:
            self._rejections[exc.reason] += 1
            raise

    def _admit(self, fix: TargetFix, now_s: float) -> list[TargetEvent]:
        cfg = self.config
        ahead_s = fix.t_s - now_s
        if ahead_s > cfg.future_tolerance_s:
            raise FixRejectedError(
                RejectReason.FROM_FUTURE,
                f"fix of {fix.target_id!r} is {ahead_s:.3f} s ahead of the receiver clock "
                f"(tolerance {cfg.future_tolerance_s} s)",
            )
        if -ahead_s > cfg.max_age_s:
            raise FixRejectedError(
                RejectReason.FROM_PAST,
                f"fix of {fix.target_id!r} is {-ahead_s:.3f} s old (limit {cfg.max_age_s} s)",
            )
        rec = self._targets.get(fix.target_id)
        if rec is None:
            if len(self._targets) >= cfg.max_targets:
                raise FixRejectedError(
                    RejectReason.TOO_MANY_TARGETS,
                    f"already tracking {len(self._targets)} targets; {fix.target_id!r} refused",
                )
            self._targets[fix.target_id] = TargetRecord(TargetState.ACTIVE, fix.t_s, now_s, 1)
            self._accepted += 1
            return [TargetEvent(now_s, fix.target_id, EventKind.NEW, fix.t_s)]
        if fix.t_s == rec.last_fix_t_s:
            raise FixRejectedError(
                RejectReason.DUPLICATE,
                f"fix of {fix.target_id!r} at t={fix.t_s!r} was already accepted",
            )
        if fix.t_s < rec.last_fix_t_s:
            raise FixRejectedError(
                RejectReason.OUT_OF_ORDER,
                f"fix of {fix.target_id!r} at t={fix.t_s!r} is older than the newest "
                f"accepted one (t={rec.last_fix_t_s!r})",
            )
        events = []
        if rec.state is TargetState.STALE:
            events.append(TargetEvent(now_s, fix.target_id, EventKind.RECOVERED, fix.t_s))
        self._targets[fix.target_id] = replace(
            rec,
            state=TargetState.ACTIVE,
            last_fix_t_s=fix.t_s,
            last_arrival_s=max(now_s, rec.last_arrival_s),
            n_accepted=rec.n_accepted + 1,
        )
        self._accepted += 1
        return events

    def tick(self, now_s: float) -> list[TargetEvent]:
        """Apply staleness at receiver time ``now_s``; return the transitions, id order."""
        events = []
        for target_id in sorted(self._targets):
            rec = self._targets[target_id]
            silent_s = now_s - rec.last_arrival_s
            if silent_s >= self.config.drop_after_s:
                if rec.state is TargetState.ACTIVE:  # skipped straight past stale
                    events.append(TargetEvent(now_s, target_id, EventKind.STALE, rec.last_fix_t_s))
                events.append(TargetEvent(now_s, target_id, EventKind.DROPPED, rec.last_fix_t_s))
                del self._targets[target_id]
            elif silent_s >= self.config.stale_after_s and rec.state is TargetState.ACTIVE:
                self._targets[target_id] = replace(rec, state=TargetState.STALE)
                events.append(TargetEvent(now_s, target_id, EventKind.STALE, rec.last_fix_t_s))
        return events
