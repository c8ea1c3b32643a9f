"""A tiny PX4-like MAVLink peer for link tests, written with pymavlink only (real UDP).

It heartbeats (when driven), answers COMMAND_LONG as configured (accept, ignore the first
N attempts, refuse with a STATUSTEXT, IN_PROGRESS first), switches its PX4 custom mode on
DO_SET_MODE / NAV_LAND, and records every message it decodes with pymavlink.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

AUTOPILOT = (1, 1)


@dataclass
class TinyAutopilot(asyncio.DatagramProtocol):
    """A PX4-like peer written with pymavlink only: heartbeats, acks, records what it gets."""

    ack_after: int = 0  # ignore this many COMMAND_LONG attempts first
    result: int = mavlink2.MAV_RESULT_ACCEPTED
    in_progress_first: bool = False
    results: dict[int, int] = field(default_factory=dict)  # per-command MAV_RESULT override
    refuse_text: str | None = None
    custom_mode: int = (4 << 16) | (3 << 24)  # AUTO.LOITER
    armed: bool = False
    home_alt_m: float = 100.0
    autopilot: int = mavlink2.MAV_AUTOPILOT_PX4  # what its HEARTBEAT says it is
    vehicle_type: int = mavlink2.MAV_TYPE_HEXAROTOR  # ... and what kind of vehicle
    foreign_ack_first: tuple[int, int] | None = None  # first answer each command to these
    received: list[Any] = field(default_factory=list)
    bytes_received: list[bytes] = field(default_factory=list)
    peer: tuple[Any, ...] | None = None
    mav: Any = None
    transport: Any = None
    attempts: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, *AUTOPILOT)

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self.peer = addr
        self.bytes_received.append(data)
        for msg in self.mav.parse_buffer(data) or []:
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG":
                self.on_command(msg)

    def on_command(self, msg: Any) -> None:
        n = self.attempts.get(msg.command, 0)
        self.attempts[msg.command] = n + 1
        if n < self.ack_after:
            return
        if self.foreign_ack_first is not None:  # another ground station's command, refused
            self.send(
                self.mav.command_ack_encode(
                    msg.command, mavlink2.MAV_RESULT_DENIED, 0, 0, *self.foreign_ack_first
                )
            )
        if msg.command in self.results:
            self.send(self.mav.command_ack_encode(msg.command, self.results[msg.command]))
            return
        if self.result != mavlink2.MAV_RESULT_ACCEPTED:
            if self.refuse_text:
                self.send(self.mav.statustext_encode(3, self.refuse_text.encode()))
            self.send(self.mav.command_ack_encode(msg.command, self.result))
            return
        if self.in_progress_first and n == self.ack_after:
            self.send(self.mav.command_ack_encode(msg.command, mavlink2.MAV_RESULT_IN_PROGRESS))
            asyncio.get_running_loop().call_later(0.1, self.accept, msg)
            return
        self.accept(msg)

    def accept(self, msg: Any) -> None:
        if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
        elif msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
            self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
        elif msg.command == mavlink2.MAV_CMD_NAV_LAND:
            self.custom_mode = (4 << 16) | (6 << 24)
        self.send(self.mav.command_ack_encode(msg.command, mavlink2.MAV_RESULT_ACCEPTED))
        self.heartbeat()

    def send(self, msg: Any) -> None:
        if self.peer is not None:
            self.transport.sendto(msg.pack(self.mav), self.peer)
            self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        self.send(
            self.mav.heartbeat_encode(
                self.vehicle_type,
                self.autopilot,
                base,
                self.custom_mode,
                mavlink2.MAV_STATE_STANDBY,
            )
        )

    def state(self, t_ms: int, down_m: float = -5.0, rel_alt_m: float = 5.0) -> None:
        self.send(self.mav.attitude_encode(t_ms, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0))
        self.send(self.mav.local_position_ned_encode(t_ms, 1.0, 2.0, down_m, 0.5, -0.5, 0.1))
        self.send(
            self.mav.global_position_int_encode(
                t_ms,
                473977420,
                85455940,
                int((self.home_alt_m + rel_alt_m) * 1000),
                int(rel_alt_m * 1000),
                0,
                0,
                0,
                0,
            )
        )

    def home(self) -> None:
        self.send(
            self.mav.home_position_encode(
                473977420, 85455940, int(self.home_alt_m * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
            )
        )

    def of_type(self, kind: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == kind]


async def start_pilot(**kw: Any) -> tuple[TinyAutopilot, int]:
    """A TinyAutopilot on a free loopback port: (pilot, port)."""
    loop = asyncio.get_running_loop()
    pilot = TinyAutopilot(**kw)
    transport, _ = await loop.create_datagram_endpoint(lambda: pilot, local_addr=("127.0.0.1", 0))
    return pilot, transport.get_extra_info("sockname")[1]


async def beat(pilot: TinyAutopilot, period_s: float = 0.05) -> None:
    """Heartbeat forever (to whoever spoke to the pilot last)."""
    while True:
        pilot.heartbeat()
        await asyncio.sleep(period_s)
