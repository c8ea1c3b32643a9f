"""The vehicle link over every transport: UDP listening (the PX4 SITL pairing), TCP both
ways, serial over a pseudo-terminal null modem; each on both backends where the backend
speaks it, against the real sim-vehicle; and the transports' own edges (frames split
across reads, a second TCP client, a stranger on the UDP port, devices that do not open).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sim_vehicle_process import fly_handshake_east_north, sim_vehicle

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.tools.null_modem import NullModem

SPEED = 4.0  # slow enough for a loaded two-core machine: 50 Hz setpoints are 200 Hz wall


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _mavsdk() -> type:
    mavsdk_link = pytest.importorskip("gcs_tracker.service.adapters.mavsdk.link")
    return mavsdk_link.MavsdkLink  # type: ignore[no-any-return]


def _link(backend: str, address: str) -> object:
    if backend == "mavsdk":
        mavsdk_link = pytest.importorskip("gcs_tracker.service.adapters.mavsdk.link")
        return mavsdk_link.MavsdkLink(address, mavsdk_link.MavsdkLinkConfig(speed=SPEED))
    return MavlinkLink(address, MavlinkLinkConfig(speed=SPEED))


async def _fly(link: object) -> None:
    async with link:  # type: ignore[attr-defined]
        await fly_handshake_east_north(link, SPEED)  # type: ignore[arg-type]
        counters = link.counters()  # type: ignore[attr-defined]
        assert counters.commands_failed == 0 and counters.bad_packets == 0


# ------------------------------------------------------------- against sim-vehicle


@pytest.mark.integration
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_tcp_client_flies_a_vehicle_serving_tcp(backend: str) -> None:
    async with sim_vehicle(SPEED, link="tcpin:127.0.0.1:0") as port:
        await _fly(_link(backend, f"tcp:127.0.0.1:{port}"))


@pytest.mark.integration
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_tcp_server_flies_a_vehicle_that_dials_in(backend: str) -> None:
    port = free_port()
    link = _link(backend, f"tcpin:127.0.0.1:{port}")
    connecting = asyncio.create_task(link.connect(timeout_s=20.0))  # type: ignore[attr-defined]
    async with sim_vehicle(SPEED, link=f"tcp:127.0.0.1:{port}"):  # dials until we listen
        await connecting
        await _fly(link)


@pytest.mark.integration
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_serial_over_a_pseudo_terminal_pair(backend: str) -> None:
    with NullModem(921600) as modem:
        async with sim_vehicle(SPEED, link=f"serial:{modem.a_device}:921600"):
            await _fly(_link(backend, f"{modem.b_device}:921600"))
        assert modem.bytes_a_to_b > 10_000 and modem.bytes_b_to_a > 1_000  # both ways


@pytest.mark.integration
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_px4_sitl_pairing_vehicle_sends_tracker_listens(backend: str) -> None:
    """sim-vehicle sends to the port as PX4's offboard link sends to 14540; we listen."""
    port = free_port(socket.SOCK_DGRAM)
    link = _link(backend, f"udpin:127.0.0.1:{port}")
    connecting = asyncio.create_task(link.connect(timeout_s=20.0))  # type: ignore[attr-defined]
    await asyncio.sleep(0)  # bound before the vehicle's first datagram (UDP drops, not queues)
    async with sim_vehicle(SPEED, link=f"udpout:127.0.0.1:{port}"):
        await connecting
        await _fly(link)


# ------------------------------------------------------------- the transports' edges


def _frames() -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mav.heartbeat_encode(2, 12, 129, (4 << 16) | (3 << 24), 4, 3),
        mav.attitude_encode(10, 0.1, -0.1, 0.5, 0, 0, 0),
        mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0, 0, 0),
    ]
    return b"".join(m.pack(mav) for m in msgs)


async def test_a_stream_keeps_frames_split_across_reads() -> None:
    """TCP delivers bytes, not packets: frames cut anywhere must still decode."""
    got_client: asyncio.Future[asyncio.StreamWriter] = asyncio.get_running_loop().create_future()

    async def serve(_r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        got_client.set_result(w)

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    link = MavlinkLink(f"tcp:127.0.0.1:{port}")
    try:
        connecting = asyncio.create_task(link.connect(timeout_s=5.0))
        writer = await asyncio.wait_for(got_client, 5.0)
        for i in range(0, len(data := _frames()), 3):  # 3 bytes per write, drained each time
            writer.write(data[i : i + 3])
            await writer.drain()
            await asyncio.sleep(0.002)
        await connecting
        snap = await link.next_telemetry(2.0) if link.latest_telemetry() is None else None
        snap = snap or link.latest_telemetry()
        assert snap is not None and snap.pos_ned_m[2] == pytest.approx(-3.0)
        assert link.counters().bad_packets == 0
    finally:
        await link.close()
        server.close()


async def test_a_second_tcp_client_is_turned_away() -> None:
    port = free_port()
    link = MavlinkLink(f"tcpin:127.0.0.1:{port}")
    connecting = asyncio.create_task(link.connect(timeout_s=5.0))
    try:
        for _ in range(100):
            try:
                _r1, w1 = await asyncio.open_connection("127.0.0.1", port)
                break
            except OSError:
                await asyncio.sleep(0.02)
        w1.write(_frames())
        await connecting
        r2, w2 = await asyncio.open_connection("127.0.0.1", port)
        assert await asyncio.wait_for(r2.read(100), 5.0) == b""  # closed at once
        assert link.counters().socket_errors == 1
        w1.close()
        w2.close()
    finally:
        await link.close()


async def test_a_stranger_cannot_redirect_a_listening_link() -> None:
    """On ``udpin`` replies go to where the vehicle spoke from, not to any sender."""
    port = free_port(socket.SOCK_DGRAM)
    link = MavlinkLink(f"udpin:127.0.0.1:{port}")
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for s in (vehicle, stranger):
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
    try:
        connecting = asyncio.create_task(link.connect(timeout_s=5.0))
        await asyncio.sleep(0.05)
        vehicle.sendto(_frames(), ("127.0.0.1", port))
        await connecting
        other = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)  # another system
        stranger.sendto(other.heartbeat_encode(2, 12, 0, 0, 4).pack(other), ("127.0.0.1", port))
        stranger.sendto(b"\xfd garbage", ("127.0.0.1", port))
        await asyncio.sleep(0.1)
        await link.send_attitude(0.0, 0.0, 0.5)
        await asyncio.sleep(0.3)
        got = [m.get_type() for m in _drain(vehicle)]
        assert "SET_ATTITUDE_TARGET" in got
        assert _drain(stranger) == []
    finally:
        await link.close()
        vehicle.close()
        stranger.close()


def _drain(sock: socket.socket) -> list[Any]:
    mav = mavlink2.MAVLink(None)
    out: list[Any] = []
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return out
        out += mav.parse_buffer(data) or []


async def test_a_listening_link_sends_nothing_before_the_vehicle_speaks() -> None:
    link = MavlinkLink(f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}")
    with pytest.raises(LinkError, match="no HEARTBEAT"):
        await link.connect(timeout_s=0.3)
    assert link.counters().heartbeats_sent == 0
    await link.close()


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("/dev/does-not-exist:57600", "cannot open serial /dev/does-not-exist"),
        ("/dev/null:57600", "/dev/null is not a usable serial port"),
        ("tcp:127.0.0.1:1", "cannot connect to tcp:127.0.0.1:1"),
    ],
)
async def test_a_link_that_cannot_open_says_why(address: str, message: str) -> None:
    link = MavlinkLink(address)
    with pytest.raises(LinkError, match=message):
        await link.connect(timeout_s=1.0)
    await link.close()


async def test_a_tcp_dial_that_never_completes_is_bounded_by_the_connect_timeout() -> None:
    """A server that never accepts, its backlog full: the kernel drops our SYNs and the
    dial would wait for the OS (minutes); connect gives up at its own timeout instead."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    port = server.getsockname()[1]
    fillers = []
    for _ in range(3):  # the accept queue (backlog 0 holds one) full, then SYNs dropped
        c = socket.socket()
        c.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            c.connect(("127.0.0.1", port))
        fillers.append(c)
    await asyncio.sleep(0.2)
    link = MavlinkLink(f"tcp:127.0.0.1:{port}")
    t0 = time.monotonic()
    try:
        with pytest.raises(LinkError, match=r"not open in 0.5 s|cannot connect"):
            await link.connect(timeout_s=0.5)
        assert time.monotonic() - t0 < 5.0
    finally:
        await link.close()
        for c in fillers:
            c.close()
        server.close()


async def test_mavsdk_refuses_a_serial_device_that_does_not_open() -> None:
    link = _mavsdk()("/dev/does-not-exist:57600")
    with pytest.raises(LinkError, match="MAVSDK cannot open serial:/dev/does-not-exist:57600"):
        await link.connect(timeout_s=1.0)
    await link.close()


async def test_serial_link_decodes_what_the_other_end_writes() -> None:
    """The serial transport over a null modem, without sim-vehicle: bytes both ways."""
    with NullModem(115200) as modem:
        link = MavlinkLink(f"serial:{modem.b_device}:115200")
        import os

        fd = os.open(modem.a_device, os.O_RDWR | os.O_NOCTTY)
        try:
            connecting = asyncio.create_task(link.connect(timeout_s=5.0))
            await asyncio.sleep(0.05)
            os.write(fd, _frames())
            await connecting
            await asyncio.sleep(1.2)  # the companion HEARTBEAT is 1 Hz
            os.set_blocking(fd, False)
            mav = mavlink2.MAVLink(None)
            got = mav.parse_buffer(os.read(fd, 4096)) or []
            assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for m in got)
        finally:
            await link.close()
            os.close(fd)


def test_sim_vehicle_keeps_a_frame_split_across_stream_reads() -> None:
    """sim-vehicle's TCP/serial path: a frame cut between reads is joined, not dropped
    (a cut UDP datagram, by contrast, is dropped and counted)."""
    import numpy as np

    from sim_vehicle.autopilot import Autopilot, AutopilotParams
    from sim_vehicle.link_spec import LinkSpec
    from sim_vehicle.mavlink_endpoint import SimVehicleEndpoint

    ep = SimVehicleEndpoint(
        Autopilot(AutopilotParams(), np.random.default_rng(0)), LinkSpec("tcpin", "127.0.0.1", 0)
    )
    data = _frames() * 2
    for i in range(0, len(data), 5):
        ep.on_stream_bytes(data[i : i + 5], "127.0.0.1:1")
    assert ep.counters.get("rx_messages") == 6
    assert "rx_truncated_datagrams" not in ep.counters and "rx_bad_data" not in ep.counters
    udp = SimVehicleEndpoint(
        Autopilot(AutopilotParams(), np.random.default_rng(0)), LinkSpec("udpin", "127.0.0.1", 0)
    )
    udp.on_datagram(data[:20], ("127.0.0.1", 1))
    udp.on_datagram(data[20:], ("127.0.0.1", 1))
    assert udp.counters.get("rx_truncated_datagrams") == 1


@pytest.mark.parametrize("side", ["tracker", "sim-vehicle"])
def test_a_serial_port_is_opened_raw_8n1_at_its_baud(side: str) -> None:
    """A fresh pseudo terminal is cooked (echo, line editing): both ends make it raw."""
    import os
    import termios

    from gcs_tracker.service.adapters.mavlink.transports import open_serial
    from gcs_tracker.service.domain.link_address import SerialAddress
    from sim_vehicle.stream_link import open_serial as sim_open_serial

    master, slave = os.openpty()
    device = os.ttyname(slave)
    assert termios.tcgetattr(slave)[3] & termios.ECHO  # cooked to begin with
    fd = (
        open_serial(SerialAddress(device, 57600))
        if side == "tracker"
        else sim_open_serial(device, 57600)
    )
    try:
        iflag, oflag, cflag, lflag, ispeed, ospeed, _ = termios.tcgetattr(fd)
        assert not lflag & (termios.ECHO | termios.ICANON | termios.ISIG | termios.IEXTEN)
        assert not iflag & (termios.ICRNL | termios.IXON | termios.ISTRIP)
        assert not oflag & termios.OPOST
        assert cflag & termios.CSIZE == termios.CS8 and not cflag & termios.PARENB
        assert ispeed == ospeed == termios.B57600
        os.write(master, b"\r\n\x03\x11")  # CR, LF, Ctrl-C, XON: bytes, not line controls
        assert os.read(fd, 16) == b"\r\n\x03\x11"
    finally:
        for d in (fd, master, slave):
            os.close(d)
