"""The scaled clock every peer runs (service, replayer, sim-vehicle's own copy).

A module of its own, with no dependency beyond the standard library, so the service and
the replayer share it without either loading the other.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class ScaledClock:
    """A wall clock run ``speed`` times faster, shared by every peer.

    ``now_s() = anchor_s + speed * (time.time() - anchor_s)``: with the same anchor, every
    process (replayer, tracker) agrees on the scaled time; at ``speed == 1`` it is Unix time.
    """

    speed: float = 1.0
    anchor_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ValueError(f"speed must be a finite number > 0, got {self.speed!r}")

    def now_s(self) -> float:
        """Scaled time now (seconds since the Unix epoch, scaled about the anchor)."""
        return self.anchor_s + self.speed * (time.time() - self.anchor_s)

    def wall_s(self, duration_s: float) -> float:
        """The wall-clock length of a scaled duration."""
        return duration_s / self.speed

    async def sleep(self, duration_s: float) -> None:
        """Sleep for a scaled duration."""
        await asyncio.sleep(max(0.0, duration_s) / self.speed)
