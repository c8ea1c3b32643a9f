"""Which autopilot the simulator is: the small interface between the firmware's conventions
and the shared physics and MAVLink transport.

A :class:`Personality` names the MAV_AUTOPILOT its HEARTBEAT carries, builds the vehicle
(the mode logic over the shared truth model) and the command handler that reads MAVLink
as that firmware does. ``--autopilot`` picks one of :data:`PERSONALITIES`:

* ``px4`` (default): PX4 (``autopilot.py``, ``mavlink_commands.py``);
* ``ardupilot``: ArduCopter (``arducopter.py``, ``ardupilot_commands.py``);
* ``generic``: PX4's behaviour under a HEARTBEAT that claims MAV_AUTOPILOT_GENERIC, for
  testing ground stations that must refuse a firmware they do not know.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_vehicle.arducopter import ArduCopter
from sim_vehicle.ardupilot_commands import ArduPilotCommandHandler
from sim_vehicle.autopilot import Autopilot, AutopilotParams
from sim_vehicle.errors import ParamError
from sim_vehicle.mavlink_commands import CommandHandler

MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


def _px4(params: AutopilotParams, rng: np.random.Generator, boot: dict[str, float]) -> Autopilot:
    if boot:
        raise ParamError(f"--param is for --autopilot ardupilot only, got {sorted(boot)}")
    return Autopilot(params, rng)


def _ardupilot(
    params: AutopilotParams, rng: np.random.Generator, boot: dict[str, float]
) -> Autopilot:
    return ArduCopter(params, rng, boot)


@dataclass(frozen=True)
class Personality:
    """One firmware: its MAV_AUTOPILOT, its vehicle, its command handler."""

    name: str
    mav_autopilot: int
    make_vehicle: Callable[[AutopilotParams, np.random.Generator, dict[str, float]], Autopilot]
    handler: type[CommandHandler]


PERSONALITIES: dict[str, Personality] = {
    "px4": Personality("px4", MAV_AUTOPILOT_PX4, _px4, CommandHandler),
    "ardupilot": Personality(
        "ardupilot", MAV_AUTOPILOT_ARDUPILOTMEGA, _ardupilot, ArduPilotCommandHandler
    ),
    "generic": Personality("generic", MAV_AUTOPILOT_GENERIC, _px4, CommandHandler),
}
