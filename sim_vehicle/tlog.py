"""The vehicle's telemetry log (``.tlog``): every MAVLink frame sent or received.

The standard format (what MAVProxy writes and ``mavlogdump.py`` reads): per message an
8-byte big-endian count of microseconds since the Unix epoch, then the frame as it
crossed the link. The stamp is the endpoint's shared scaled clock (Unix time at
``--speed 1``), the clock of its truth log's ``t_unix_s``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import IO

_STAMP = struct.Struct(">Q")


class Tlog:
    """Writes ``stamp + frame`` records to ``path``; flushed every ``flush_every``."""

    def __init__(self, path: str | Path, flush_every: int = 200) -> None:
        self.path = Path(path)
        self.records = 0
        self._flush_every = flush_every
        self._file: IO[bytes] | None = self.path.open("wb")
        self.clock: Callable[[], float] | None = None  # set by the endpoint

    def write(self, frame: bytes) -> None:
        if self._file is None or self.clock is None:
            return
        self._file.write(_STAMP.pack(max(0, round(self.clock() * 1e6))) + bytes(frame))
        self.records += 1
        if self.records % self._flush_every == 0:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Tlog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
