"""sim-vehicle as an autopilot's MAVLink instance: a table of peers, each getting all the
telemetry, a flood from one sender that cannot starve another, and trust by system id.
Real sim-vehicle subprocesses over UDP loopback; the flood comes from a process of its
own. Rates are counted over the vehicle's own clock (time_boot_ms) and reported on the
scaled clock; none of the assertions depend on how fast the machine is."""

from __future__ import annotations

import asyncio
import sys
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2
from sim_vehicle_process import sim_vehicle

from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink

# nominal snapshots per vehicle second at sim-vehicle's default rates: ATTITUDE 50,
# LOCAL_POSITION_NED 25, GLOBAL_POSITION_INT 10, HEARTBEAT 1 (each makes one)
NOMINAL_SNAPSHOTS_HZ = 86.0
ATTITUDE_HZ = 50.0

FLOODER = r"""
import socket, sys, time
from pymavlink.dialects.v20 import common as m
port, rate, secs = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
mav = m.MAVLink(None, 77, 1)  # a stranger's system id
buf = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)  # valid HEARTBEATs
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
n, t0 = 0, time.monotonic()
while (now := time.monotonic() - t0) < secs:
    while n < int(now * rate):
        s.sendto(buf, ("127.0.0.1", port))
        n += 1
    time.sleep(0.0005)
print(n, n / secs)
"""


class Station(asyncio.DatagramProtocol):
    """A ground station on pymavlink: heartbeats, counts what it receives by type."""

    def __init__(self, system_id: int, component_id: int = 190, mav: Any = None) -> None:
        self.mav = mav if mav is not None else mavlink2.MAVLink(None, system_id, component_id)
        self.mav.robust_parsing = True
        self.counts: dict[str, int] = {}
        self.boot_ms: list[int] = []  # time_boot_ms of each ATTITUDE
        self.received: list[Any] = []
        self.transport: Any = None

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            self.counts[kind] = self.counts.get(kind, 0) + 1
            self.received.append(msg)
            if kind == "ATTITUDE":
                self.boot_ms.append(msg.time_boot_ms)

    def send(self, msg: Any) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.transport.sendto(buf)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    async def beat(self, period_s: float = 0.2) -> None:
        while True:
            self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 4))
            await asyncio.sleep(period_s)

    def attitude_rate_hz(self, since: int = 0) -> float:
        """ATTITUDE per vehicle second over what was received after index ``since``."""
        ms = self.boot_ms[since:]
        return 1000.0 * (len(ms) - 1) / (ms[-1] - ms[0]) if len(ms) > 1 else 0.0


async def station(port: int, system_id: int, mav: Any = None) -> tuple[Station, asyncio.Task[None]]:
    """A heartbeating Station talking to the vehicle at ``port`` (``mav``: its codec)."""
    loop = asyncio.get_running_loop()
    st = Station(system_id, mav=mav)
    st.transport, _ = await loop.create_datagram_endpoint(
        lambda: st, remote_addr=("127.0.0.1", port)
    )
    return st, asyncio.create_task(st.beat())


async def test_two_ground_stations_both_get_full_telemetry() -> None:
    async with sim_vehicle(5.0) as port:
        a, beat_a = await station(port, 255)
        b, beat_b = await station(port, 254)
        try:
            await asyncio.sleep(0.5)
            na, nb = len(a.boot_ms), len(b.boot_ms)
            await asyncio.sleep(3.0)  # 15 vehicle seconds
            rates = a.attitude_rate_hz(na), b.attitude_rate_hz(nb)
            # each station its own full stream: not one starving the other (7 vs 595 before)
            assert all(r >= 0.8 * ATTITUDE_HZ for r in rates), rates
            assert len(a.boot_ms) - na > 0.5 * ATTITUDE_HZ * 15 * 0.8
            assert len(b.boot_ms) - nb > 0.5 * ATTITUDE_HZ * 15 * 0.8
        finally:
            beat_a.cancel()
            beat_b.cancel()
            a.transport.close()
            b.transport.close()


async def test_a_strangers_heartbeat_flood_does_not_starve_the_tracker() -> None:
    speed, flood_hz, flood_s = 2.0, 12_000.0, 4.0
    counters: dict[str, int] = {}
    async with sim_vehicle(speed, counters=counters) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=speed))
        await link.connect(timeout_s=10.0)
        await link.next_telemetry(5.0)
        flooder = await asyncio.create_subprocess_exec(
            sys.executable, "-c", FLOODER, str(port), str(flood_hz), str(flood_s),
            stdout=asyncio.subprocess.PIPE,
        )  # fmt: skip
        try:
            await asyncio.sleep(0.5)  # the flood is on
            s0, n0 = link.latest_telemetry(), link.counters().telemetry_updates
            loop = asyncio.get_running_loop()
            w0 = loop.time()
            await asyncio.sleep(2.5)
            s1, n1 = link.latest_telemetry(), link.counters().telemetry_updates
            wall_s = loop.time() - w0
            out, _ = await flooder.communicate()
        finally:
            if flooder.returncode is None:
                flooder.kill()
                await flooder.wait()
            await link.close()
        assert s0 is not None and s1 is not None
        vehicle_s = s1.t_s - s0.t_s
        per_vehicle_s = (n1 - n0) / vehicle_s
        per_scaled_s = (n1 - n0) / (speed * wall_s)
        sent = int(out.split()[0])
        print(f"flood {sent} datagrams; tracker telemetry {per_vehicle_s:.1f}/vehicle s, "
              f"{per_scaled_s:.1f}/scaled s (nominal {NOMINAL_SNAPSHOTS_HZ})")  # fmt: skip
        assert per_vehicle_s >= 0.8 * NOMINAL_SNAPSHOTS_HZ, per_vehicle_s
    # the flood did arrive, and was dropped before parsing, counted
    assert sent > 0.5 * flood_hz * flood_s
    assert counters.get("rx_rate_limited", 0) > 0.5 * sent, counters
