"""Which firmware a HEARTBEAT comes from, and how that firmware numbers its modes.

``identify`` maps HEARTBEAT.autopilot and .type to the domain's conventions
(:mod:`gcs_tracker.service.domain.autopilot_conventions`): MAV_AUTOPILOT_PX4 is PX4;
MAV_AUTOPILOT_ARDUPILOTMEGA with a multirotor or helicopter type is ArduPilot Copter (its
mode numbers are Copter's: Plane and Rover number theirs differently, so they are
refused); anything else is refused with the reason. ``mode_name`` decodes
HEARTBEAT.custom_mode into the firmware's mode name and ``set_mode_params`` encodes a
name into MAV_CMD_DO_SET_MODE's param1..param3.
"""

from __future__ import annotations

from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import LinkError
from gcs_tracker.service.domain.autopilot_conventions import (
    ARDUPILOT,
    PX4,
    AutopilotConventions,
)

AUTOPILOT_NAMES: Mapping[int, str] = {k: e.name for k, e in mavlink2.enums["MAV_AUTOPILOT"].items()}
TYPE_NAMES: Mapping[int, str] = {k: e.name for k, e in mavlink2.enums["MAV_TYPE"].items()}

#: MAV_TYPEs that ArduCopter reports (multirotors and helicopters)
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})  # quad coax heli hexa octo tri dodeca deca

# PX4 custom_mode: bits 16-23 main mode, bits 24-31 sub mode (px4_custom_mode.h).
_PX4_MAIN = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
    7: "STABILIZED", 8: "RATTITUDE",
}  # fmt: skip
_PX4_AUTO_SUB = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
    8: "FOLLOW_TARGET", 9: "PRECLAND",
}  # fmt: skip

# ArduCopter custom_mode: the mode number (ArduCopter/mode.h).
COPTER_MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE", 29: "RATE_ACRO",
}  # fmt: skip


def identify(autopilot: int, vehicle_type: int) -> tuple[AutopilotConventions | None, str | None]:
    """(conventions, None) for a firmware we fly, else (None, why it is refused)."""
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return PX4, None
    name = AUTOPILOT_NAMES.get(autopilot, f"MAV_AUTOPILOT {autopilot}")
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        if vehicle_type in COPTER_TYPES:
            return ARDUPILOT, None
        kind = TYPE_NAMES.get(vehicle_type, f"MAV_TYPE {vehicle_type}")
        return None, (
            f"{name} with {kind} is not ArduPilot Copter: only Copter's modes and "
            "commands are implemented, so it is neither armed nor commanded"
        )
    return None, (
        f"{name}, not MAV_AUTOPILOT_PX4 or ARDUPILOTMEGA (Copter): only PX4's and "
        "ArduCopter's modes and commands are implemented, so it is neither armed nor commanded"
    )


def px4_mode_name(custom_mode: int) -> str:
    """HEARTBEAT.custom_mode of PX4 -> ``"OFFBOARD"``, ``"AUTO.LOITER"``, ... or ``"UNKNOWN"``."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = _PX4_MAIN.get(main)
    if name is None:
        return "UNKNOWN"
    if name == "AUTO":
        return f"AUTO.{_PX4_AUTO_SUB[sub]}" if sub in _PX4_AUTO_SUB else "UNKNOWN"
    return name


def px4_custom_mode(name: str) -> tuple[int, int]:
    """``"AUTO.LOITER"`` -> (main mode, sub mode) for MAV_CMD_DO_SET_MODE param2/param3.

    Raises
    ------
    LinkError
        For a name this table does not know.
    """
    main_name, _, sub_name = name.partition(".")
    mains = {v: k for k, v in _PX4_MAIN.items()}
    subs = {v: k for k, v in _PX4_AUTO_SUB.items()}
    if (
        main_name not in mains
        or (main_name == "AUTO") != bool(sub_name)
        or (sub_name and sub_name not in subs)
    ):
        raise LinkError(f"unknown PX4 mode {name!r}")
    return mains[main_name], subs.get(sub_name, 0)


def mode_name(conv: AutopilotConventions | None, custom_mode: int) -> str:
    """The firmware's name for HEARTBEAT.custom_mode (``"UNKNOWN"`` if it has none)."""
    if conv is ARDUPILOT:
        return COPTER_MODES.get(custom_mode, "UNKNOWN")
    return px4_mode_name(custom_mode)


def set_mode_params(conv: AutopilotConventions, name: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE param1..param3 for mode ``name`` of this firmware.

    Raises
    ------
    LinkError
        For a mode the firmware does not have.
    """
    flag = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if conv is ARDUPILOT:
        numbers = {v: k for k, v in COPTER_MODES.items()}
        if name not in numbers:
            raise LinkError(f"unknown ArduCopter mode {name!r}")
        return flag, float(numbers[name]), 0.0
    main, sub = px4_custom_mode(name)
    return flag, float(main), float(sub)
