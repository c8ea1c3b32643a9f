"""A null-modem cable between two pseudo terminals, for serial links without hardware.

Two pty pairs are opened; each side's program opens one slave device (``a_device``,
``b_device``: ``/dev/pts/N``) as it would open ``/dev/ttyAMA0``, and a thread per
direction copies what one master reads into the other, paced at ``baud`` (10 bits a
byte, 8N1): what ``socat pty pty`` does, in the standard library. Both slaves are put
in raw mode at once, so bytes written before a program opens its side are neither
echoed back nor cooked.

Use as a context manager::

    with NullModem(921600) as modem:
        start("sim-vehicle", "--link", f"serial:{modem.a_device}:921600")
        start("gcs-tracker", "--link", f"serial:{modem.b_device}:921600")
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from types import TracebackType

_CHUNK_BYTES = 1024
_POLL_S = 0.05


class NullModem:
    """Two pseudo terminals cross-connected at ``baud`` (see module doc).

    Attributes
    ----------
    a_device, b_device : str
        The slave device paths the two programs open.
    bytes_a_to_b, bytes_b_to_a : int
        What has crossed so far.
    """

    def __init__(self, baud: int = 921600) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud!r}")
        self.baud = baud
        self._a_master, self._a_slave = os.openpty()
        self._b_master, self._b_slave = os.openpty()
        for fd in (self._a_slave, self._b_slave):
            tty.setraw(fd)
        self.a_device = os.ttyname(self._a_slave)
        self.b_device = os.ttyname(self._b_slave)
        self.bytes_a_to_b = 0
        self.bytes_b_to_a = 0
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._copy, args=(self._a_master, self._b_master, "ab"),
                             name="null-modem-a-b", daemon=True),
            threading.Thread(target=self._copy, args=(self._b_master, self._a_master, "ba"),
                             name="null-modem-b-a", daemon=True),
        ]  # fmt: skip

    def start(self) -> NullModem:
        for thread in self._threads:
            thread.start()
        return self

    def _copy(self, src: int, dst: int, direction: str) -> None:
        """Copy ``src`` -> ``dst`` at ``baud`` until stopped."""
        byte_s = 10.0 / self.baud
        due = time.monotonic()
        while not self._stop.is_set():
            ready, _, _ = select.select([src], [], [], _POLL_S)
            if not ready:
                continue
            try:
                data = os.read(src, _CHUNK_BYTES)
                os.write(dst, data)
            except OSError:  # a side closed for good: nothing more to carry
                return
            if direction == "ab":
                self.bytes_a_to_b += len(data)
            else:
                self.bytes_b_to_a += len(data)
            due = max(due, time.monotonic()) + len(data) * byte_s
            time.sleep(max(0.0, due - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout=1.0)
        for fd in (self._a_master, self._a_slave, self._b_master, self._b_slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> NullModem:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
