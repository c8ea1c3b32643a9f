"""The ArduCopter parameters the simulator implements: names, MAVLink types, defaults, units.

Values are kept as ArduCopter keeps them (centimetres where ArduCopter uses them, e.g.
``WPNAV_SPEED_UP`` in cm/s); :class:`CopterParams` reads them in SI units. PARAM_VALUE
carries every value as a float (ArduPilot's ``MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT``), with
the parameter's own type in ``param_type``. An integer parameter set to a non-integer value,
or any value outside the range below, is refused (ArduPilot would store a truncated value;
refusing is this simulator's stricter choice, echoed with the unchanged value).

==============  =====  =======  ========  ==============================================
name            type   default  unit      meaning
==============  =====  =======  ========  ==============================================
GUID_OPTIONS    INT32  0        bitmask   bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust
GUID_TIMEOUT    REAL32 3        s         guided attitude/velocity target timeout
WPNAV_SPEED_UP  REAL32 250      cm/s      climb rate at thrust 1 (climb-rate reading)
WPNAV_SPEED_DN  REAL32 150      cm/s      descent rate at thrust 0
LAND_SPEED      INT16  50       cm/s      final descent rate (LAND, RTL)
LAND_ALT_LOW    INT16  1000     cm        below this LAND descends at LAND_SPEED
RTL_ALT         INT32  1500     cm        RTL climbs to at least this before going home
DISARM_DELAY    INT8   10       s         auto-disarm when landed and idle (0: off)
FS_GCS_ENABLE   INT8   0        enum      GCS failsafe: 0 off, 1 RTL, 5 LAND
FS_GCS_TIMEOUT  REAL32 5        s         no GCS HEARTBEAT this long: GCS failsafe
SYSID_MYGCS     INT16  255      sysid     whose HEARTBEAT keeps the GCS failsafe away
ATC_ANGLE_BOOST INT8   1        bool      thrust raised by 1/cos(tilt) when leaning
==============  =====  =======  ========  ==============================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.errors import ParamError

PARAM_TYPE_INT8 = 2
PARAM_TYPE_INT16 = 4
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9

GUID_OPTION_THRUST_AS_THRUST = 8  # GUID_OPTIONS bit 3 (ModeGuided::Option)
FS_GCS_ACTIONS = (0, 1, 5)  # off, RTL, LAND: the ones the simulator flies


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink type, default, inclusive range."""

    name: str
    param_type: int
    default: float
    low: float
    high: float

    def accepts(self, value: float) -> bool:
        """Whether PARAM_SET may store ``value``."""
        if not math.isfinite(value) or not self.low <= value <= self.high:
            return False
        if self.param_type != PARAM_TYPE_REAL32 and value != int(value):
            return False
        return not (self.name == "FS_GCS_ENABLE" and int(value) not in FS_GCS_ACTIONS)


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("GUID_OPTIONS", PARAM_TYPE_INT32, 0, 0, 2**31 - 1),
    ParamSpec("GUID_TIMEOUT", PARAM_TYPE_REAL32, 3.0, 0.1, 5.0),
    ParamSpec("WPNAV_SPEED_UP", PARAM_TYPE_REAL32, 250.0, 10.0, 1000.0),
    ParamSpec("WPNAV_SPEED_DN", PARAM_TYPE_REAL32, 150.0, 10.0, 500.0),
    ParamSpec("LAND_SPEED", PARAM_TYPE_INT16, 50, 30, 200),
    ParamSpec("LAND_ALT_LOW", PARAM_TYPE_INT16, 1000, 100, 10000),
    ParamSpec("RTL_ALT", PARAM_TYPE_INT32, 1500, 200, 300000),
    ParamSpec("DISARM_DELAY", PARAM_TYPE_INT8, 10, 0, 127),
    ParamSpec("FS_GCS_ENABLE", PARAM_TYPE_INT8, 0, 0, 7),
    ParamSpec("FS_GCS_TIMEOUT", PARAM_TYPE_REAL32, 5.0, 2.0, 120.0),
    ParamSpec("SYSID_MYGCS", PARAM_TYPE_INT16, 255, 1, 255),
    ParamSpec("ATC_ANGLE_BOOST", PARAM_TYPE_INT8, 1, 0, 1),
)
SPEC_BY_NAME = {spec.name: spec for spec in SPECS}


class CopterParams:
    """The current parameter values (ArduCopter's units), read in SI by the vehicle."""

    def __init__(self, boot: dict[str, float] | None = None) -> None:
        self._values = {spec.name: float(spec.default) for spec in SPECS}
        for name, value in (boot or {}).items():
            if not self.set(name, value):
                raise ParamError(f"ArduCopter parameter {name}={value!r} unknown or out of range")

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def set(self, name: str, value: float) -> bool:
        """Store ``value``; False (nothing changed) if unknown or refused."""
        spec = SPEC_BY_NAME.get(name)
        if spec is None or not spec.accepts(value):
            return False
        self._values[name] = float(value)
        return True

    @property
    def thrust_as_thrust(self) -> bool:
        """GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate."""
        return bool(int(self["GUID_OPTIONS"]) & GUID_OPTION_THRUST_AS_THRUST)

    @property
    def guided_timeout_s(self) -> float:
        return max(self["GUID_TIMEOUT"], 0.1)  # ModeGuided::get_timeout_ms

    @property
    def climb_max_m_s(self) -> float:
        return self["WPNAV_SPEED_UP"] * 0.01

    @property
    def descent_max_m_s(self) -> float:
        return self["WPNAV_SPEED_DN"] * 0.01

    @property
    def land_speed_m_s(self) -> float:
        return self["LAND_SPEED"] * 0.01

    @property
    def land_alt_low_m(self) -> float:
        return self["LAND_ALT_LOW"] * 0.01

    @property
    def rtl_alt_m(self) -> float:
        return self["RTL_ALT"] * 0.01
