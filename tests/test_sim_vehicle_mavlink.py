"""sim_vehicle over real UDP loopback, driven by a pymavlink (mavutil) ground station.

The endpoint runs in-process on its own event-loop thread at --speed 10 (one test runs
the real ``python -m sim_vehicle`` subprocess); the client is
``mavutil.mavlink_connection("udpout:127.0.0.1:PORT")``, as against a real autopilot.
Rates are checked against ``time_boot_ms`` (simulated time), so a loaded machine
slows the test down but does not fail it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

from sim_vehicle.attitude_math import euler_to_quaternion
from sim_vehicle.autopilot import AttitudeSetpoint, Autopilot, AutopilotParams
from sim_vehicle.cli import main as cli_main
from sim_vehicle.geo import Home
from sim_vehicle.link_spec import LinkSpec
from sim_vehicle.mavlink_commands import CommandHandler
from sim_vehicle.mavlink_endpoint import SimVehicleEndpoint
from sim_vehicle.px4_modes import FlightMode
from sim_vehicle.stream_schedule import StreamSchedule
from sim_vehicle.telemetry import STREAMS

pytestmark = pytest.mark.integration

SPEED = 10.0
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
LOITER = (4 << 16) | (3 << 24)  # PX4 AUTO.LOITER
LAND = (4 << 16) | (6 << 24)
OFFBOARD = 6 << 16
POSCTL = 3 << 16
MASK_USE_ATTITUDE = 0b0000_0111  # ignore the three body rates
LOSS_S = 3.0  # setpoint-loss timeout of the tolerant fixture, simulated s


@contextlib.contextmanager
def running_vehicle(
    speed: float = SPEED, endpoint: dict[str, Any] | None = None, **params: Any
) -> Iterator[SimVehicleEndpoint]:
    """The endpoint on an ephemeral loopback port, run by a private event loop thread.

    ``endpoint``: keyword arguments of SimVehicleEndpoint (peer budget, trust, signing).
    """
    ap = Autopilot(replace(AutopilotParams(), **params), np.random.default_rng(1))
    link = LinkSpec("udpin", "127.0.0.1", 0)
    ep = SimVehicleEndpoint(ap, link, Home(), speed=speed, **(endpoint or {}))
    loop = asyncio.new_event_loop()
    started = threading.Event()
    box: dict[str, asyncio.Event] = {}

    async def serve() -> None:
        box["stop"] = asyncio.Event()
        await ep.start()
        started.set()
        await ep.run(box["stop"])

    thread = threading.Thread(target=loop.run_until_complete, args=(serve(),), daemon=True)
    thread.start()
    assert started.wait(5.0), "endpoint did not start"
    try:
        yield ep
    finally:
        loop.call_soon_threadsafe(box["stop"].set)
        thread.join(10.0)
        loop.close()


class Gcs:
    """A minimal ground station on mavutil."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.texts: list[str] = []
        self.last_ms = 0
        self._pending: list[Any] = []  # read while checking for duplicate ACKs
        self.vehicle_started_before_s = -math.inf  # wall (monotonic) s, set by the fixture
        self.heartbeat_now()
        self.hb = self.wait("HEARTBEAT", 5.0)

    def heartbeat_now(self) -> None:
        self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID

    def recv(self, timeout_s: float) -> Any:
        if self._pending:
            return self._pending.pop(0)
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if msg is None:
            return None
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self.texts.append(msg.text)
        elif kind == "HEARTBEAT":
            self.hb = msg
        if hasattr(msg, "time_boot_ms"):
            self.last_ms = msg.time_boot_ms
        return msg

    def wait(self, kind: str, timeout_s: float, cond: Any = None) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(max(deadline - time.monotonic(), 0.01))
            if msg is not None and msg.get_type() == kind and (cond is None or cond(msg)):
                return msg
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def drain_sim(self, sim_s: float, wall_limit_s: float = 60.0) -> list[Any]:
        """Messages until their ``time_boot_ms`` span ``sim_s`` simulated seconds (the
        generous wall limit only guards against a vehicle that stopped)."""

        def read() -> list[Any]:
            msg = self.recv(0.05)
            return [] if msg is None else [msg]

        return self._for_sim_s(sim_s, wall_limit_s, read)

    def _for_sim_s(
        self, sim_s: float, wall_limit_s: float, read: Callable[[], list[Any]]
    ) -> list[Any]:
        """The messages of repeated ``read()`` calls until their ``time_boot_ms`` span
        ``sim_s`` simulated seconds; AssertionError after ``wall_limit_s`` of wall time."""
        out: list[Any] = []
        first_ms: int | None = None
        deadline = time.monotonic() + wall_limit_s
        while time.monotonic() < deadline:
            for msg in read():
                out.append(msg)
                if hasattr(msg, "time_boot_ms"):
                    first_ms = msg.time_boot_ms if first_ms is None else first_ms
                    if msg.time_boot_ms - first_ms >= sim_s * 1000.0:
                        return out
        raise AssertionError(f"{sim_s} simulated s did not pass within {wall_limit_s} wall s")

    def drain(self, wall_s: float) -> list[Any]:
        out, deadline = [], time.monotonic() + wall_s
        while time.monotonic() < deadline:
            msg = self.recv(0.01)
            if msg is not None:
                out.append(msg)
        return out

    def command(self, command: int, *params: float, target: int = 1) -> Any:
        """COMMAND_LONG; returns its ACK and checks that exactly one ACK comes back."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(target, 1, command, 0, *p)
        ack = self.wait("COMMAND_ACK", 3.0, lambda m: m.command == command)
        later = self.drain(0.05)
        extra = [m for m in later if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert extra == [], f"more than one ACK for command {command}"
        self._pending.extend(later)
        return ack

    def attitude(
        self, roll: float, pitch: float, thrust: float, mask: int = MASK_USE_ATTITUDE
    ) -> None:
        q = euler_to_quaternion(roll, pitch, 0.0)
        self.conn.mav.set_attitude_target_send(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust)

    def stream(self, roll: float, pitch: float, thrust: float, wall_s: float) -> list[Any]:
        """Send setpoints every ~10-20 ms of wall time (5-10 Hz simulated), reading telemetry."""
        out, deadline = [], time.monotonic() + wall_s
        while time.monotonic() < deadline:
            self.attitude(roll, pitch, thrust)
            out.extend(self.drain(0.01))
        return out

    def stream_sim(
        self, roll: float, pitch: float, thrust: float, sim_s: float, wall_limit_s: float = 60.0
    ) -> list[Any]:
        """As ``stream``, until the telemetry's ``time_boot_ms`` spans ``sim_s`` simulated
        seconds: what the vehicle did in that time, however slowly a loaded machine runs it
        (the wall limit only guards against a vehicle that stopped)."""

        def read() -> list[Any]:
            self.attitude(roll, pitch, thrust)
            return self.drain(0.01)

        return self._for_sim_s(sim_s, wall_limit_s, read)

    def mode(self) -> tuple[int, bool]:
        return self.hb.custom_mode, bool(self.hb.base_mode & 128)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def gcs_and_vehicle() -> Iterator[tuple[Gcs, SimVehicleEndpoint]]:
    started_before_s = time.monotonic()
    with running_vehicle() as ep:
        assert ep.local_address is not None
        gcs = Gcs(ep.local_address[1])
        gcs.vehicle_started_before_s = started_before_s
        try:
            yield gcs, ep
        finally:
            gcs.close()


def _fly_up(gcs: Gcs, alt_m: float = 10.0) -> None:
    assert gcs.command(400, 1.0).result == ACCEPTED
    assert gcs.command(22, 0, 0, 0, 0, 0, 0, Home().alt_amsl_m + alt_m).result == ACCEPTED
    gcs.wait("GLOBAL_POSITION_INT", 10.0, lambda m: m.relative_alt >= (alt_m - 0.3) * 1000)
    gcs.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == LOITER)


# ------------------------------------------------- transport-free handler properties
finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 21196.0, 148.0, 30.0, -1.0]),
)


def _handler() -> tuple[CommandHandler, Autopilot]:
    ap = Autopilot(AutopilotParams(), np.random.default_rng(0))
    mav = mav2.MAVLink(None, 1, 1)
    schedule = StreamSchedule({k: v for k, (_, v) in STREAMS.items()}, 0.02)
    return CommandHandler(ap, Home(), mav, schedule, {}), ap


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([20, 21, 22, 176, 192, 400, 510, 511, 512, 519, 520, 0, 16, 31000, 65535]),
    st.lists(finite_or_not, min_size=7, max_size=7),
    st.booleans(),
)
def test_any_command_gets_exactly_one_ack(command: int, params: list[float], as_int: bool) -> None:
    handler, ap = _handler()
    gcs = mav2.MAVLink(None, 255, 190)
    if as_int:
        x, y = (int(v) if math.isfinite(v) and abs(v) < 2**31 else 0 for v in params[4:6])
        msg = gcs.command_int_encode(1, 1, 6, command, 0, 0, *params[:4], x, y, params[6])
    else:
        msg = gcs.command_long_encode(1, 1, command, 0, *params)
    # Through the wire format and back, as the endpoint sees it.
    decoded = mav2.MAVLink(None, 1, 1).parse_buffer(msg.pack(gcs))[0]
    replies = handler.handle(decoded)
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command
    assert acks[0].result in (ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED)
    assert (acks[0].target_system, acks[0].target_component) == (255, 190)
    ap.tick()  # whatever was accepted, the vehicle still steps
    assert np.all(np.isfinite(ap.state.pos_ned_m))


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 255),
    st.lists(finite_or_not, min_size=8, max_size=8),
    st.booleans(),
)
def test_any_attitude_target_is_applied_or_counted_never_raises(
    mask: int, values: list[float], offboard: bool
) -> None:
    handler, ap = _handler()
    if offboard:
        ap.command_arm(True)
        ap.attitude_target(AttitudeSetpoint(0.0, 0.0, 0.0, 0.5))
        ap.command_set_mode(FlightMode.OFFBOARD)
    gcs = mav2.MAVLink(None, 255, 190)
    msg = gcs.set_attitude_target_encode(0, 1, 1, mask, values[:4], *values[4:8])
    decoded = mav2.MAVLink(None, 1, 1).parse_buffer(msg.pack(gcs))[0]
    before = sum(handler.counters.values()) + sum(ap.counters.values())
    replies = handler.handle(decoded)
    assert all(r.get_type() == "STATUSTEXT" for r in replies)  # setpoints are never ACKed
    after = sum(handler.counters.values()) + sum(ap.counters.values())
    assert after > before  # every setpoint lands in some counter
    for _ in range(5):
        ap.tick()
    state = ap.state
    assert np.all(np.isfinite(state.pos_ned_m)) and np.all(np.isfinite(state.roll_rad))
    assert abs(float(state.roll_rad[0])) <= math.radians(45.0) + 1e-9


# ------------------------------------------------------------------------ tests
def test_heartbeat_identity_and_stream_rates_in_simulated_time(gcs_and_vehicle) -> None:
    gcs, _ = gcs_and_vehicle
    hb = gcs.hb
    assert (hb.type, hb.autopilot) == (
        mavutil.mavlink.MAV_TYPE_HEXAROTOR,
        mavutil.mavlink.MAV_AUTOPILOT_PX4,
    )
    assert hb.base_mode & 1 and not hb.base_mode & 128 and hb.custom_mode == LOITER
    # what queued in the socket before the window (fixture set-up) is read away first
    gcs.drain(0.3)
    msgs = gcs.drain_sim(4.0)  # however long the machine takes to simulate 4 s
    received_by_s = time.monotonic()
    stamps: dict[str, list[int]] = {}
    for m in msgs:
        if hasattr(m, "time_boot_ms"):
            stamps.setdefault(m.get_type(), []).append(m.time_boot_ms)
    sim_s = (max(stamps["ATTITUDE"]) - min(stamps["ATTITUDE"])) / 1000.0
    # Never faster than asked: a message received by now was simulated by now, and the
    # vehicle started after started_before_s; a loaded machine only makes it slower.
    # (slack: one physics tick and the loop's 1 ms stepping window, at SPEED)
    wall_since_start_s = received_by_s - gcs.vehicle_started_before_s
    newest_sim_s = max(m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")) / 1000.0
    assert newest_sim_s <= SPEED * wall_since_start_s + 0.02 + SPEED * 0.002
    counts = {k: len(v) for k, v in stamps.items()}
    assert counts["ATTITUDE"] == pytest.approx(50 * sim_s, rel=0.05)
    assert counts["LOCAL_POSITION_NED"] == pytest.approx(25 * sim_s, rel=0.05)
    assert counts["GLOBAL_POSITION_INT"] == pytest.approx(10 * sim_s, rel=0.1)
    kinds = {m.get_type() for m in msgs}
    assert {
        "HEARTBEAT",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "GPS_RAW_INT",
        "HOME_POSITION",
    } <= kinds
    home = next(m for m in msgs if m.get_type() == "HOME_POSITION")
    assert (home.latitude, home.longitude) == (
        round(Home().lat_deg * 1e7),
        round(Home().lon_deg * 1e7),
    )


def test_every_command_is_acknowledged_with_the_right_result(gcs_and_vehicle) -> None:
    gcs, ep = gcs_and_vehicle
    home_alt = Home().alt_amsl_m
    nan = math.nan
    assert gcs.command(22, 0, 0, 0, 0, 0, 0, nan).result == TEMP_REJECTED
    assert gcs.command(21).result == DENIED
    assert gcs.command(176, 1, 6, 0).result == TEMP_REJECTED  # OFFBOARD without a stream
    assert gcs.command(176, 1, 2, 0).result == UNSUPPORTED  # ALTCTL
    assert gcs.command(176, 0, 3, 0).result == UNSUPPORTED  # no custom-mode flag
    assert gcs.command(31000).result == UNSUPPORTED
    assert gcs.command(400, 2.0).result == DENIED
    assert gcs.command(512, 9999).result == UNSUPPORTED
    assert gcs.command(511, 148, 1e6).result == UNSUPPORTED  # AUTOPILOT_VERSION cannot stream
    assert gcs.command(512, 148).result == ACCEPTED
    version = gcs.wait("AUTOPILOT_VERSION", 2.0)
    assert version.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert gcs.command(520, 1).result == ACCEPTED
    gcs.wait("AUTOPILOT_VERSION", 2.0)
    assert gcs.command(510, 30).result == ACCEPTED
    assert gcs.wait("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == 30).interval_us == 20000
    assert gcs.command(511, 31, 100_000).result == ACCEPTED  # ATTITUDE_QUATERNION at 10 Hz
    gcs.wait("ATTITUDE_QUATERNION", 2.0)
    gcs.drain(0.2)
    assert any("arm first" in t for t in gcs.texts)
    assert any("unsupported" in t for t in gcs.texts)

    assert gcs.command(400, 1.0).result == ACCEPTED
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.base_mode & 128)
    assert gcs.command(22, 0, 0, 0, 0, 0, 0, home_alt + 12.0).result == ACCEPTED
    gcs.wait("GLOBAL_POSITION_INT", 10.0, lambda m: m.relative_alt > 11_500)
    assert gcs.command(400, 0.0).result == DENIED  # not landed
    gcs.drain(0.1)
    assert any("not landed" in t for t in gcs.texts)
    gcs.conn.mav.set_mode_send(1, 1, POSCTL)  # SET_MODE is acknowledged as DO_SET_MODE
    assert gcs.wait("COMMAND_ACK", 2.0, lambda m: m.command == 176).result == ACCEPTED
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == POSCTL)
    gcs.conn.mav.command_int_send(1, 1, 3, 21, 0, 0, 0, 0, 0, 0, 0, 0, nan)
    assert gcs.wait("COMMAND_ACK", 2.0, lambda m: m.command == 21).result == ACCEPTED
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == LAND)
    # Addressed to another system: silently ignored, counted.
    gcs.conn.mav.command_long_send(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert not [m for m in gcs.drain(0.3) if m.get_type() == "COMMAND_ACK"]
    assert ep.counters["rx_not_for_us"] == 1
    assert "rx_handler_errors" not in ep.counters


def test_attitude_setpoints_do_not_move_a_disarmed_vehicle(gcs_and_vehicle) -> None:
    gcs, ep = gcs_and_vehicle
    gcs.stream(0.3, 0.0, 0.9, 0.3)
    # With the stream alive OFFBOARD may be entered disarmed (as in PX4) ...
    assert gcs.command(176, 1, 6, 0).result == ACCEPTED
    msgs = gcs.stream(0.3, 0.0, 0.9, 1.0)  # ~10 s simulated
    # ... but nothing flies: level, on the ground, motors off.
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    pos = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(att) > 100 and max(abs(m.roll) for m in att) == 0.0
    assert max(abs(m.z) for m in pos) == 0.0
    assert ep.ap.counters["setpoint_ignored_disarmed"] > 20
    assert gcs.mode() == (OFFBOARD, False)


def test_offboard_positive_roll_moves_east_positive_pitch_south(tolerant_gcs_and_vehicle) -> None:
    gcs, ep = tolerant_gcs_and_vehicle
    _fly_up(gcs)
    thrust = 0.5 / math.cos(0.2)
    gcs.stream(0.2, 0.0, thrust, 0.1)
    assert gcs.command(176, 1, 6, 0).result == ACCEPTED
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == OFFBOARD)
    msgs = gcs.stream_sim(0.2, 0.0, thrust, 5.0)  # 5 s of the vehicle's time (0.5 s at 10x)
    lp = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert lp.y > 2.0 and lp.vy > 1.0 and abs(lp.x) < 0.05
    east = lp.y
    msgs = gcs.stream_sim(0.0, 0.2, thrust, 5.0)
    lp = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert lp.vx < -1.0 and lp.x < -1.0 and lp.y > east
    att = [m for m in msgs if m.get_type() == "ATTITUDE"][-1]
    assert att.pitch == pytest.approx(0.2, abs=0.01) and abs(att.roll) < 0.01
    assert ep.ap.counters["setpoint_applied"] > 20
    assert gcs.mode() == (OFFBOARD, True)


def test_nan_takeoff_flies_to_mis_takeoff_alt_as_set_over_the_wire() -> None:
    """What MAVSDK does for PX4: PARAM_SET MIS_TAKEOFF_ALT (REAL32), then NAV_TAKEOFF with
    param7 NaN. The vehicle booted with 12 m must climb to the 20 m just set; a later
    explicit altitude flies there and leaves the parameter at 20 m."""
    with running_vehicle(takeoff_alt_m=12.0) as ep:
        assert ep.local_address is not None
        gcs = Gcs(ep.local_address[1])
        try:

            def read_param() -> Any:
                gcs.conn.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
                return gcs.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")

            boot = read_param()
            assert boot.param_value == 12.0 and boot.param_type == mav2.MAV_PARAM_TYPE_REAL32
            gcs.conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 20.0, mav2.MAV_PARAM_TYPE_REAL32)
            echo = gcs.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
            assert echo.param_value == 20.0
            assert gcs.command(400, 1.0).result == ACCEPTED
            nan = math.nan
            assert gcs.command(22, nan, nan, nan, nan, nan, nan, nan).result == ACCEPTED
            gcs.wait("GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > 19_000)
            gcs.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == LOITER)  # take-off done
            t_done_ms = gcs.last_ms  # then 4 s of vehicle time holding (settles in ~3 s)
            pos = gcs.wait("GLOBAL_POSITION_INT", 5.0, lambda m: m.time_boot_ms > t_done_ms + 4000)
            assert pos.relative_alt == pytest.approx(20_000, abs=150), pos
            assert any("Takeoff complete at 20" in t for t in gcs.texts), gcs.texts
            assert read_param().param_value == 20.0

            amsl_25 = Home().alt_amsl_m + 25.0
            assert gcs.command(22, nan, nan, nan, nan, nan, nan, amsl_25).result == ACCEPTED
            gcs.wait("GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > 24_600)
            assert read_param().param_value == 20.0  # explicit altitude: parameter unchanged
            assert ep.counters["param_set"] == 1
        finally:
            gcs.close()


@pytest.fixture
def tolerant_gcs_and_vehicle() -> Iterator[tuple[Gcs, SimVehicleEndpoint]]:
    """As gcs_and_vehicle, with a 3 s setpoint-loss timeout (0.3 s of wall time at 10x), so
    that a client thread descheduled for a moment on a loaded machine cannot trip it."""
    with running_vehicle(offboard_loss_timeout_s=LOSS_S) as ep:
        assert ep.local_address is not None
        gcs = Gcs(ep.local_address[1])
        try:
            yield gcs, ep
        finally:
            gcs.close()


def test_setpoint_loss_holds_position_then_lands_and_disarms(tolerant_gcs_and_vehicle) -> None:
    gcs, ep = tolerant_gcs_and_vehicle
    _fly_up(gcs)
    gcs.stream(0.0, 0.0, 0.5, 0.1)
    assert gcs.command(176, 1, 6, 0).result == ACCEPTED
    gcs.stream(0.0, 0.0, 0.5, 0.2)
    t_last_ms = gcs.last_ms
    hold = gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode != OFFBOARD)
    t_hold_ms = gcs.last_ms
    assert hold.custom_mode == LOITER and hold.system_status == mav2.MAV_STATE_CRITICAL
    # The timeout, plus up to one heartbeat period and the client's last-message lag.
    assert LOSS_S - 0.2 <= (t_hold_ms - t_last_ms) / 1000.0 <= LOSS_S + 1.3
    land = gcs.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode != LOITER)
    assert land.custom_mode == LAND
    assert 9.0 <= (gcs.last_ms - t_hold_ms) / 1000.0 <= 12.0
    gcs.wait("HEARTBEAT", 5.0, lambda m: not m.base_mode & 128)
    gpi = gcs.wait("GLOBAL_POSITION_INT", 1.0)
    assert gpi.relative_alt == 0
    ess = gcs.wait("EXTENDED_SYS_STATE", 2.0)
    assert ess.landed_state == mav2.MAV_LANDED_STATE_ON_GROUND
    assert any(t.startswith("Failsafe: no offboard") for t in gcs.texts)
    assert any(t.startswith("Failsafe: landing") for t in gcs.texts)
    assert ep.ap.counters["failsafe_setpoint_loss"] == 1 and ep.ap.counters["failsafe_land"] == 1


def test_type_mask_handling(tolerant_gcs_and_vehicle) -> None:
    gcs, ep = tolerant_gcs_and_vehicle
    _fly_up(gcs)
    mav = gcs.conn.mav
    bad_q = (2.0, 0.0, 0.0, 0.0)
    mav.set_attitude_target_send(0, 1, 1, MASK_USE_ATTITUDE, bad_q, 0, 0, 0, 0.5)
    mav.set_attitude_target_send(0, 1, 1, MASK_USE_ATTITUDE | 32, (1, 0, 0, 0), 0, 0, 0, 0.5)
    mav.set_attitude_target_send(0, 1, 1, 0b1000_0111, (1, 0, 0, 0), 0, 0, 0, 0.5)  # nothing
    # the vehicle's thread counts them when it gets to them: wait for the third (or the
    # guard), then check each was counted once
    counted = ("setpoint_rejected_bad_quaternion", "setpoint_thrust_body_unsupported",
               "setpoint_rejected_no_attitude_no_rates")  # fmt: skip
    deadline = time.monotonic() + 30.0
    while sum(ep.counters.get(k, 0) for k in counted) < 3 or not any(
        "thrust_body unsupported" in t for t in gcs.texts
    ):
        assert time.monotonic() < deadline, "the setpoints were not counted"
        gcs.drain(0.05)
    gcs.drain(0.05)
    assert ep.counters["setpoint_rejected_bad_quaternion"] == 1
    assert ep.counters["setpoint_thrust_body_unsupported"] == 1
    assert ep.counters["setpoint_rejected_no_attitude_no_rates"] == 1
    assert any("thrust_body unsupported" in t for t in gcs.texts)
    # Rate-only (attitude ignored, roll rate 0.1 rad/s, throttle ignored) flies in OFFBOARD.
    rate_mask = 0b1100_0110

    def rate_sp() -> None:
        mav.set_attitude_target_send(0, 1, 1, rate_mask, (1, 0, 0, 0), 0.1, 0, 0, 0)

    rate_sp()
    assert gcs.command(176, 1, 6, 0).result == ACCEPTED
    rolls = []
    start_ms = gcs.last_ms
    deadline = time.monotonic() + 30.0  # a guard only: the span is 1.5 s simulated
    while gcs.last_ms - start_ms < 1500:
        assert time.monotonic() < deadline, "the vehicle stopped simulating"
        rate_sp()
        rolls += [m.roll for m in gcs.drain(0.01) if m.get_type() == "ATTITUDE"]
    assert 0.05 < rolls[-1] < 0.3 and rolls[-1] > rolls[0]


def test_garbled_packets_are_counted_and_survived() -> None:
    # a budget for the whole burst: this is about the parser, not the receive budget
    with running_vehicle(endpoint={"peer_burst": 1000.0}) as ep:
        assert ep.local_address is not None
        gcs = Gcs(ep.local_address[1])
        try:
            _garbled_packets_are_counted_and_survived(gcs, ep)
        finally:
            gcs.close()


def _garbled_packets_are_counted_and_survived(gcs: Gcs, ep: SimVehicleEndpoint) -> None:
    rng = np.random.default_rng(42)
    good = mav2.MAVLink(None, 255, 190).command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    frame = bytearray(good.pack(mav2.MAVLink(None, 255, 190)))
    datagrams = [bytes(frame[:9]), bytes(frame[: len(frame) - 3])]  # truncated frames
    for _ in range(200):
        if rng.random() < 0.5:
            datagrams.append(rng.bytes(int(rng.integers(1, 300))))
        else:
            bad = bytearray(frame)
            bad[int(rng.integers(1, len(bad)))] ^= 1 << int(rng.integers(0, 8))  # one bit flip
            datagrams.append(bytes(bad))
    datagrams.append(b"\xfd" + bytes(200))  # a v2 start byte and zeros
    for d in datagrams:
        gcs.conn.write(d)
        if rng.random() < 0.1:
            gcs.drain(0.001)
    # A valid command right after a truncated frame still gets through.
    gcs.conn.write(bytes(frame[:20]))
    assert gcs.command(512, 148).result == ACCEPTED
    gcs.wait("AUTOPILOT_VERSION", 2.0)
    c = ep.counters
    assert c["rx_datagrams"] >= len(datagrams) + 2
    assert c.get("rx_garbled_datagrams", 0) >= 100
    assert c.get("rx_bad_data", 0) + c.get("rx_truncated_datagrams", 0) >= 2
    assert "rx_handler_errors" not in c
    gcs.wait("ATTITUDE", 1.0)  # still streaming


def test_cli_runs_flies_and_flushes_the_truth_log_on_sigterm(tmp_path) -> None:
    log = tmp_path / "truth.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle", "--link", "udpin:127.0.0.1:0", "--speed", "10",
         "--log", str(log), "--home", "47.0,8.0,400"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        found = re.search(r"listening udpin:127\.0\.0\.1:(\d+) sysid 1 speed 10x", line)
        assert found, line
        gcs = Gcs(int(found.group(1)))
        assert gcs.command(400, 1.0).result == ACCEPTED
        assert gcs.command(22, 0, 0, 0, 0, 0, 0, 408.0).result == ACCEPTED
        gcs.wait("GLOBAL_POSITION_INT", 10.0, lambda m: m.relative_alt >= 7_700)
        gcs.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "stopped at t =" in err and "cmd_22_accepted" in err
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    assert len(rows) > 20
    np.testing.assert_allclose(np.diff([r["t_s"] for r in rows]), 0.1, atol=1e-6)
    assert rows[0]["armed"] is False and rows[-1]["armed"] is True
    assert rows[-1]["alt_m"] > 7.5 and rows[-1]["mode"] in ("AUTO.TAKEOFF", "AUTO.LOITER")
    assert rows[-1]["alt_amsl_m"] == pytest.approx(400.0 + rows[-1]["alt_m"])
    assert abs(rows[-1]["lat_deg"] - 47.0) < 1e-6 and "t_unix_s" in rows[-1]


def test_cli_refuses_bad_options(capsys) -> None:
    assert cli_main(["--link", "udpbcast:1.2.3.4:5"]) == 2
    assert "unsupported link type" in capsys.readouterr().err
    assert cli_main(["--home", "1,2"]) == 2
    assert "LAT,LON,ALT" in capsys.readouterr().err
    assert cli_main(["--speed", "0"]) == 2
    assert "--speed" in capsys.readouterr().err
