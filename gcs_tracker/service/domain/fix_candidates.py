"""First fixes of unlisted ids, held until a second fix confirms them (bounded memory).

Without an allow-list any id may become a target, so a flood of made-up ids (one fix
each) must neither fill the tracker nor lock out a genuine newcomer. A new unlisted id
is only a *candidate*: its fix is held here, and the id becomes a target when a second,
later and plausible fix of the same id arrives within ``ttl_s``. The table has a fixed
number of slots, indexed by a salted hash of the id: a newcomer evicts whatever
occupies its slot. So memory never grows with the flood, and a genuine target that
sends a fix a second survives a flood of ``F`` ids/s in a table of ``M`` slots with
probability about ``exp(-F / M)`` per attempt (16,384 slots, 10,000 ids/s: 0.54), so
it is confirmed within a few fixes however long the flood lasts.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs_tracker.errors import ConfigError
from gcs_tracker.service.domain.fix_schema import TargetFix


@dataclass(frozen=True)
class _Held:
    fix: TargetFix
    arrival_s: float


class CandidateTable:
    """Fixed-size table of candidate ids and their first fix.

    Parameters
    ----------
    n_slots : int
        Number of slots (memory is bounded by ``n_slots`` held fixes).
    ttl_s : float
        A held fix older than this (receiver time) no longer confirms anything.
    salt : int
        Mixed into the slot hash so a flood cannot aim at a known id's slot.

    Examples
    --------
    >>> table = CandidateTable(n_slots=8, ttl_s=5.0, salt=1)
    >>> first = TargetFix("c1", t_s=10.0, lat_deg=47.0, lon_deg=8.0)
    >>> table.hold(first, now_s=10.2)
    >>> table.held("c1", now_s=11.0) == first
    True
    >>> table.held("c1", now_s=16.0) is None  # expired
    True
    """

    def __init__(self, n_slots: int, ttl_s: float, salt: int) -> None:
        if n_slots < 1:
            raise ConfigError(f"n_slots must be >= 1, got {n_slots}")
        if not ttl_s > 0.0:
            raise ConfigError(f"ttl_s must be > 0, got {ttl_s!r}")
        self._slots: list[_Held | None] = [None] * n_slots
        self._ttl_s = ttl_s
        self._salt = salt

    def _index(self, target_id: str) -> int:
        return hash((self._salt, target_id)) % len(self._slots)

    def held(self, target_id: str, now_s: float) -> TargetFix | None:
        """The held first fix of ``target_id`` if it is still in its slot and fresh."""
        entry = self._slots[self._index(target_id)]
        if entry is None or entry.fix.target_id != target_id:
            return None
        if now_s - entry.arrival_s > self._ttl_s:
            return None
        return entry.fix

    def hold(self, fix: TargetFix, now_s: float) -> None:
        """Hold ``fix`` as its id's candidate fix (evicting its slot's occupant)."""
        self._slots[self._index(fix.target_id)] = _Held(fix, now_s)

    def release(self, target_id: str) -> None:
        """Forget the candidate ``target_id`` (it became a target)."""
        i = self._index(target_id)
        entry = self._slots[i]
        if entry is not None and entry.fix.target_id == target_id:
            self._slots[i] = None

    def __len__(self) -> int:
        """Number of occupied slots (expired ones included)."""
        return sum(entry is not None for entry in self._slots)
