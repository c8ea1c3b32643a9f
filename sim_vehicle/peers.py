"""Who sim-vehicle talks to: a table of MAVLink peers, and a per-address receive budget.

As an autopilot's MAVLink instance (or a router) does, the endpoint keeps every peer
that has sent it valid MAVLink: its UDP address, system and component id, and when it
was last heard. Telemetry and replies go to every live peer; a peer silent for longer
than the timeout ages out. A datagram counts for the table only once it parsed as
MAVLink (garbage never makes its sender a peer, and never displaces one).

:class:`ReceiveBudget` caps what any one address can make the vehicle do: a token
bucket per address (rate and burst in datagrams per wall second), checked before a
datagram is parsed, so a flood from one sender is dropped cheaply and cannot starve
the others or the physics loop. All times here are wall-clock monotonic seconds; the
endpoint converts simulated rates with its speed.
"""

from __future__ import annotations

from dataclasses import dataclass

Address = tuple[str, int]


@dataclass
class Peer:
    """One MAVLink peer: where it is, who it says it is, when it was last heard."""

    address: Address
    system_id: int
    component_id: int
    last_seen_s: float


class PeerTable:
    """Peers by address, aged out after ``timeout_s`` of silence, at most ``max_peers``.

    When the table is full a new peer replaces the one silent for longest.
    """

    def __init__(self, timeout_s: float, max_peers: int = 16) -> None:
        if not (timeout_s > 0.0 and max_peers >= 1):
            raise ValueError("peer timeout must be > 0 and max_peers >= 1")
        self.timeout_s = timeout_s
        self.max_peers = max_peers
        self._peers: dict[Address, Peer] = {}
        self.aged_out = 0
        self.replaced = 0

    def __len__(self) -> int:
        return len(self._peers)

    def heard(self, address: Address, system_id: int, component_id: int, now_s: float) -> None:
        """``address`` sent valid MAVLink from (system_id, component_id) at ``now_s``."""
        peer = self._peers.get(address)
        if peer is not None:
            peer.system_id, peer.component_id, peer.last_seen_s = system_id, component_id, now_s
            return
        if len(self._peers) >= self.max_peers:
            oldest = min(self._peers.values(), key=lambda p: p.last_seen_s)
            del self._peers[oldest.address]
            self.replaced += 1
        self._peers[address] = Peer(address, system_id, component_id, now_s)

    def live(self, now_s: float) -> list[Address]:
        """Addresses of the peers heard within the timeout (the silent ones are removed)."""
        stale = [a for a, p in self._peers.items() if now_s - p.last_seen_s > self.timeout_s]
        for address in stale:
            del self._peers[address]
        self.aged_out += len(stale)
        return list(self._peers)

    def peers(self) -> list[Peer]:
        return list(self._peers.values())


class ReceiveBudget:
    """A token bucket per sender address: ``rate`` datagrams per second, ``burst`` at once.

    At most ``max_senders`` buckets are kept; the least recently refilled is forgotten
    first (a spoofed-address flood cannot grow memory without bound).
    """

    def __init__(self, rate_per_s: float, burst: float, max_senders: int = 1024) -> None:
        if not (rate_per_s > 0.0 and burst >= 1.0):
            raise ValueError("receive budget rate must be > 0 and burst >= 1")
        self.rate_per_s = rate_per_s
        self.burst = burst
        self.max_senders = max_senders
        self._buckets: dict[Address, list[float]] = {}  # address -> [tokens, last refill s]

    def allow(self, address: Address, now_s: float) -> bool:
        """Take one token for a datagram from ``address``; False when its budget is spent."""
        bucket = self._buckets.get(address)
        if bucket is None:
            if len(self._buckets) >= self.max_senders:
                del self._buckets[next(iter(self._buckets))]  # the oldest inserted
            bucket = self._buckets[address] = [self.burst, now_s]
        else:
            tokens = bucket[0] + (now_s - bucket[1]) * self.rate_per_s
            bucket[0] = tokens if tokens < self.burst else self.burst
            bucket[1] = now_s
        if bucket[0] < 1.0:
            return False
        bucket[0] -= 1.0
        return True
