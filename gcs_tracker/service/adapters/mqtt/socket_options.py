"""Socket options every MQTT client of ours sets."""

from __future__ import annotations

import socket

# MQTT packets are small and come in bursts (one fix per target per GPS epoch): with
# Nagle's algorithm on, the second packet of a burst waits for the first one's delayed
# ACK (~40 ms on Linux). Every client of ours turns it off; brokers should too
# (mosquitto: ``set_tcp_nodelay true``).
TCP_NODELAY_OPTIONS: tuple[tuple[int, int, int], ...] = (
    (socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),
)
