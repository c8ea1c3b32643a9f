"""Each firmware's conventions (domain) and their MAVLink encoding (adapter), checked
against independent references: pymavlink's own ArduCopter mode table, the cosine of the
tilt, the home altitude."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.mavlink.autopilot_modes import (
    COPTER_MODES,
    identify,
    mode_name,
    set_mode_params,
)
from gcs_tracker.service.adapters.mavsdk.telemetry_state import mode_from_mavsdk
from gcs_tracker.service.domain.autopilot_conventions import ARDUPILOT, PX4, conventions
from gcs_tracker.tools.score import TRACKING_MODES


def test_copter_mode_numbers_match_pymavlink() -> None:
    """Every number we decode names the mode pymavlink's table (mode_mapping_acm) gives it
    (pymavlink also keeps 8 POSITION and 10 OF_LOITER, which ArduCopter 4 no longer has)."""
    for number, name in COPTER_MODES.items():
        assert mavutil.mode_mapping_acm[number] == name
        assert mode_name(ARDUPILOT, number) == name
        assert set_mode_params(ARDUPILOT, name) == (1.0, float(number), 0.0)
    assert set(mavutil.mode_mapping_acm) - set(COPTER_MODES) - {8, 10} <= {
        k for k in mavutil.mode_mapping_acm if isinstance(k, str)
    }
    assert mode_name(ARDUPILOT, 99) == "UNKNOWN"
    with pytest.raises(LinkError, match="unknown ArduCopter mode"):
        set_mode_params(ARDUPILOT, "OFFBOARD")


def test_px4_modes_are_encoded_as_before() -> None:
    assert set_mode_params(PX4, "OFFBOARD") == (1.0, 6.0, 0.0)
    assert set_mode_params(PX4, "AUTO.LOITER") == (1.0, 4.0, 3.0)
    assert mode_name(PX4, (4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert mode_name(PX4, 4) == "UNKNOWN"  # GUIDED's number means nothing to PX4
    with pytest.raises(LinkError):
        set_mode_params(PX4, "GUIDED")


@pytest.mark.parametrize(
    ("autopilot", "vehicle_type", "flown"),
    [
        (mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_TYPE_HEXAROTOR, "px4"),
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_HEXAROTOR, "ardupilot"),
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_QUADROTOR, "ardupilot"),
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_FIXED_WING, None),
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_GROUND_ROVER, None),
        (mavlink2.MAV_AUTOPILOT_GENERIC, mavlink2.MAV_TYPE_HEXAROTOR, None),
    ],
)
def test_identify(autopilot: int, vehicle_type: int, flown: str | None) -> None:
    conv, refusal = identify(autopilot, vehicle_type)
    if flown is None:
        assert conv is None and refusal and "neither armed nor commanded" in refusal
    else:
        assert conv is conventions(flown) and refusal is None


def test_control_hold_and_takeoff_conventions() -> None:
    assert PX4.in_control(True, "OFFBOARD") and not PX4.in_control(True, "GUIDED")
    assert ARDUPILOT.in_control(True, "GUIDED") and ARDUPILOT.in_control(True, "GUIDED_NOGPS")
    assert not ARDUPILOT.in_control(False, "GUIDED")  # disarmed
    for mode in ("LOITER", "STABILIZE", "RTL", "LAND", "BRAKE", "OFFBOARD", "UNKNOWN"):
        assert not ARDUPILOT.in_control(True, mode)
    assert ARDUPILOT.is_hold("LOITER") and ARDUPILOT.is_hold("BRAKE")
    assert not ARDUPILOT.is_hold("GUIDED") and PX4.is_hold("AUTO.LOITER")
    assert ARDUPILOT.takeoff_param7_m(30.0, 488.0) == 30.0  # above home
    assert ARDUPILOT.takeoff_param7_m(30.0, None) == 30.0  # needs no home
    assert PX4.takeoff_param7_m(30.0, 488.0) == 518.0  # AMSL
    with pytest.raises(ValueError, match="home altitude"):
        PX4.takeoff_param7_m(30.0, None)


@pytest.mark.parametrize(("roll", "pitch"), [(0.0, 0.0), (0.3, 0.0), (0.0, -0.4), (0.5, 0.35)])
def test_thrust_is_pre_divided_by_the_angle_boost(roll: float, pitch: float) -> None:
    """ArduCopter multiplies by 1 / (cos roll cos pitch): what we send times that is what
    we meant, channel by channel."""
    sent = ARDUPILOT.sent_thrust(0.6, roll, pitch, boost=True)
    assert sent / (math.cos(roll) * math.cos(pitch)) == pytest.approx(0.6)
    assert ARDUPILOT.sent_thrust(0.6, roll, pitch, boost=False) == 0.6
    assert PX4.sent_thrust(0.6, roll, pitch, boost=False) == 0.6


def test_mavsdk_mode_names_per_firmware() -> None:
    assert mode_from_mavsdk("ardupilot", "OFFBOARD") == "GUIDED"
    assert mode_from_mavsdk("ardupilot", "HOLD") == "LOITER|BRAKE"
    assert ARDUPILOT.is_hold(mode_from_mavsdk("ardupilot", "HOLD"))
    assert mode_from_mavsdk("ardupilot", "STABILIZED") == "STABILIZE"
    assert mode_from_mavsdk("ardupilot", "UNKNOWN") == "UNKNOWN"
    assert mode_from_mavsdk("px4", "HOLD") == "AUTO.LOITER"
    assert mode_from_mavsdk("px4", "OFFBOARD") == "OFFBOARD"


def test_score_counts_every_firmwares_control_mode_as_tracking() -> None:
    assert {"OFFBOARD", "GUIDED", "GUIDED_NOGPS"} <= TRACKING_MODES
    assert not TRACKING_MODES & {"LOITER", "AUTO.LOITER", "BRAKE", "STABILIZE"}


class _Params:
    """A vehicle's parameter table as ParamExchange would see it; ``keep`` refuses sets."""

    def __init__(self, values: dict[str, float], keep: bool = False) -> None:
        self.values, self.keep, self.sets = dict(values), keep, []

    async def read(self, name: str, deadline: float) -> float:
        return self.values[name]

    async def set(self, name: str, value: float, param_type: int, deadline: float) -> float:
        self.sets.append((name, value, param_type))
        if not self.keep:
            self.values[name] = value
        return self.values[name]


async def test_the_thrust_bit_is_set_keeping_the_other_options_and_confirmed() -> None:
    from gcs_tracker.service.adapters.mavlink.parameters import prepare_thrust

    params = _Params({"GUID_OPTIONS": 3.0, "ATC_ANGLE_BOOST": 1.0})
    assert await prepare_thrust(params, ARDUPILOT, math.inf) is True  # type: ignore[arg-type]
    assert params.sets == [("GUID_OPTIONS", 11.0, 6)]  # 3 | 8, as INT32
    params = _Params({"GUID_OPTIONS": 8.0, "ATC_ANGLE_BOOST": 0.0})
    assert await prepare_thrust(params, ARDUPILOT, math.inf) is False  # type: ignore[arg-type]
    assert params.sets == []  # set already: nothing written
    kept = _Params({"GUID_OPTIONS": 0.0, "ATC_ANGLE_BOOST": 1.0}, keep=True)
    with pytest.raises(LinkError, match=r"kept 0 \(bit 3 unset\).*"):
        await prepare_thrust(kept, ARDUPILOT, math.inf)  # type: ignore[arg-type]
    assert await prepare_thrust(kept, PX4, math.inf) is False  # type: ignore[arg-type]
