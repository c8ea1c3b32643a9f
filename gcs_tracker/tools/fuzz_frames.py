"""MAVLink datagrams for fuzzing: valid frames packed by pymavlink, then mutated.

Every field of a message is filled from its declared type (``uint8_t`` ... ``double``,
``char[N]``, arrays), biased towards what a receiver acts on: the autopilot's system
id, PX4's HEARTBEAT, the commands sim-vehicle knows, its parameter names, unit
quaternions, and for floats a share of NaN, infinities, -0.0, denormals and float32
extremes. Datagrams are then mutated (bit flips, truncation, bad CRC, a wrong length
byte, random bytes, MAVLink 1 frames, several frames in one datagram, signed frames
with a bad signature). The generation of input ``i`` of seed ``s`` depends on
``(s, i)`` only, so a finding is reproduced from its seed and index.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

#: mutations after which the receiver must count a bad packet (every byte is still there
#: but the frame cannot be valid, or the frame is cut short)
SURELY_BAD = frozenset({"bad_crc", "truncate"})
AUTOPILOT_SYSTEM = 1
KEY = bytes(range(32))  # the signing key of the signed frames (the receivers have none)

F32_ODD = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e30, -1e30, -0.0, 1e-45, 1e6, 7.0]
F64_ODD = [math.nan, math.inf, -math.inf, 1.7e308, -1.7e308, 5e-324, -0.0, 1e15]
INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}  # fmt: skip
PARAM_NAMES = [b"MIS_TAKEOFF_ALT", b"COM_OF_LOSS_T", b"COM_DISARM_LAND", b"SIM_FS_LAND_T",
               b"NOPE", b"", b"MIS_TAKEOFF_ALT\xff", b"\x00" * 16]  # fmt: skip
COMMANDS = [400, 400, 22, 22, 21, 176, 176, 511, 512, 520, 519, 246, 300, 0, 65535]

TO_TRACKER = ["HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS",
              "HOME_POSITION", "COMMAND_ACK", "STATUSTEXT", "TIMESYNC", "PARAM_VALUE"]  # fmt: skip
TO_VEHICLE = ["HEARTBEAT", "COMMAND_LONG", "COMMAND_LONG", "COMMAND_INT", "SET_MODE",
              "SET_ATTITUDE_TARGET", "SET_ATTITUDE_TARGET", "SET_ATTITUDE_TARGET", "TIMESYNC",
              "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "PARAM_SET",
              "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_ACK", "ATTITUDE"]  # fmt: skip


def _class(dialect: Any, name: str) -> Any:
    return getattr(dialect, f"MAVLink_{name.lower()}_message")


def _f32(rng: random.Random, lo: float = -10.0, hi: float = 10.0) -> float:
    return rng.choice(F32_ODD) if rng.random() < 0.15 else rng.uniform(lo, hi)


def _int(rng: random.Random, kind: str) -> int:
    lo, hi = INT_RANGES[kind]
    r = rng.random()
    if r < 0.2:
        return rng.choice([lo, hi, 0, 1])
    return rng.randint(lo, hi) if r < 0.4 else rng.randint(max(lo, 0), min(hi, 255))


def _value(rng: random.Random, kind: str, length: int) -> Any:
    if kind == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(length + 1)))
    one: Callable[[], Any]
    if kind == "float":
        one = lambda: _f32(rng)  # noqa: E731
    elif kind == "double":
        one = lambda: rng.choice(F64_ODD) if rng.random() < 0.15 else rng.uniform(-1e3, 1e3)  # noqa: E731
    else:
        one = lambda: _int(rng, kind)  # noqa: E731
    return [one() for _ in range(length)] if length else one()


def _biased(rng: random.Random, name: str, fields: dict[str, Any]) -> None:
    """Values a receiver acts on, in place of some of the random ones."""
    if rng.random() < 0.2:
        return
    for key in ("target_system",):
        if key in fields:
            fields[key] = rng.choice([0, AUTOPILOT_SYSTEM, AUTOPILOT_SYSTEM, 255, 42])
    if "target_component" in fields:
        fields["target_component"] = rng.choice([0, 1, 1, 190])
    if name == "HEARTBEAT":
        fields.update(type=rng.choice([2, 13, 6, 18]), autopilot=rng.choice([12, 12, 8, 3]))
        fields.update(base_mode=rng.choice([0, 1, 129, 157, 209, 255]))
        fields.update(custom_mode=rng.choice([0, 6 << 16, (4 << 16) | (3 << 24), 2**32 - 1]))
    elif name in ("COMMAND_LONG", "COMMAND_INT"):
        fields["command"] = rng.choice(COMMANDS)
        fields["param1"] = rng.choice([0.0, 1.0, 29.0, 21196.0, math.nan, _f32(rng)])
    elif name == "SET_ATTITUDE_TARGET":
        fields["type_mask"] = rng.choice([7, 7, 0, 64, 128, 135, 32, 255])
        q = [rng.gauss(0, 1) for _ in range(4)]
        norm = math.sqrt(sum(v * v for v in q)) or 1.0
        fields["q"] = [v / norm for v in q] if rng.random() < 0.8 else fields["q"]
        fields["thrust"] = _f32(rng, 0.0, 1.0)
    elif name.startswith("PARAM_"):
        if "param_id" in fields:
            fields["param_id"] = rng.choice(PARAM_NAMES)
        if "param_index" in fields:
            fields["param_index"] = rng.choice([-1, 0, 5, 6, 32767, -32768])
        if "param_value" in fields:
            fields["param_value"] = _f32(rng, -10.0, 100.0)
    elif name == "TIMESYNC":
        fields["tc1"] = rng.choice([0, 0, 1, -1])


def message(rng: random.Random, dialect: Any, name: str) -> Any:
    """One message of type ``name`` with generated field values."""
    cls = _class(dialect, name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    fields = {
        f: _value(rng, kind, lengths[f])
        for f, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    }
    _biased(rng, name, fields)
    return cls(**fields)


def _pack(rng: random.Random, dialect: Any, msg: Any, *, src: int, sign: bool) -> bytes:
    mav = dialect.MAVLink(None, srcSystem=src, srcComponent=rng.choice([1, 1, 190, 0]))
    mav.seq = rng.randrange(256)
    if sign:
        mav.signing.secret_key = KEY
        mav.signing.link_id = rng.randrange(256)
        mav.signing.timestamp = rng.randrange(1, 2**40)
        mav.signing.sign_outgoing = True
    try:
        return bytes(msg.pack(mav))
    except Exception:  # a value pymavlink will not pack: send zeros instead
        cls = type(msg)
        zeros: dict[str, object] = {f: ([0] * n if n else 0) for f, n in
                 zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)}  # fmt: skip
        for f, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            if kind == "char":
                zeros[f] = b""
        return bytes(cls(**zeros).pack(mav))


def _frame(rng: random.Random, names: Sequence[str], *, v1: bool = False, sign: bool = False
           ) -> tuple[str, bytes]:  # fmt: skip
    name = rng.choice(names)
    dialect = mavlink1 if v1 else mavlink2
    msg = message(rng, dialect, name)
    src = AUTOPILOT_SYSTEM if rng.random() < 0.85 else rng.randrange(256)
    return name, _pack(rng, dialect, msg, src=src, sign=sign)


def datagram(seed: int, index: int, names: Sequence[str], first: str | None = None
             ) -> tuple[str, bytes]:  # fmt: skip
    """Input ``index`` of run ``seed``: (mutation, datagram bytes).

    ``first``: the message type of input 0 (a HEARTBEAT, so the tracker has a target).
    """
    rng = random.Random(f"mavlink:{seed}:{index}")
    if index == 0 and first is not None:
        return "valid", _pack(rng, mavlink2, message(rng, mavlink2, first), src=1, sign=False)
    r = rng.random()
    _, frame = _frame(rng, names, sign=0.9 < r < 0.95)
    if r < 0.45:
        return "valid", frame
    if r < 0.9:
        return _mutate(rng, frame, names)
    if r < 0.95:  # signed, and the signature (or its timestamp) damaged half the time
        if rng.random() < 0.5:
            return "signed", frame
        buf = bytearray(frame)
        buf[-rng.randrange(1, 14)] ^= 1 << rng.randrange(8)
        return "bad_signature", bytes(buf)
    _, v1 = _frame(rng, names, v1=True)
    return "mavlink1", v1


def _mutate(rng: random.Random, frame: bytes, names: Sequence[str]) -> tuple[str, bytes]:
    buf = bytearray(frame)
    kind = rng.randrange(7)
    if kind == 0:
        for _ in range(rng.randint(1, 3)):
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        return "bit_flip", bytes(buf)
    if kind == 1:
        return "truncate", bytes(buf[: rng.randrange(1, len(buf))])
    if kind == 2:
        buf[-rng.choice([1, 2])] ^= rng.randrange(1, 256)  # the CRC (unsigned frames)
        return "bad_crc", bytes(buf)
    if kind == 3:
        buf[1] = rng.randrange(256)  # the payload length byte
        return "bad_length", bytes(buf)
    if kind == 4:
        n = rng.randrange(0, 400)
        data = rng.randbytes(n)
        return "random_bytes", data if rng.random() < 0.5 else b"\xfd" + data
    if kind == 5:
        frames = [bytes(buf)] + [_frame(rng, names)[1] for _ in range(rng.randint(1, 6))]
        return "concatenated", b"".join(frames)
    return "garbage_around", rng.randbytes(rng.randrange(1, 20)) + bytes(buf) + rng.randbytes(3)
