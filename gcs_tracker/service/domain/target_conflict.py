"""Evidence that one target id carries two inconsistent streams of fixes (no I/O).

A spoofer re-publishing a genuine id shows up in one of two ways: its fixes, or the
genuine ones, are refused (``from_future``, ``out_of_order``, ``implausible_speed``,
``too_far``, ``kind_changed``) while the other stream is accepted; or both streams pass
one by one but the accepted positions jump back and forth (a *reversal*: two
successive moves longer than ``reversal_min_m`` that end near where they began).
:class:`ConflictWatch` keeps, per target, the receiver times of such evidence in a
sliding window; ``n_evidence`` pieces within ``window_s`` put the target in conflict.
Duplicates and stale fixes (``duplicate``, ``from_past``) are not evidence: QoS 1
redelivery and late links produce them honestly.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass

from gcs_tracker.errors import ConfigError
from gcs_tracker.service.domain.fix_schema import RejectReason

EVIDENCE_REASONS = frozenset(
    {
        RejectReason.FROM_FUTURE,
        RejectReason.OUT_OF_ORDER,
        RejectReason.IMPLAUSIBLE_SPEED,
        RejectReason.TOO_FAR,
        RejectReason.KIND_CHANGED,
    }
)
REVERSAL = "reversal"


@dataclass(frozen=True)
class ConflictConfig:
    """When a target is in conflict, and when (if ever) it leaves it.

    ``release_after_s`` ``None`` (the default) keeps a conflicting id refused for the
    rest of the session: a drone team would rather lose a target than follow a
    spoofed one, and restarting the tracker is the operator's decision. A number
    forgets the id once *no* fix of it has arrived for that long (both streams silent);
    its next fix then makes it a new target.
    """

    n_evidence: int = 3
    window_s: float = 5.0
    reversal_min_m: float = 20.0
    release_after_s: float | None = None

    def __post_init__(self) -> None:
        if self.n_evidence < 1:
            raise ConfigError(f"n_evidence must be >= 1, got {self.n_evidence}")
        for name in ("window_s", "reversal_min_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
        if self.release_after_s is not None and not (
            math.isfinite(self.release_after_s) and self.release_after_s > 0.0
        ):
            raise ConfigError(f"release_after_s must be > 0 or None: {self.release_after_s!r}")


def is_reversal(d01_m: float, d12_m: float, d02_m: float, min_m: float) -> bool:
    """Two moves (0 -> 1 -> 2) each longer than ``min_m`` that end near their start.

    >>> is_reversal(30.0, 30.0, 1.0, 10.0)
    True
    >>> is_reversal(30.0, 30.0, 60.0, 10.0)  # straight on
    False
    """
    return d01_m > min_m and d12_m > min_m and d02_m < 0.5 * min(d01_m, d12_m)


class ConflictWatch:
    """Per-target evidence of inconsistent streams in a sliding receiver-time window."""

    def __init__(self, config: ConflictConfig) -> None:
        self.config = config
        self._recent: dict[str, deque[float]] = {}
        self._totals: dict[str, Counter[str]] = {}

    def note(self, target_id: str, evidence: str, now_s: float, last_accept_s: float) -> bool:
        """Record one piece of evidence; True when the target is now in conflict.

        In conflict: ``n_evidence`` pieces within ``window_s``, and a fix of the target
        was accepted (at ``last_accept_s``) after the oldest of them, so two streams
        interleave. A target all of whose fixes are refused (a receiver with a wrong
        clock) is one stream gone bad, not a conflict: it goes stale instead.
        """
        window = self._recent.setdefault(target_id, deque(maxlen=self.config.n_evidence))
        window.append(now_s)
        self._totals.setdefault(target_id, Counter())[evidence] += 1
        return (
            len(window) == self.config.n_evidence
            and now_s - window[0] <= self.config.window_s
            and last_accept_s > window[0]
        )

    def counts(self, target_id: str) -> Mapping[str, int]:
        """Evidence counts of ``target_id`` by kind (reason code or ``reversal``)."""
        return dict(self._totals.get(target_id, {}))

    def forget(self, target_id: str) -> None:
        self._recent.pop(target_id, None)
        self._totals.pop(target_id, None)
