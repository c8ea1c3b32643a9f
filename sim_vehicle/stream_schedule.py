"""Which telemetry messages are due, in simulated time (SET_MESSAGE_INTERVAL state)."""

from __future__ import annotations

import math


class StreamSchedule:
    """Per-message intervals and due times, all in simulated seconds.

    Parameters
    ----------
    defaults : dict
        message id -> default interval (s), or None for "off by default".
    min_interval_s : float
        Fastest rate served (the physics tick); faster requests are capped to it.
    """

    def __init__(self, defaults: dict[int, float | None], min_interval_s: float) -> None:
        self._defaults = dict(defaults)
        self._min_interval_s = min_interval_s
        self._interval_s: dict[int, float | None] = dict(defaults)
        self._next_s: dict[int, float] = dict.fromkeys(defaults, 0.0)

    def __contains__(self, msg_id: int) -> bool:
        return msg_id in self._defaults

    def interval_s(self, msg_id: int) -> float | None:
        """Current interval, None if the stream is off."""
        return self._interval_s[msg_id]

    def set_interval_us(self, msg_id: int, interval_us: float, now_s: float) -> float | None:
        """Apply SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 microseconds.

        Returns the interval now in force (s), None when off. The caller checks
        ``msg_id in self`` and that ``interval_us`` is finite and >= -1 first.
        """
        if interval_us < 0:
            interval: float | None = None
        elif interval_us == 0:
            interval = self._defaults[msg_id]
        else:
            interval = max(interval_us * 1e-6, self._min_interval_s)
        self._interval_s[msg_id] = interval
        self._next_s[msg_id] = now_s
        return interval

    def due(self, now_s: float) -> list[int]:
        """Message ids due at ``now_s``; advances their next due time on a fixed grid."""
        out = []
        eps = 1e-9
        for msg_id, interval in self._interval_s.items():
            if interval is None:
                continue
            nxt = self._next_s[msg_id]
            if now_s + eps >= nxt:
                out.append(msg_id)
                nxt += interval
                if nxt <= now_s + eps:  # fell behind: skip missed slots, keep the grid
                    nxt += (math.floor((now_s + eps - nxt) / interval) + 1) * interval
                self._next_s[msg_id] = nxt
        return out
