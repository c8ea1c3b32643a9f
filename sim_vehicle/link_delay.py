"""A UDP relay that delays every datagram, both ways: a slow radio link on loopback.

``python -m sim_vehicle.link_delay --to HOST:PORT --delay-ms D [--speed S]`` listens on
a free loopback port (printed: ``link-delay: listening udpin:127.0.0.1:PORT``), sends
each datagram it receives there to ``HOST:PORT`` ``D`` ms later, and each answer from
``HOST:PORT`` back to the latest ground-side sender ``D`` ms later. ``D`` is in the
simulated time of a vehicle run ``--speed S`` times faster than real time (``D / S`` ms of
wall time). Order is kept; nothing is dropped or duplicated. Counters go to stderr at exit.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from typing import Any


class DelayRelay:
    """Relays datagrams between one ground peer and ``vehicle`` after ``delay_wall_s``.

    Parameters
    ----------
    vehicle : (host, port)
    delay_wall_s : float
        One-way delay (wall seconds), >= 0.
    """

    def __init__(self, vehicle: tuple[str, int], delay_wall_s: float) -> None:
        if not delay_wall_s >= 0.0:
            raise ValueError(f"delay must be >= 0, got {delay_wall_s!r}")
        self.vehicle = vehicle
        self.delay_wall_s = delay_wall_s
        self.ground: tuple[str, int] | None = None
        self.counts = {"up": 0, "down": 0, "down_no_peer": 0}
        self._ground_side: asyncio.DatagramTransport | None = None
        self._vehicle_side: asyncio.DatagramTransport | None = None

    async def start(self, host: str = "127.0.0.1", port: int = 0) -> int:
        """Open both sockets; the ground-side port."""
        loop = asyncio.get_running_loop()
        ground, _ = await loop.create_datagram_endpoint(
            lambda: _Side(self._from_ground), local_addr=(host, port)
        )
        veh, _ = await loop.create_datagram_endpoint(
            lambda: _Side(self._from_vehicle), remote_addr=self.vehicle
        )
        self._ground_side, self._vehicle_side = ground, veh
        return int(ground.get_extra_info("sockname")[1])

    def close(self) -> None:
        for t in (self._ground_side, self._vehicle_side):
            if t is not None:
                t.close()

    def _from_ground(self, data: bytes, addr: tuple[str, int]) -> None:
        self.ground = addr
        asyncio.get_running_loop().call_later(self.delay_wall_s, self._up, data)

    def _from_vehicle(self, data: bytes, _addr: tuple[str, int]) -> None:
        asyncio.get_running_loop().call_later(self.delay_wall_s, self._down, data)

    def _up(self, data: bytes) -> None:
        if self._vehicle_side is not None and not self._vehicle_side.is_closing():
            self._vehicle_side.sendto(data)
            self.counts["up"] += 1

    def _down(self, data: bytes) -> None:
        side = self._ground_side
        if self.ground is None or side is None or side.is_closing():
            self.counts["down_no_peer"] += 1
            return
        side.sendto(data, self.ground)
        self.counts["down"] += 1


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_data: Any) -> None:
        self._on_data = on_data

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._on_data(data, (str(addr[0]), int(addr[1])))


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


async def _serve(args: argparse.Namespace) -> None:
    relay = DelayRelay(args.to, args.delay_ms / 1e3 / args.speed)
    port = await relay.start(port=args.port)
    print(f"link-delay: listening udpin:127.0.0.1:{port} to {args.to[0]}:{args.to[1]}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        relay.close()
        print(f"link-delay: {relay.counts}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_vehicle.link_delay", description=__doc__)
    parser.add_argument("--to", type=_host_port, required=True, help="vehicle HOST:PORT")
    parser.add_argument("--delay-ms", type=float, required=True, help="one-way delay, ms")
    parser.add_argument("--speed", type=float, default=1.0, help="simulated s per wall s")
    parser.add_argument("--port", type=int, default=0, help="ground-side port (0: free)")
    args = parser.parse_args(argv)
    if not (args.delay_ms >= 0 and args.speed > 0):
        parser.error("--delay-ms must be >= 0 and --speed > 0")
    asyncio.run(_serve(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
