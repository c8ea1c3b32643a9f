"""MavlinkLink's identity, ACK addressing, command authority and autopilot check, against
the tiny pymavlink autopilot over real UDP loopback (``tiny_autopilot.py``)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from tiny_autopilot import TinyAutopilot, beat, start_pilot

from gcs_tracker.errors import CommandLostError, FailsafeUncoveredError, LinkError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mavlink.messages import px4_custom_mode
from gcs_tracker.service.domain.gcs_failsafe import GcsFailsafePolicy

FAST = MavlinkLinkConfig(command_attempt_s=0.15, prestream_s=0.2, setpoint_hold_s=0.3)
RISK_ACCEPTED = replace(FAST, gcs_failsafe=GcsFailsafePolicy(accept_risk=True))
QGC = (255, mavlink2.MAV_COMP_ID_MISSIONPLANNER)  # QGroundControl's identity


@pytest.fixture
async def flying(
    request: pytest.FixtureRequest,
) -> AsyncIterator[tuple[TinyAutopilot, MavlinkLink]]:
    """Armed and in OFFBOARD at the link's request: the link has command."""
    pilot, port = await start_pilot()
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", FAST)
    beating = asyncio.create_task(beat(pilot))
    await link.connect(timeout_s=2.0)
    await link.arm(timeout_s=2.0)
    await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=2.0)
    yield pilot, link
    beating.cancel()
    await link.close()
    pilot.transport.close()


async def _until(pred: Any, timeout_s: float = 2.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.005)


def _mode(name: str) -> int:
    main, sub = px4_custom_mode(name)
    return (main << 16) | (sub << 24)


@pytest.mark.parametrize("ours", [(255, mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER), None])
async def test_an_ack_for_another_ground_station_is_not_ours(ours: tuple[int, int] | None) -> None:
    """QGC (255:190) on the same link: its refused ARM must not answer our ARM.

    Run with our default identity and with the same system id as QGC (255:191), where
    only the target component tells the ACKs apart.
    """
    pilot, port = await start_pilot(foreign_ack_first=QGC)
    cfg = FAST if ours is None else MavlinkLinkConfig(
        source_system=ours[0], source_component=ours[1], command_attempt_s=0.15
    )  # fmt: skip
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", cfg)
    beating = asyncio.create_task(beat(pilot))
    try:
        await link.connect(timeout_s=2.0)
        await link.arm(timeout_s=2.0)  # the DENIED addressed to QGC came first
        assert pilot.armed
        cmd = pilot.of_type("COMMAND_LONG")[0]
        assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (
            cfg.source_system,
            cfg.source_component,
        )
    finally:
        beating.cancel()
        await link.close()
        pilot.transport.close()


@pytest.mark.parametrize("change", ["mode", "disarm"])
async def test_command_taken_stops_the_stream_at_once_and_is_never_taken_back(
    flying: tuple[TinyAutopilot, MavlinkLink], change: str
) -> None:
    pilot, link = flying
    await link.send_attitude(0.05, 0.0, 0.5)
    assert link.command_lost is None
    if change == "mode":  # a pilot or another station switched to hold
        pilot.custom_mode = _mode("AUTO.LOITER")
    else:
        pilot.armed = False
    n_cmds = len(pilot.of_type("COMMAND_LONG"))
    pilot.heartbeat()
    await _until(lambda: link.command_lost is not None)
    assert link.command_lost == ("mode AUTO.LOITER" if change == "mode" else "disarmed")
    with pytest.raises(CommandLostError, match="command lost"):
        await link.send_attitude(0.05, 0.0, 0.5)
    for hand_back in (link.hold, link.land, link.return_to_launch):  # refused, unsent
        with pytest.raises(CommandLostError, match="command lost"):
            await hand_back(timeout_s=1.0)
    await asyncio.sleep(0.1)  # datagrams already in flight
    n = len(pilot.of_type("SET_ATTITUDE_TARGET"))
    await asyncio.sleep(0.5)  # longer than the keep-alive's hold window
    assert len(pilot.of_type("SET_ATTITUDE_TARGET")) == n
    assert len(pilot.of_type("COMMAND_LONG")) == n_cmds  # no mode or arm command sent


async def test_our_own_hold_is_not_a_loss(flying: tuple[TinyAutopilot, MavlinkLink]) -> None:
    pilot, link = flying
    await link.hold(timeout_s=2.0)
    pilot.heartbeat()
    await asyncio.sleep(0.1)
    assert link.command_lost is None


@pytest.mark.parametrize(
    ("autopilot", "vehicle_type", "says"),
    [
        (mavlink2.MAV_AUTOPILOT_GENERIC, mavlink2.MAV_TYPE_HEXAROTOR,
         "GENERIC, not MAV_AUTOPILOT_PX4 or ARDUPILOTMEGA"),
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_FIXED_WING,
         "FIXED_WING is not ArduPilot Copter"),
    ],
)  # fmt: skip
async def test_an_unknown_autopilot_is_refused_before_any_command(
    autopilot: int, vehicle_type: int, says: str
) -> None:
    """Another firmware, or an ArduPilot that is no Copter (Plane numbers its modes
    differently): refused at connect, and nothing is ever sent to it."""
    pilot, port = await start_pilot(autopilot=autopilot, vehicle_type=vehicle_type)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", FAST)
    beating = asyncio.create_task(beat(pilot))
    try:
        with pytest.raises(LinkError, match=says):
            await link.connect(timeout_s=2.0)
        with pytest.raises(LinkError, match="neither armed nor commanded"):
            await link.arm(timeout_s=1.0)
        with pytest.raises(LinkError, match="neither armed nor commanded"):
            await link.send_attitude(0.0, 0.0, 0.5)
        assert not pilot.of_type("COMMAND_LONG") and not pilot.of_type("SET_ATTITUDE_TARGET")
    finally:
        beating.cancel()
        await link.close()


async def test_an_ardupilot_whose_gcs_failsafe_cannot_be_read_is_not_armed() -> None:
    """ArduCopter that answers no parameter request: its GCS failsafe is unknown, so
    ``connect`` fails naming it, and so do arming and attitude control if tried anyway;
    nothing is set or commanded."""
    pilot, port = await start_pilot(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=0)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", FAST)
    beating = asyncio.create_task(beat(pilot))
    try:
        with pytest.raises(FailsafeUncoveredError, match=r"could not be read.*FS_GCS_ENABLE"):
            await link.connect(timeout_s=1.0)
        assert link.conventions.name == "ardupilot"
        with pytest.raises(FailsafeUncoveredError, match="not taking command"):
            await link.arm(timeout_s=1.0)
        with pytest.raises(FailsafeUncoveredError, match="not taking command"):
            await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=1.0)
        asked = {m.param_id for m in pilot.of_type("PARAM_REQUEST_READ")}
        assert asked == {"FS_GCS_ENABLE"}  # the first read failed: nothing more was tried
        assert not pilot.of_type("PARAM_SET") and not pilot.of_type("COMMAND_LONG")
        assert not pilot.of_type("SET_ATTITUDE_TARGET")
    finally:
        beating.cancel()
        await link.close()
        pilot.transport.close()


async def test_an_ardupilot_that_cannot_read_thrust_as_thrust_is_not_armed() -> None:
    """ArduCopter that never confirms GUID_OPTIONS bit 3 (here: no parameter protocol; the
    GCS failsafe check waived): arming is refused with the reason, and no command or
    setpoint is sent."""
    pilot, port = await start_pilot(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=0)
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", RISK_ACCEPTED)
    beating = asyncio.create_task(beat(pilot))
    try:
        await link.connect(timeout_s=2.0)
        assert link.conventions.name == "ardupilot"
        with pytest.raises(LinkError, match=r"GUID_OPTIONS bit 3.*not flown.*no PARAM_VALUE"):
            await link.arm(timeout_s=1.0)
        with pytest.raises(LinkError, match="read the thrust as a climb rate"):
            await link.send_attitude(0.0, 0.0, 0.5)
        assert pilot.of_type("PARAM_REQUEST_READ")  # it asked
        assert not pilot.of_type("COMMAND_LONG") and not pilot.of_type("SET_ATTITUDE_TARGET")
    finally:
        beating.cancel()
        await link.close()
        pilot.transport.close()
