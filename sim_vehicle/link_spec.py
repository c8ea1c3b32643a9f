"""Connection strings in pymavlink's syntax, as an autopilot's link is configured.

- ``udpin:HOST:PORT`` (and ``udp:``, as in ``mavutil``) listens on HOST:PORT and talks to
  every peer that sent it valid MAVLink (``peers.py``);
- ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port (PX4 SITL's offboard
  link sends to 14540: ``udpout:127.0.0.1:14540`` is the default);
- ``tcpin:HOST:PORT`` listens for one TCP client at a time (as ArduPilot SITL's 5760);
- ``tcp:HOST:PORT`` connects to a TCP server;
- ``serial:/dev/ttyX[:BAUD]`` or ``/dev/ttyX[:BAUD]`` opens a serial port (a pseudo
  terminal too), 115200 baud by default.

``scheme://`` is accepted for ``scheme:``. Port 0 with ``udpin`` or ``tcpin`` binds an
ephemeral port (the CLI prints the one it got).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from sim_vehicle.errors import LinkSpecError

_KINDS = {
    "udpin": "udpin", "udp": "udpin", "udpout": "udpout",
    "tcpin": "tcpin", "tcp": "tcp", "tcpout": "tcp", "serial": "serial",
}  # fmt: skip
LISTENING = frozenset({"udpin", "tcpin"})
STREAMS = frozenset({"tcp", "tcpin", "serial"})
DEFAULT_BAUD = 115200
_BAUDS = frozenset(
    {1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
     921600, 1000000, 1152000, 1500000, 2000000, 3000000, 4000000}
)  # fmt: skip
_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT or serial:DEV[:BAUD]"


@dataclass(frozen=True)
class LinkSpec:
    """A parsed connection string (``device``/``baud`` for serial, ``host``/``port`` else)."""

    kind: str  # "udpin", "udpout", "tcpin", "tcp" or "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_link(text: str) -> LinkSpec:
    """Parse ``udpout:127.0.0.1:14540`` and friends; LinkSpecError names what is wrong."""
    s = text.strip()
    if s.startswith("/"):
        return _serial(s, text)
    scheme, sep, rest = s.partition(":")
    if not sep:
        raise LinkSpecError(f"link must look like {_FORMS}, got {text!r}")
    kind = _KINDS.get(scheme.lower())
    if kind is None:
        raise LinkSpecError(f"unsupported link type {scheme!r} in {text!r}: use {_FORMS}")
    rest = rest[2:] if rest.startswith("//") else rest
    if kind == "serial":
        return _serial(rest, text)
    parts = rest.split(":")
    if len(parts) != 2:
        raise LinkSpecError(f"link must look like {kind}:HOST:PORT, got {text!r}")
    host, port_text = parts
    listening = kind in LISTENING
    if not host:
        host = "0.0.0.0" if listening else ""
    if not host:
        raise LinkSpecError(f"{kind} needs a host, got {text!r}")
    if host != "localhost":
        try:
            ipaddress.IPv4Address(host)
        except ValueError as exc:
            raise LinkSpecError(f"host must be an IPv4 address or localhost, got {host!r}") from exc
    try:
        port = int(port_text)
    except ValueError as exc:
        raise LinkSpecError(f"port must be an integer, got {port_text!r}") from exc
    if not 0 <= port <= 65535 or (port == 0 and not listening):
        raise LinkSpecError(f"port {port} out of range for {kind}")
    return LinkSpec(kind, host, port)


def _serial(rest: str, text: str) -> LinkSpec:
    device, sep, baud_text = rest.rpartition(":")
    if not sep:
        device, baud_text = rest, str(DEFAULT_BAUD)
    if not device.startswith("/") or len(device) < 2:
        raise LinkSpecError(f"a serial device is a path such as /dev/ttyUSB0, got {text!r}")
    try:
        baud = int(baud_text)
    except ValueError as exc:
        raise LinkSpecError(f"baud rate must be an integer, got {baud_text!r}") from exc
    if baud not in _BAUDS:
        raise LinkSpecError(f"{baud} baud is not a standard rate (e.g. 57600, 115200, 921600)")
    return LinkSpec("serial", device=device, baud=baud)
