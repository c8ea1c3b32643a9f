"""How the tools connect a child ``sim-vehicle`` to the tracker: UDP, TCP or serial.

:func:`start_vehicle` starts sim-vehicle on the chosen transport and returns the
tracker's ``--link`` for it, in pymavlink's connection strings:

- ``udp``: sim-vehicle listens on a free loopback port (``udpin:127.0.0.1:0``, it says
  which), the tracker sends to it (``udpout:127.0.0.1:PORT``);
- ``tcp``: sim-vehicle serves TCP on a free port (``tcpin:127.0.0.1:0``, as ArduPilot
  SITL's 5760), the tracker connects (``tcp:127.0.0.1:PORT``);
- ``serial``: a :class:`~gcs_tracker.tools.null_modem.NullModem` at ``SERIAL_BAUD``
  joins two pseudo terminals; sim-vehicle opens one, the tracker the other, as a
  companion computer opens its flight controller's UART.
"""

from __future__ import annotations

import contextlib
import re
import sys
from pathlib import Path

from gcs_tracker.errors import DemoError
from gcs_tracker.tools.null_modem import NullModem
from gcs_tracker.tools.processes import ChildProcesses, drain, read_line

VEHICLE_LINKS = ("udp", "tcp", "serial")
SERIAL_BAUD = 921600  # a companion's usual UART rate (e.g. /dev/ttyAMA0 on a Pi)


def gcs_failsafe_params(system_id: int, backend: str, speed: float) -> list[str]:
    """sim-vehicle's ``--param`` options that make ArduCopter land when the tracker's
    HEARTBEAT stops (FS_GCS_ENABLE 5, SYSID_MYGCS its system id), so that the tracker's
    check before command passes (``domain/gcs_failsafe.py``).

    FS_GCS_TIMEOUT is ArduCopter's 5 s; for MAVSDK, which heartbeats once a wall second
    whatever the speed (once every ``speed`` vehicle seconds), three of its heartbeats.

    >>> gcs_failsafe_params(1, "pymavlink", 4.0)
    ['--param', 'FS_GCS_ENABLE=5', '--param', 'SYSID_MYGCS=1', '--param', 'FS_GCS_TIMEOUT=5']
    >>> gcs_failsafe_params(1, "mavsdk", 4.0)[-1]
    'FS_GCS_TIMEOUT=12'
    """
    timeout_s = 5.0 if backend == "pymavlink" else min(120.0, max(5.0, 3.0 * speed))
    values = ("FS_GCS_ENABLE=5", f"SYSID_MYGCS={system_id}", f"FS_GCS_TIMEOUT={timeout_s:g}")
    return [arg for value in values for arg in ("--param", value)]


def start_vehicle(
    procs: ChildProcesses, out: Path, args: list[str], kind: str, stack: contextlib.ExitStack
) -> str:
    """sim-vehicle (with ``args``) linked by ``kind``; the tracker's ``--link`` value.

    ``stack`` owns what must outlive this call (the null modem of a serial link).
    """
    if kind not in VEHICLE_LINKS:
        raise DemoError(f"vehicle link must be one of {', '.join(VEHICLE_LINKS)}, got {kind!r}")
    if kind == "serial":
        modem = stack.enter_context(NullModem(SERIAL_BAUD))
        vehicle_link = f"serial:{modem.a_device}:{SERIAL_BAUD}"
    else:
        vehicle_link = f"{kind}in:127.0.0.1:0"
    cmd = [sys.executable, "-m", "sim_vehicle", "--link", vehicle_link, *args]
    proc = procs.start("sim-vehicle", cmd, out, stdout_pipe=True)
    if proc.stdout is None:  # stdout_pipe=True: never
        raise DemoError("sim-vehicle has no stdout pipe")
    line = read_line(proc.stdout, 20.0)
    drain_to = procs.logs[-1]
    if kind == "serial":
        if line is None or "open on serial:" not in line:
            raise DemoError(f"sim-vehicle did not open its serial port (said {line!r})")
        drain(proc.stdout, drain_to)
        return f"serial:{modem.b_device}:{SERIAL_BAUD}"
    match = re.search(rf"{kind}in:[^:\s]+:(\d+)", line or "")
    if match is None:
        raise DemoError(f"sim-vehicle did not report its port (said {line!r}); see its log")
    drain(proc.stdout, drain_to)
    return f"{'udpout' if kind == 'udp' else 'tcp'}:127.0.0.1:{match.group(1)}"
