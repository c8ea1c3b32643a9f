"""The simulated autopilot behind a MAVLink 2 endpoint: UDP, TCP or serial (asyncio).

Clock: the physics runs in fixed simulated steps (``physics_dt_s``, 50 Hz); each step is
scheduled at ``wall_start + n * dt / speed`` on the event loop's monotonic clock, so
``--speed N`` runs N times faster than real time and *everything* -- stream rates,
setpoint-loss timeouts, auto-disarm delays, ``time_boot_ms`` -- is in simulated time.
The truth log's ``t_unix_s`` is the scaled clock shared with gcs-tracker's peers,
``anchor + speed * (unix_now - anchor)`` (``--clock-anchor``, default: start time).
If the host cannot keep up, the simulation slows down (it never skips physics); a lag
of more than 0.5 s of wall time is dropped rather than caught up in a burst, and counted
(``clock_resyncs``).

Links: ``udpin`` binds HOST:PORT and keeps a table of peers (``peers.py``): every
address that sent valid MAVLink gets all telemetry, at the configured rates, and every
reply, until it has been silent for ``peer_timeout_wall_s`` (wall clock: a peer's
presence is the network's, not the simulation's); ``udpout`` sends to
HOST:PORT only; ``tcpin``, ``tcp`` and ``serial`` carry the same as a byte stream
(``stream_link.py``: one peer, frames may be split across reads; no receive budget,
the stream's own rate bounds it). Telemetry is scheduled by the physics loop, never by what arrives.
Each sender has a receive budget (``peer_rate_hz`` datagrams per simulated second,
burst ``peer_burst``), checked before parsing: a flood is dropped cheaply and counted
(``rx_rate_limited``), and cannot starve another peer. Each datagram is parsed on its
own: a garbled or truncated datagram is counted (``rx_garbled_datagrams``,
``rx_bad_data``) and cannot corrupt the next one.

Whose commands are obeyed: ``trusted_sysids`` (``mavlink_commands.py``); with
``signing_key`` everything sent is signed and only packets signed with the key are
accepted (``signing.py``; refusals counted as ``rx_signing_<reason>``).

A HEARTBEAT goes out at once when the flight mode or the armed state changes (besides
the 1 Hz stream), so a ground station learns of a mode change without waiting a second.
``autopilot`` is the MAV_AUTOPILOT the HEARTBEAT names and ``handler_class`` reads the
commands (``personality.py``: PX4's by default, ArduCopter's with an ``ArduCopter``).

With ``gimbal`` the vehicle carries a camera gimbal (``gimbal.py``) and its gimbal
protocol v2 manager (``gimbal_manager.py``): stepped with the physics, its messages
streamed and requestable, its attitude in the truth log.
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
from sim_vehicle.gimbal import Gimbal, GimbalParams
from sim_vehicle.gimbal_manager import MESSAGES as GIMBAL_MESSAGES
from sim_vehicle.gimbal_manager import STREAM_INTERVALS_S, GimbalManager
from sim_vehicle.link_spec import STREAMS as STREAM_KINDS
from sim_vehicle.link_spec import LinkSpec
from sim_vehicle.mavlink_commands import CommandHandler
from sim_vehicle.peers import PeerTable, ReceiveBudget
from sim_vehicle.signing import SigningCodec
from sim_vehicle.stream_link import StreamLink
from sim_vehicle.stream_schedule import StreamSchedule
from sim_vehicle.telemetry import MAV_AUTOPILOT_PX4, STREAMS, heartbeat
from sim_vehicle.tlog import Tlog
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
    clock_anchor_s : float, optional
        Where the scaled clock agrees with Unix time (default: now).
    trusted_sysids : frozenset of int, optional
        Whose commands are obeyed (default: everyone's).
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key (default: no signing).
    peer_timeout_wall_s, peer_rate_hz, peer_burst : float
        Peer ageing (wall s) and the per-sender receive budget (datagrams per
        simulated s, and at once).
    autopilot : int
        MAV_AUTOPILOT in the HEARTBEAT.
    handler_class : type of CommandHandler
        How commands are read (the personality's).
    tlog : Tlog, optional
        Records every frame sent and every good message received (``tlog.py``).
    gimbal : GimbalParams, optional
        A camera gimbal and its manager (default: none).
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
        trusted_sysids: frozenset[int] | None = None,
        signing_key: bytes | None = None,
        peer_timeout_wall_s: float = 5.0,
        peer_rate_hz: float = 200.0,
        peer_burst: float = 100.0,
        autopilot: int = MAV_AUTOPILOT_PX4,
        handler_class: type[CommandHandler] = CommandHandler,
        tlog: Tlog | None = None,
        gimbal: GimbalParams | None = None,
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
        self.autopilot = autopilot
        self._key = signing_key
        writer = _DatagramWriter(self)
        self._tx = (
            mavlink.MAVLink(writer, srcSystem=system_id, srcComponent=component_id)
            if signing_key is None
            else SigningCodec(writer, system_id, component_id, signing_key)
        )
        self._rx = self._new_parser()
        self.peers = PeerTable(peer_timeout_wall_s)
        self.budget = ReceiveBudget(peer_rate_hz * speed, peer_burst)
        self._announced: tuple[object, bool] | None = None  # (mode, armed) last heartbeat
        ids = (system_id, component_id)
        self.gimbal = None if gimbal is None else GimbalManager(Gimbal(gimbal, ids), self._tx, ap)
        streams = {msg_id: interval for msg_id, (_, interval) in STREAMS.items()}
        streams.update(STREAM_INTERVALS_S if self.gimbal is not None else {})
        self.schedule = StreamSchedule(streams, ap.params.physics_dt_s)
        self.handler = handler_class(
            ap, self.home, self._tx, self.schedule, self.counters, component_id, trusted_sysids
        )
        self.handler.gimbal = self.gimbal
        self._transport: asyncio.DatagramTransport | None = None
        self._stream: StreamLink | None = None  # tcp, tcpin, serial (stream_link.py)
        self.tlog = tlog
        if tlog is not None:
            tlog.clock = self.scaled_unix_s
        self.local_address: tuple[str, int] | None = None

    def scaled_unix_s(self) -> float:
        """The shared scaled clock: ``anchor + speed * (time.time() - anchor)``."""
        return self.clock_anchor_s + self.speed * (time.time() - self.clock_anchor_s)

    def _new_parser(self) -> mavlink.MAVLink:
        sid, cid = self._system_id, self._component_id
        rx = (
            mavlink.MAVLink(None, srcSystem=sid, srcComponent=cid)
            if self._key is None
            else SigningCodec(None, sid, cid, self._key)
        )
        rx.robust_parsing = True
        return rx

    def _reset_parser(self) -> None:
        """Drop a partial frame; the signing streams' timestamps are kept (no replay)."""
        rx = self._rx
        rx.buf, rx.buf_index = bytearray(), 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    # -------------------------------------------------------------- transport
    async def start(self) -> None:
        """Open the socket or device (idempotent; OSError or LinkSpecError if it fails)."""
        if self._transport is not None or self._stream is not None:
            return
        if self.link.kind in STREAM_KINDS:
            stream = StreamLink(self.link, self.on_stream_bytes, self._count)
            await stream.start()
            self._stream = stream
            self.local_address = stream.local_address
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
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def _send_bytes(self, buf: bytes) -> None:
        sent = self._transmit(buf)
        self._count("tx_messages" if sent else "tx_no_peer")
        if sent and self.tlog is not None:  # the log holds what went out, not what had no peer
            self.tlog.write(buf)

    def _transmit(self, buf: bytes) -> bool:
        if self._stream is not None:
            return self._stream.send(buf)
        if self._transport is None:
            return False
        if self.link.kind == "udpout":
            self._transport.sendto(buf)
            return True
        peers = self.peers.live(time.monotonic())
        if not peers:
            return False
        for address in peers:
            self._transport.sendto(buf, address)
        self._count("tx_datagrams", len(peers))
        return True

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack and send one message to the peer (dropped and counted if there is none)."""
        self._tx.send(msg)

    # ---------------------------------------------------------------- receive
    def on_stream_bytes(self, data: bytes, peer: str) -> None:
        """Parse bytes read from a TCP or serial link (a frame may continue in the next)."""
        self._count("rx_chunks")
        self._handle_bytes(data, peer, whole=False)

    def on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Parse one datagram, act on its messages, reply. Never raises."""
        self._count("rx_datagrams")
        if self.link.kind == "udpin" and not self.budget.allow(addr, time.monotonic()):
            self._count("rx_rate_limited")  # before parsing: a flood costs next to nothing
            return
        self._handle_bytes(data, addr, whole=True)

    def _handle_bytes(self, data: bytes, addr: tuple[str, int] | str, whole: bool) -> None:
        now = time.monotonic()
        refused = dict(self._rx.refused) if self._key is not None else None
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            self._count("rx_parse_errors")
            _log.debug("unparseable datagram from %s: %r", addr, exc)
            self._reset_parser()
            return
        if whole and self._rx.buf_len() > 0:  # a cut frame must not swallow the next datagram
            self._count("rx_truncated_datagrams")
            self._reset_parser()
        if refused is not None:
            for reason, n in self._rx.refused.items():
                if n != refused[reason]:
                    self._count(f"rx_signing_{reason}", n - refused[reason])
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if self.tlog is not None:
            for msg in good:
                self.tlog.write(msg.get_msgbuf())
        if len(good) < len(msgs):
            self._count("rx_bad_data", len(msgs) - len(good))
        if not good:
            self._count("rx_garbled_datagrams")
            return
        if self.link.kind == "udpin" and isinstance(addr, tuple):  # valid MAVLink: a peer
            self.peers.heard(addr, good[0].get_srcSystem(), good[0].get_srcComponent(), now)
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
        ap = self.ap
        due = self.schedule.due(ap.t_s)
        now = (ap.heartbeat_mode(), ap.armed)
        if now != self._announced and mavlink.MAVLINK_MSG_ID_HEARTBEAT not in due:
            due.insert(0, mavlink.MAVLINK_MSG_ID_HEARTBEAT)  # a change: say so at once
        for msg_id in due:
            if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self._announced = now
                self.send(heartbeat(self._tx, ap, self.home, self.autopilot))
                continue
            if self.gimbal is not None and msg_id in GIMBAL_MESSAGES:
                self.send(self.gimbal.build(msg_id))
                continue
            builder, _ = STREAMS[msg_id]
            self.send(builder(self._tx, ap, self.home))
        self._send_events()

    def _truth_extra(self) -> dict[str, Any]:
        peers = len(self.peers) if self._stream is None else int(self._stream.connected)
        gimbal = self.gimbal.truth() if self.gimbal is not None else {}
        return {"setpoints_rx": self.counters.get("rx_setpoints", 0), "peers": peers, **gimbal}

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
                self.truth_log.maybe_write(self.ap, self.scaled_unix_s, self._truth_extra())
            while not stop.is_set():
                if duration_s is not None and self.ap.t_s >= duration_s - 1e-9:
                    break
                self.ap.tick()
                if self.gimbal is not None:
                    self.gimbal.step()  # after the vehicle: it stabilises against its attitude
                ticks += 1
                self._emit_due()
                if self.truth_log is not None:
                    self.truth_log.maybe_write(self.ap, self.scaled_unix_s, self._truth_extra())
                delay = wall0 + ticks * wall_dt - loop.time()
                if delay < -_MAX_LAG_WALL_S:
                    wall0 -= delay
                    self._count("clock_resyncs")
                # The loop's timers have ~1 ms resolution: sleep only when that far
                # ahead, else just yield to the socket callbacks and keep stepping.
                await asyncio.sleep(delay if delay > _MIN_SLEEP_S else 0.0)
        finally:
            self.close()
