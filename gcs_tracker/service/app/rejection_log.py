"""Rate-limited warnings: one log line per reason per interval, with the count.

A flood of bad fixes must not become a flood of log lines (100,000 rejections once
wrote 44 MB of WARNINGs). :class:`RateLimitedLog` logs the first occurrence of each
reason at once, with its message; further ones within ``interval_s`` are only counted,
and the next occurrence after the interval (or :meth:`flush`) logs one summary line:
``N more <reason> in the last S s``. Every rejection is still counted exactly by the
gate; only the log is thinned.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from gcs_tracker.errors import ConfigError


@dataclass
class _Window:
    opened_s: float
    suppressed: int = 0
    last_message: str = ""


class RateLimitedLog:
    """Per-reason rate limit in front of a logger.

    Parameters
    ----------
    logger : logging.Logger
    interval_s : float
        At most one line per reason per interval (wall or scaled: the clock's seconds).
    clock : callable
        Seconds (monotonic is best).
    level : int
        The level of every line.
    """

    def __init__(
        self,
        logger: logging.Logger,
        interval_s: float,
        clock: Callable[[], float],
        level: int = logging.WARNING,
    ) -> None:
        if not interval_s > 0.0:
            raise ConfigError(f"interval_s must be > 0, got {interval_s!r}")
        self._log = logger
        self._interval_s = interval_s
        self._clock = clock
        self._level = level
        self._windows: dict[str, _Window] = {}
        self.lines = 0  # lines written (a test's and the status' figure)

    def warn(self, reason: str, message: str) -> None:
        """Log ``message`` under ``reason`` unless this reason was logged within the interval."""
        now_s = self._clock()
        window = self._windows.get(reason)
        if window is not None and now_s - window.opened_s < self._interval_s:
            window.suppressed += 1
            window.last_message = message
            return
        if window is not None:
            self._summary(reason, window, now_s)
        self._windows[reason] = _Window(now_s)
        self._emit("%s", message)

    def flush(self) -> None:
        """Log the summary of every reason whose interval has passed with suppressed lines."""
        now_s = self._clock()
        for reason, window in list(self._windows.items()):
            if now_s - window.opened_s >= self._interval_s:
                self._summary(reason, window, now_s)
                del self._windows[reason]

    def _summary(self, reason: str, window: _Window, now_s: float) -> None:
        if window.suppressed:
            self._emit(
                "%d more [%s] in the last %.1f s (latest: %s)",
                window.suppressed,
                reason,
                now_s - window.opened_s,
                window.last_message,
            )

    def _emit(self, fmt: str, *args: object) -> None:
        self.lines += 1
        self._log.log(self._level, fmt, *args)
