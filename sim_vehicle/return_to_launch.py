"""AUTO.RTL as PX4 flies it on a multicopter (``RTL_TYPE`` 0), in NED metres about home.

Phases: climb to ``RTL_RETURN_ALT`` where the vehicle is (if it is lower), fly home at
that altitude, descend to ``RTL_DESCEND_ALT`` above home, then land (descend at the land
speed and touch down; the autopilot disarms as after any landing). PX4's
``RTL_LAND_DELAY`` is 0 by default (land at once) and so it is here; the return cone
(``RTL_CONE_ANG``) is not modelled: the vehicle always climbs to the return altitude.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sim_vehicle.errors import ParamError


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LAND = "land"


@dataclass(frozen=True)
class RtlParams:
    return_alt_m: float = 60.0  # RTL_RETURN_ALT
    descend_alt_m: float = 30.0  # RTL_DESCEND_ALT
    arrive_radius_m: float = 1.0  # horizontally this close to home: descend
    alt_margin_m: float = 0.5  # vertically this close to a phase's altitude: next phase

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ParamError(f"RtlParams.{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class RtlStep:
    """Where the position controller should go now, and the phase it is in."""

    phase: RtlPhase
    target_ned_m: tuple[float, float, float]
    cruise_alt_m: float  # altitude of the return leg, fixed when RTL starts


def start(pos_ned_m: tuple[float, float, float], params: RtlParams) -> RtlStep:
    """The first step of a return from ``pos_ned_m``."""
    cruise = max(-pos_ned_m[2], params.return_alt_m)
    return RtlStep(RtlPhase.CLIMB, (pos_ned_m[0], pos_ned_m[1], -cruise), cruise)


def advance(step: RtlStep, pos_ned_m: tuple[float, float, float], params: RtlParams) -> RtlStep:
    """The step after ``step`` given the vehicle's position (phases only move forward)."""
    n, e, d = pos_ned_m
    alt = -d
    phase, cruise = step.phase, step.cruise_alt_m
    if phase is RtlPhase.CLIMB and alt >= cruise - params.alt_margin_m:
        phase = RtlPhase.RETURN
    if phase is RtlPhase.RETURN and math.hypot(n, e) <= params.arrive_radius_m:
        phase = RtlPhase.DESCEND
    descend_to = min(params.descend_alt_m, cruise)
    if phase is RtlPhase.DESCEND and alt <= descend_to + params.alt_margin_m:
        phase = RtlPhase.LAND
    if phase is RtlPhase.CLIMB:
        target = step.target_ned_m
    elif phase is RtlPhase.RETURN:
        target = (0.0, 0.0, -cruise)
    elif phase is RtlPhase.DESCEND:
        target = (0.0, 0.0, -descend_to)
    else:
        target = (0.0, 0.0, 0.0)
    return RtlStep(phase, target, cruise)
