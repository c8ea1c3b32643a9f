"""PROTOCOL_VERSION (message 300), which pymavlink's generated ``common`` dialect lacks.

A ground station sends MAV_CMD_REQUEST_PROTOCOL_VERSION (519) or REQUEST_MESSAGE 300 to
learn whether the vehicle speaks MAVLink 2; with no answer QGroundControl keeps to
MAVLink 1. PX4 acknowledges and sends ``version = 200`` (it speaks MAVLink 2),
``min_version = 100``, ``max_version = 200`` and the first 8 bytes of its MAVLink
library's git hash (zeros here: there is no such library).

The wire layout is MAVLink's (``PROTOCOL_VERSION`` in the MAVLink message definitions):
three ``uint16_t`` then two ``uint8_t[8]``, 22 bytes, CRC extra 217. The class follows the
shape of pymavlink's generated message classes, so :meth:`register` lets any pymavlink
``MAVLink`` decode it too.
"""

from __future__ import annotations

import struct
from types import ModuleType
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink

MSG_ID_PROTOCOL_VERSION = 300
CMD_REQUEST_PROTOCOL_VERSION = 519
PROTOCOL_VERSION_CRC_EXTRA = 217
MAVLINK2_VERSION = 200  # version * 100, as PX4 reports it


class ProtocolVersionMessage(mavlink.MAVLink_message):  # type: ignore[misc]
    """MAVLink message PROTOCOL_VERSION (id 300)."""

    id: ClassVar[int] = MSG_ID_PROTOCOL_VERSION
    msgname: ClassVar[str] = "PROTOCOL_VERSION"
    fieldnames: ClassVar[list[str]] = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    ordered_fieldnames: ClassVar[list[str]] = fieldnames
    fieldtypes: ClassVar[list[str]] = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: ClassVar[dict[str, str]] = {}
    fieldenums_by_name: ClassVar[dict[str, str]] = {}
    fieldunits_by_name: ClassVar[dict[str, str]] = {}
    native_format = bytearray(b"<HHHBB")
    orders: ClassVar[list[int]] = [0, 1, 2, 3, 4]
    lengths: ClassVar[list[int]] = [1, 1, 1, 8, 8]
    array_lengths: ClassVar[list[int]] = [0, 0, 0, 8, 8]
    crc_extra: ClassVar[int] = PROTOCOL_VERSION_CRC_EXTRA
    unpacker: ClassVar[struct.Struct] = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(
        self,
        version: int,
        min_version: int,
        max_version: int,
        spec_version_hash: Any = (0,) * 8,
        library_version_hash: Any = (0,) * 8,
    ) -> None:
        super().__init__(MSG_ID_PROTOCOL_VERSION, "PROTOCOL_VERSION")
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash,
            *self.library_version_hash,
        )
        packed: bytes = self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
        return packed


def register(dialect: ModuleType = mavlink) -> None:
    """Let a pymavlink dialect module (``common`` by default; mavutil's ``mavutil.mavlink``)
    decode PROTOCOL_VERSION. Idempotent."""
    dialect.mavlink_map.setdefault(MSG_ID_PROTOCOL_VERSION, ProtocolVersionMessage)


def protocol_version(mav: mavlink.MAVLink, ap: object, home: object) -> ProtocolVersionMessage:
    """PX4's answer: MAVLink 2 spoken, 1 and 2 understood, hashes unknown (zeros)."""
    return ProtocolVersionMessage(MAVLINK2_VERSION, 100, 200)
