"""When the service steps the tracker: a deadline grid phase-locked to GPS fix epochs.

Pure decisions over times passed in (no clock, no asyncio), so the rules are testable.

``Tracker.step`` integrates its rate commands over ``dt`` and so must run every ``dt``.
GPS receivers fix on the GPS second: the fixes of one epoch arrive together once a
second. The grid:

* ticks every ``period_s`` (:meth:`ControlGrid.tick`; missed ticks are skipped, never
  run in a burst);
* on an epoch's fixes (:meth:`ControlGrid.fix`), steps at once if the last step is at
  least ``period_s / 2`` old, and restarts from there: the fix reaches the vehicle
  within milliseconds instead of waiting up to ``dt``;
* after such an epoch, runs ``margin_s / ticks_per_epoch`` slow per tick (for up to
  1.5 epochs), so that one GPS period later its tick falls ``margin_s`` after the next
  epoch's expected arrival: the lock holds through jitter and drift;
* an epoch arriving sooner than ``period_s / 2`` after a step waits for a step at
  ``period_s / 2`` after it (no two steps are ever closer), and the grid is then
  re-phased to tick ``margin_s`` after the epoch's arrival time, modulo ``dt``, so
  the next epoch finds it locked.

The price: a stretched interval is ``margin_s / ticks_per_epoch`` longer than the
``dt`` the tracker integrates over (0.8 ms of 100 ms with the service's settings), a
re-lock makes one interval as short as ``dt / 2`` or as long as ``dt + margin_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class ControlGrid:
    """The step schedule; times in seconds of one monotonic clock.

    Parameters
    ----------
    period_s : float
        ``dt`` in wall seconds.
    next_t : float
        Time of the first tick.
    margin_s : float
        How long after an expected epoch the grid's tick falls (>= 0, < period_s / 2).
    ticks_per_epoch : int
        Ticks per GPS period (10 at 10 Hz and 1 Hz fixes).
    """

    period_s: float
    next_t: float
    margin_s: float = 0.0
    ticks_per_epoch: int = 10
    last_step_t: float = -math.inf
    stretch_until: float = -math.inf
    relock_from: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s must be finite and > 0, got {self.period_s!r}")
        if not (math.isfinite(self.margin_s) and 0 <= self.margin_s < 0.5 * self.period_s):
            raise ValueError(f"margin_s must be in [0, period_s / 2), got {self.margin_s!r}")
        if self.ticks_per_epoch < 1:
            raise ValueError(f"ticks_per_epoch must be >= 1, got {self.ticks_per_epoch}")

    @property
    def stretch_s(self) -> float:
        """Extra length of each tick after an epoch."""
        return self.margin_s / self.ticks_per_epoch

    def tick(self, now: float) -> None:
        """A tick came due (``now >= next_t``): step now; schedule the next one."""
        if self.relock_from is not None:  # the deferred step of an early epoch: re-phase
            base = self.relock_from + self.margin_s
            k = math.ceil((now + 0.5 * self.period_s - base) / self.period_s)
            self.next_t = base + k * self.period_s
            self.relock_from = None
        else:
            stretched = now < self.stretch_until
            step_s = self.period_s + (self.stretch_s if stretched else 0.0)
            if now >= self.next_t:
                self.next_t += step_s * (math.floor((now - self.next_t) / step_s) + 1)
        self.last_step_t = now

    def fix(self, now: float) -> bool:
        """An epoch's fixes are in at ``now``: True to step now, False to wait for ``next_t``."""
        if now < self.next_t and now - self.last_step_t < 0.5 * self.period_s:
            self.next_t = self.last_step_t + 0.5 * self.period_s
            self.relock_from = now
            return False
        self.next_t = now + self.period_s + self.stretch_s
        self.stretch_until = now + 1.5 * self.ticks_per_epoch * self.period_s
        self.relock_from = None
        self.last_step_t = now
        return True
