"""ArduCopter's GCS failsafe check against the real sim-vehicle (``--autopilot ardupilot``)
over UDP, both backends: with ArduCopter's own parameters (FS_GCS_ENABLE 0, SYSID_MYGCS
255) the links refuse to take command, arm nothing, set nothing (counted at the vehicle)
and say why, and the whole service exits HANDSHAKE_FAILED; with FS_GCS_ENABLE 5 and
SYSID_MYGCS the tracker's system id they fly; with ``allow_without_gcs_failsafe`` they fly
an uncovered vehicle with a warning; PX4 is flown without a parameter read."""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import pytest
from lead_fix import LeadFixSource
from sim_vehicle_process import ARDUPILOT_DEFAULTS, ARDUPILOT_SIM, sim_vehicle
from test_sim_vehicle_authority import HOME, HoverTracker

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import FailsafeUncoveredError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.gcs_failsafe import GcsFailsafePolicy

pytestmark = pytest.mark.integration

SPEED = 10.0
BACKENDS = ("pymavlink", "mavsdk")
ACCEPT_RISK = GcsFailsafePolicy(accept_risk=True)


def _link(port: int, backend: str, sysid: int = 1, policy: GcsFailsafePolicy | None = None) -> Any:
    address = f"udpout:127.0.0.1:{port}"
    policy = policy or GcsFailsafePolicy()
    if backend == "mavsdk":
        mavsdk_link = pytest.importorskip("gcs_tracker.service.adapters.mavsdk.link")
        config = mavsdk_link.MavsdkLinkConfig(speed=SPEED, source_system=sysid, gcs_failsafe=policy)
        return mavsdk_link.MavsdkLink(address, config)
    return MavlinkLink(address, MavlinkLinkConfig(speed=SPEED, source_system=sysid,
                                                  gcs_failsafe=policy))  # fmt: skip


async def _fly(link: Any) -> None:
    """Arm, take off, attitude control, a second of setpoints: tracking in GUIDED."""
    await link.connect(timeout_s=10.0)
    await link.next_telemetry(5.0)
    await link.arm(timeout_s=8.0)
    await link.takeoff(8.0, timeout_s=30.0)
    await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=5.0)
    t0_s = (await link.next_telemetry(2.0)).t_s
    while (snap := await link.next_telemetry(2.0)).t_s < t0_s + 1.0:
        await link.send_attitude(0.05, 0.0, 0.5)
    assert snap.mode == "GUIDED" and snap.armed and snap.height_m > 6.0, snap
    assert link.command_lost is None


@pytest.mark.parametrize("backend", BACKENDS)
async def test_arducopter_defaults_are_refused_before_anything_is_commanded(backend: str) -> None:
    """(a) FS_GCS_ENABLE 0: ``connect`` fails with the reason, and arming and attitude
    control tried anyway are refused; the vehicle stays disarmed, receives no PARAM_SET
    (GUID_OPTIONS untouched), no arming command and no setpoint."""
    counters: dict[str, int] = {}
    vehicle = sim_vehicle(SPEED, *ARDUPILOT_DEFAULTS, counters=counters)
    async with vehicle as port, _link(port, backend) as link:
        with pytest.raises(FailsafeUncoveredError) as caught:
            await link.connect(timeout_s=10.0)
        assert caught.value.reason == "FS_GCS_ENABLE = 0: the GCS failsafe is off"
        assert "not taking command" in str(caught.value)
        assert "SYSID_MYGCS = 1" in str(caught.value)  # what to set, for system 1
        with pytest.raises(FailsafeUncoveredError):
            await link.arm(timeout_s=8.0)
        with pytest.raises(FailsafeUncoveredError):
            await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=8.0)
        assert not (await link.next_telemetry(2.0)).armed
    assert "param_set" not in counters, counters
    assert not any(k.startswith("cmd_400_") for k in counters), counters  # no arming
    assert counters.get("rx_setpoints", 0) == 0, counters


@pytest.mark.parametrize("backend", BACKENDS)
async def test_a_failsafe_watching_another_ground_station_is_refused(backend: str) -> None:
    """FS_GCS_ENABLE 5 but SYSID_MYGCS 255 (QGroundControl's): refused, naming it; the
    same vehicle is flown once the operator declares that system 255 stops with the
    tracker (``mavlink.gcs_failsafe_sysid``)."""
    params = ("--param", "FS_GCS_ENABLE=5", "--param", "FS_GCS_TIMEOUT=30")
    async with sim_vehicle(SPEED, *ARDUPILOT_DEFAULTS, *params) as port:
        async with _link(port, backend) as link:
            with pytest.raises(FailsafeUncoveredError, match=r"SYSID_MYGCS = 255: .* id 1"):
                await link.connect(timeout_s=10.0)
            assert not (await link.next_telemetry(2.0)).armed
        async with _link(port, backend, policy=GcsFailsafePolicy(covering_sysid=255)) as link:
            await _fly(link)


@pytest.mark.parametrize("backend", BACKENDS)
async def test_a_failsafe_watching_the_tracker_is_flown(
    backend: str, caplog: pytest.LogCaptureFixture
) -> None:
    """(b) FS_GCS_ENABLE 5, SYSID_MYGCS the tracker's system id (7 here, not the default
    1): tracked in GUIDED, with the failsafe logged."""
    caplog.set_level(logging.INFO)
    params = ("--param", "FS_GCS_ENABLE=5", "--param", "SYSID_MYGCS=7",
              "--param", "FS_GCS_TIMEOUT=30")  # fmt: skip
    vehicle = sim_vehicle(SPEED, *ARDUPILOT_DEFAULTS, *params)
    async with vehicle as port, _link(port, backend, sysid=7) as link:
        await _fly(link)
    assert any("GCS failsafe Land" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("backend", BACKENDS)
async def test_the_opt_out_flies_an_uncovered_vehicle_with_a_warning(
    backend: str, caplog: pytest.LogCaptureFixture
) -> None:
    """(c) ArduCopter's defaults and ``allow_without_gcs_failsafe``: tracked, warned."""
    caplog.set_level(logging.WARNING)
    vehicle = sim_vehicle(SPEED, *ARDUPILOT_DEFAULTS)
    async with vehicle as port, _link(port, backend, policy=ACCEPT_RISK) as link:
        await _fly(link)
    warned = [r for r in caplog.records if "allow_without_gcs_failsafe" in r.getMessage()]
    assert warned and warned[0].levelno == logging.WARNING


class _Sink:
    def __init__(self) -> None:
        self.events: list[Any] = []

    async def publish(self, status: dict[str, Any]) -> None:
        pass

    async def publish_event(self, event: object) -> None:
        self.events.append(event)


async def test_the_service_exits_handshake_failed_and_arms_nothing(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The whole service against ArduCopter's defaults: the link refuses at ``connect``,
    the service stops with HANDSHAKE_FAILED (exit code 3) having logged the reason, and
    the vehicle never armed; the same with the failsafe set tracks."""
    anchor = time.time()
    clock = ScaledClock(speed=SPEED, anchor_s=anchor)
    counters: dict[str, int] = {}
    config = ServiceConfig(start_alt_m=10.0, max_duration_s=3.0, command_timeout_s=8.0)
    caplog.set_level(logging.ERROR)

    def service(port: int, sink: _Sink) -> TrackerService:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        source = LeadFixSource(clock, HOME)
        gate = FixGate(GateConfig(allow=("lead",)))
        svc = TrackerService(HoverTracker(), link, source, gate, sink, config, clock)
        source.admitted = svc.state.fix_admitted.is_set
        return svc

    extra = ("--clock-anchor", str(anchor))
    async with sim_vehicle(SPEED, *extra, *ARDUPILOT_DEFAULTS, counters=counters) as port:
        svc = service(port, _Sink())
        try:
            reason = await asyncio.wait_for(svc.run(), 60.0)
        finally:
            await svc.link.close()
    assert reason is ExitReason.HANDSHAKE_FAILED and int(reason) == 3
    assert svc.state.airborne is False
    failed = [r.getMessage() for r in caplog.records if "handshake failed" in r.getMessage()]
    assert failed and "FS_GCS_ENABLE = 0" in failed[0], failed
    assert not any(k.startswith("cmd_400_") for k in counters) and "param_set" not in counters

    async with sim_vehicle(SPEED, *extra, *ARDUPILOT_SIM.args) as port:
        svc = service(port, _Sink())
        try:
            reason = await asyncio.wait_for(svc.run(), 90.0)
        finally:
            await svc.link.close()
    assert reason is ExitReason.STOPPED and svc.state.airborne


async def test_px4_is_flown_without_reading_a_parameter() -> None:
    """PX4's offboard-loss failsafe covers the tracker: no PARAM_REQUEST_READ at all."""
    counters: dict[str, int] = {}
    async with sim_vehicle(SPEED, counters=counters) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        async with link:
            await link.connect(timeout_s=10.0)
            await link.next_telemetry(5.0)
            await link.arm(timeout_s=5.0)
            await link.takeoff(8.0, timeout_s=30.0)
            await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=5.0)
            assert link.latest_telemetry().mode == "OFFBOARD"
    assert counters.get("cmd_400_accepted", 0) >= 1
    assert not any("param" in k for k in counters), counters
