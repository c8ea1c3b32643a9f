"""ArduCopter's flight modes as its HEARTBEAT carries them, and its base_mode flags.

ArduCopter puts the mode number itself in ``HEARTBEAT.custom_mode`` (``Copter::Mode::Number``
in ``ArduCopter/mode.h``); ground stations decode it that way when the HEARTBEAT says
``autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA`` and ``type`` is a multirotor. The simulator
flies seven of them:

=============  ======  =========================================================
mode           number  flown by the simulator as
=============  ======  =========================================================
STABILIZE      0       level attitude at hover thrust (there is no RC here)
GUIDED         4       take-off, position hold, or attitude targets (angle submode)
LOITER         5       hold position
RTL            6       climb to RTL_ALT, fly home, land, disarm
LAND           9       descend where it is, touch down, disarm
BRAKE          17      stop and hold position
GUIDED_NOGPS   20      attitude targets only (level with climb rate 0 until one comes)
=============  ======  =========================================================

Any other ArduCopter mode (ACRO, ALT_HOLD, AUTO, CIRCLE, ...) is refused with
MAV_RESULT_UNSUPPORTED; a number that is no ArduCopter mode with MAV_RESULT_FAILED, as
ArduCopter answers a mode change it cannot make.

``base_mode`` (``GCS_MAVLINK_Copter::base_mode``): ArduCopter always sets
CUSTOM_MODE_ENABLED, STABILIZE_ENABLED and MANUAL_INPUT_ENABLED, adds GUIDED_ENABLED
while its horizontal position controller runs, and SAFETY_ARMED when armed; it never
sets AUTO_ENABLED. Only ``custom_mode`` says which mode it is.
"""

from __future__ import annotations

import enum

from sim_vehicle.px4_modes import (
    MODE_FLAG_CUSTOM_MODE_ENABLED,
    MODE_FLAG_GUIDED_ENABLED,
    MODE_FLAG_MANUAL_INPUT_ENABLED,
    MODE_FLAG_SAFETY_ARMED,
    MODE_FLAG_STABILIZE_ENABLED,
)

#: every mode number ArduCopter 4.6 knows (mode.h), flown here or not
COPTER_MODE_NUMBERS = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE", 29: "RATE_ACRO",
}  # fmt: skip


class CopterMode(enum.Enum):
    """The ArduCopter modes the simulator flies; value = ArduCopter's mode number."""

    STABILIZE = 0
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17
    GUIDED_NOGPS = 20

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: the mode number."""
        return self.value

    @property
    def label(self) -> str:
        """ArduCopter's name, e.g. ``GUIDED_NOGPS`` (as MAVProxy and Mission Planner show it)."""
        return self.name

    @property
    def in_guided(self) -> bool:
        """Whether SET_ATTITUDE_TARGET is obeyed (``Mode::in_guided_mode``)."""
        return self in (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS)

    def base_mode(self, armed: bool, position_control: bool = True) -> int:
        """HEARTBEAT.base_mode; ``position_control``: the horizontal position loop runs."""
        flags = (
            MODE_FLAG_CUSTOM_MODE_ENABLED
            | MODE_FLAG_STABILIZE_ENABLED
            | MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if position_control and self not in (CopterMode.STABILIZE, CopterMode.GUIDED_NOGPS):
            flags |= MODE_FLAG_GUIDED_ENABLED
        if armed:
            flags |= MODE_FLAG_SAFETY_ARMED
        return flags


def copter_mode(number: int) -> CopterMode | None:
    """The flown mode for an ArduCopter mode number, or None."""
    for mode in CopterMode:
        if mode.value == number:
            return mode
    return None
