"""The simulated autopilot behind a MAVLink 2 UDP endpoint (asyncio, pure Python).

Clock: the physics runs in fixed simulated steps (``physics_dt_s``, 50 Hz); each step is
scheduled at ``wall_start + n * dt / speed`` on the event loop's monotonic clock, so
``--speed N`` runs N times faster than real time and *everything* -- stream rates,
setpoint-loss timeouts, auto-disarm delays, ``time_boot_ms`` -- is in simulated time.
The truth log's ``t_unix_s`` is the scaled clock shared with gcs-tracker's peers,
``anchor + speed * (unix_now - anchor)`` (``--clock-anchor``, default: start time).
If the host cannot keep up, the simulation slows down (it never skips physics); a lag
of more than 0.5 s of wall time is dropped rather than caught up in a burst, and counted
(``clock_resyncs``).

Links: ``udpin`` binds HOST:PORT and replies to the sender of the latest datagram;
``udpout`` sends to HOST:PORT. Each datagram is parsed on its own: a garbled or
truncated datagram is counted (``rx_garbled_datagrams``, ``rx_bad_data``) and cannot
corrupt the next one.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.autopilot import Autopilot
from sim_vehicle.errors import ParamError
from sim_vehicle.geo import Home
from sim_vehicle.link_spec import LinkSpec
from sim_vehicle.mavlink_commands import CommandHandler
from sim_vehicle.stream_schedule import StreamSchedule
from sim_vehicle.telemetry import STREAMS
from sim_vehicle.truth_log import TruthLog

_log = logging.getLogger(__name__)

_MAX_LAG_WALL_S = 0.5
_MIN_SLEEP_S = 0.001


class _DatagramWriter:
    """The file-like object pymavlink's ``MAVLink.send`` writes packed frames to."""

    def __init__(self, endpoint: SimVehicleEndpoint) -> None:
        self._endpoint = endpoint

    def write(self, buf: bytes) -> None:
        self._endpoint._send_bytes(bytes(buf))


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, endpoint: SimVehicleEndpoint) -> None:
        self._endpoint = endpoint

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self._endpoint.on_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        self._endpoint._count("socket_errors")
        _log.debug("socket error: %r", exc)


class SimVehicleEndpoint:
    """Runs an :class:`Autopilot` in (scaled) real time and speaks MAVLink 2 over UDP.

    Parameters
    ----------
    ap : Autopilot
    link : LinkSpec
        ``udpin`` (listen) or ``udpout`` (send to).
    home : Home
        NED origin for GLOBAL_POSITION_INT / HOME_POSITION.
    speed : float
        Simulated seconds per wall second (> 0).
    system_id, component_id : int
        MAVLink identity (PX4: 1 and MAV_COMP_ID_AUTOPILOT1 = 1).
    truth_log : TruthLog, optional
        Written from the physics loop.
    """

    def __init__(
        self,
        ap: Autopilot,
        link: LinkSpec,
        home: Home | None = None,
        speed: float = 1.0,
        system_id: int = 1,
        component_id: int = 1,
        truth_log: TruthLog | None = None,
        clock_anchor_s: float | None = None,
    ) -> None:
        if not speed > 0.0:
            raise ParamError(f"speed must be > 0, got {speed!r}")
        self.ap = ap
        self.link = link
        self.home = home if home is not None else Home()
        self.speed = speed
        self.truth_log = truth_log
        self.clock_anchor_s = time.time() if clock_anchor_s is None else clock_anchor_s
        self.counters: dict[str, int] = {}
        self._system_id = system_id
        self._component_id = component_id
        self._tx = mavlink.MAVLink(
            _DatagramWriter(self), srcSystem=system_id, srcComponent=component_id
        )
        self._rx = self._new_parser()
        self.schedule = StreamSchedule(
            {msg_id: interval for msg_id, (_, interval) in STREAMS.items()}, ap.params.physics_dt_s
        )
        self.handler = CommandHandler(
            ap, self.home, self._tx, self.schedule, self.counters, component_id
        )
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = (
            (link.host, link.port) if link.kind == "udpout" else None
        )
        self.local_address: tuple[str, int] | None = None

    def scaled_unix_s(self) -> float:
        """The shared scaled clock: ``anchor + speed * (time.time() - anchor)``."""
        return self.clock_anchor_s + self.speed * (time.time() - self.clock_anchor_s)

    def _new_parser(self) -> mavlink.MAVLink:
        rx = mavlink.MAVLink(None, srcSystem=self._system_id, srcComponent=self._component_id)
        rx.robust_parsing = True
        return rx

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    # -------------------------------------------------------------- transport
    async def start(self) -> None:
        """Open the UDP socket (idempotent)."""
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        if self.link.kind == "udpin":
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), local_addr=(self.link.host, self.link.port)
            )
        else:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), remote_addr=(self.link.host, self.link.port)
            )
        self._transport = transport
        sockname = transport.get_extra_info("sockname")
        self.local_address = (str(sockname[0]), int(sockname[1]))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def _send_bytes(self, buf: bytes) -> None:
        if self._transport is None or self._peer is None:
            self._count("tx_no_peer")
            return
        if self.link.kind == "udpout":
            self._transport.sendto(buf)
        else:
            self._transport.sendto(buf, self._peer)
        self._count("tx_messages")

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack and send one message to the peer (dropped and counted if there is none)."""
        self._tx.send(msg)

    # ---------------------------------------------------------------- receive
    def on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Parse one datagram, act on its messages, reply. Never raises."""
        self._count("rx_datagrams")
        if self.link.kind == "udpin":
            self._peer = addr
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            self._count("rx_parse_errors")
            _log.debug("unparseable datagram from %s: %r", addr, exc)
            self._rx = self._new_parser()
            return
        if self._rx.buf_len() > 0:  # a truncated frame: do not let it swallow the next datagram
            self._count("rx_truncated_datagrams")
            self._rx = self._new_parser()
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if len(good) < len(msgs):
            self._count("rx_bad_data", len(msgs) - len(good))
        if not good:
            self._count("rx_garbled_datagrams")
        for msg in good:
            self._count("rx_messages")
            try:
                replies = self.handler.handle(msg)
            except Exception as exc:  # a handler bug must not take the vehicle down
                self._count("rx_handler_errors")
                _log.warning("error handling %s: %r", msg.get_type(), exc)
                continue
            for reply in replies:
                self.send(reply)
            self._send_events()

    def _send_events(self) -> None:
        for event in self.ap.drain_events():
            text = event.text[:50].encode("ascii", "replace")
            self.send(self._tx.statustext_encode(event.severity, text))

    # ------------------------------------------------------------------- loop
    def _emit_due(self) -> None:
        for msg_id in self.schedule.due(self.ap.t_s):
            builder, _ = STREAMS[msg_id]
            self.send(builder(self._tx, self.ap, self.home))
        self._send_events()

    async def run(self, stop: asyncio.Event, duration_s: float | None = None) -> None:
        """Step the physics in scaled real time until ``stop`` is set (or ``duration_s``).

        ``duration_s`` is simulated time since boot. The socket is closed on return.
        """
        await self.start()
        loop = asyncio.get_running_loop()
        wall_dt = self.ap.params.physics_dt_s / self.speed
        wall0 = loop.time()
        ticks = 0
        try:
            self._emit_due()
            if self.truth_log is not None:
                self.truth_log.maybe_write(self.ap, self.scaled_unix_s)
            while not stop.is_set():
                if duration_s is not None and self.ap.t_s >= duration_s - 1e-9:
                    break
                self.ap.tick()
                ticks += 1
                self._emit_due()
                if self.truth_log is not None:
                    self.truth_log.maybe_write(self.ap, self.scaled_unix_s)
                delay = wall0 + ticks * wall_dt - loop.time()
                if delay < -_MAX_LAG_WALL_S:
                    wall0 -= delay
                    self._count("clock_resyncs")
                # The loop's timers have ~1 ms resolution: sleep only when that far
                # ahead, else just yield to the socket callbacks and keep stepping.
                await asyncio.sleep(delay if delay > _MIN_SLEEP_S else 0.0)
        finally:
            self.close()
