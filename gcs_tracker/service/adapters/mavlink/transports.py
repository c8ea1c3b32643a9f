"""Byte carriers of the MAVLink link: UDP (listen or send), TCP (connect or listen), serial.

One :class:`Transport` per :data:`domain.link_address.LinkAddress` kind
(:func:`open_transport`). Each hands what it receives to ``on_bytes`` and sends what the
link packs; none parses MAVLink. ``stream`` says whether a frame may be split across
reads (TCP, serial: the decoder keeps a partial frame for the next read) or arrives
whole (UDP: a cut frame is dropped, not glued to the next datagram).

- UDP, listening: binds HOST:PORT; replies go to the address whose datagram last
  carried the vehicle's messages (``on_bytes`` returned True), so a stranger's datagram
  cannot redirect the setpoints. Nothing is sent before the vehicle has spoken.
- UDP, sending: a socket connected to HOST:PORT from an ephemeral port.
- TCP, connecting: ``connect`` fails at once if nobody listens; a dropped connection is
  re-dialled every ``TCP_REDIAL_WALL_S`` until the link closes (nothing is sent
  meanwhile; the link's telemetry timeout decides whether the loss matters).
- TCP, listening: one client at a time; a second one is turned away (counted in
  ``socket_errors``) while the first is connected.
- Serial: the device opened non-blocking in raw mode (8N1, no flow control, the given
  baud rate, termios); a pseudo terminal behaves the same.

A write that cannot be queued (the peer stopped reading: more than
``MAX_PENDING_BYTES`` waiting) is dropped and counted in ``socket_errors``, as a lost
datagram would be: setpoints are never queued behind stale ones without bound.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import termios
from collections.abc import Callable
from typing import Any, Protocol

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.cancellation import cancel_and_wait
from gcs_tracker.service.domain.link_address import (
    LinkAddress,
    SerialAddress,
    TcpAddress,
    UdpAddress,
)

log = logging.getLogger(__name__)

#: wall seconds between attempts to re-dial a lost TCP connection
TCP_REDIAL_WALL_S = 0.5
#: bytes a stream transport queues for a slow peer before it drops what is sent
MAX_PENDING_BYTES = 65536
_READ_BYTES = 4096

OnBytes = Callable[[bytes], bool]  # True: the bytes carried the vehicle's messages
Count = Callable[..., None]


class Transport(Protocol):
    """What the link needs from a byte carrier (see module doc)."""

    stream: bool

    async def open(self) -> None: ...

    def can_send(self) -> bool: ...

    def send(self, buf: bytes) -> None: ...

    async def close(self) -> None: ...


def open_transport(address: LinkAddress, on_bytes: OnBytes, count: Count) -> Transport:
    """The transport for ``address`` (not opened yet: await its ``open()``)."""
    if isinstance(address, UdpAddress):
        return UdpTransport(address, on_bytes, count)
    if isinstance(address, TcpAddress):
        if address.listen:
            return TcpServerTransport(address, on_bytes, count)
        return TcpClientTransport(address, on_bytes, count)
    return SerialTransport(address, on_bytes, count)


async def open_within(io: Transport, address: LinkAddress, timeout_s: float) -> None:
    """``io.open()`` within ``timeout_s``, else a LinkError (a TCP dial to a server that
    never accepts would wait for the OS: minutes)."""
    try:
        async with asyncio.timeout(timeout_s):
            await io.open()
    except TimeoutError as exc:
        raise LinkError(f"connect: {address} not open in {timeout_s} s") from exc


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._owner.received(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._owner.count(socket_errors=1)
        log.debug("UDP error on %s: %s", self._owner.address, exc)


class UdpTransport:
    """UDP, listening (``udpin``) or sending (``udpout``)."""

    stream = False

    def __init__(self, address: UdpAddress, on_bytes: OnBytes, count: Count) -> None:
        self.address = address
        self._on_bytes = on_bytes
        self.count = count
        self._sock: asyncio.DatagramTransport | None = None
        self.peer: tuple[Any, ...] | None = None  # listening: where the vehicle spoke from

    async def open(self) -> None:
        a = self.address
        try:
            self._sock, _ = await asyncio.get_running_loop().create_datagram_endpoint(
                lambda: _Datagrams(self),
                local_addr=(a.host, a.port) if a.listen else None,
                remote_addr=None if a.listen else (a.host, a.port),
            )
        except OSError as exc:
            raise LinkError(f"connect: cannot open UDP socket for {a}: {exc}") from exc

    def received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        if self._on_bytes(data) and self.address.listen:
            self.peer = addr

    def can_send(self) -> bool:
        sock = self._sock
        ready = sock is not None and not sock.is_closing()
        return ready and (self.peer is not None or not self.address.listen)

    def send(self, buf: bytes) -> None:
        assert self._sock is not None  # can_send() was True
        if self.address.listen:
            self._sock.sendto(buf, self.peer)
        else:
            self._sock.sendto(buf)

    async def close(self) -> None:
        if self._sock is not None:
            self._sock.close()


class _StreamTransport:
    """What TCP client and server share: read a connection into ``on_bytes``, write it."""

    stream = True

    def __init__(self, on_bytes: OnBytes, count: Count) -> None:
        self._on_bytes = on_bytes
        self.count = count
        self._writer: asyncio.StreamWriter | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = False

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Read one connection until it ends; it is the one written to meanwhile."""
        self._writer = writer
        try:
            while data := await reader.read(_READ_BYTES):
                self._on_bytes(data)
        except OSError as exc:
            self.count(socket_errors=1)
            log.warning("TCP connection lost: %s", exc)
        finally:
            if self._writer is writer:
                self._writer = None
            writer.close()

    def can_send(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    def send(self, buf: bytes) -> None:
        assert self._writer is not None  # can_send() was True
        if self._writer.transport.get_write_buffer_size() > MAX_PENDING_BYTES:
            self.count(socket_errors=1)  # the peer stopped reading: drop, as UDP would
            return
        self._writer.write(buf)

    async def close(self) -> None:
        self._closed = True
        for task in self._tasks:
            await cancel_and_wait(task)
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class TcpClientTransport(_StreamTransport):
    """TCP, connecting (``tcp:``); re-dials a dropped connection."""

    def __init__(self, address: TcpAddress, on_bytes: OnBytes, count: Count) -> None:
        super().__init__(on_bytes, count)
        self.address = address

    async def open(self) -> None:
        try:
            first = await asyncio.open_connection(self.address.host, self.address.port)
        except OSError as exc:
            raise LinkError(f"connect: cannot connect to {self.address}: {exc}") from exc
        self._tasks.append(asyncio.create_task(self._serve(first), name="mav-tcp-client"))

    async def _serve(self, first: tuple[asyncio.StreamReader, asyncio.StreamWriter]) -> None:
        connection: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = first
        while not self._closed:
            if connection is not None:
                await self._pump(*connection)
                log.warning("TCP connection to %s ended; re-dialling", self.address)
            await asyncio.sleep(TCP_REDIAL_WALL_S)
            try:
                connection = await asyncio.open_connection(self.address.host, self.address.port)
            except OSError:
                connection = None


class TcpServerTransport(_StreamTransport):
    """TCP, listening (``tcpin:``): one client at a time."""

    def __init__(self, address: TcpAddress, on_bytes: OnBytes, count: Count) -> None:
        super().__init__(on_bytes, count)
        self.address = address
        self._server: asyncio.Server | None = None

    async def open(self) -> None:
        a = self.address
        try:
            self._server = await asyncio.start_server(self._accept, a.host, a.port)
        except OSError as exc:
            raise LinkError(f"connect: cannot listen on {a}: {exc}") from exc

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.can_send():
            self.count(socket_errors=1)
            peer = writer.get_extra_info("peername")
            log.warning("TCP client %s turned away: one is connected", peer)
            writer.close()
            return
        await self._pump(reader, writer)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        await super().close()


class SerialTransport:
    """A serial device in raw mode at the address's baud rate."""

    stream = True

    def __init__(self, address: SerialAddress, on_bytes: OnBytes, count: Count) -> None:
        self.address = address
        self._on_bytes = on_bytes
        self.count = count
        self._fd: int | None = None
        self._pending = bytearray()
        self._writing = False

    async def open(self) -> None:
        self._fd = open_serial(self.address)
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._fd, self._readable)

    def _readable(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, _READ_BYTES)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: the other end of a pseudo terminal closed
            self.count(socket_errors=1)
            log.warning("serial %s: %s; no longer reading", self.address.device, exc)
            self._loop.remove_reader(self._fd)
            return
        if data:
            self._on_bytes(data)

    def can_send(self) -> bool:
        return self._fd is not None

    def send(self, buf: bytes) -> None:
        if len(self._pending) + len(buf) > MAX_PENDING_BYTES:
            self.count(socket_errors=1)
            return
        self._pending += buf
        self._flush()

    def _flush(self) -> None:
        assert self._fd is not None
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self.count(socket_errors=1)
            log.debug("serial %s write: %s", self.address.device, exc)
            n = len(self._pending)
        del self._pending[:n]
        if self._pending and not self._writing:
            self._loop.add_writer(self._fd, self._flush)
            self._writing = True
        elif not self._pending and self._writing:
            self._loop.remove_writer(self._fd)
            self._writing = False

    async def close(self) -> None:
        if self._fd is None:
            return
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = None


def open_serial(address: SerialAddress) -> int:
    """Open ``address.device`` non-blocking, raw 8N1 at its baud rate; the descriptor.

    Raises
    ------
    LinkError
        If the device cannot be opened or is not a terminal.
    """
    try:
        fd = os.open(address.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise LinkError(f"connect: cannot open serial {address.device}: {exc}") from exc
    try:
        attrs = termios.tcgetattr(fd)
        speed = getattr(termios, f"B{address.baud}")
        iflag, oflag, cflag, lflag = attrs[0], attrs[1], attrs[2], attrs[3]
        iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                   | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON
                   | termios.IXOFF | termios.INPCK)  # fmt: skip
        oflag &= ~termios.OPOST
        lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
        cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
        cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
        attrs[0:4] = [iflag, oflag, cflag, lflag]
        attrs[4] = attrs[5] = speed
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 0, 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (termios.error, AttributeError) as exc:
        os.close(fd)
        raise LinkError(f"connect: {address.device} is not a usable serial port: {exc}") from exc
    return fd
