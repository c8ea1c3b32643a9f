"""What each supported autopilot firmware calls its modes and how it reads our commands.

One table per firmware, so that the links and the service ask a question ("is this the
mode in which our setpoints are flown?", "where does a hold leave it?") instead of
comparing mode names. Mode names are the firmware's own, as the links report them in
``VehicleTelemetry.mode``; the MAVLink numbers behind them are the adapters' business
(``adapters/mavlink/autopilot_modes.py``).

=======================  ==========================  ====================================
convention               PX4                         ArduPilot Copter
=======================  ==========================  ====================================
attitude control mode    OFFBOARD                    GUIDED (GUIDED_NOGPS also obeys)
setpoints needed first   yes (COM_OF_LOSS_T)         no (the first one enters angle mode)
hold                     AUTO.LOITER                 LOITER (BRAKE counts as a hold too)
land                     AUTO.LAND                   LAND
return to launch         AUTO.RTL                    RTL
before arming            any armable mode            GUIDED (the take-off is flown there)
NAV_TAKEOFF param7       AMSL altitude               altitude above home
SET_ATTITUDE_TARGET      thrust 0..1                 climb rate unless GUID_OPTIONS bit 3;
thrust                                               then thrust x 1/cos(tilt) while
                                                     ATC_ANGLE_BOOST = 1
setpoints stop           OFFBOARD -> hold (failsafe) levels, holds altitude, stays GUIDED
the tracker's death      covered (as above)          only by the GCS failsafe: checked
                                                     before command (``gcs_failsafe.py``)
=======================  ==========================  ====================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class AutopilotConventions:
    """One firmware's conventions (see the module table).

    ``thrust_option``: (parameter, bit) that must be set for SET_ATTITUDE_TARGET.thrust to
    be read as thrust, or None when it always is; ``angle_boost_param``: the parameter that,
    at 1, makes the firmware divide the thrust by cos(tilt) itself (so the link multiplies
    by it first), or None. ``gcs_failsafe_check``: whether the setpoints' end leaves the
    vehicle in its control mode, so that only its GCS failsafe would end a flight whose
    tracker died (``domain/gcs_failsafe.py``), and the links check it before command.
    """

    name: str
    label: str
    control_mode: str
    control_modes: frozenset[str]
    hold_mode: str
    hold_modes: frozenset[str]
    land_mode: str
    rtl_mode: str
    arm_mode: str | None
    takeoff_above_home: bool
    prestream: bool
    thrust_option: tuple[str, int] | None
    angle_boost_param: str | None
    gcs_failsafe_check: bool = False

    def in_control(self, armed: bool, mode: str) -> bool:
        """Armed and in a mode in which our attitude setpoints are flown."""
        return armed and mode in self.control_modes

    def is_hold(self, mode: str) -> bool:
        return mode in self.hold_modes

    def takeoff_param7_m(self, alt_above_home_m: float, home_amsl_m: float | None) -> float:
        """NAV_TAKEOFF param7 for a take-off to ``alt_above_home_m``.

        Raises
        ------
        ValueError
            When the firmware wants AMSL and the home altitude is unknown.
        """
        if self.takeoff_above_home:
            return alt_above_home_m
        if home_amsl_m is None:
            raise ValueError("the home altitude (AMSL) is not known yet")
        return home_amsl_m + alt_above_home_m

    def sent_thrust(self, thrust01: float, roll_rad: float, pitch_rad: float, boost: bool) -> float:
        """The thrust to send so that the vehicle flies ``thrust01`` along its body axis.

        With the firmware's angle boost on, it multiplies the thrust by
        ``1 / cos(roll) cos(pitch)`` (``AC_AttitudeControl_Multi::get_throttle_boosted``,
        for tilts below 84 deg), so the link sends ``thrust01 * cos(roll) cos(pitch)``.
        """
        if not boost:
            return thrust01
        return thrust01 * math.cos(roll_rad) * math.cos(pitch_rad)


PX4 = AutopilotConventions(
    name="px4",
    label="PX4",
    control_mode="OFFBOARD",
    control_modes=frozenset({"OFFBOARD"}),
    hold_mode="AUTO.LOITER",
    hold_modes=frozenset({"AUTO.LOITER"}),
    land_mode="AUTO.LAND",
    rtl_mode="AUTO.RTL",
    arm_mode=None,
    takeoff_above_home=False,
    prestream=True,
    thrust_option=None,
    angle_boost_param=None,
)

ARDUPILOT = AutopilotConventions(
    name="ardupilot",
    label="ArduPilot Copter",
    control_mode="GUIDED",
    control_modes=frozenset({"GUIDED", "GUIDED_NOGPS"}),
    hold_mode="LOITER",
    hold_modes=frozenset({"LOITER", "BRAKE", "LOITER|BRAKE"}),  # the last: MAVSDK's Hold
    land_mode="LAND",
    rtl_mode="RTL",
    arm_mode="GUIDED",
    takeoff_above_home=True,
    prestream=False,
    thrust_option=("GUID_OPTIONS", 8),
    angle_boost_param="ATC_ANGLE_BOOST",
    gcs_failsafe_check=True,
)

CONVENTIONS: dict[str, AutopilotConventions] = {c.name: c for c in (PX4, ARDUPILOT)}


def conventions(name: str) -> AutopilotConventions:
    """The conventions of ``"px4"`` or ``"ardupilot"``; KeyError for anything else."""
    return CONVENTIONS[name]
