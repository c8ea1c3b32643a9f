"""Target fixes over MAVLink: a :class:`ports.FixSource` that listens for FOLLOW_TARGET.

:class:`FollowTargetSource` binds its own link (``follow_target.link``, a connection
string as the vehicle link's: ``udpin:127.0.0.1:14560`` by default; TCP and serial work
the same, ``udpout`` is refused since a listener that never sends would hear nothing),
decodes every packet with pymavlink's MAVLink 2 parser (MAVLink 1 packets too, unless
signing is on), and yields for each FOLLOW_TARGET what
:class:`domain.follow_target.FollowTargetReader` makes of it: a
:class:`ports.DecodedFix` for the gate to judge, or a :class:`ports.SourceRefusal` with
its reason. Other messages (the sender's HEARTBEAT, ...) are counted and ignored.

Refused before any fix exists, each counted under its reason like any refused fix:

* ``flood``: more than ``queue_size`` packets waiting to be read (the receive callback
  drops the excess unread, so a flood costs a counter and never memory);
* ``garbled``: undecodable bytes, a bad CRC, a packet cut at the end of a datagram (one
  count per datagram);
* with ``signing_key``: ``unsigned``, ``bad_signature``, ``replayed`` (``signing.py``);
* ``unknown_sender``, ``too_frequent``, ``no_position``, ``nan``, ``out_of_range``
  (``domain/follow_target.py``).

Arrival times are taken on the receiver's clock (``now_s``, the service's scaled clock)
when the bytes arrive, not when they are read.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.adapters.mavlink.messages import DatagramDecoder
from gcs_tracker.service.adapters.mavlink.signing import REFUSAL_REASONS, signing_codec
from gcs_tracker.service.adapters.mavlink.transports import Transport, open_transport
from gcs_tracker.service.domain.fix_schema import RejectReason
from gcs_tracker.service.domain.follow_target import (
    FollowTargetPolicy,
    FollowTargetReader,
    FollowTargetReport,
    sender_text,
)
from gcs_tracker.service.domain.link_address import UdpAddress, parse_link_address
from gcs_tracker.service.ports import ClosingContext, DecodedFix, FixItem, SourceRefusal

log = logging.getLogger(__name__)

QUEUE_SIZE = 1024  # packets waiting to be read before the rest of a flood is dropped
SOURCE = "mavlink"


@dataclass(frozen=True)
class FollowTargetConfig:
    """Where to listen, whom to trust (``policy``), and the optional signing key."""

    link: str
    policy: FollowTargetPolicy
    signing_key: bytes | None = field(default=None, repr=False)  # never in a repr or log
    queue_size: int = QUEUE_SIZE

    def __post_init__(self) -> None:
        address = parse_link_address(self.link)
        if isinstance(address, UdpAddress) and not address.listen:
            raise ConfigError(
                f"follow_target.link {self.link!r} sends (udpout): a fix source must listen "
                "(udpin:HOST:PORT), connect (tcp:) or open a serial port"
            )
        if self.queue_size < 1:
            raise ConfigError(f"follow_target queue_size must be >= 1, got {self.queue_size}")


def report_of(msg: Any) -> FollowTargetReport:
    """The fields of a decoded pymavlink FOLLOW_TARGET message."""
    vel = tuple(float(v) for v in msg.vel)
    cov = [float(v) for v in msg.position_cov]
    return FollowTargetReport(
        sender=(int(msg.get_srcSystem()), int(msg.get_srcComponent())),
        timestamp_ms=int(msg.timestamp),
        est_capabilities=int(msg.est_capabilities),
        lat_e7=int(msg.lat),
        lon_e7=int(msg.lon),
        alt_m=float(msg.alt),
        vel_ned_m_s=(vel[0], vel[1], vel[2]),
        eph_m=cov[0] if cov else math.nan,
    )


class FollowTargetSource(ClosingContext):
    """FOLLOW_TARGET from the configured senders, as fix items (see the module doc).

    ``async with source:`` binds the link (a :class:`LinkError` if it cannot);
    :meth:`messages` then yields until :meth:`close`. ``counters`` holds ``datagrams``
    (reads), ``follow_target`` (FOLLOW_TARGET messages decoded), ``ignored`` (other
    messages) and ``socket_errors``.
    """

    def __init__(self, config: FollowTargetConfig, now_s: Callable[[], float]) -> None:
        self.config = config
        self._now_s = now_s
        self.reader = FollowTargetReader(config.policy)
        self._signed = signing_codec(1, mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER, config.signing_key)
        self._address = parse_link_address(config.link)
        self._transport: Transport | None = None
        mav = self._signed if self._signed is not None else mavlink2.MAVLink(None, 1, 191)
        # UDP carries whole packets; TCP and serial a stream (a frame may span reads)
        self._decoder = DatagramDecoder(mav, stream=not isinstance(self._address, UdpAddress))
        self._queue: asyncio.Queue[tuple[bytes, float] | None] = asyncio.Queue(config.queue_size)
        self._flooded = 0  # dropped unread since the reader last looked
        self._up = asyncio.Event()
        self._closed = asyncio.Event()
        self.counters: dict[str, int] = dict.fromkeys(
            ("datagrams", "follow_target", "ignored", "socket_errors"), 0
        )

    def _count(self, **increments: int) -> None:
        for key, n in increments.items():
            self.counters[key] = self.counters.get(key, 0) + n

    def _on_bytes(self, data: bytes) -> bool:
        try:
            self._queue.put_nowait((data, self._now_s()))
        except asyncio.QueueFull:
            self._flooded += 1
        return False  # never a reply address: this source sends nothing

    async def open(self) -> None:
        """Bind (or connect, or open) the link."""
        if self._transport is not None:
            return
        transport = open_transport(self._address, self._on_bytes, self._count)
        await transport.open()
        self._transport = transport
        self._up.set()
        log.info("FOLLOW_TARGET source on %s: %d senders trusted%s", self._address,
                 len(self.config.policy.senders), ", signed" if self._signed else "")  # fmt: skip

    async def close(self) -> None:
        if self._transport is not None:
            await self._transport.close()
            self._transport = None
        self._closed.set()
        with contextlib.suppress(asyncio.QueueFull):  # full: the reader sees _closed next
            self._queue.put_nowait(None)
        self._up.clear()

    async def __aenter__(self) -> FollowTargetSource:
        await self.open()
        return self

    async def wait_connected(self) -> None:
        """Return once the link is open (nothing on UDP can refuse it)."""
        await self._up.wait()

    async def wait_disconnected(self) -> None:
        """Return once the source is closed."""
        await self._closed.wait()

    async def messages(self) -> AsyncIterator[FixItem]:
        await self.open()
        while not self._closed.is_set():
            if self._flooded:
                n, self._flooded = self._flooded, 0
                detail = f"receive queue full: {n} packets dropped unread"
                yield SourceRefusal(RejectReason.FLOOD, detail, str(self._address), count=n)
            item = await self._queue.get()
            if item is None:
                return
            for out in self.decode(*item):
                yield out

    def decode(self, data: bytes, now_s: float) -> list[FixItem]:
        """What one read (a datagram, or a chunk of a stream) means, in order."""
        self._count(datagrams=1)
        signed = self._signed
        before = {}
        if signed is not None:  # a new stream may be at most a minute behind the wall clock
            signed.advance_clock()
            before = dict(signed.refused)
        msgs, bad = self._decoder.decode(data)
        out: list[FixItem] = []
        where = str(self._address)
        n_refused = 0
        if signed is not None:
            for reason in REFUSAL_REASONS:
                n = signed.refused[reason] - before[reason]
                n_refused += n
                out += [SourceRefusal(reason, f"signing: {reason} packet", where)] * n
        if len(bad) > n_refused:
            out.append(SourceRefusal(RejectReason.GARBLED, f"{bad[-1]} ({len(bad)} bad)", where))
        for msg in msgs:
            if msg.get_type() != "FOLLOW_TARGET":
                self._count(ignored=1)
                continue
            self._count(follow_target=1)
            report = report_of(msg)
            text = f"FOLLOW_TARGET from {sender_text(report.sender)}"
            try:
                fix = self.reader.read(report, now_s)
            except FixRejectedError as exc:
                out.append(SourceRefusal(exc.reason, exc.detail, text))
                continue
            out.append(DecodedFix(fix, SOURCE, text))
        return out
