"""MAVLink 2 signing for sim-vehicle (the MAVLink "Message Signing" spec, on pymavlink).

With a key, everything sim-vehicle sends is signed and everything it receives must be:
unsigned packets, packets signed with another key (or altered), and replays (a
timestamp not newer than the last one accepted on that (link id, system, component)
stream, or a new stream more than a minute behind our clock) are refused and counted
by reason in :attr:`SigningCodec.refused`. The signature is checked before the stream's
timestamp is recorded, so a forged packet cannot block a genuine stream.

Timestamps are 10 us units since 2015-01-01 UTC on the wall clock (never scaled by
``--speed``). The key file holds 32 raw bytes or 64 hex digits.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.errors import ParamError

KEY_BYTES = 32
_EPOCH_2015_UNIX_S = 1420070400
_NEW_STREAM_MAX_LAG = 60 * 100_000


def wall_timestamp() -> int:
    """Now on the signing clock (10 us units since 2015-01-01)."""
    return int((max(time.time(), _EPOCH_2015_UNIX_S) - _EPOCH_2015_UNIX_S) * 100_000)


def load_key(path: str) -> bytes:
    """The key in ``path`` (32 raw bytes or 64 hex digits); ParamError otherwise."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ParamError(f"--signing-key {path}: {exc.strerror}") from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ParamError(f"--signing-key {path}: want 32 raw bytes or 64 hex digits")


class SigningCodec(mavlink.MAVLink):  # type: ignore[misc]
    """A pymavlink codec that signs what it packs and checks what it parses."""

    def __init__(self, file: Any, system_id: int, component_id: int, key: bytes) -> None:
        super().__init__(file, srcSystem=system_id, srcComponent=component_id)
        if len(key) != KEY_BYTES:
            raise ParamError(f"signing key must be {KEY_BYTES} bytes")
        self.signing.secret_key = key
        self.signing.sign_outgoing = True
        self.signing.link_id = 0
        self.signing.timestamp = wall_timestamp()
        self.signing.allow_unsigned_callback = self._refused_one
        self.refused = {"unsigned": 0, "bad_signature": 0, "replayed": 0}
        self._why: str | None = None

    def send(self, mavmsg: Any, force_mavlink1: bool = False) -> None:
        self.signing.timestamp = max(self.signing.timestamp, wall_timestamp())
        super().send(mavmsg, force_mavlink1=force_mavlink1)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            self._why = "bad_signature"
            return False
        stamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        too_old = stamp + _NEW_STREAM_MAX_LAG < self.signing.timestamp
        if (last is not None and stamp <= last) or (last is None and too_old):
            self._why = "replayed"
            return False
        self.signing.stream_timestamps[stream] = stamp
        self.signing.timestamp = max(self.signing.timestamp, stamp)
        return True

    def _refused_one(self, mav: Any, msg_id: int) -> bool:
        self.refused[self._why or "unsigned"] += 1
        self._why = None
        return False
