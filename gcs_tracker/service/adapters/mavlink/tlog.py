"""Telemetry logs (``.tlog``): every MAVLink message sent or received, time-stamped.

The format every MAVLink tool reads (MAVProxy writes it, QGroundControl, MAVExplorer and
pymavlink's ``mavlogdump.py`` read it): per message, an 8-byte big-endian unsigned
count of microseconds since the Unix epoch, then the message's frame exactly as it
crossed the link (MAVLink 1 or 2, signed or not). Nothing else: no header, no index.

The writer's clock is the caller's (the service's scaled clock: Unix time at
``--speed 1``, so the log lines up with the replayer's target log at any speed). The
reader (:func:`read_tlog`) walks the records by the frames' own lengths and decodes each
with pymavlink; a record that is cut (a session killed mid-write) or does not decode is
counted and skipped, never fatal.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import InputError

_STAMP = struct.Struct(">Q")
_V2, _V1 = 0xFD, 0xFE
_V2_HEADER, _V1_HEADER, _CRC, _SIGNATURE = 10, 6, 2, 13


class TlogWriter:
    """Appends ``stamp + frame`` records to ``path`` (truncated when opened).

    Parameters
    ----------
    path : str or Path
    now_s : callable
        Seconds since the Unix epoch for the stamp (the service's scaled clock).
    flush_every : int
        Records between flushes (and on close), so a crash loses at most that many.
    """

    def __init__(self, path: str | Path, now_s: Callable[[], float], flush_every: int = 200):
        self.path = Path(path)
        self._now_s = now_s
        self._flush_every = flush_every
        self.records = 0
        self._file: IO[bytes] | None = self.path.open("wb")

    def write(self, frame: bytes) -> None:
        """One message's frame, stamped now (ignored once closed)."""
        if self._file is None:
            return
        self._file.write(_STAMP.pack(max(0, round(self._now_s() * 1e6))) + bytes(frame))
        self.records += 1
        if self.records % self._flush_every == 0:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


@dataclass
class TlogRead:
    """What :func:`read_tlog` found besides the messages."""

    records: int = 0
    bad_records: int = 0
    first_error: str | None = None

    def bad(self, offset: int, why: str) -> None:
        self.bad_records += 1
        if self.first_error is None:
            self.first_error = f"byte {offset}: {why}"


def _frame_length(data: bytes, at: int) -> int | None:
    """The length of the frame starting at ``at`` (None: not a MAVLink magic byte)."""
    if at + 2 > len(data):
        return None
    magic, payload = data[at], data[at + 1]
    if magic == _V2:
        signed = at + 2 < len(data) and data[at + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
        return _V2_HEADER + payload + _CRC + (_SIGNATURE if signed else 0)
    if magic == _V1:
        return _V1_HEADER + payload + _CRC
    return None


def read_tlog(path: str | Path, report: TlogRead | None = None) -> Iterator[tuple[float, Any]]:
    """(Unix seconds, pymavlink message) for each good record of a ``.tlog``.

    ``report``, if given, is filled with the record counts. Messages come in file order.

    Raises
    ------
    InputError
        If the file cannot be read.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read tlog {str(path)!r}: {exc}") from None
    found = report if report is not None else TlogRead()
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    at = 0
    while at + _STAMP.size < len(data):
        (stamp_us,) = _STAMP.unpack_from(data, at)
        length = _frame_length(data, at + _STAMP.size)
        if length is None:  # not a record boundary: look for the next one byte further on
            found.bad(at, "no MAVLink frame after the time stamp")
            at = _resync(data, at + 1)
            continue
        start = at + _STAMP.size
        if start + length > len(data):
            found.bad(at, "cut short (the session ended mid-record?)")
            break
        frame = data[start : start + length]
        at = start + length
        found.records += 1
        try:
            msgs = mav.parse_buffer(frame) or []
        except Exception as exc:  # pymavlink raises assorted errors on garbage
            msgs = []
            found.bad(start, f"undecodable: {exc}")
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if len(good) != 1:
            found.bad(start, "not one valid message (CRC, unknown id?)")
            continue
        yield stamp_us / 1e6, good[0]


def _resync(data: bytes, at: int) -> int:
    """The next offset where a stamp is followed by a frame magic, or the end."""
    while at + _STAMP.size < len(data) and _frame_length(data, at + _STAMP.size) is None:
        at += 1
    return at
