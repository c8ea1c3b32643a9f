"""PX4 flight modes as PX4 encodes them in HEARTBEAT.custom_mode, and HEARTBEAT.base_mode.

PX4 packs its mode into the 32-bit ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``
(``px4_custom_mode.h``); MAVSDK and QGroundControl decode it this way when the
HEARTBEAT says ``autopilot = MAV_AUTOPILOT_PX4``. The simulator flies seven of them:

========================  =========  ========  ==========================================
mode                      main_mode  sub_mode  flown by the simulator as
========================  =========  ========  ==========================================
MANUAL                    1          0         level attitude at hover thrust (no RC here)
POSCTL                    3          0         hold position (no RC sticks here)
AUTO.TAKEOFF              4          2         climb to the takeoff altitude, then LOITER
AUTO.LOITER ("Hold")      4          3         hold position
AUTO.RTL                  4          5         climb, fly home, descend, land (return_to_launch.py)
AUTO.LAND                 4          6         descend, touch down, auto-disarm
OFFBOARD                  6          0         follow SET_ATTITUDE_TARGET
========================  =========  ========  ==========================================

Any other PX4 mode (ALTCTL, ACRO, STABILIZED, AUTO.MISSION, ...) is refused
with MAV_RESULT_UNSUPPORTED.
"""

from __future__ import annotations

import enum

# MAV_MODE_FLAG bits (MAVLink common.xml).
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_TEST_ENABLED = 2
MODE_FLAG_AUTO_ENABLED = 4
MODE_FLAG_GUIDED_ENABLED = 8
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_HIL_ENABLED = 32
MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MODE_FLAG_SAFETY_ARMED = 128

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


class FlightMode(enum.Enum):
    """The PX4 modes the simulator flies; value = (main_mode, sub_mode)."""

    MANUAL = (MAIN_MANUAL, 0)
    POSCTL = (MAIN_POSCTL, 0)
    AUTO_TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    AUTO_LOITER = (MAIN_AUTO, SUB_AUTO_LOITER)
    AUTO_LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    AUTO_RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode as PX4 packs it."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        """PX4's name, e.g. ``AUTO.LOITER`` (used in logs and STATUSTEXT)."""
        return self.name.replace("_", ".", 1) if self.name.startswith("AUTO_") else self.name

    def base_mode(self, armed: bool) -> int:
        """HEARTBEAT.base_mode: custom-mode flag, PX4's per-mode flags, armed flag."""
        flags = MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAG_STABILIZE_ENABLED
        if self is FlightMode.MANUAL:
            flags |= MODE_FLAG_MANUAL_INPUT_ENABLED
        elif self is FlightMode.POSCTL:
            flags |= MODE_FLAG_MANUAL_INPUT_ENABLED | MODE_FLAG_GUIDED_ENABLED
        elif self is FlightMode.OFFBOARD:
            flags |= MODE_FLAG_GUIDED_ENABLED
        else:
            flags |= MODE_FLAG_AUTO_ENABLED | MODE_FLAG_GUIDED_ENABLED
        if armed:
            flags |= MODE_FLAG_SAFETY_ARMED
        return flags


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Split a PX4 ``custom_mode`` into (main_mode, sub_mode)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_from_main_sub(main_mode: int, sub_mode: int) -> FlightMode | None:
    """The flown mode for a PX4 (main, sub) pair, or None if the simulator does not fly it.

    ``AUTO`` with sub-mode 0 is read as LOITER, as PX4 does for a bare AUTO request.
    """
    if main_mode == MAIN_AUTO and sub_mode == 0:
        return FlightMode.AUTO_LOITER
    if main_mode != MAIN_AUTO:
        sub_mode = 0  # PX4 ignores the sub-mode outside AUTO
    for mode in FlightMode:
        if mode.value == (main_mode, sub_mode):
            return mode
    return None


def mode_from_label(label: str) -> FlightMode:
    """Parse ``AUTO.LOITER`` / ``auto_loiter`` / ``offboard``; ValueError if unknown."""
    key = label.strip().upper().replace(".", "_")
    try:
        return FlightMode[key]
    except KeyError:
        names = ", ".join(m.label for m in FlightMode)
        raise ValueError(f"unknown flight mode {label!r}; one of {names}") from None
