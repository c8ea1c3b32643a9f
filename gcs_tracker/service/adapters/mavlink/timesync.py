"""Round-trip time of the MAVLink link from the TIMESYNC exchange (MAVLink common).

A request is ``TIMESYNC(tc1=0, ts1=our clock in ns)``; the autopilot answers with
``tc1`` = its own clock and ``ts1`` echoed. The round trip is our clock at the answer
minus the echoed ``ts1``, on our clock alone, so neither the vehicle's clock (simulated
time, boot time) nor its rate matters. Answers that echo no ``ts1`` we sent (another
station's, a replay, a duplicate) are ignored and counted.

The estimate is the median of the last ``window`` samples, which one late datagram does
not move; a sample longer than ``max_rtt_s`` (an answer to a request the link held for
seconds) is counted and dropped.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from typing import Any

WINDOW = 9  # samples in the median
MAX_PENDING = 32  # requests awaiting an answer (older ones are forgotten)
MAX_RTT_S = 10.0
PERIOD_WALL_S = 0.5  # request period (wall s: the round trip is a wall-clock quantity)


class RttEstimator:
    """Requests, answers and the median round-trip time (seconds, our monotonic clock).

    Parameters
    ----------
    window : int
        Samples in the median.
    max_rtt_s : float
        Longer samples are dropped (counted in ``counters["too_late"]``).
    """

    def __init__(self, window: int = WINDOW, max_rtt_s: float = MAX_RTT_S) -> None:
        self._pending: OrderedDict[int, None] = OrderedDict()
        self._samples: deque[float] = deque(maxlen=window)
        self._max_rtt_ns = round(max_rtt_s * 1e9)
        self._last_ts1 = 0
        self.counters = {"requests": 0, "answers": 0, "unmatched": 0, "too_late": 0}

    def request(self, now_ns: int) -> int:
        """The ``ts1`` of a new request at ``now_ns`` (unique, increasing)."""
        ts1 = max(now_ns, self._last_ts1 + 1)
        self._last_ts1 = ts1
        self._pending[ts1] = None
        while len(self._pending) > MAX_PENDING:
            self._pending.popitem(last=False)
        self.counters["requests"] += 1
        return ts1

    def on_answer(self, tc1: int, ts1: int, now_ns: int) -> bool:
        """An answer (``tc1 != 0``) at ``now_ns``; True if it gave a sample."""
        if tc1 == 0 or ts1 not in self._pending:
            self.counters["unmatched"] += 1
            return False
        del self._pending[ts1]
        rtt_ns = now_ns - ts1
        if not 0 <= rtt_ns <= self._max_rtt_ns:
            self.counters["too_late"] += 1
            return False
        self._samples.append(rtt_ns * 1e-9)
        self.counters["answers"] += 1
        return True

    @property
    def rtt_s(self) -> float | None:
        """Median of the recent samples, None before the first."""
        return statistics.median(self._samples) if self._samples else None


def monotonic_ns() -> int:
    return time.monotonic_ns()


async def timesync_loop(
    mav: Any,
    send: Callable[[Any], bool],
    rtt: RttEstimator,
    period_wall_s: float,
    clock_ns: Callable[[], int] = monotonic_ns,
) -> None:
    """A TIMESYNC request every ``period_wall_s``."""
    while True:
        ts1 = rtt.request(clock_ns())
        send(mav.timesync_encode(0, ts1))
        await asyncio.sleep(period_wall_s)
