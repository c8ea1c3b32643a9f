"""MavlinkLink: the message pieces against pymavlink's own code, the link against a tiny
pymavlink autopilot over a real UDP loopback socket, and the whole handshake against the
real ``sim-vehicle`` subprocess (``test_handshake_and_frames_against_sim_vehicle``)."""

from __future__ import annotations

import asyncio
import itertools
import math
import os
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")  # before mavutil's first import picks its dialect
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.quaternion import QuaternionBase
from sim_vehicle_process import (
    ARDUPILOT_SIM,
    PERSONALITIES,
    SPEED,
    VEHICLE_TAKEOFF_ALT_M,
    SimPersonality,
    fly_handshake_east_north,
    sim_vehicle,
    take_off_above_the_vehicle_default,
)
from test_sim_vehicle_peers import station
from tiny_autopilot import AUTOPILOT, TinyAutopilot, beat, start_pilot

from gcs_tracker.errors import ConfigError, InputError, LinkError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mavlink.messages import (
    ATTITUDE_TYPE_MASK,
    DatagramDecoder,
    VehicleState,
    euler_to_quaternion,
    px4_custom_mode,
    px4_mode_name,
)
from gcs_tracker.service.ports import VehicleLink

# --------------------------------------------------------------------------- pure pieces


@given(
    st.floats(-1.5, 1.5),
    st.floats(-1.5, 1.5),
    st.floats(-math.pi, math.pi),
)
def test_quaternion_matches_pymavlink(roll: float, pitch: float, yaw: float) -> None:
    ours = euler_to_quaternion(roll, pitch, yaw)
    theirs = QuaternionBase([roll, pitch, yaw]).q
    sign = 1.0 if ours[0] * theirs[0] >= 0 else -1.0  # q and -q are the same rotation
    assert ours == pytest.approx([sign * t for t in theirs], abs=1e-12)
    back = QuaternionBase(ours).euler
    # compare angles modulo 2 pi: yaw -pi and +pi are the same heading
    diff = [
        (b - e + math.pi) % (2 * math.pi) - math.pi
        for b, e in zip(back, (roll, pitch, yaw), strict=True)
    ]
    assert diff == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)


def test_px4_mode_names_match_mavutil() -> None:
    names = {
        "OFFBOARD": "OFFBOARD",
        "AUTO.LOITER": "LOITER",
        "AUTO.LAND": "LAND",
        "AUTO.TAKEOFF": "TAKEOFF",
        "POSCTL": "POSCTL",
        "MANUAL": "MANUAL",
        "AUTO.MISSION": "MISSION",
    }
    for ours, theirs in names.items():
        main, sub = px4_custom_mode(ours)
        custom = (main << 16) | (sub << 24)
        assert mavutil.interpret_px4_mode(0, custom) == theirs
        assert px4_mode_name(custom) == ours
    assert px4_mode_name(99 << 16) == "UNKNOWN"
    assert px4_mode_name((4 << 16) | (77 << 24)) == "UNKNOWN"
    for bad in ("AUTO", "OFFBOARD.X", "AUTO.NOPE", "FLY"):
        with pytest.raises(LinkError, match="unknown PX4 mode"):
            px4_custom_mode(bad)


def test_config_validates() -> None:
    with pytest.raises(ConfigError):
        MavlinkLinkConfig(speed=0.0)
    with pytest.raises(ConfigError):
        MavlinkLinkConfig(setpoint_period_s=math.nan)
    assert MavlinkLinkConfig(speed=10.0).wall_s(1.0) == pytest.approx(0.1)


FAST = MavlinkLinkConfig(command_attempt_s=0.15, prestream_s=0.2, setpoint_hold_s=0.3)


async def _until(pred: Any, timeout_s: float = 10.0) -> None:
    """Poll ``pred`` (the machine is shared: never trust one fixed sleep)."""
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.01)


@pytest.fixture
async def pair(request: pytest.FixtureRequest) -> AsyncIterator[tuple[TinyAutopilot, MavlinkLink]]:
    kw = getattr(request, "param", {})
    pilot, port = await start_pilot(**kw)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", FAST)
    # the pilot answers only once it knows our address: our first HEARTBEAT tells it
    beating = asyncio.create_task(beat(pilot))
    await link.connect(timeout_s=2.0)
    yield pilot, link
    beating.cancel()
    await link.close()
    pilot.transport.close()


async def test_connect_finds_the_autopilot_and_we_send_heartbeats(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    assert link.target == AUTOPILOT
    hb = pilot.of_type("HEARTBEAT")
    # a companion (onboard controller, 1:191), never QGroundControl's 255:190
    assert hb and hb[0].type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb[0].autopilot == mavlink2.MAV_AUTOPILOT_INVALID
    assert (hb[0].get_srcSystem(), hb[0].get_srcComponent()) == (
        1,
        mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER,
    )
    assert all(m.get_header().mlen >= 9 and m.get_msgbuf()[0] == 0xFD for m in hb)  # MAVLink 2
    assert link.counters().heartbeats_sent >= 1


async def test_connect_times_out_with_a_clear_error() -> None:
    pilot, port = await start_pilot()  # never sends a heartbeat
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", FAST)
    with pytest.raises(LinkError, match="no HEARTBEAT from an autopilot"):
        await link.connect(timeout_s=0.3)
    await link.close()
    await link.close()  # idempotent
    pilot.transport.close()


async def test_telemetry_is_converted_from_mavlink_units(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    pilot.home()
    pilot.state(12_345)
    await _until(lambda: (s := link.latest_telemetry()) is not None and s.home and s.t_s > 12)
    snap = link.latest_telemetry()
    assert snap is not None
    assert snap.t_s == pytest.approx(12.345)
    assert snap.pos_ned_m == pytest.approx((1.0, 2.0, -5.0))
    assert snap.vel_ned_m_s == pytest.approx((0.5, -0.5, 0.1))
    assert (snap.roll_rad, snap.pitch_rad, snap.yaw_rad) == pytest.approx((0.1, -0.2, 0.3))
    assert (snap.lat_deg, snap.lon_deg) == pytest.approx((47.397742, 8.545594))
    assert snap.alt_m == pytest.approx(5.0)
    assert snap.mode == "AUTO.LOITER" and snap.armed is False
    assert snap.home is not None and snap.home.alt_m == pytest.approx(100.0)
    nxt = asyncio.ensure_future(link.next_telemetry(1.0))
    await asyncio.sleep(0.02)
    pilot.state(12_400)
    assert (await nxt).t_s == pytest.approx(12.4)


async def test_garbled_packets_are_counted_and_change_nothing(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    pilot.state(1_000)
    await _until(lambda: (s := link.latest_telemetry()) is not None and math.isfinite(s.alt_m))
    before = link.latest_telemetry()
    bad0 = link.counters().bad_packets
    good = pilot.mav.attitude_encode(2_000, 0.9, 0.9, 0.9, 0, 0, 0).pack(pilot.mav)
    bad_crc = bytearray(good)
    bad_crc[12] ^= 0xFF
    nan_att = pilot.mav.attitude_encode(2_000, math.nan, 0, 0, 0, 0, 0).pack(pilot.mav)
    for data in (b"\x00\x01garbage", bytes(bad_crc), good[:9], nan_att, b"\xfd"):
        pilot.transport.sendto(data, pilot.peer)
    await _until(lambda: link.counters().bad_packets - bad0 >= 5)
    after = link.latest_telemetry()
    assert after is not None and before is not None
    assert (after.roll_rad, after.t_s) == (before.roll_rad, before.t_s)
    pilot.transport.sendto(good, pilot.peer)  # the stream is still in sync
    await _until(lambda: link.latest_telemetry().roll_rad == pytest.approx(0.9))  # type: ignore[union-attr]


def _packed(src: tuple[int, int], *msgs: Any) -> list[bytes]:
    mav = mavlink2.MAVLink(None, *src)
    out = []
    for m in msgs:
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def _decode_into(state: VehicleState, data: bytes) -> list[str]:
    msgs, bad = DatagramDecoder(mavlink2.MAVLink(None, 255, 190)).decode(data)
    for m in msgs:
        try:
            state.handle(m)
        except InputError as exc:
            bad.append(str(exc))
    return bad


def _px4_heartbeat(custom_mode: int = (6 << 16), armed: bool = True) -> Any:
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (128 if armed else 0)
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, custom_mode, 3, 3
    )


def test_vehicle_state_picks_the_autopilot_and_ignores_others() -> None:
    state = VehicleState()
    gcs = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
    )
    for data in _packed((255, 190), gcs):
        _decode_into(state, data)
    assert state.target is None  # a ground station is not an autopilot
    att = mavlink2.MAVLink_attitude_message(500, 0.1, 0.2, 0.3, 0, 0, 0)
    pos = mavlink2.MAVLink_local_position_ned_message(500, 1, 2, -3, 0, 0, 0)
    for data in _packed((1, 1), _px4_heartbeat(), att, pos):
        assert _decode_into(state, data) == []
    assert state.target == (1, 1) and state.armed and state.mode == "OFFBOARD"
    snap = state.snapshot
    assert snap is not None and snap.pos_ned_m == (1, 2, -3) and snap.t_s == 0.5
    other = mavlink2.MAVLink_attitude_message(900, 1.0, 1.0, 1.0, 0, 0, 0)
    for data in _packed((2, 1), other, _px4_heartbeat(armed=False)):
        _decode_into(state, data)
    assert state.snapshot is snap and state.armed  # system 2 is someone else


def test_vehicle_state_rejects_impossible_values_and_keeps_its_state() -> None:
    state = VehicleState()
    for data in _packed((1, 1), _px4_heartbeat()):
        _decode_into(state, data)
    home = mavlink2.MAVLink_home_position_message(
        473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
    )
    bad_home = mavlink2.MAVLink_home_position_message(
        950000000, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
    )
    bad_gpos = mavlink2.MAVLink_global_position_int_message(1, 2000000000, 0, 0, 0, 0, 0, 0, 0)
    datagrams = _packed((1, 1), home, bad_home, bad_gpos)
    assert _decode_into(state, datagrams[0]) == []
    assert len(_decode_into(state, datagrams[1])) == 1  # latitude 95 deg
    assert len(_decode_into(state, datagrams[2])) == 1  # latitude 200 deg
    assert state.home is not None and state.home.lat_deg == pytest.approx(47.397742)
    assert state.home_amsl_m == pytest.approx(488.0)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 2))
def test_random_bytes_never_raise_or_corrupt(data: bytes, where: int) -> None:
    """Garbage before, inside or after a good packet: never an exception, state intact."""
    state = VehicleState()
    good = b"".join(_packed((1, 1), _px4_heartbeat()))
    blob = [data + good, good + data, data][where]
    _decode_into(state, data)  # pure garbage first: nothing learnt (a CRC guards each packet)
    assert (state.target, state.snapshot, state.mode) == (None, None, "UNKNOWN")
    _decode_into(state, blob)
    if where == 1:  # a whole packet first: it must have been decoded
        assert state.target == (1, 1) and state.mode == "OFFBOARD"


async def test_attitude_setpoint_as_pymavlink_decodes_it(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    await link.send_attitude(0.2, -0.1, 0.62)
    await _until(lambda: pilot.of_type("SET_ATTITUDE_TARGET"))
    msg = pilot.of_type("SET_ATTITUDE_TARGET")[0]
    assert (msg.target_system, msg.target_component) == AUTOPILOT
    assert msg.type_mask == ATTITUDE_TYPE_MASK == 7
    assert msg.thrust == pytest.approx(0.62)
    assert list(msg.q) == pytest.approx(QuaternionBase([0.2, -0.1, 0.0]).q, abs=1e-6)
    with pytest.raises(InputError, match="out of range"):
        await link.send_attitude(math.nan, 0.0, 0.5)
    with pytest.raises(InputError):
        await link.send_attitude(0.0, 0.0, 1.5)
    assert link.counters().setpoints_rejected == 2


async def test_keep_alive_stream_stops_when_the_caller_stops() -> None:
    """One setpoint is repeated every period for setpoint_hold_s, then the stream falls
    silent and says so. Checked on the setpoints' own send stamps (time_boot_ms, the
    link's monotonic clock), so a loaded machine that delays the loop cannot fail it;
    the hold (2 s) is long enough that two sends need only two loop wake-ups in it."""
    period_s, hold_s = 0.05, 2.0
    cfg = MavlinkLinkConfig(setpoint_period_s=period_s, setpoint_hold_s=hold_s)
    pilot, port = await start_pilot()
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", cfg)
    beating = asyncio.create_task(beat(pilot))
    try:
        await link.connect(timeout_s=10.0)
        await link.send_attitude(0.0, 0.0, 0.5)
        await _until(lambda: link.counters().setpoints_stale == 1, timeout_s=30.0)
        await asyncio.sleep(0.2)  # let datagrams already in flight arrive
        sent = [m.time_boot_ms for m in pilot.of_type("SET_ATTITUDE_TARGET")]
        assert len(sent) >= 2  # it was repeated
        gaps_ms = np.diff(sent)
        assert gaps_ms.min() >= 0.9 * period_s * 1000 - 1  # on its period, never a burst
        assert sent[-1] - sent[0] <= hold_s * 1000 + 1  # nothing sent past the hold
        await asyncio.sleep(0.3)
        assert len(pilot.of_type("SET_ATTITUDE_TARGET")) == len(sent)  # and silent since
    finally:
        beating.cancel()
        await link.close()
        pilot.transport.close()


@pytest.mark.parametrize("pair", [{"ack_after": 2}], indirect=True)
async def test_commands_are_retried_until_acked(pair: tuple[TinyAutopilot, MavlinkLink]) -> None:
    pilot, link = pair
    await link.arm(timeout_s=2.0)
    cmds = pilot.of_type("COMMAND_LONG")
    assert [m.confirmation for m in cmds] == [0, 1, 2]
    assert cmds[0].command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and cmds[0].param1 == 1
    assert link.counters().command_retries == 2
    assert pilot.armed


@pytest.mark.parametrize(
    "pair",
    [{"result": mavlink2.MAV_RESULT_DENIED, "refuse_text": "Arming denied: not ready"}],
    indirect=True,
)
async def test_denied_command_raises_with_the_reason(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    _, link = pair
    with pytest.raises(LinkError, match=r"arm: refused, MAV_RESULT_DENIED.*Arming denied"):
        await link.arm(timeout_s=1.0)
    assert link.counters().commands_failed == 1


@pytest.mark.parametrize("pair", [{"ack_after": 1}], indirect=True)
async def test_close_lets_a_command_in_flight_finish(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    arm = asyncio.ensure_future(link.arm(timeout_s=2.0))
    await _until(lambda: pilot.of_type("COMMAND_LONG"))  # first attempt out, unanswered
    await link.close()  # waits for the retry and its ACK
    assert pilot.armed and len(pilot.of_type("COMMAND_LONG")) == 2
    try:  # the ACK arrived; whether the armed HEARTBEAT beat the close is a race
        await arm
    except LinkError as exc:
        assert "closed" in str(exc)


@pytest.mark.parametrize("pair", [{"ack_after": 1000}], indirect=True)
async def test_unanswered_command_times_out(pair: tuple[TinyAutopilot, MavlinkLink]) -> None:
    pilot, link = pair
    with pytest.raises(LinkError, match="arm: timed out, no COMMAND_ACK"):
        await link.arm(timeout_s=0.5)
    assert 2 <= len(pilot.of_type("COMMAND_LONG")) <= 5  # one per 0.15 s (fewer if loaded)


@pytest.mark.parametrize("pair", [{"in_progress_first": True}], indirect=True)
async def test_in_progress_waits_for_the_final_ack(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    await link.arm(timeout_s=2.0)
    assert len(pilot.of_type("COMMAND_LONG")) == 1  # not re-sent while in progress
    assert link.counters().command_retries == 0


async def test_offboard_needs_a_stream_and_setpoints_precede_the_switch(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    with pytest.raises(LinkError, match="no setpoint stream"):
        await link.set_mode_attitude_control(timeout_s=0.5)
    await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=2.0)
    received = [m for m in pilot.received if m.get_type() not in ("HEARTBEAT", "TIMESYNC")]
    first_cmd = [m.get_type() for m in received].index("COMMAND_LONG")
    prestream = [m.time_boot_ms for m in received[:first_cmd]]
    assert {m.get_type() for m in received[:first_cmd]} == {"SET_ATTITUDE_TARGET"}
    # the stream ran for prestream_s (0.2 s, on the setpoints' own send stamps) before
    # the mode command, refreshed every period (as many as the loop could wake for)
    assert len(prestream) >= 2
    assert prestream[-1] - prestream[0] >= (0.2 - FAST.setpoint_period_s) * 1000 - 1
    cmd = pilot.of_type("COMMAND_LONG")[0]
    assert cmd.command == mavlink2.MAV_CMD_DO_SET_MODE
    assert (cmd.param1, cmd.param2, cmd.param3) == (1, 6, 0)
    pilot.state(5_000)
    snap = await link.next_telemetry(1.0)
    assert snap.mode == "OFFBOARD"
    await link.hold(timeout_s=1.0)
    assert px4_mode_name(pilot.custom_mode) == "AUTO.LOITER"
    await asyncio.sleep(0.1)  # let datagrams already in flight arrive
    n = len(pilot.of_type("SET_ATTITUDE_TARGET"))
    await asyncio.sleep(0.2)
    assert len(pilot.of_type("SET_ATTITUDE_TARGET")) == n  # the stream stopped after hold


async def test_takeoff_sends_amsl_altitude_and_waits_until_reached(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    with pytest.raises(LinkError, match="home altitude"):
        await link.takeoff(10.0, timeout_s=0.5)
    pilot.home()
    pilot.state(1_000, down_m=0.0, rel_alt_m=0.0)
    await _until(lambda: (s := link.latest_telemetry()) is not None and s.home is not None)
    task = asyncio.ensure_future(link.takeoff(10.0, timeout_s=3.0))
    await asyncio.sleep(0.3)
    assert not task.done()  # accepted, but not there yet
    cmd = pilot.of_type("COMMAND_LONG")[-1]
    assert cmd.command == mavlink2.MAV_CMD_NAV_TAKEOFF
    assert cmd.param7 == pytest.approx(110.0)  # PX4: AMSL = home 100 m + 10 m
    pilot.state(2_000, down_m=-9.7, rel_alt_m=9.7)  # within 0.5 m
    await asyncio.wait_for(task, 1.0)
    with pytest.raises(InputError):
        await link.takeoff(-1.0)


async def test_land_is_confirmed_by_the_mode(pair: tuple[TinyAutopilot, MavlinkLink]) -> None:
    pilot, link = pair
    await link.land(timeout_s=1.0)
    assert pilot.of_type("COMMAND_LONG")[-1].command == mavlink2.MAV_CMD_NAV_LAND
    assert px4_mode_name(pilot.custom_mode) == "AUTO.LAND"


@pytest.mark.parametrize(
    "pair",
    [{"results": {mavlink2.MAV_CMD_NAV_LAND: mavlink2.MAV_RESULT_UNSUPPORTED}}],
    indirect=True,
)
async def test_land_falls_back_to_the_mode_when_nav_land_is_unsupported(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    pilot, link = pair
    await link.land(timeout_s=1.0)
    cmd = pilot.of_type("COMMAND_LONG")[-1]
    assert (cmd.command, cmd.param2, cmd.param3) == (mavlink2.MAV_CMD_DO_SET_MODE, 4, 6)
    assert px4_mode_name(pilot.custom_mode) == "AUTO.LAND"


async def test_udpin_listens_and_replies_to_the_sender() -> None:
    probe = await asyncio.get_running_loop().create_datagram_endpoint(
        asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0)
    )
    port = probe[0].get_extra_info("sockname")[1]
    probe[0].close()  # a free port for the link to bind
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", FAST)
    pilot, _ = await start_pilot()
    pilot.peer = ("127.0.0.1", port)
    beating = asyncio.create_task(beat(pilot))
    try:
        await link.connect(timeout_s=2.0)
        await link.send_attitude(0.1, 0.0, 0.5)
        await _until(lambda: pilot.of_type("SET_ATTITUDE_TARGET"))
    finally:
        beating.cancel()
        await link.close()
        pilot.transport.close()


async def test_telemetry_iterator_ends_when_closed(pair: tuple[TinyAutopilot, MavlinkLink]) -> None:
    pilot, link = pair
    got = []

    async def consume() -> None:
        async for snap in link.telemetry():
            got.append(snap)

    task = asyncio.create_task(consume())
    for k in range(3):
        pilot.state(1_000 + k)
        await asyncio.sleep(0.03)
    await link.close()
    await asyncio.wait_for(task, 1.0)
    assert got and all(b.t_s >= a.t_s for a, b in itertools.pairwise(got))
    with pytest.raises(LinkError, match="closed"):
        await link.next_telemetry(0.5)


# --------------------------------------------------------------------------- the real sim


@pytest.mark.integration
@pytest.mark.parametrize("sim", PERSONALITIES, ids=lambda p: p.name)
async def test_handshake_and_frames_against_sim_vehicle(sim: SimPersonality) -> None:
    """Take-off, attitude control in the frames, hold, land: as PX4 and as ArduCopter."""
    async with sim_vehicle(SPEED, *sim.args) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        async with link:
            await fly_handshake_east_north(link, SPEED, sim)
            c = link.counters()
            assert c.bad_packets == 0 and c.commands_failed == 0 and c.telemetry_updates > 100


async def test_one_keep_alive_loop_across_hold_and_restart(
    pair: tuple[TinyAutopilot, MavlinkLink],
) -> None:
    _, link = pair
    for _ in range(3):  # start, hold, start again quickly: never two keep-alive loops
        await link.send_attitude(0.0, 0.0, 0.5)
        await link.hold(timeout_s=1.0)
    await link.send_attitude(0.0, 0.0, 0.5)
    loops = [t for t in asyncio.all_tasks() if t.get_name() == "mav-setpoints" and not t.done()]
    assert len(loops) == 1


def test_it_implements_the_port() -> None:
    link: VehicleLink = MavlinkLink("udpout:127.0.0.1:9")  # mypy checks the structure
    members = [n for n in vars(VehicleLink) if not n.startswith("_")]
    assert members and all(callable(getattr(link, n)) for n in members)


@pytest.mark.integration
async def test_a_silent_caller_lets_the_autopilot_failsafe_engage() -> None:
    """The keep-alive stream stops setpoint_hold_s after the last send_attitude, so a dead
    service does not fly on with a stale attitude: sim-vehicle's COM_OF_LOSS_T failsafe
    (1 s of vehicle time) takes over and holds position."""
    async with sim_vehicle() as port:
        cfg = MavlinkLinkConfig(speed=SPEED, prestream_s=0.3)
        async with MavlinkLink(f"udpout:127.0.0.1:{port}", cfg) as link:
            await link.connect(timeout_s=10.0)
            await link.next_telemetry(5.0)
            await link.arm(timeout_s=5.0)
            await link.takeoff(5.0, timeout_s=30.0)
            await link.start_attitude_control(0.05, 0.0, 0.5, timeout_s=5.0)
            await link.send_attitude(0.05, 0.0, 0.5)  # the last one: the caller goes silent
            t_stop = (await link.next_telemetry(2.0)).t_s
            async with asyncio.timeout(5.0 / SPEED + 2.0):
                while (snap := await link.next_telemetry(2.0)).mode == "OFFBOARD":
                    pass
            assert snap.mode == "AUTO.LOITER"
            # hold 0.5 s + loss timeout 1 s of vehicle time, give or take the stream rates
            assert 1.2 <= snap.t_s - t_stop <= 2.2, snap.t_s - t_stop
            assert link.counters().setpoints_stale == 1


@pytest.mark.integration
@pytest.mark.parametrize("sim", PERSONALITIES, ids=lambda p: p.name)
async def test_takeoff_reaches_the_links_altitude_not_the_vehicles_boot_value(
    sim: SimPersonality,
) -> None:
    """NAV_TAKEOFF with the altitude in param7 (PX4: AMSL; ArduCopter: above home, where
    an AMSL value would send it 488 m too high): the vehicle's MIS_TAKEOFF_ALT is moot."""
    async with sim_vehicle(SPEED, "--takeoff-alt", str(VEHICLE_TAKEOFF_ALT_M), *sim.args) as port:
        cfg = MavlinkLinkConfig(speed=SPEED)
        async with MavlinkLink(f"udpout:127.0.0.1:{port}", cfg) as link:
            await take_off_above_the_vehicle_default(link, SPEED, sim)
            assert link.counters().commands_failed == 0


@pytest.mark.integration
async def test_a_silent_caller_lets_arducopter_level_and_hold_in_guided() -> None:
    """ArduCopter's guided timeout instead of PX4's failsafe: once the keep-alive pauses,
    GUID_TIMEOUT (3 s of vehicle time) after the last target the vehicle levels and holds
    its altitude, and stays in GUIDED (no mode change, so no loss of command is seen)."""
    async with sim_vehicle(SPEED, *ARDUPILOT_SIM.args) as port:
        cfg = MavlinkLinkConfig(speed=SPEED, prestream_s=0.3)
        async with MavlinkLink(f"udpout:127.0.0.1:{port}", cfg) as link:
            await link.connect(timeout_s=10.0)
            await link.next_telemetry(5.0)
            await link.arm(timeout_s=5.0)
            await link.takeoff(10.0, timeout_s=30.0)
            await link.start_attitude_control(0.1, 0.0, 0.5, timeout_s=5.0)
            await link.send_attitude(0.1, 0.0, 0.5)  # the last one: the caller goes silent
            t_stop = (await link.next_telemetry(2.0)).t_s
            async with asyncio.timeout(8.0 / SPEED + 2.0):
                while abs((snap := await link.next_telemetry(2.0)).roll_rad) > 0.02:
                    assert snap.mode == "GUIDED" and snap.armed
            # setpoint_hold_s 0.5 s + GUID_TIMEOUT 3 s + levelling (attitude rate 5 1/s)
            assert 3.3 <= snap.t_s - t_stop <= 4.6, snap.t_s - t_stop
            alt_m = snap.height_m
            while (later := await link.next_telemetry(2.0)).t_s - snap.t_s < 3.0:
                pass
            assert later.mode == "GUIDED" and abs(later.height_m - alt_m) < 0.5
            assert abs(later.roll_rad) < 0.02 and link.command_lost is None
            assert link.counters().setpoints_stale == 1


@pytest.mark.integration
async def test_arducopter_lands_on_its_gcs_failsafe_when_the_tracker_dies() -> None:
    """FS_GCS_ENABLE 5 (LAND) with SYSID_MYGCS the tracker's system id: the tracker's link
    closed (its companion HEARTBEAT stops) -> after FS_GCS_TIMEOUT (5 s) ArduCopter lands
    where it is and disarms; the same link reconnected sees it."""
    extra = (
        "--param",
        "FS_GCS_ENABLE=5",
        "--param",
        "SYSID_MYGCS=1",
        "--param",
        "FS_GCS_TIMEOUT=5",
    )
    async with sim_vehicle(SPEED, *ARDUPILOT_SIM.args, *extra) as port:
        cfg = MavlinkLinkConfig(speed=SPEED)
        async with MavlinkLink(f"udpout:127.0.0.1:{port}", cfg) as link:
            await link.connect(timeout_s=10.0)
            await link.next_telemetry(5.0)
            await link.arm(timeout_s=5.0)
            await link.takeoff(8.0, timeout_s=30.0)
            await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=5.0)
            t_dead = (await link.next_telemetry(2.0)).t_s
        # the tracker is gone; a station with another system id (not SYSID_MYGCS) watches
        watch, beating = await station(port, 77)
        try:
            async with asyncio.timeout(40.0 / SPEED + 5.0):
                while not (hb := _last(watch, "HEARTBEAT")) or hb.custom_mode != 9:  # LAND
                    assert hb is None or hb.base_mode & 128  # armed, flying on until then
                    await asyncio.sleep(0.01)
            t_fs = _last(watch, "ATTITUDE").time_boot_ms * 1e-3
            # FS_GCS_TIMEOUT 5 s after the last companion HEARTBEAT, which left up to one
            # heartbeat period (1 s) before the link closed at t_dead
            assert 3.9 <= t_fs - t_dead <= 7.0, t_fs - t_dead
            async with asyncio.timeout(30.0 / SPEED + 5.0):
                while _last(watch, "HEARTBEAT").base_mode & 128:
                    await asyncio.sleep(0.01)  # lands and disarms
        finally:
            beating.cancel()
            watch.transport.close()


def _last(watch: Any, kind: str) -> Any:
    return next((m for m in reversed(watch.received) if m.get_type() == kind), None)
