"""sim-vehicle as ArduCopter (``--autopilot ardupilot``), transport-free: every message goes
through the MAVLink wire format into ``ArduPilotCommandHandler`` and the physics is stepped
in simulated time. The facts checked are ArduCopter 4.5's (see sim_vehicle/arducopter.py)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav2

from sim_vehicle.arducopter import ArduCopter
from sim_vehicle.arducopter_modes import CopterMode
from sim_vehicle.ardupilot_commands import ArduPilotCommandHandler
from sim_vehicle.autopilot import AutopilotParams
from sim_vehicle.geo import Home
from sim_vehicle.stream_schedule import StreamSchedule
from sim_vehicle.telemetry import STREAMS, heartbeat

ACCEPTED, FAILED, UNSUPPORTED = 0, 4, 3
GUIDED_FLAG, ARMED_FLAG, CUSTOM_FLAG = 8, 128, 1
TRACKER = (1, 191)  # the tracker's companion identity
MASK_RATES_IGNORED = 7


class Station:
    """A ground station's encoder, and the vehicle behind its wire format."""

    def __init__(self, boot: dict[str, float] | None = None) -> None:
        self.ap = ArduCopter(AutopilotParams(), np.random.default_rng(0), boot)
        schedule = StreamSchedule({k: v for k, (_, v) in STREAMS.items()}, 0.02)
        self.vehicle_mav = mav2.MAVLink(None, 1, 1)
        self.handler = ArduPilotCommandHandler(self.ap, Home(), self.vehicle_mav, schedule, {})
        self.gcs = mav2.MAVLink(None, *TRACKER)

    def send(self, msg: Any) -> list[Any]:
        decoded = mav2.MAVLink(None, 1, 1).parse_buffer(msg.pack(self.gcs))[0]
        return self.handler.handle(decoded)

    def command(self, command: int, *params: float) -> int:
        p = (*params, *(0.0,) * (7 - len(params)))
        replies = self.send(self.gcs.command_long_encode(1, 1, command, 0, *p))
        acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        return int(acks[0].result)

    def set_mode(self, number: int) -> int:
        return self.command(176, 1.0, float(number))

    def attitude(
        self, roll: float, pitch: float, thrust: float, mask: int = MASK_RATES_IGNORED
    ) -> None:
        q = euler_q(roll, pitch, 0.0)
        self.send(self.gcs.set_attitude_target_encode(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust))

    def run(self, sim_s: float, each: Any = None) -> None:
        for _ in range(round(sim_s / self.ap.params.physics_dt_s)):
            if each is not None:
                each()
            self.ap.tick()

    def heartbeat(self) -> Any:
        return heartbeat(self.vehicle_mav, self.ap, Home(), 3)

    def param(self, name: str) -> Any:
        replies = self.send(self.gcs.param_request_read_encode(1, 1, name.encode(), -1))
        return next(r for r in replies if r.get_type() == "PARAM_VALUE")

    def set_param(self, name: str, value: float, param_type: int = 6) -> list[Any]:
        return self.send(self.gcs.param_set_encode(1, 1, name.encode(), value, param_type))

    def fly_up(self, alt_m: float = 10.0) -> None:
        assert self.set_mode(4) == ACCEPTED
        assert self.command(400, 1.0) == ACCEPTED
        assert self.command(22, 0, 0, 0, math.nan, math.nan, math.nan, alt_m) == ACCEPTED
        self.run(20.0)

    @property
    def alt_m(self) -> float:
        return self.ap.alt_m

    @property
    def climb_m_s(self) -> float:
        return -float(self.ap.state.vel_ned_m_s[0, 2])


def euler_q(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]  # fmt: skip


def test_heartbeat_says_ardupilot_hexarotor_and_the_mode_number() -> None:
    st_ = Station()
    hb = st_.heartbeat()
    assert (hb.autopilot, hb.type, hb.custom_mode) == (3, 13, 0)  # STABILIZE at boot
    assert hb.base_mode & CUSTOM_FLAG and not hb.base_mode & ARMED_FLAG
    assert not hb.base_mode & 4  # ArduCopter never sets AUTO_ENABLED
    for number in (4, 5, 6, 9, 17, 20, 0):
        assert st_.set_mode(number) == ACCEPTED
        assert st_.heartbeat().custom_mode == number
    st_.fly_up()
    hb = st_.heartbeat()
    assert hb.custom_mode == 4 and hb.base_mode & ARMED_FLAG and hb.base_mode & GUIDED_FLAG
    st_.attitude(0.0, 0.0, 0.5)  # guided's angle submode: no position control
    assert not st_.heartbeat().base_mode & GUIDED_FLAG
    assert st_.heartbeat().custom_mode == 4


def test_mode_changes_answer_as_arducopter() -> None:
    st_ = Station()
    assert st_.set_mode(2) == UNSUPPORTED  # ALT_HOLD: ArduCopter's, not flown here
    assert st_.set_mode(99) == FAILED  # no ArduCopter mode
    assert st_.command(176, 0.0, 4.0) == UNSUPPORTED  # without CUSTOM_MODE_ENABLED
    assert st_.ap.mode is CopterMode.STABILIZE  # none of them changed anything
    replies = st_.send(st_.gcs.set_mode_encode(1, 1, 5))  # SET_MODE: custom_mode = number
    assert replies[0].get_type() == "COMMAND_ACK" and replies[0].result == ACCEPTED
    assert st_.ap.mode is CopterMode.LOITER


@pytest.mark.parametrize(("number", "armable"), [(0, True), (4, True), (5, True), (20, True),
                                                 (6, False), (9, False), (17, False)])  # fmt: skip
def test_arming_is_refused_in_rtl_land_and_brake(number: int, armable: bool) -> None:
    st_ = Station()
    st_.set_mode(number)
    assert st_.command(400, 1.0) == (ACCEPTED if armable else FAILED)
    assert st_.ap.armed is armable
    if not armable:
        assert st_.command(400, 1.0, 2989.0) == ACCEPTED  # the force magic arms anyway


def test_takeoff_altitude_is_above_home_and_only_in_guided_armed_on_the_ground() -> None:
    st_ = Station()
    nan = math.nan
    takeoff = (22, 0, 0, 0, nan, nan, nan, 12.0)
    assert st_.command(*takeoff) == FAILED  # STABILIZE has no user take-off
    st_.set_mode(4)
    assert st_.command(*takeoff) == FAILED  # not armed
    st_.command(400, 1.0)
    assert st_.command(*takeoff) == ACCEPTED
    st_.run(15.0)
    assert st_.alt_m == pytest.approx(12.0, abs=0.4)  # 12 m above home, not AMSL
    assert st_.ap.mode is CopterMode.GUIDED  # GUIDED holds after the climb
    assert st_.command(*takeoff) == FAILED  # flying already
    st_.run(10.0)
    assert st_.alt_m == pytest.approx(12.0, abs=0.2)


def test_climb_rate_reading_of_thrust() -> None:
    """Default GUID_OPTIONS: 0.5 is level flight, 1 climbs at WPNAV_SPEED_UP (2.5 m/s),
    0 descends at WPNAV_SPEED_DN (1.5 m/s), linearly in between; the hover thrust plays
    no part."""
    st_ = Station()
    st_.fly_up(20.0)
    for thrust, climb in ((0.7, 1.0), (0.3, -0.6), (0.5, 0.0), (1.0, 2.5)):
        st_.run(4.0, lambda t=thrust: st_.attitude(0.0, 0.0, t))
        assert st_.climb_m_s == pytest.approx(climb, abs=0.05), (thrust, st_.climb_m_s)


def test_thrust_reading_with_guid_options_bit_3_and_the_angle_boost() -> None:
    """GUID_OPTIONS = 8: thrust is thrust. Hover thrust level holds altitude; leaning 0.3
    rad at hover thrust still holds it while ATC_ANGLE_BOOST = 1 (thrust / cos tilt); with
    the boost off the same target sinks; 0.6 climbs."""
    st_ = Station()
    st_.fly_up(30.0)
    echo = st_.set_param("GUID_OPTIONS", 8.0)
    assert echo[0].param_value == 8.0 and st_.ap.copter.thrust_as_thrust
    st_.run(3.0, lambda: st_.attitude(0.0, 0.0, 0.5))
    assert abs(st_.climb_m_s) < 0.05
    st_.run(3.0, lambda: st_.attitude(0.3, 0.0, 0.5))
    assert abs(st_.climb_m_s) < 0.1
    st_.set_param("ATC_ANGLE_BOOST", 0.0, 2)
    st_.run(3.0, lambda: st_.attitude(0.3, 0.0, 0.5))
    assert st_.climb_m_s < -0.5
    st_.run(3.0, lambda: st_.attitude(0.0, 0.0, 0.6))
    assert st_.climb_m_s > 0.5


def test_guided_timeout_levels_and_holds_altitude_and_stays_guided() -> None:
    """No target for GUID_TIMEOUT (3 s): level (yaw kept), climb rate 0, still GUIDED."""
    st_ = Station({"GUID_OPTIONS": 8})
    st_.fly_up(30.0)
    st_.run(2.0, lambda: st_.attitude(0.2, 0.0, 0.55))  # leaning and climbing
    alt0 = st_.alt_m
    st_.run(2.8)  # within the timeout: the last target still flies
    assert float(st_.ap.state.roll_rad[0]) == pytest.approx(0.2, abs=0.02)
    assert "guided_attitude_timeout" not in st_.ap.counters
    st_.run(2.0)
    assert st_.ap.counters["guided_attitude_timeout"] == 1
    assert abs(float(st_.ap.state.roll_rad[0])) < 0.02
    st_.run(3.0)
    assert abs(st_.climb_m_s) < 0.05 and st_.alt_m > alt0
    assert st_.ap.mode is CopterMode.GUIDED
    st_.run(1.0, lambda: st_.attitude(0.1, 0.0, 0.5))  # a new target resumes
    assert float(st_.ap.state.roll_rad[0]) == pytest.approx(0.1, abs=0.02)


def test_targets_outside_guided_and_ill_defined_ones() -> None:
    st_ = Station()
    st_.fly_up(20.0)
    st_.set_mode(5)  # LOITER obeys no attitude target
    st_.run(2.0, lambda: st_.attitude(0.3, 0.0, 0.9))
    assert abs(float(st_.ap.state.roll_rad[0])) < 0.02 and abs(st_.climb_m_s) < 0.1
    assert st_.handler.counters["setpoint_ignored_not_guided"] > 0
    st_.set_mode(4)
    st_.run(1.0, lambda: st_.attitude(0.2, 0.0, 0.5))
    st_.attitude(0.2, 0.0, 0.5, mask=MASK_RATES_IGNORED | 64)  # throttle ignored: init
    assert st_.ap.guided_submode == "hold"
    st_.run(4.0)
    assert abs(float(st_.ap.state.roll_rad[0])) < 0.05  # back to holding position
    st_.attitude(0.2, 0.0, 0.5, mask=1)  # two of three rates ignored: ill-defined
    assert st_.ap.guided_submode == "hold"
    assert st_.handler.counters["setpoint_rejected_ill_defined"] == 2


@pytest.mark.parametrize(("action", "mode"), [(5, CopterMode.LAND), (1, CopterMode.RTL)])
def test_gcs_failsafe_after_the_ground_station_falls_silent(action: int, mode: CopterMode) -> None:
    st_ = Station({"FS_GCS_ENABLE": action, "SYSID_MYGCS": 1})
    beat = lambda: st_.send(st_.gcs.heartbeat_encode(18, 8, 0, 0, 4))  # noqa: E731
    st_.fly_up(20.0)
    st_.run(3.0, beat)
    st_.set_mode(4)
    other = mav2.MAVLink(None, 77, 190)  # another ground station keeps beating: not ours

    def stranger() -> None:
        buf = other.heartbeat_encode(6, 8, 0, 0, 4).pack(other)
        st_.handler.handle(mav2.MAVLink(None, 1, 1).parse_buffer(buf)[0])

    st_.run(4.9, stranger)  # FS_GCS_TIMEOUT 5 s
    assert st_.ap.mode is CopterMode.GUIDED and not st_.ap.failsafe_active
    st_.run(0.3, stranger)
    assert st_.ap.mode is mode and st_.ap.failsafe_active
    st_.run(0.1, beat)  # the station is back: cleared, the mode stays
    assert not st_.ap.failsafe_active and st_.ap.mode is mode
    st_.run(60.0)
    assert not st_.ap.armed and st_.alt_m < 0.05  # landed (RTL: at home) and disarmed
    if mode is CopterMode.RTL:
        assert np.hypot(*st_.ap.state.pos_ned_m[0, :2]) < 1.5


def test_no_gcs_failsafe_by_default_or_before_a_station_was_seen() -> None:
    for boot in ({}, {"FS_GCS_ENABLE": 5, "SYSID_MYGCS": 1}):
        st_ = Station(boot)
        st_.fly_up(20.0)  # no HEARTBEAT from the station ever
        st_.run(10.0)
        assert st_.ap.mode is CopterMode.GUIDED and st_.ap.armed


def test_parameters_carry_their_types_and_refuse_bad_values() -> None:
    st_ = Station()
    assert (st_.param("GUID_OPTIONS").param_type, st_.param("GUID_TIMEOUT").param_type) == (6, 9)
    assert st_.param("WPNAV_SPEED_UP").param_value == 250.0
    assert st_.set_param("GUID_OPTIONS", 8.5)[0].param_value == 0.0  # not an integer
    assert st_.set_param("FS_GCS_ENABLE", 3.0, 2)[0].param_value == 0.0  # action not flown
    assert st_.set_param("GUID_TIMEOUT", 1.5, 9)[0].param_value == 1.5
    assert st_.ap.copter.guided_timeout_s == 1.5


def test_touchdown_disarms_in_land_and_disarm_delay_on_the_ground() -> None:
    st_ = Station()
    st_.set_mode(4)
    st_.command(400, 1.0)
    st_.run(9.5)
    assert st_.ap.armed
    st_.run(1.0)  # DISARM_DELAY 10 s without a take-off
    assert not st_.ap.armed
    st_.fly_up(5.0)
    assert st_.command(21) == ACCEPTED and st_.ap.mode is CopterMode.LAND  # NAV_LAND
    st_.run(20.0)
    assert not st_.ap.armed and st_.ap.mode is CopterMode.LAND


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                     min_size=8, max_size=8))  # fmt: skip
def test_any_attitude_target_is_applied_or_counted_never_raises(mask: int, v: list[float]) -> None:
    st_ = Station()
    st_.set_mode(4)
    st_.command(400, 1.0)
    before = sum(st_.handler.counters.values()) + sum(st_.ap.counters.values())
    replies = st_.send(st_.gcs.set_attitude_target_encode(0, 1, 1, mask, v[:4], *v[4:8]))
    assert replies == []
    assert sum(st_.handler.counters.values()) + sum(st_.ap.counters.values()) > before
    st_.run(0.1)
    assert np.all(np.isfinite(st_.ap.state.pos_ned_m)) and np.isfinite(st_.ap.state.roll_rad[0])


def test_return_to_launch_and_reposition_as_arducopter_reads_them() -> None:
    """NAV_RETURN_TO_LAUNCH (20) switches to RTL (6), which flies home and lands there;
    DO_REPOSITION (192) switches to GUIDED (4) and holds at the new point, in the air only."""
    st_ = Station()
    assert st_.command(192, -1, 0, 0, math.nan, math.nan, math.nan, 12.0) == FAILED  # on ground
    st_.fly_up(10.0)
    assert st_.set_mode(5) == ACCEPTED  # LOITER
    assert st_.command(192, -1, 0, 0, math.nan, math.nan, math.nan, 15.0) == ACCEPTED
    assert st_.ap.mode is CopterMode.GUIDED and st_.heartbeat().custom_mode == 4
    st_.run(15.0)
    assert st_.ap.alt_m == pytest.approx(15.0, abs=0.5)
    st_.ap.state.pos_ned_m[0, :2] = (30.0, -20.0)  # away from home
    assert st_.command(20) == ACCEPTED
    assert st_.ap.mode is CopterMode.RTL and st_.heartbeat().custom_mode == 6
    st_.run(120.0)
    n, e, _ = (float(v) for v in st_.ap.state.pos_ned_m[0])
    assert math.hypot(n, e) < 2.0 and st_.ap.landed() and not st_.ap.armed


@pytest.mark.parametrize(("share", "mode"), [(0.06, CopterMode.RTL), (0.04, CopterMode.LAND)])
def test_the_battery_failsafe_returns_in_rtl_then_lands(share: float, mode: CopterMode) -> None:
    """Critical share: RTL (BATT_FS_LOW_ACT 2), emergency share: LAND (BATT_FS_CRT_ACT 1),
    from GUIDED too; never PX4's AUTO.RTL (a custom_mode ArduCopter has not)."""
    st_ = Station()
    st_.fly_up(10.0)
    assert st_.ap.mode is CopterMode.GUIDED
    battery = st_.ap.battery
    battery.consumed_mah = battery.params.capacity_mah * (1.0 - share)
    st_.run(0.5)
    assert st_.ap.mode is mode and st_.heartbeat().custom_mode == mode.value
    key = "failsafe_battery_return" if mode is CopterMode.RTL else "failsafe_battery_land"
    assert st_.ap.counters.get(key) == 1
