"""MAVLink 2 message signing (the MAVLink "Message Signing" spec) on pymavlink's codec.

A signed packet ends with a 13-byte block: link id (1), timestamp (6, units of 10 us
since 2015-01-01 00:00 UTC) and the first 6 bytes of SHA-256(key + the packet up to and
including the timestamp). pymavlink packs that block for outgoing messages
(``MAVLink.signing``); :class:`SignedMavlink` replaces its check of incoming ones so
that

* the signature is verified *before* the timestamp is recorded (pymavlink records the
  stream's timestamp first, so one forged packet with a huge timestamp would make every
  genuine packet of that stream look replayed);
* a packet of a known stream (link id, system id, component id) whose timestamp is not
  newer than the last accepted one is refused as ``replayed``; a new stream is accepted
  when its timestamp is at most one minute behind ours;
* every refusal is counted by reason in :attr:`SignedMavlink.refused`:
  ``unsigned``, ``bad_signature`` (wrong key or altered bytes), ``replayed``.

Refused packets never reach the caller (pymavlink reports them as BAD_DATA).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import ConfigError

SIGNING_KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
NEW_STREAM_MAX_LAG = 60 * 100_000  # one minute in 10 us units
REFUSAL_REASONS = ("unsigned", "bad_signature", "replayed")


def signing_timestamp_now() -> int:
    """The signing clock now: 10 us units since 2015-01-01 (wall clock, never scaled)."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


def read_signing_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``: raw 32 bytes, or 64 hexadecimal digits (one line).

    Raises
    ------
    ConfigError
        When the file cannot be read or holds anything else (the key is never shown).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"MAVLink signing key file {path}: {exc.strerror}") from None
    if len(data) == SIGNING_KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ConfigError(
        f"MAVLink signing key file {path}: want 32 raw bytes or 64 hex digits, "
        f"got {len(data)} bytes"
    )


class SignedMavlink(mavlink2.MAVLink):  # type: ignore[misc]
    """pymavlink's MAVLink 2 codec, signing what it sends and refusing unsigned input.

    Parameters
    ----------
    src_system, src_component : int
        Our identity.
    key : bytes
        The 32-byte shared secret.
    link_id : int
        Our signing link id (0..255); (link id, system, component) names our stream.
    """

    def __init__(self, src_system: int, src_component: int, key: bytes, link_id: int = 0):
        super().__init__(None, src_system, src_component)
        if len(key) != SIGNING_KEY_BYTES:
            raise ConfigError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self.signing.secret_key = key
        self.signing.sign_outgoing = True
        self.signing.link_id = link_id
        self.signing.timestamp = signing_timestamp_now()
        self.signing.allow_unsigned_callback = self._refuse
        self.refused: dict[str, int] = dict.fromkeys(REFUSAL_REASONS, 0)
        self._failure: str | None = None

    def advance_clock(self) -> None:
        """Bring the outgoing timestamp up to the wall clock (it never goes back)."""
        self.signing.timestamp = max(self.signing.timestamp, signing_timestamp_now())

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        """Signature first, then the stream's timestamp (see the module doc)."""
        key = self.signing.secret_key
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            self._failure = "bad_signature"
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (link_id, srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            self._failure = "replayed"
            return False
        if last is None and timestamp + NEW_STREAM_MAX_LAG < self.signing.timestamp:
            self._failure = "replayed"
            return False
        self.signing.stream_timestamps[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True

    def _refuse(self, mav: Any, msg_id: int) -> bool:
        """pymavlink's hook for every packet without a good signature: count, refuse."""
        reason = self._failure or "unsigned"
        self._failure = None
        self.refused[reason] += 1
        return False


def signing_codec(
    src_system: int, src_component: int, key: bytes | None, link_id: int = 0
) -> SignedMavlink | None:
    """The signing codec for this identity, or None without a key (no signing)."""
    return None if key is None else SignedMavlink(src_system, src_component, key, link_id)
