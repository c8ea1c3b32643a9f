"""sim-vehicle's peer table, receive budget and trusted system ids: the pieces alone, and
the endpoint over UDP loopback (in-process endpoint, real sockets)."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sim_vehicle_process import sim_vehicle
from test_sim_vehicle_peers import station

from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from sim_vehicle.peers import PeerTable, ReceiveBudget

SPEED = 5.0


def test_peers_age_out_and_a_full_table_replaces_the_most_silent() -> None:
    table = PeerTable(timeout_s=1.0, max_peers=2)
    table.heard(("a", 1), 1, 191, 0.0)
    table.heard(("b", 2), 255, 190, 0.5)
    assert table.live(0.9) == [("a", 1), ("b", 2)]
    assert table.live(1.2) == [("b", 2)] and table.aged_out == 1
    table.heard(("a", 1), 1, 191, 1.3)
    table.heard(("c", 3), 77, 1, 1.4)  # full: b (silent since 0.5) goes
    assert sorted(table.live(1.4)) == [("a", 1), ("c", 3)] and table.replaced == 1
    with pytest.raises(ValueError):
        PeerTable(timeout_s=0.0)


def test_the_receive_budget_is_per_sender_and_refills_at_its_rate() -> None:
    budget = ReceiveBudget(rate_per_s=10.0, burst=5.0)
    assert sum(budget.allow(("flood", 1), 0.0) for _ in range(100)) == 5
    assert all(budget.allow(("honest", 2), 0.0) for _ in range(5))  # its own budget
    assert sum(budget.allow(("flood", 1), 1.0) for _ in range(100)) == 5  # burst cap
    assert sum(budget.allow(("flood", 1), 1.3) for _ in range(100)) == 3  # 0.3 s * 10/s
    small = ReceiveBudget(rate_per_s=1.0, burst=1.0, max_senders=3)
    for i in range(10):
        small.allow((str(i), i), 0.0)
    assert len(small._buckets) == 3  # spoofed addresses cannot grow it without bound


async def test_garbage_never_makes_a_peer_and_silent_peers_age_out() -> None:
    counters: dict[str, int] = {}
    async with sim_vehicle(SPEED, "--peer-timeout", "0.5", counters=counters) as port:
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk.setblocking(False)
        for _ in range(50):
            junk.sendto(b"\xfd" + bytes(30), ("127.0.0.1", port))
        await asyncio.sleep(0.3)
        with pytest.raises(BlockingIOError):
            junk.recv(1000)  # not a peer: nothing was sent to it
        st, beating = await station(port, 255)
        await asyncio.sleep(0.5)
        assert st.counts.get("ATTITUDE", 0) > 0
        beating.cancel()
        await asyncio.sleep(1.0)  # silent for longer than the timeout
        n = st.counts.get("ATTITUDE", 0)
        await asyncio.sleep(0.5)
        assert st.counts.get("ATTITUDE", 0) == n  # aged out: no more telemetry
        st.transport.close()
        junk.close()
    assert counters.get("rx_garbled_datagrams", 0) >= 50


async def test_only_trusted_systems_are_obeyed() -> None:
    """--trusted-sysids 1: the tracker (1:191) arms; a stranger's arm, SET_MODE and
    setpoints are refused (DENIED where there is an ACK) and counted."""
    counters: dict[str, int] = {}
    async with sim_vehicle(SPEED, "--trusted-sysids", "1", counters=counters) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        await link.connect(timeout_s=10.0)
        await link.next_telemetry(5.0)
        st, beating = await station(port, 77)
        try:
            st.send(st.mav.command_long_encode(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0))
            st.send(st.mav.set_mode_encode(1, 1, 3 << 16))
            q = [1.0, 0.0, 0.0, 0.0]
            for _ in range(5):
                st.send(st.mav.set_attitude_target_encode(0, 1, 1, 7, q, 0, 0, 0, 0.9))
            async with asyncio.timeout(5.0):
                while len([m for m in st.received if m.get_type() == "COMMAND_ACK"]) < 2:
                    await asyncio.sleep(0.01)
            acks = [m for m in st.received if m.get_type() == "COMMAND_ACK"]
            assert {(a.command, a.result) for a in acks} == {
                (400, mavlink2.MAV_RESULT_DENIED),
                (176, mavlink2.MAV_RESULT_DENIED),
            }
            assert all(a.target_system == 77 for a in acks)
            snap = link.latest_telemetry()
            assert snap is not None and not snap.armed
            await link.arm(timeout_s=5.0)  # ours is obeyed
            assert link.latest_telemetry().armed  # type: ignore[union-attr]
        finally:
            beating.cancel()
            st.transport.close()
            await link.close()
    assert counters["rx_untrusted_command_long"] == 1
    assert counters["rx_untrusted_set_mode"] == 1
    assert counters["rx_untrusted_set_attitude_target"] == 5
    assert "rx_setpoints" not in counters
