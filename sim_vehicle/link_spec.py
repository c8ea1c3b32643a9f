"""Connection strings in pymavlink's syntax: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udp:``.

``udpin`` (and ``udp``, as in ``mavutil``) listens on HOST:PORT and talks to every peer
that sent it valid MAVLink (``peers.py``); ``udpout`` sends to HOST:PORT from an
ephemeral port. Port 0 with ``udpin`` binds an ephemeral port (the CLI prints the one it got).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from sim_vehicle.errors import LinkSpecError

_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout"}


@dataclass(frozen=True)
class LinkSpec:
    """A parsed connection string."""

    kind: str  # "udpin" or "udpout"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_link(text: str) -> LinkSpec:
    """Parse ``udpin:127.0.0.1:14550`` and friends; LinkSpecError names what is wrong."""
    parts = text.strip().split(":")
    if len(parts) != 3:
        raise LinkSpecError(
            f"link must look like udpin:HOST:PORT or udpout:HOST:PORT, got {text!r}"
        )
    scheme, host, port_text = parts
    kind = _KINDS.get(scheme.lower())
    if kind is None:
        raise LinkSpecError(
            f"unsupported link type {scheme!r} in {text!r}: use udpin, udp or udpout"
        )
    if not host:
        host = "0.0.0.0" if kind == "udpin" else ""
    if not host:
        raise LinkSpecError(f"udpout needs a host, got {text!r}")
    if host != "localhost":
        try:
            ipaddress.IPv4Address(host)
        except ValueError as exc:
            raise LinkSpecError(f"host must be an IPv4 address or localhost, got {host!r}") from exc
    try:
        port = int(port_text)
    except ValueError as exc:
        raise LinkSpecError(f"port must be an integer, got {port_text!r}") from exc
    if not 0 <= port <= 65535 or (port == 0 and kind == "udpout"):
        raise LinkSpecError(f"port {port} out of range for {kind}")
    return LinkSpec(kind, host, port)
