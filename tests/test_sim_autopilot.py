"""sim_vehicle's autopilot logic without sockets: modes, control, failsafes, helpers."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sim_vehicle.attitude_math import (
    body_rates_to_euler_rates,
    euler_rates_to_body_rates,
    euler_to_quaternion,
    quaternion_to_euler,
)
from sim_vehicle.autopilot import (
    AttitudeSetpoint,
    Autopilot,
    AutopilotParams,
    CommandResult,
    LandedState,
    SetpointOutcome,
)
from sim_vehicle.errors import ParamError
from sim_vehicle.geo import Home
from sim_vehicle.px4_modes import (
    FlightMode,
    decode_custom_mode,
    mode_from_label,
    mode_from_main_sub,
)
from sim_vehicle.stream_schedule import StreamSchedule
from sim_vehicle.truth_log import TruthLog
from sim_vehicle.wind import WindParams

DT = 0.02


def _ap(**kw: object) -> Autopilot:
    return Autopilot(replace(AutopilotParams(), **kw), np.random.default_rng(0))


def _run(ap: Autopilot, seconds: float, sp: AttitudeSetpoint | None = None) -> None:
    for _ in range(round(seconds / DT)):
        if sp is not None:
            ap.attitude_target(sp)
        ap.tick()


def _airborne(alt_m: float = 10.0, **kw: object) -> Autopilot:
    ap = _ap(**kw)
    assert ap.command_arm(True).result is CommandResult.ACCEPTED
    assert ap.command_takeoff(alt_m).result is CommandResult.ACCEPTED
    _run(ap, 15.0)
    return ap


def _level(thrust: float = 0.5, roll: float = 0.0, pitch: float = 0.0) -> AttitudeSetpoint:
    return AttitudeSetpoint(roll, pitch, 0.0, thrust)


# ------------------------------------------------------------------ PX4 modes
def test_custom_mode_matches_px4_encoding() -> None:
    # px4_custom_mode.h: custom_mode = main << 16 | sub << 24.
    assert FlightMode.MANUAL.custom_mode == 0x00010000
    assert FlightMode.POSCTL.custom_mode == 0x00030000
    assert FlightMode.AUTO_TAKEOFF.custom_mode == 0x02040000
    assert FlightMode.AUTO_LOITER.custom_mode == 0x03040000
    assert FlightMode.AUTO_LAND.custom_mode == 0x06040000
    assert FlightMode.OFFBOARD.custom_mode == 0x00060000
    for mode in FlightMode:
        assert mode_from_main_sub(*decode_custom_mode(mode.custom_mode)) is mode
        assert mode.base_mode(True) & 0x81 == 0x81  # custom-mode and armed flags
        assert mode.base_mode(False) & 0x80 == 0
    assert mode_from_main_sub(2, 0) is None  # ALTCTL: not flown here
    assert mode_from_main_sub(4, 4) is None  # AUTO.MISSION
    assert mode_from_main_sub(4, 0) is FlightMode.AUTO_LOITER
    assert mode_from_label("auto.loiter") is FlightMode.AUTO_LOITER
    with pytest.raises(ValueError, match="unknown flight mode"):
        mode_from_label("ACRO")


# ------------------------------------------------------------- attitude maths
angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))


@given(angles)
def test_quaternion_matches_scipy_and_round_trips(rpy: tuple[float, float, float]) -> None:
    roll, pitch, yaw = rpy
    w, x, y, z = euler_to_quaternion(roll, pitch, yaw)
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # (x, y, z, w)
    mine = np.array([x, y, z, w])
    assert min(np.abs(mine - ref).max(), np.abs(mine + ref).max()) < 1e-12  # q ~ -q
    np.testing.assert_allclose(quaternion_to_euler((w, x, y, z)), rpy, atol=1e-9)


@given(angles.filter(lambda a: abs(a[1]) < 1.4), st.tuples(*(st.floats(-3, 3) for _ in range(3))))
def test_body_and_euler_rates_are_inverse(
    rpy: tuple[float, float, float], pqr: tuple[float, ...]
) -> None:
    roll, pitch, _ = rpy
    e = body_rates_to_euler_rates(roll, pitch, *pqr)
    np.testing.assert_allclose(euler_rates_to_body_rates(roll, pitch, *e), pqr, atol=1e-9)


# --------------------------------------------------------- arming and modes
def test_arming_rules() -> None:
    ap = _ap()
    assert ap.command_takeoff().result is CommandResult.TEMPORARILY_REJECTED
    assert ap.command_land().result is CommandResult.DENIED
    assert ap.command_set_mode(FlightMode.OFFBOARD).result is CommandResult.TEMPORARILY_REJECTED
    ap.command_set_mode(FlightMode.AUTO_LAND)
    assert ap.mode is FlightMode.AUTO_LOITER  # land refused while landed and disarmed
    assert ap.command_arm(True).result is CommandResult.ACCEPTED
    assert ap.command_arm(True).result is CommandResult.ACCEPTED  # idempotent
    assert ap.command_arm(False).result is CommandResult.ACCEPTED  # landed: fine
    texts = [e.text for e in ap.drain_events()]
    assert "Takeoff denied: arm first" in texts


def test_disarm_in_the_air_needs_force() -> None:
    ap = _airborne()
    assert ap.command_arm(False).result is CommandResult.DENIED
    assert ap.armed
    assert ap.command_arm(False, force=True).result is CommandResult.ACCEPTED
    _run(ap, 3.0)
    assert ap.alt_m < 10.0 - 0.5 * 9.0 * 2.0  # motors off: it falls


def test_preflight_auto_disarm_after_10_s_without_takeoff() -> None:
    ap = _ap()
    ap.command_arm(True)
    _run(ap, 9.9)
    assert ap.armed
    _run(ap, 0.2)
    assert not ap.armed and ap.counters["auto_disarm_preflight"] == 1


# ------------------------------------------------------------ internal flight
def test_takeoff_climbs_to_the_requested_altitude_then_holds() -> None:
    ap = _ap()
    ap.command_arm(True)
    ap.command_takeoff(15.0)
    climb = []
    for _ in range(round(20.0 / DT)):
        ap.tick()
        climb.append(-float(ap.state.vel_ned_m_s[0, 2]))
    assert ap.mode is FlightMode.AUTO_LOITER
    assert ap.alt_m == pytest.approx(15.0, abs=0.1)
    assert max(climb) <= ap.params.control.max_climb_m_s + 0.3
    assert np.abs(ap.state.pos_ned_m[0, :2]).max() < 1e-9
    assert ap.landed_state is LandedState.IN_AIR


def test_takeoff_without_altitude_climbs_to_mis_takeoff_alt_as_set_not_the_boot_value() -> None:
    # PX4: NAV_TAKEOFF with NaN altitude flies to MIS_TAKEOFF_ALT's current value.
    ap = _ap(takeoff_alt_m=12.0)
    assert ap.takeoff_alt_m == 12.0
    assert ap.set_takeoff_altitude(20.0)
    ap.command_arm(True)
    assert ap.command_takeoff(None).result is CommandResult.ACCEPTED
    assert ap.hold_target_ned_m[2] == -20.0
    _run(ap, 20.0)  # 20 m at <= 3 m/s of climb
    assert ap.mode is FlightMode.AUTO_LOITER
    assert ap.alt_m == pytest.approx(20.0, abs=0.1)
    assert ap.takeoff_alt_m == 20.0


@given(
    boot_m=st.floats(1.0, 1000.0),
    param_m=st.floats(1.0, 1000.0),
    explicit_m=st.floats(1.0, 1000.0),
    bad_m=st.sampled_from([0.0, 0.99, 1000.5, -5.0, math.nan, math.inf, -math.inf]),
)
def test_mis_takeoff_alt_is_what_a_nan_takeoff_uses_and_explicit_ones_leave_it(
    boot_m: float, param_m: float, explicit_m: float, bad_m: float
) -> None:
    ap = _ap(takeoff_alt_m=boot_m)
    ap.command_arm(True)
    assert ap.set_takeoff_altitude(param_m)
    assert not ap.set_takeoff_altitude(bad_m)  # refused: unchanged
    assert ap.command_takeoff(explicit_m).result is CommandResult.ACCEPTED
    assert ap.takeoff_target_alt_m == explicit_m and ap.hold_target_ned_m[2] == -explicit_m
    assert ap.takeoff_alt_m == param_m  # an explicit altitude does not touch the parameter
    assert ap.command_takeoff(None).result is CommandResult.ACCEPTED
    assert ap.takeoff_target_alt_m == param_m and ap.hold_target_ned_m[2] == -param_m


def test_hold_in_steady_wind_has_the_p_controller_offset() -> None:
    wind_e = 5.0
    ap = _airborne(wind=WindParams(mean_ned_m_s=(0.0, wind_e, 0.0)))
    _run(ap, 40.0)
    c = ap.params.control
    # Steady state: kv * kp * offset = c_d * wind (air-relative drag, ground-speed feed-forward).
    expected = ap.params.hex.c_d_per_s * wind_e / (c.kp_xy_per_s * c.kv_xy_per_s)
    offset = float(ap.state.pos_ned_m[0, 1]) - ap.hold_target_ned_m[1]
    assert offset == pytest.approx(expected, rel=0.01)
    assert ap.alt_m == pytest.approx(10.0, abs=0.05)


def test_land_touches_down_then_auto_disarms() -> None:
    ap = _airborne()
    assert ap.command_land().result is CommandResult.ACCEPTED
    t0 = ap.t_s
    while ap.armed and ap.t_s - t0 < 30.0:
        ap.tick()
    assert not ap.armed and ap.alt_m == 0.0
    assert ap.counters["auto_disarm_landed"] == 1
    # 5 m at 1.5 m/s, 5 m at 1 m/s, plus the 2 s landed delay (and some braking).
    assert 10.0 < ap.t_s - t0 < 14.0


# ------------------------------------------------------------------ offboard
def test_setpoints_do_not_steer_a_disarmed_vehicle() -> None:
    ap = _ap()
    sp = _level(0.9, roll=0.3)
    assert ap.attitude_target(sp) is SetpointOutcome.IGNORED_DISARMED
    assert ap.command_set_mode(FlightMode.OFFBOARD).result is CommandResult.ACCEPTED
    _run(ap, 2.0, sp)
    assert ap.alt_m == 0.0 and float(ap.state.roll_rad[0]) == 0.0
    assert ap.counters["setpoint_ignored_disarmed"] > 90


def test_offboard_roll_moves_east_and_pitch_south() -> None:
    for roll, pitch, axis, sign in ((0.2, 0.0, 1, 1.0), (0.0, 0.2, 0, -1.0)):
        ap = _airborne()
        thrust = 0.5 / (math.cos(roll) * math.cos(pitch))
        sp = _level(thrust, roll, pitch)
        assert ap.attitude_target(sp) is SetpointOutcome.STORED
        assert ap.command_set_mode(FlightMode.OFFBOARD).result is CommandResult.ACCEPTED
        _run(ap, 3.0, sp)
        pos = ap.state.pos_ned_m[0]
        assert sign * pos[axis] > 3.0
        assert abs(pos[1 - axis]) < 1e-6
        assert ap.counters["setpoint_applied"] >= 150


def test_offboard_thrust_is_limited_to_idle_and_full() -> None:
    ap = _airborne()
    ap.attitude_target(_level(0.0))
    ap.command_set_mode(FlightMode.OFFBOARD)
    _run(ap, 3.0, _level(0.0))
    assert float(ap.state.thrust01[0]) == pytest.approx(ap.params.idle_thrust01, abs=0.01)


def test_invalid_setpoints_are_rejected_and_counted() -> None:
    ap = _airborne()
    for sp in (_level(math.nan), _level(1.5), AttitudeSetpoint(None, None, None, 0.5, None)):
        assert ap.attitude_target(sp) is SetpointOutcome.REJECTED_INVALID
    assert ap.counters["setpoint_rejected_invalid"] == 3
    assert ap.command_set_mode(FlightMode.OFFBOARD).result is CommandResult.TEMPORARILY_REJECTED


def test_a_thrust_ignoring_setpoint_keeps_the_previous_thrust() -> None:
    ap = _airborne()
    ap.attitude_target(_level(0.7))
    ap.command_set_mode(FlightMode.OFFBOARD)
    _run(ap, 3.0, AttitudeSetpoint(0.0, 0.0, 0.0, None))  # type_mask bit 6: thrust ignored
    assert float(ap.state.thrust01[0]) == pytest.approx(0.7, abs=0.01)


def test_rate_only_setpoints_integrate_into_the_attitude() -> None:
    ap = _airborne()
    sp = AttitudeSetpoint(None, None, None, None, (0.1, 0.0, 0.0))
    ap.attitude_target(sp)
    ap.command_set_mode(FlightMode.OFFBOARD)
    _run(ap, 2.0, sp)
    # Commanded roll grows at 0.1 rad/s; the 5 1/s lag trails it by about 0.1 / 5 rad.
    assert float(ap.state.roll_rad[0]) == pytest.approx(0.2 - 0.02, abs=0.01)


def test_setpoint_loss_holds_then_lands() -> None:
    ap = _airborne()
    sp = _level(0.5 / math.cos(0.2), roll=0.2)
    ap.attitude_target(sp)
    ap.command_set_mode(FlightMode.OFFBOARD)
    _run(ap, 2.0, sp)
    t_last = ap.t_s
    while ap.mode is FlightMode.OFFBOARD:
        ap.tick()
    assert ap.mode is FlightMode.AUTO_LOITER and ap.failsafe_active
    assert ap.t_s - t_last == pytest.approx(1.0, abs=DT + 1e-9)
    assert abs(float(ap.state.roll_rad[0])) < 0.25
    while ap.mode is FlightMode.AUTO_LOITER:
        ap.tick()
    assert ap.mode is FlightMode.AUTO_LAND
    assert ap.t_s - t_last == pytest.approx(11.0, abs=2 * DT)
    events = [e.text for e in ap.drain_events()]
    assert any(t.startswith("Failsafe: no offboard setpoint") for t in events)
    assert any(t.startswith("Failsafe: landing") for t in events)
    _run(ap, 20.0)
    assert not ap.armed and ap.alt_m == 0.0


def test_a_mode_command_during_the_failsafe_hold_cancels_the_landing() -> None:
    ap = _airborne()
    ap.attitude_target(_level())
    ap.command_set_mode(FlightMode.OFFBOARD)
    _run(ap, 3.0)
    assert ap.failsafe_active
    ap.command_set_mode(FlightMode.POSCTL)
    _run(ap, 15.0)
    assert ap.mode is FlightMode.POSCTL and ap.armed and ap.alt_m > 9.0


# ------------------------------------------------------------------- helpers
def test_stream_schedule_rates_in_simulated_time() -> None:
    sched = StreamSchedule({0: 1.0, 30: 0.02, 33: 0.1, 31: None}, min_interval_s=DT)
    counts = dict.fromkeys((0, 30, 33, 31), 0)
    for k in range(500):  # 10 s, from t = 0
        for msg_id in sched.due(k * DT):
            counts[msg_id] += 1
    assert counts == {0: 10, 30: 500, 33: 100, 31: 0}
    sched.set_interval_us(31, 200_000, 10.0)
    sched.set_interval_us(33, -1, 10.0)
    sched.set_interval_us(30, 1000, 10.0)  # faster than the physics: capped
    assert sched.interval_s(30) == DT
    counts = dict.fromkeys(counts, 0)
    for k in range(500, 1000):
        for msg_id in sched.due(k * DT):
            counts[msg_id] += 1
    assert counts[31] == 50 and counts[33] == 0 and counts[30] == 500
    sched.set_interval_us(33, 0, 20.0)
    assert sched.interval_s(33) == 0.1


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ParamError, match="takeoff_alt_m"):
        AutopilotParams(takeoff_alt_m=-1.0)
    with pytest.raises(ParamError, match="LAT,LON,ALT"):
        Home.parse("47.0,8.0")
    with pytest.raises(ParamError, match="latitude"):
        Home.parse("97.0,8.0,0")


def _meridian_and_normal_radius_m(lat_rad: float) -> tuple[float, float]:
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    s2 = math.sin(lat_rad) ** 2
    return a * (1.0 - e2) / (1.0 - e2 * s2) ** 1.5, a / math.sqrt(1.0 - e2 * s2)


def test_truth_log_lines_and_geodesy(tmp_path) -> None:
    home = Home(47.0, 8.0, 400.0)
    path = tmp_path / "truth.jsonl"
    ap = _ap()
    ap.command_arm(True)
    ap.command_takeoff(20.0)
    with TruthLog(path, home, rate_hz=10.0) as log:
        log.maybe_write(ap)
        for _ in range(round(12.0 / DT)):
            ap.tick()
            log.maybe_write(ap, clock=lambda: 1.7e9)
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(rows) == 121
    np.testing.assert_allclose(np.diff([r["t_s"] for r in rows]), 0.1, atol=1e-9)
    need = {
        "t_s",
        "lat_deg",
        "lon_deg",
        "alt_m",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
        "thrust",
        "mode",
        "armed",
    }
    assert all(need <= set(r) for r in rows)
    assert rows[0]["thrust"] == 0.0 and rows[-1]["alt_m"] == pytest.approx(20.0, abs=0.3)
    assert rows[-1]["alt_amsl_m"] == pytest.approx(420.0, abs=0.3) and rows[-1]["t_unix_s"] == 1.7e9
    # 1 km north and east of home against the local radii of curvature.
    lat, lon, alt = home.to_geodetic(1000.0, 1000.0, -50.0)
    m, n = _meridian_and_normal_radius_m(math.radians(47.0))
    assert lat - 47.0 == pytest.approx(math.degrees(1000.0 / m), rel=1e-3)
    assert lon - 8.0 == pytest.approx(
        math.degrees(1000.0 / (n * math.cos(math.radians(47.0)))), rel=1e-3
    )
    assert alt == 450.0
