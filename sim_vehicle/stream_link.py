"""Byte-stream links of the simulated vehicle: TCP (listen or connect) and serial.

The endpoint's UDP links live in ``mavlink_endpoint.py``; these carry the same MAVLink
as a byte stream, so a frame may arrive split across reads (the endpoint keeps the
partial frame for the next read instead of dropping it).

- ``tcpin``: listens; one client at a time (a second is turned away and counted as
  ``tcp_refused``), as ArduPilot SITL's TCP port serves one ground station.
- ``tcp``: connects; a server not listening yet, or a lost connection, is dialled
  again every ``REDIAL_WALL_S``.
- ``serial``: the device in raw mode, 8N1, no flow control, at the given baud rate
  (termios; a pseudo terminal works the same).

Bytes that cannot be written (a peer that stopped reading: ``MAX_PENDING_BYTES``
queued) are dropped and counted as ``tx_dropped``, as a radio would lose them.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import termios
from collections.abc import Callable

from sim_vehicle.errors import LinkSpecError
from sim_vehicle.link_spec import LinkSpec

_log = logging.getLogger(__name__)

REDIAL_WALL_S = 0.5
MAX_PENDING_BYTES = 65536
_READ_BYTES = 4096


class StreamLink:
    """A TCP or serial link; ``on_bytes(data, peer)`` gets what arrives.

    Parameters
    ----------
    link : LinkSpec
        Of kind ``tcpin``, ``tcp`` or ``serial``.
    on_bytes : callable
        Called with each chunk read and a peer label (``host:port`` or the device).
    count : callable
        ``count(name)`` adds one to an endpoint counter.
    """

    def __init__(
        self, link: LinkSpec, on_bytes: Callable[[bytes, str], None], count: Callable[[str], None]
    ) -> None:
        self.link = link
        self._on_bytes = on_bytes
        self._count = count
        self._writer: asyncio.StreamWriter | None = None
        self._server: asyncio.Server | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._fd: int | None = None
        self._pending = bytearray()
        self._writing = False
        self._closed = False
        self.local_address: tuple[str, int] | None = None

    @property
    def connected(self) -> bool:
        if self.link.kind == "serial":
            return self._fd is not None
        return self._writer is not None and not self._writer.is_closing()

    async def start(self) -> None:
        """Listen, connect or open the device (OSError if that fails)."""
        link = self.link
        if link.kind == "tcpin":
            self._server = await asyncio.start_server(self._accept, link.host, link.port)
            host, port = self._server.sockets[0].getsockname()[:2]
            self.local_address = (str(host), int(port))
        elif link.kind == "tcp":  # a ground station not up yet is dialled until it is
            first = None
            with contextlib.suppress(OSError):
                first = await asyncio.open_connection(link.host, link.port)
            self._tasks.append(asyncio.create_task(self._dial(first), name="sim-tcp"))
        else:
            self._fd = open_serial(link.device, link.baud)
            self._loop = asyncio.get_running_loop()
            self._loop.add_reader(self._fd, self._readable)

    # ----------------------------------------------------------------- TCP
    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writer = writer
        peer = writer.get_extra_info("peername")
        label = f"{peer[0]}:{peer[1]}" if peer else str(self.link)
        try:
            while data := await reader.read(_READ_BYTES):
                self._on_bytes(data, label)
        except OSError as exc:
            self._count("socket_errors")
            _log.info("TCP connection %s lost: %r", label, exc)
        finally:
            if self._writer is writer:
                self._writer = None
            writer.close()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.connected:
            self._count("tcp_refused")
            writer.close()
            return
        await self._pump(reader, writer)

    async def _dial(self, first: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None) -> None:
        connection: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = first
        while not self._closed:
            if connection is not None:
                await self._pump(*connection)
            await asyncio.sleep(REDIAL_WALL_S)
            try:
                connection = await asyncio.open_connection(self.link.host, self.link.port)
            except OSError:
                connection = None

    # -------------------------------------------------------------- serial
    def _readable(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, _READ_BYTES)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: the other end of a pseudo terminal went away
            self._count("socket_errors")
            _log.info("serial %s: %r; no longer reading", self.link.device, exc)
            self._loop.remove_reader(self._fd)
            return
        if data:
            self._on_bytes(data, self.link.device)

    def _flush(self) -> None:
        assert self._fd is not None
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            n = 0
        except OSError:
            self._count("socket_errors")
            n = len(self._pending)
        del self._pending[:n]
        if self._pending and not self._writing:
            self._loop.add_writer(self._fd, self._flush)
            self._writing = True
        elif not self._pending and self._writing:
            self._loop.remove_writer(self._fd)
            self._writing = False

    # ---------------------------------------------------------------- both
    def send(self, buf: bytes) -> bool:
        """Queue ``buf``; False (and counted) if there is no peer or no room."""
        if not self.connected:
            return False
        if self._fd is not None:
            if len(self._pending) + len(buf) > MAX_PENDING_BYTES:
                self._count("tx_dropped")
                return False
            self._pending += buf
            self._flush()
            return True
        assert self._writer is not None
        if self._writer.transport.get_write_buffer_size() > MAX_PENDING_BYTES:
            self._count("tx_dropped")
            return False
        self._writer.write(buf)
        return True

    def close(self) -> None:
        self._closed = True
        for task in self._tasks:
            task.cancel()
        if self._server is not None:
            self._server.close()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._fd is not None:
            self._loop.remove_reader(self._fd)
            self._loop.remove_writer(self._fd)
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None


def open_serial(device: str, baud: int) -> int:
    """Open ``device`` non-blocking in raw 8N1 mode at ``baud``; the file descriptor.

    Raises OSError if it cannot be opened, LinkSpecError if it is not a terminal.
    """
    fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        attrs = termios.tcgetattr(fd)
        speed = getattr(termios, f"B{baud}")
        attrs[0] &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                      | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON
                      | termios.IXOFF | termios.INPCK)  # fmt: skip
        attrs[1] &= ~termios.OPOST
        attrs[2] &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
        attrs[2] |= termios.CS8 | termios.CREAD | termios.CLOCAL
        attrs[3] &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG
                      | termios.IEXTEN)  # fmt: skip
        attrs[4] = attrs[5] = speed
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 0, 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (termios.error, AttributeError) as exc:
        os.close(fd)
        raise LinkSpecError(f"{device} is not a usable serial port: {exc}") from exc
    return fd
