"""MavsdkLink (MAVSDK 4 native binding) against the tiny pymavlink autopilot over UDP."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.quaternion import QuaternionBase
from sim_vehicle_process import (
    PERSONALITIES,
    SPEED,
    VEHICLE_TAKEOFF_ALT_M,
    SimPersonality,
    fly_handshake_east_north,
    sim_vehicle,
    take_off_above_the_vehicle_default,
)
from tiny_autopilot import TinyAutopilot, beat, start_pilot

from gcs_tracker.errors import (
    CommandLostError,
    ConfigError,
    FailsafeUncoveredError,
    InputError,
    LinkError,
)
from gcs_tracker.service.adapters.mavlink.messages import px4_custom_mode
from gcs_tracker.service.domain.gcs_failsafe import GcsFailsafePolicy
from gcs_tracker.service.ports import VehicleLink

mavsdk_link = pytest.importorskip(
    "gcs_tracker.service.adapters.mavsdk.link", reason="needs the mavsdk package (native binding)"
)
pytest.importorskip("mavsdk.asyncio", reason="needs MAVSDK 4 (native binding with mavsdk.asyncio)")
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from gcs_tracker.service.adapters.mavsdk import requests  # noqa: E402
from gcs_tracker.service.adapters.mavsdk.telemetry_state import (  # noqa: E402
    px4_mode_from_mavsdk,
)

MavsdkLink = mavsdk_link.MavsdkLink
MavsdkLinkConfig = mavsdk_link.MavsdkLinkConfig


def test_urls_and_mode_names() -> None:
    for mode in FlightMode:
        name = px4_mode_from_mavsdk(mode.name)
        if mode is FlightMode.UNKNOWN:
            assert name == "UNKNOWN"
        elif mode is not FlightMode.READY:
            px4_custom_mode(name)  # every other name is one the pymavlink link knows too
    assert px4_mode_from_mavsdk("HOLD") == "AUTO.LOITER"
    with pytest.raises(ConfigError):
        MavsdkLinkConfig(speed=-1.0)


async def _until(pred: Any, timeout_s: float = 3.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.01)


async def _stream_state(pilot: TinyAutopilot) -> None:
    k = 0
    while True:
        pilot.home()
        pilot.state(1_000 + 50 * k)
        k += 1
        await asyncio.sleep(0.05)


@pytest.fixture
async def pair(request: pytest.FixtureRequest) -> AsyncIterator[tuple[TinyAutopilot, Any]]:
    kw = dict(getattr(request, "param", {}))
    config = kw.pop("link_config", MavsdkLinkConfig(prestream_s=0.2))
    pilot, port = await start_pilot(**kw)
    link = MavsdkLink(f"udpout:127.0.0.1:{port}", config)
    tasks = [asyncio.create_task(beat(pilot)), asyncio.create_task(_stream_state(pilot))]
    await link.connect(timeout_s=5.0)
    yield pilot, link
    for t in tasks:
        t.cancel()
    await link.close()
    pilot.transport.close()


async def test_connect_times_out() -> None:
    pilot, port = await start_pilot()
    link = MavsdkLink(f"udpout:127.0.0.1:{port}")
    with pytest.raises(LinkError, match="no HEARTBEAT from an autopilot"):
        await link.connect(timeout_s=0.3)
    await link.close()
    pilot.transport.close()


async def test_telemetry_through_mavsdk(pair: tuple[TinyAutopilot, Any]) -> None:
    _, link = pair
    await _until(lambda: (s := link.latest_telemetry()) is not None and s.home is not None)
    snap = await link.next_telemetry(2.0)
    assert snap.pos_ned_m == pytest.approx((1.0, 2.0, -5.0))
    assert snap.vel_ned_m_s == pytest.approx((0.5, -0.5, 0.1), abs=1e-6)
    assert (snap.roll_rad, snap.pitch_rad, snap.yaw_rad) == pytest.approx(
        (0.1, -0.2, 0.3), abs=1e-6
    )
    assert (snap.lat_deg, snap.lon_deg, snap.alt_m) == pytest.approx((47.397742, 8.545594, 5.0))
    assert snap.mode == "AUTO.LOITER" and not snap.armed
    assert snap.home is not None and snap.home.alt_m == pytest.approx(100.0, abs=1e-3)


async def test_arm_offboard_hold_land(pair: tuple[TinyAutopilot, Any]) -> None:
    pilot, link = pair
    await _until(lambda: link.latest_telemetry() is not None)
    await link.arm(timeout_s=3.0)
    assert pilot.armed
    await link.start_attitude_control(0.2, -0.1, 0.6, timeout_s=3.0)
    assert link.latest_telemetry().mode == "OFFBOARD"
    kinds = [m.get_type() for m in pilot.received]
    sp = pilot.of_type("SET_ATTITUDE_TARGET")
    set_mode = [m for m in pilot.of_type("COMMAND_LONG") if m.command == 176]
    assert set_mode and (set_mode[0].param2, set_mode[0].param3) == (6, 0)
    # setpoints were streaming before the switch (PX4 refuses OFFBOARD otherwise)
    assert kinds.index("SET_ATTITUDE_TARGET") < pilot.received.index(set_mode[0])
    assert list(sp[-1].q) == pytest.approx(QuaternionBase([0.2, -0.1, 0.0]).q, abs=1e-5)
    assert sp[-1].thrust == pytest.approx(0.6)
    await link.hold(timeout_s=3.0)
    assert link.latest_telemetry().mode == "AUTO.LOITER"
    await link.land(timeout_s=3.0)
    assert pilot.of_type("COMMAND_LONG")[-1].command == mavlink2.MAV_CMD_NAV_LAND
    assert link.latest_telemetry().mode == "AUTO.LAND"
    n = link.counters()  # arm, OFFBOARD start, OFFBOARD stop (hold), land; one setpoint
    assert (n.commands_sent, n.setpoints_sent, n.commands_failed) == (4, 1, 0)
    with pytest.raises(InputError):
        await link.send_attitude(0.0, math.nan, 0.5)
    assert link.counters().setpoints_rejected == 1


async def test_after_a_loss_no_hand_back_is_sent_and_close_is_bounded(
    pair: tuple[TinyAutopilot, Any],
) -> None:
    """A pilot's POSCTL after our OFFBOARD: the link cuts its connection, refuses hold,
    land and return unsent (CommandLostError), and closes without a request left."""
    pilot, link = pair
    await _until(lambda: link.latest_telemetry() is not None)
    await link.arm(timeout_s=3.0)
    await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=3.0)
    main, sub = px4_custom_mode("POSCTL")
    pilot.custom_mode = (main << 16) | (sub << 24)
    await _until(lambda: link.command_lost is not None, 3.0)
    assert link.command_lost == "mode POSCTL"
    sent = link.counters().commands_sent
    for hand_back in (link.hold, link.land, link.return_to_launch):
        with pytest.raises(CommandLostError, match="command lost: mode POSCTL"):
            await hand_back(timeout_s=2.0)
    assert link.counters().commands_sent == sent  # not one of them tried
    async with asyncio.timeout(20.0):  # bounded: grace, removal, drain
        await link.close()
    assert not link._in_flight and link._requests.cut is not None and link._requests.cut.done()


@pytest.mark.parametrize("pair", [{"result": mavlink2.MAV_RESULT_DENIED}], indirect=True)
async def test_denied_arm_raises(pair: tuple[TinyAutopilot, Any]) -> None:
    _, link = pair
    with pytest.raises(LinkError, match="arm: refused"):
        await link.arm(timeout_s=3.0)
    assert link.counters().commands_failed == 1


async def test_offboard_needs_a_stream(pair: tuple[TinyAutopilot, Any]) -> None:
    _, link = pair
    with pytest.raises(LinkError, match="no setpoint stream"):
        await link.set_mode_attitude_control(timeout_s=1.0)


ARDUPILOT_PILOT = {"autopilot": mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, "custom_mode": 4}
RISK_ACCEPTED = MavsdkLinkConfig(prestream_s=0.2, gcs_failsafe=GcsFailsafePolicy(accept_risk=True))


async def test_an_ardupilot_whose_gcs_failsafe_cannot_be_read_is_refused() -> None:
    """MAVSDK's Param plugin cannot get FS_GCS_ENABLE (the vehicle answers no parameter
    request): ``connect`` fails naming the GCS failsafe, and so does arming; nothing is
    set, armed or streamed."""
    pilot, port = await start_pilot(**ARDUPILOT_PILOT)
    link = MavsdkLink(f"udpout:127.0.0.1:{port}", MavsdkLinkConfig(prestream_s=0.2))
    tasks = [asyncio.create_task(beat(pilot)), asyncio.create_task(_stream_state(pilot))]
    try:
        with pytest.raises(FailsafeUncoveredError, match=r"could not be read.*FS_GCS_ENABLE"):
            await link.connect(timeout_s=6.0)
        with pytest.raises(FailsafeUncoveredError, match="not taking command"):
            await link.arm(timeout_s=6.0)
        assert pilot.of_type("PARAM_REQUEST_READ") or pilot.of_type("PARAM_REQUEST_LIST")
        assert not pilot.of_type("PARAM_SET")
        assert not [m for m in pilot.of_type("COMMAND_LONG") if m.command == 400]
        assert not pilot.of_type("SET_ATTITUDE_TARGET") and not pilot.armed
    finally:
        for t in tasks:
            t.cancel()
        await link.close()
        pilot.transport.close()


@pytest.mark.parametrize("pair", [{**ARDUPILOT_PILOT, "link_config": RISK_ACCEPTED}], indirect=True)
async def test_an_ardupilot_that_cannot_read_thrust_as_thrust_is_refused(
    pair: tuple[TinyAutopilot, Any],
) -> None:
    """MAVSDK's Param plugin cannot get GUID_OPTIONS (the vehicle answers no parameter
    request; the GCS failsafe check is waived): arming is refused naming the reason, and
    nothing is armed or streamed."""
    pilot, link = pair
    assert link.conventions.name == "ardupilot"
    await _until(lambda: (s := link.latest_telemetry()) is not None and s.mode == "GUIDED")
    with pytest.raises(LinkError, match=r"GUID_OPTIONS bit 3\), so it is not flown"):
        await link.arm(timeout_s=3.0)
    with pytest.raises(LinkError, match="read the thrust as a climb rate"):
        await link.send_attitude(0.0, 0.0, 0.5)
    assert pilot.of_type("PARAM_REQUEST_READ") or pilot.of_type("PARAM_REQUEST_LIST")
    assert not [m for m in pilot.of_type("COMMAND_LONG") if m.command == 400]
    assert not pilot.of_type("SET_ATTITUDE_TARGET") and not pilot.armed


@pytest.mark.integration
@pytest.mark.parametrize("sim", PERSONALITIES, ids=lambda p: p.name)
async def test_handshake_and_frames_against_sim_vehicle(sim: SimPersonality) -> None:
    """Take-off, attitude control in the frames, hold, land: as PX4 and as ArduCopter."""
    async with sim_vehicle(SPEED, *sim.args) as port:
        link = MavsdkLink(f"udpout:127.0.0.1:{port}", MavsdkLinkConfig(speed=SPEED))
        async with link:
            await fly_handshake_east_north(link, SPEED, sim)
            assert link.counters().commands_failed == 0


@pytest.mark.integration
@pytest.mark.parametrize("sim", PERSONALITIES, ids=lambda p: p.name)
async def test_takeoff_reaches_the_links_altitude_not_the_vehicles_boot_value(
    sim: SimPersonality,
) -> None:
    """MAVSDK's PX4 take-off is PARAM_SET MIS_TAKEOFF_ALT then NAV_TAKEOFF with NaN
    altitude: the vehicle must climb to the parameter just set, not its --takeoff-alt.
    On ArduPilot MAVSDK switches to GUIDED and sends the altitude above home in param7."""
    boot_alt = str(VEHICLE_TAKEOFF_ALT_M)
    async with sim_vehicle(SPEED, "--takeoff-alt", boot_alt, *sim.args) as port:
        cfg = MavsdkLinkConfig(speed=SPEED)
        async with MavsdkLink(f"udpout:127.0.0.1:{port}", cfg) as link:
            await take_off_above_the_vehicle_default(link, SPEED, sim)
            assert link.counters().commands_failed == 0


@pytest.mark.parametrize("pair", [{"ack_after": 1000}], indirect=True)
async def test_unanswered_arm_times_out_and_close_waits_for_mavsdk(
    pair: tuple[TinyAutopilot, Any],
) -> None:
    pilot, link = pair
    with pytest.raises(LinkError, match="arm: timed out"):
        await link.arm(timeout_s=0.2)
    await link.close()  # MAVSDK is still retrying the arm in its thread: wait, then destroy
    assert not link._in_flight
    assert len(pilot.of_type("COMMAND_LONG")) >= 1


@pytest.mark.parametrize("pair", [{"ack_after": 1000}], indirect=True)
async def test_close_removes_the_connection_under_a_request_then_destroys(
    pair: tuple[TinyAutopilot, Any],
) -> None:
    """An arm never answered, still retried by MAVSDK when the grace is over: the
    connection is removed, MAVSDK fails the request itself, and only then is it
    destroyed (destroying it under the request would block its thread for ever)."""
    _, link = pair
    link.config = dataclasses.replace(link.config, close_grace_s=0.05)
    with pytest.raises(LinkError, match="arm: timed out"):
        await link.arm(timeout_s=0.05)
    assert link._in_flight  # MAVSDK retries it on
    t0 = asyncio.get_running_loop().time()
    async with asyncio.timeout(15.0):
        await link.close()
    assert not link._in_flight and link._requests.cut is not None and link._requests.cut.done()
    assert asyncio.get_running_loop().time() - t0 <= 0.05 + 2 * link.config.close_drain_s
    assert not requests.UNDESTROYED


def test_it_implements_the_port() -> None:
    link: VehicleLink = MavsdkLink("udpout:127.0.0.1:9")  # mypy checks the structure
    members = [n for n in vars(VehicleLink) if not n.startswith("_")]
    assert members and all(callable(getattr(link, n)) for n in members)


async def test_a_bad_position_update_is_counted_and_keeps_the_last_good_one() -> None:
    from mavsdk.plugins.telemetry import (
        EulerAngle,
        Position,
        PositionNed,
        PositionVelocityNed,
        VelocityNed,
    )

    link = MavsdkLink("udpout:127.0.0.1:9")  # never connected: updates fed as MAVSDK yields them

    def updates(*items: Any) -> Any:
        async def gen() -> AsyncIterator[Any]:
            for item in items:
                yield item

        return gen

    pv = PositionVelocityNed(PositionNed(1.0, 2.0, -5.0), VelocityNed(0.0, 0.0, 0.0))
    await link._consume(updates(EulerAngle(0.0, 0.0, 0.0, 1_000_000)), link._tm.on_attitude)
    await link._consume(updates(pv), link._tm.on_position_velocity)
    await link._consume(updates(Position(47.0, 8.0, 505.0, 5.0)), link._tm.on_position)
    bad = [Position(95.0, 8.0, 505.0, 5.0), Position(47.0, 181.0, 505.0, 5.0)]
    bad.append(Position(47.0, 8.0, 505.0, math.inf))
    await link._consume(updates(*bad), link._tm.on_position)
    assert link.counters().bad_packets == 3
    await link._consume(updates(EulerAngle(5.7, 0.0, 0.0, 2_000_000)), link._tm.on_attitude)
    snap = link.latest_telemetry()
    assert snap is not None and snap.t_s == pytest.approx(2.0)  # later updates still publish
    assert (snap.lat_deg, snap.lon_deg, snap.alt_m) == (47.0, 8.0, 5.0)
    assert snap.roll_rad == pytest.approx(math.radians(5.7))
    await link.close()
