"""Vehicle connection strings as the MAVLink ecosystem writes them, parsed once.

The grammar is pymavlink's (``mavutil.mavlink_connection``, MAVProxy's ``--master``),
with MAVSDK's ``scheme://`` spelling accepted for the same schemes:

- ``udpin:HOST:PORT`` or ``udp:HOST:PORT``: bind HOST:PORT and talk to the vehicle that
  sends there (:class:`UdpAddress`, ``listen=True``; MAVSDK's ``udp://`` is the same);
- ``udpout:HOST:PORT``: send to a vehicle listening at HOST:PORT (``listen=False``);
- ``tcp:HOST:PORT`` (or ``tcpout:``): connect to a TCP server (:class:`TcpAddress`);
- ``tcpin:HOST:PORT``: listen for one TCP client at HOST:PORT (``listen=True``);
- ``/dev/ttyX[:BAUD]``, ``serial:/dev/ttyX[:BAUD]`` or MAVSDK's ``serial:///dev/ttyX:BAUD``:
  a serial port (:class:`SerialAddress`; 115200 baud when none is given, as pymavlink).

A listening address with an empty host (``udpin::14540``, ``udp://:14540``) binds every
interface; a sending or connecting one needs a host. PX4 SITL's offboard link sends to
port 14540, so ``udpin:127.0.0.1:14540`` (the shipped default) is where the companion
listens. Ports are 1..65535, baud rates the standard termios ones. Every other string
raises :class:`gcs_tracker.errors.ConfigError` saying what is wrong and what is accepted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from gcs_tracker.errors import ConfigError

#: pymavlink's default baud rate (``mavutil.mavlink_connection(..., baud=115200)``)
DEFAULT_BAUD = 115200

#: the rates termios names on Linux (``termios.B50`` .. ``termios.B4000000``)
STANDARD_BAUDS = frozenset(
    {50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800, 9600, 19200, 38400,
     57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000, 1152000, 1500000,
     2000000, 2500000, 3000000, 3500000, 4000000}
)  # fmt: skip

ACCEPTED = (
    "udpin:HOST:PORT, udp:HOST:PORT (listen), udpout:HOST:PORT (send to), "
    "tcp:HOST:PORT (connect), tcpin:HOST:PORT (listen), /dev/ttyX[:BAUD] or "
    "serial:/dev/ttyX[:BAUD]"
)

_SCHEME_RE = re.compile(r"^([A-Za-z]+)(://|:)(.*)$", re.DOTALL)
_HOST_PORT_RE = re.compile(r"^(\[[^\]]+\]|[^:/\s\[\]]*):([^:]*)$")
_UDP_LISTEN = {"udpin": True, "udp": True, "udpout": False}
_TCP_LISTEN = {"tcpin": True, "tcp": False, "tcpout": False}


@dataclass(frozen=True)
class UdpAddress:
    """UDP: ``listen`` binds host:port and replies to the vehicle; else we send to it."""

    listen: bool
    host: str
    port: int

    @property
    def kind(self) -> str:
        return "udpin" if self.listen else "udpout"

    def __str__(self) -> str:
        return f"{self.kind}:{_host_text(self.host)}:{self.port}"


@dataclass(frozen=True)
class TcpAddress:
    """TCP: ``listen`` accepts one client at host:port; else we connect to host:port."""

    listen: bool
    host: str
    port: int

    @property
    def kind(self) -> str:
        return "tcpin" if self.listen else "tcp"

    def __str__(self) -> str:
        return f"{self.kind}:{_host_text(self.host)}:{self.port}"


@dataclass(frozen=True)
class SerialAddress:
    """A serial device (a UART, a USB adapter, a pseudo terminal) at ``baud``."""

    device: str
    baud: int = DEFAULT_BAUD

    @property
    def kind(self) -> str:
        return "serial"

    def __str__(self) -> str:
        return f"serial:{self.device}:{self.baud}"


LinkAddress = UdpAddress | TcpAddress | SerialAddress


def _host_text(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def parse_link_address(text: str) -> LinkAddress:
    """Parse a connection string (see the module doc for the grammar).

    Examples
    --------
    >>> parse_link_address("udpin:127.0.0.1:14540")
    UdpAddress(listen=True, host='127.0.0.1', port=14540)
    >>> parse_link_address("udp://:14540")
    UdpAddress(listen=True, host='0.0.0.0', port=14540)
    >>> parse_link_address("tcp:127.0.0.1:5760")
    TcpAddress(listen=False, host='127.0.0.1', port=5760)
    >>> parse_link_address("/dev/ttyAMA0:921600")
    SerialAddress(device='/dev/ttyAMA0', baud=921600)

    Raises
    ------
    ConfigError
        For an unknown scheme, a missing or bad host, port or baud rate.
    """
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"link address {text!r} is empty: use one of {ACCEPTED}")
    s = text.strip()
    if s.startswith("/"):
        return _serial(s, text)
    m = _SCHEME_RE.match(s)
    if m is None:
        raise ConfigError(f"link address {text!r} has no scheme: use one of {ACCEPTED}")
    scheme, rest = m.group(1).lower(), m.group(3)
    if scheme == "serial":
        return _serial(rest, text)
    if scheme in _UDP_LISTEN:
        listen = _UDP_LISTEN[scheme]
        host, port = _host_port(rest, text, listen)
        return UdpAddress(listen, host, port)
    if scheme in _TCP_LISTEN:
        listen = _TCP_LISTEN[scheme]
        host, port = _host_port(rest, text, listen)
        return TcpAddress(listen, host, port)
    raise ConfigError(f"link address {text!r}: unsupported scheme {scheme!r}: use {ACCEPTED}")


def _host_port(rest: str, text: str, listen: bool) -> tuple[str, int]:
    m = _HOST_PORT_RE.match(rest)
    if m is None:
        raise ConfigError(f"link address {text!r} is not SCHEME:HOST:PORT ({ACCEPTED})")
    host, port_text = m.group(1).strip("[]"), m.group(2)
    if not port_text.isdigit():
        raise ConfigError(f"link address {text!r}: port {port_text!r} is not a number")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise ConfigError(f"link address {text!r}: port {port} is outside 1..65535")
    if not host:
        if not listen:
            raise ConfigError(f"link address {text!r}: sending or connecting needs a host")
        host = "0.0.0.0"
    return host, port


def _serial(rest: str, text: str) -> SerialAddress:
    device, sep, baud_text = rest.rpartition(":")
    if not sep:
        device, baud_text = rest, str(DEFAULT_BAUD)
    if not device.startswith("/") or len(device) < 2:
        raise ConfigError(f"link address {text!r}: a serial device is a path such as /dev/ttyAMA0")
    if not baud_text.isdigit():
        raise ConfigError(f"link address {text!r}: baud rate {baud_text!r} is not a number")
    baud = int(baud_text)
    if baud not in STANDARD_BAUDS:
        raise ConfigError(
            f"link address {text!r}: {baud} baud is not a standard rate "
            f"(e.g. 57600, 115200, 921600)"
        )
    return SerialAddress(device, baud)
