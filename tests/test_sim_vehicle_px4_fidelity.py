"""sim_vehicle answers what a PX4 answers where ground stations look: PROTOCOL_VERSION,
the (empty) mission, fence and rally lists, BATTERY_STATUS / VFR_HUD / ALTITUDE, the
geofence bits of SYS_STATUS, settable parameters, RTL and DO_REPOSITION in the air, and
a battery that drains and triggers PX4's low-battery failsafe. Over real UDP loopback
with a pymavlink ground station (``test_sim_vehicle_mavlink``'s), and with MAVSDK."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2
from pymavlink.generator.mavcrc import x25crc
from test_sim_vehicle_mavlink import (
    ACCEPTED,
    DENIED,
    LAND,
    LOITER,
    OFFBOARD,
    TEMP_REJECTED,
    Gcs,
    _fly_up,
    running_vehicle,
)

from sim_vehicle import protocol_version
from sim_vehicle.autopilot import Autopilot, AutopilotParams
from sim_vehicle.battery import (
    Battery,
    BatteryAction,
    BatteryParams,
    ChargeState,
    failsafe_action,
)
from sim_vehicle.geo import Home
from sim_vehicle.return_to_launch import RtlParams

pytestmark = pytest.mark.integration

RTL = (4 << 16) | (5 << 24)  # PX4 AUTO.RTL
MISSION, FENCE, RALLY = 0, 1, 2


def _gcs(ep: Any) -> Gcs:
    assert ep.local_address is not None
    return Gcs(ep.local_address[1])


# ------------------------------------------------------------------ PROTOCOL_VERSION


def test_protocol_version_crc_extra_is_the_one_mavlink_defines() -> None:
    """Computed as pymavlink's generator does, from the message definition."""
    crc = x25crc(b"PROTOCOL_VERSION ")
    for ftype, name, length in (
        ("uint16_t", "version", 0),
        ("uint16_t", "min_version", 0),
        ("uint16_t", "max_version", 0),
        ("uint8_t", "spec_version_hash", 8),
        ("uint8_t", "library_version_hash", 8),
    ):
        crc.accumulate_str(f"{ftype} ")
        crc.accumulate_str(f"{name} ")
        if length:
            crc.accumulate([length])
    assert (crc.crc & 0xFF) ^ (crc.crc >> 8) == protocol_version.PROTOCOL_VERSION_CRC_EXTRA
    assert protocol_version.ProtocolVersionMessage.unpacker.size == 22


def test_protocol_version_is_answered_to_the_command_and_to_request_message() -> None:
    with running_vehicle() as ep:
        gcs = _gcs(ep)
        protocol_version.register(mavutil.mavlink)  # the ground station decodes 300 too
        try:
            assert gcs.command(519).result == ACCEPTED  # MAV_CMD_REQUEST_PROTOCOL_VERSION
            msg = gcs.wait("PROTOCOL_VERSION", 3.0)
            assert (msg.version, msg.min_version, msg.max_version) == (200, 100, 200)
            assert msg.get_srcSystem() == 1 and not msg.get_header().incompat_flags & ~1
            assert gcs.command(512, 300).result == ACCEPTED  # REQUEST_MESSAGE 300
            assert gcs.wait("PROTOCOL_VERSION", 3.0).version == 200
        finally:
            gcs.close()


# --------------------------------------------------------------- mission protocol


def test_mission_fence_and_rally_lists_are_empty_and_uploads_refused() -> None:
    with running_vehicle() as ep:
        gcs = _gcs(ep)
        mav = gcs.conn.mav
        try:
            for mission_type in (MISSION, FENCE, RALLY):
                mav.mission_request_list_send(1, 1, mission_type)
                count = gcs.wait(
                    "MISSION_COUNT", 3.0, lambda m, t=mission_type: m.mission_type == t
                )
                assert count.count == 0
                assert (count.target_system, count.target_component) == (255, 190)
            mav.mission_count_send(1, 1, 2, MISSION)  # an upload of two items
            ack = gcs.wait("MISSION_ACK", 3.0)
            assert (ack.type, ack.mission_type) == (mav2.MAV_MISSION_UNSUPPORTED, MISSION)
            mav.mission_count_send(1, 1, 0, FENCE)  # an empty upload clears: fine
            ack = gcs.wait("MISSION_ACK", 3.0)
            assert (ack.type, ack.mission_type) == (mav2.MAV_MISSION_ACCEPTED, FENCE)
            mav.mission_clear_all_send(1, 1, RALLY)
            ack = gcs.wait("MISSION_ACK", 3.0)
            assert (ack.type, ack.mission_type) == (mav2.MAV_MISSION_ACCEPTED, RALLY)
            mav.mission_request_int_send(1, 1, 0, MISSION)  # item 0 of an empty list
            ack = gcs.wait("MISSION_ACK", 3.0)
            assert ack.type == mav2.MAV_MISSION_INVALID_SEQUENCE
            mav.mission_request_list_send(2, 1, MISSION)  # for another system: ignored
            assert not [m for m in gcs.drain(0.5) if m.get_type() == "MISSION_COUNT"]
            assert gcs.command(512, 148).result == ACCEPTED  # AUTOPILOT_VERSION
            version = gcs.wait("AUTOPILOT_VERSION", 3.0)
            assert version.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            assert ep.counters["mission_list_fence"] == 1
        finally:
            gcs.close()


# --------------------------------------------------------- streams and SYS_STATUS


def test_battery_vfr_hud_and_altitude_stream_at_px4_rates_and_agree() -> None:
    with running_vehicle() as ep:
        gcs = _gcs(ep)
        try:
            _fly_up(gcs, 10.0)
            msgs = gcs.drain_sim(20.0)
        finally:
            gcs.close()
    counts = {
        k: sum(m.get_type() == k for m in msgs) for k in ("BATTERY_STATUS", "VFR_HUD", "ALTITUDE")
    }
    # 20 simulated s at 0.5, 4 and 1 Hz (PX4's normal-mode rates), one either side
    assert 9 <= counts["BATTERY_STATUS"] <= 11
    assert 79 <= counts["VFR_HUD"] <= 81
    assert 19 <= counts["ALTITUDE"] <= 21
    bat = [m for m in msgs if m.get_type() == "BATTERY_STATUS"][-1]
    hud = [m for m in msgs if m.get_type() == "VFR_HUD"][-1]
    alt = [m for m in msgs if m.get_type() == "ALTITUDE"][-1]
    sys = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    assert 90 <= bat.battery_remaining < 100  # a few % used by the climb and the hover
    cells = [v for v in bat.voltages if v != 65535]
    assert len(cells) == 6 and 3500 < cells[0] < 4050
    assert 20.0 < bat.current_battery / 100.0 < 40.0  # hovering: about the hover current
    assert bat.current_consumed > 0 and bat.charge_state == 1  # OK
    assert hud.alt == pytest.approx(Home().alt_amsl_m + 10.0, abs=0.5)
    assert abs(hud.climb) < 0.3 and 40 <= hud.throttle <= 60  # hover thrust 0.5
    assert alt.altitude_relative == pytest.approx(10.0, abs=0.5)
    assert alt.altitude_amsl == pytest.approx(hud.alt, abs=0.5)
    fence = mav2.MAV_SYS_STATUS_GEOFENCE
    assert sys.onboard_control_sensors_present & fence  # MAVProxy: "fence present"
    assert sys.onboard_control_sensors_health & fence  # no "fence breach"
    assert not sys.onboard_control_sensors_enabled & fence  # no fence loaded
    assert sys.battery_remaining == bat.battery_remaining
    assert sys.voltage_battery == pytest.approx(sum(cells), abs=6)


# ------------------------------------------------------------------- parameters


def test_the_px4_parameters_are_settable_within_their_ranges() -> None:
    with running_vehicle() as ep:
        gcs = _gcs(ep)
        try:

            def set_param(name: bytes, value: float) -> float:
                gcs.conn.mav.param_set_send(1, 1, name, value, mav2.MAV_PARAM_TYPE_REAL32)
                reply = gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name.decode())
                return float(reply.param_value)

            assert set_param(b"COM_OF_LOSS_T", 2.5) == 2.5  # echoed: MAVSDK's set succeeds
            assert ep.ap.params.offboard_loss_timeout_s == 2.5  # and the autopilot uses it
            assert set_param(b"MPC_LAND_SPEED", 0.8) == pytest.approx(0.8)
            assert ep.ap.params.land_speed_m_s == pytest.approx(0.8)
            assert set_param(b"COM_OF_LOSS_T", -1.0) == 2.5  # outside (0, 60]: kept
            assert any("COM_OF_LOSS_T" in t and "refused" in t for t in gcs.texts + [
                m.text for m in gcs.drain(0.3) if m.get_type() == "STATUSTEXT"])  # fmt: skip
        finally:
            gcs.close()


# ----------------------------------------------------------- RTL and DO_REPOSITION

SHORT_RTL = RtlParams(return_alt_m=20.0, descend_alt_m=8.0)


def test_reposition_then_return_to_launch_in_the_air() -> None:
    home = Home()
    with running_vehicle(rtl=SHORT_RTL) as ep:
        gcs = _gcs(ep)
        try:
            assert gcs.command(20).result == DENIED  # RTL on the ground: not flying
            assert gcs.command(192, -1, 1, 0, math.nan, 0, 0, 500).result == TEMP_REJECTED
            _fly_up(gcs, 10.0)
            lat, lon, _ = home.to_geodetic(40.0, -30.0, 0.0)
            # DO_REPOSITION as COMMAND_INT, relative altitude (MAVSDK's goto sends AMSL)
            gcs.conn.mav.command_int_send(
                1, 1, 6, 192, 0, 0, -1, 1, 0, math.nan, round(lat * 1e7), round(lon * 1e7), 15.0
            )
            assert gcs.wait("COMMAND_ACK", 3.0, lambda m: m.command == 192).result == ACCEPTED
            gcs.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == LOITER)

            def at(n: float, e: float, alt: float, tol: float) -> Any:
                return lambda m: (
                    math.hypot(m.x - n, m.y - e) < tol and abs(-m.z - alt) < tol
                )  # LOCAL_POSITION_NED

            gcs.wait("LOCAL_POSITION_NED", 15.0, at(40.0, -30.0, 15.0, 0.5))
            assert gcs.command(20).result == ACCEPTED  # MAV_CMD_NAV_RETURN_TO_LAUNCH
            assert gcs.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == RTL)
            # climbs to RTL_RETURN_ALT first, where it is, then flies home at that altitude
            gcs.wait("LOCAL_POSITION_NED", 15.0, at(40.0, -30.0, 20.0, 0.7))
            gcs.wait("LOCAL_POSITION_NED", 20.0, at(0.0, 0.0, 20.0, 1.2))
            gcs.wait("HEARTBEAT", 40.0, lambda m: not m.base_mode & 128)  # landed, disarmed
            n, e, d = (float(v) for v in ep.ap.state.pos_ned_m[0])
            assert math.hypot(n, e) < 1.0 and abs(d) < 0.05
        finally:
            gcs.close()


def test_rtl_as_a_mode_and_its_refusal_on_the_ground() -> None:
    with running_vehicle(rtl=SHORT_RTL) as ep:
        gcs = _gcs(ep)
        try:
            assert gcs.command(176, 1, 4, 5).result == DENIED  # AUTO.RTL, landed
            _fly_up(gcs, 10.0)
            assert gcs.command(176, 1, 4, 5).result == ACCEPTED
            assert gcs.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == RTL)
        finally:
            gcs.close()


# --------------------------------------------------------------------- the battery


def test_battery_drain_follows_thrust_to_the_three_halves_and_sags_with_current() -> None:
    p = BatteryParams(capacity_mah=1000.0, hover_current_a=20.0, internal_resistance_ohm=0.05)
    hover, dt = 0.5, 0.02
    for thrust in (0.5, 0.8):
        bat = Battery(p)
        for _ in range(500):  # 10 s
            bat.advance(dt, thrust, hover, armed=True)
        current = 0.5 + 20.0 * (thrust / hover) ** 1.5
        assert bat.current_a == pytest.approx(current)
        assert bat.consumed_mah == pytest.approx(current * 10.0 / 3.6, rel=1e-9)
        share = 1.0 - bat.consumed_mah / 1000.0
        assert bat.remaining_share == pytest.approx(share)
        ocv = 6 * (3.5 + share * (4.05 - 3.5))
        assert bat.voltage_v == pytest.approx(ocv - current * 0.05)
    idle = Battery(p)
    idle.advance(10.0, 0.9, hover, armed=False)  # disarmed: the avionics only
    assert idle.consumed_mah == pytest.approx(0.5 * 10.0 / 3.6)


def test_charge_states_and_the_failsafe_ladder() -> None:
    p = BatteryParams()
    shares = [(0.151, ChargeState.OK), (0.149, ChargeState.LOW), (0.071, ChargeState.LOW),
              (0.069, ChargeState.CRITICAL), (0.051, ChargeState.CRITICAL),
              (0.049, ChargeState.EMERGENCY), (1e-6, ChargeState.EMERGENCY)]  # fmt: skip
    for share, state in shares:
        assert Battery(BatteryParams(initial_share=share)).charge_state is state, share
    ok, low, crit, emer = (
        ChargeState.OK,
        ChargeState.LOW,
        ChargeState.CRITICAL,
        ChargeState.EMERGENCY,
    )
    assert failsafe_action(low, ok, True) is BatteryAction.WARN
    assert failsafe_action(crit, low, True) is BatteryAction.RETURN
    assert failsafe_action(emer, crit, True) is BatteryAction.LAND
    assert failsafe_action(crit, crit, True) is BatteryAction.NONE  # once per change
    assert failsafe_action(crit, low, False) is BatteryAction.NONE  # on the ground
    assert p.low_share > p.critical_share > p.emergency_share


def test_low_battery_takes_the_vehicle_out_of_offboard_home_then_lands_it() -> None:
    """PX4's COM_LOW_BAT_ACT 3: critical -> RTL (even in OFFBOARD), emergency -> LAND."""
    # about 0.5 % per simulated second: low after ~4 s, critical ~20 s in, emergency ~5 s later
    battery = BatteryParams(capacity_mah=2000.0, initial_share=0.17)
    with running_vehicle(battery=battery, rtl=SHORT_RTL, offboard_loss_timeout_s=3.0) as ep:
        gcs = _gcs(ep)
        try:
            _fly_up(gcs, 10.0)
            gcs.stream(0.0, 0.0, 0.5, 0.3)
            assert gcs.command(176, 1, 6, 0).result == ACCEPTED  # OFFBOARD
            assert ep.ap.battery.remaining_share > 0.07  # not critical yet
            modes: list[int] = []
            deadline = time.monotonic() + 60.0
            while RTL not in modes and time.monotonic() < deadline:
                msgs = gcs.stream(0.0, 0.0, 0.5, 0.5)  # the tracker keeps streaming
                modes += [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT"]
            assert OFFBOARD in modes and RTL in modes
            assert modes.index(RTL) > modes.index(OFFBOARD)
            texts = gcs.texts
            assert any("Low battery" in t for t in texts), texts
            assert any("battery critical" in t for t in texts), texts
            gcs.wait("HEARTBEAT", 30.0, lambda m: m.custom_mode == LAND)
            if not any("battery emergency" in t for t in gcs.texts):  # may follow the beat
                gcs.wait("STATUSTEXT", 3.0, lambda m: "battery emergency" in m.text)
            assert ep.ap.counters["failsafe_battery_return"] == 1
            assert ep.ap.counters["failsafe_battery_land"] == 1
        finally:
            gcs.close()


def test_the_autopilot_drains_its_battery_with_the_flight() -> None:
    ap = Autopilot(AutopilotParams(), np.random.default_rng(0))
    for _ in range(50):
        ap.tick()
    assert ap.battery.current_a == pytest.approx(0.5)  # disarmed
    ap.command_arm(True)
    ap.command_takeoff(10.0)
    for _ in range(1500):  # 30 s: climb and hover
        ap.tick()
    used_mah = ap.battery.consumed_mah
    assert 200.0 < used_mah < 330.0  # ~30 A for 30 s = 250 mAh (+ the climb)
    assert ap.battery.voltage_v < ap.battery.open_circuit_v  # sag under load


# -------------------------------------------------------------------------- MAVSDK


def test_mavsdk_goto_return_battery_parameters_and_mission_download() -> None:
    try:
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mission_raw import MissionRaw
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import FlightMode, Telemetry
    except Exception as exc:
        pytest.skip(f"mavsdk binding unavailable: {exc!r}")
    home = Home()
    with running_vehicle(speed=5.0, rtl=SHORT_RTL) as ep:
        assert ep.local_address is not None
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert sdk.add_any_connection(f"udpout://127.0.0.1:{ep.local_address[1]}") == (
                ConnectionResult.SUCCESS
            )
            system = sdk.first_autopilot(10.0)
            assert system is not None
            telemetry, action = Telemetry(system), Action(system)
            param, mission = Param(system), MissionRaw(system)
            _until(lambda: telemetry.health().is_armable, 5.0, "armable")
            param.set_param_float("COM_OF_LOSS_T", 2.0)  # raised on timeout before
            assert param.get_param_float("COM_OF_LOSS_T") == pytest.approx(2.0)
            assert mission.download_mission() == []  # MISSION_COUNT 0
            battery = _until(lambda: (b := telemetry.battery()).voltage_v > 0 and b, 5.0, "battery")
            assert 95.0 < battery.remaining_percent <= 100.0
            action.arm()
            action.takeoff()
            _until(lambda: telemetry.position().relative_altitude_m > 9.5, 15.0, "takeoff")
            lat, lon, _ = home.to_geodetic(25.0, 20.0, 0.0)
            action.goto_location(lat, lon, home.alt_amsl_m + 14.0, math.nan)  # DO_REPOSITION
            _until(lambda: _near(ep, 25.0, 20.0, 14.0, 0.5), 20.0, "at the goto point")
            assert telemetry.flight_mode() == FlightMode.HOLD
            action.return_to_launch()
            _until(lambda: telemetry.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 3.0, "RTL")
            _until(lambda: not telemetry.armed(), 60.0, "landed and disarmed at home")
            assert _near(ep, 0.0, 0.0, 0.0, 1.0)
        finally:
            sdk.destroy()


def _near(ep: Any, n: float, e: float, alt: float, tol_m: float) -> bool:
    pn, pe, pd = (float(v) for v in ep.ap.state.pos_ned_m[0])
    return math.hypot(pn - n, pe - e) < tol_m and abs(-pd - alt) < tol_m


def _until(cond: Any, wall_s: float, what: str) -> Any:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")
