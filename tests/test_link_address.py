"""Connection strings: one parse (``domain.link_address``), each backend's translation,
and sim-vehicle's own parser agreeing on what every string means."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs_tracker.config.settings import Settings
from gcs_tracker.errors import ConfigError
from gcs_tracker.service.adapters.mavsdk.link import mavsdk_url
from gcs_tracker.service.domain.link_address import (
    DEFAULT_BAUD,
    LinkAddress,
    SerialAddress,
    TcpAddress,
    UdpAddress,
    parse_link_address,
)
from sim_vehicle.errors import LinkSpecError
from sim_vehicle.link_spec import parse_link

PARSED: list[tuple[str, LinkAddress]] = [
    ("udpin:127.0.0.1:14540", UdpAddress(True, "127.0.0.1", 14540)),
    ("udp:127.0.0.1:14540", UdpAddress(True, "127.0.0.1", 14540)),  # pymavlink: udp = listen
    ("udp://:14540", UdpAddress(True, "0.0.0.0", 14540)),  # MAVSDK's spelling, same meaning
    ("udpin::14550", UdpAddress(True, "0.0.0.0", 14550)),
    (" udpin:127.0.0.1:1 ", UdpAddress(True, "127.0.0.1", 1)),
    ("udpout:10.0.0.2:14540", UdpAddress(False, "10.0.0.2", 14540)),
    ("UDPOUT:localhost:14550", UdpAddress(False, "localhost", 14550)),
    ("udpout://[::1]:14550", UdpAddress(False, "::1", 14550)),
    ("tcp:127.0.0.1:5760", TcpAddress(False, "127.0.0.1", 5760)),
    ("tcp://127.0.0.1:5760", TcpAddress(False, "127.0.0.1", 5760)),
    ("tcpout:127.0.0.1:5760", TcpAddress(False, "127.0.0.1", 5760)),
    ("tcpin:127.0.0.1:5760", TcpAddress(True, "127.0.0.1", 5760)),
    ("tcpin::5760", TcpAddress(True, "0.0.0.0", 5760)),
    ("/dev/ttyAMA0", SerialAddress("/dev/ttyAMA0", DEFAULT_BAUD)),
    ("/dev/ttyAMA0:921600", SerialAddress("/dev/ttyAMA0", 921600)),
    ("serial:/dev/ttyUSB0:57600", SerialAddress("/dev/ttyUSB0", 57600)),
    ("serial:///dev/ttyUSB0:57600", SerialAddress("/dev/ttyUSB0", 57600)),
    ("serial:/dev/serial/by-id/usb-x:115200", SerialAddress("/dev/serial/by-id/usb-x", 115200)),
]  # fmt: skip


@pytest.mark.parametrize(("text", "expected"), PARSED)
def test_parse(text: str, expected: LinkAddress) -> None:
    assert parse_link_address(text) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("x", "no scheme"),
        ("udpbcast:1.2.3.4:5", "unsupported scheme 'udpbcast'"),
        ("file:/tmp/x.tlog", "unsupported scheme 'file'"),
        ("udp:1.2.3.4", "not SCHEME:HOST:PORT"),
        ("udpout:1.2.3.4:abc", "port 'abc' is not a number"),
        ("udpin:1.2.3.4:0", "outside 1..65535"),
        ("tcp:1.2.3.4:70000", "outside 1..65535"),
        ("udpout::14550", "needs a host"),
        ("tcp::5760", "needs a host"),
        ("tcp:1.2.3.4:5760/", "port .5760/. is not a number"),
        ("serial:ttyUSB0:57600", "a serial device is a path"),
        ("/dev/ttyUSB0:fast", "baud rate 'fast' is not a number"),
        ("/dev/ttyUSB0:", "baud rate '' is not a number"),
        ("/dev/ttyUSB0:12345", "12345 baud is not a standard rate"),
        ("/", "a serial device is a path"),
    ],
)
def test_bad_strings_are_refused_with_the_reason(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_link_address(text)


@given(
    st.sampled_from([UdpAddress, TcpAddress]),
    st.booleans(),
    st.from_regex(r"[a-z0-9.\-]{1,20}", fullmatch=True),
    st.integers(1, 65535),
)
def test_network_addresses_round_trip(kind: type, listen: bool, host: str, port: int) -> None:
    a = kind(listen, host, port)
    assert parse_link_address(str(a)) == a


@pytest.mark.parametrize("baud", [9600, 57600, 115200, 921600, 3000000])
def test_serial_round_trips(baud: int) -> None:
    a = SerialAddress("/dev/ttyS1", baud)
    assert parse_link_address(str(a)) == a


@pytest.mark.parametrize(
    ("text", "url"),
    [
        ("udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
        ("udp://:14540", "udpin://0.0.0.0:14540"),
        ("udpout:127.0.0.1:14550", "udpout://127.0.0.1:14550"),
        ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
        ("tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
        ("/dev/ttyAMA0:921600", "serial:///dev/ttyAMA0:921600"),
        ("udpout:[::1]:14550", "udpout://[::1]:14550"),
    ],
)
def test_mavsdk_urls_mean_the_same(text: str, url: str) -> None:
    assert mavsdk_url(parse_link_address(text)) == url


def test_settings_refuse_a_bad_link_when_loaded() -> None:
    with pytest.raises(ValueError, match="unsupported scheme 'udpbroadcast'"):
        Settings.model_validate({"mavlink": {"link": "udpbroadcast:1.2.3.4:5"}})
    assert Settings().mavlink.link == "udpin:127.0.0.1:14540"  # where PX4 SITL sends


@pytest.mark.parametrize(
    "text",
    [t for t, _ in PARSED if "[" not in t and "localhost" not in t.lower()],
)
def test_sim_vehicle_reads_every_string_the_same_way(text: str) -> None:
    """sim-vehicle has its own parser (it never imports gcs_tracker): same meanings."""
    ours = parse_link_address(text)
    sim = parse_link(text)
    if isinstance(ours, SerialAddress):
        assert (sim.kind, sim.device, sim.baud) == ("serial", ours.device, ours.baud)
    else:
        assert (sim.kind, sim.host, sim.port) == (ours.kind, ours.host, ours.port)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("udpbcast:1.2.3.4:5", "unsupported link type"),
        ("udpin:127.0.0.1", "udpin:HOST:PORT"),
        ("udpin:127.0.0.1:abc", "port must be an integer"),
        ("udpin:127.0.0.1:70000", "out of range"),
        ("udpout:127.0.0.1:0", "out of range"),
        ("tcp:127.0.0.1:0", "out of range"),
        ("tcp::5760", "needs a host"),
        ("udpin:host.example:1", "IPv4"),
        ("serial:ttyS0:57600", "serial device is a path"),
        ("/dev/ttyS0:12345", "not a standard rate"),
    ],
)
def test_sim_vehicle_refuses_bad_strings(text: str, message: str) -> None:
    with pytest.raises(LinkSpecError, match=message):
        parse_link(text)


def test_sim_vehicle_listens_on_port_zero_and_defaults_to_px4_pairing() -> None:
    from sim_vehicle.cli import build_parser

    assert str(parse_link("tcpin:127.0.0.1:0")) == "tcpin:127.0.0.1:0"
    assert build_parser().parse_args([]).link == "udpout:127.0.0.1:14540"
