"""Below ``return_below_battery_share`` the tracker hands the vehicle back with RTL.

Over the in-memory vehicle of test_app (the exit path, the event, the switches that turn
it off), and against the real ``sim-vehicle`` subprocess with a nearly flat battery on
both backends, as PX4 and as ArduCopter: the service reports the battery in its status,
stops with BATTERY_LOW while tracking, and the vehicle is left in the firmware's return
mode (AUTO.RTL; ArduCopter RTL).
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import time
from typing import Any

import numpy as np
import pytest
from lead_fix import LeadFixSource
from sim_vehicle_process import PERSONALITIES, SimPersonality, sim_vehicle
from test_app import HOME, ScriptedVehicle, _run, _service

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.params import TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.errors import CommandLostError
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.app.vehicle import leave_vehicle_safe
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.service_event import ServiceEventKind
from gcs_tracker.service.ports import MODE_HOLD, MODE_RTL, VehicleTelemetry


@dataclasses.dataclass
class DrainingVehicle(ScriptedVehicle):
    """Reports a battery that loses ``drain_per_s`` of its charge per scaled second of
    telemetry; ``return_to_launch`` switches to AUTO.RTL."""

    battery: float = 0.3
    drain_per_s: float = 0.02

    def _snapshot(self) -> VehicleTelemetry:
        if self.streaming and self.drain_per_s:  # drains while flown (a snapshot: 0.05 s)
            self.battery = max(0.0, self.battery - 0.05 * self.drain_per_s)
        return dataclasses.replace(super()._snapshot(), battery_remaining_frac=self.battery)

    async def return_to_launch(self, timeout_s: float = 5.0) -> None:
        self.mode = MODE_RTL
        self.events.append(("mode", MODE_RTL))


async def test_a_low_battery_stops_tracking_and_returns() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = DrainingVehicle(clock, battery=0.27, drain_per_s=0.01)
    svc, _, sink, source = _service(
        veh, clock, max_duration_s=30.0, return_below_battery_share=0.25
    )
    assert await _run(svc, source, []) is ExitReason.BATTERY_LOW
    assert int(ExitReason.BATTERY_LOW) == 11
    assert veh.events[-1] == ("mode", MODE_RTL)  # handed back with a return, not a hold
    assert ("mode", MODE_HOLD) not in veh.events
    assert veh.battery < 0.25
    shares = [d["battery_remaining_share"] for d in sink.docs]
    assert shares and shares[0] > 0.25 and all(0.0 < s <= 0.27 for s in shares)
    stopped = [e for e in sink.events if e.kind is ServiceEventKind.TRACKING_STOPPED]
    assert stopped[-1].reason == "BATTERY_LOW" and stopped[-1].details["on_exit"] == "rtl"


@dataclasses.dataclass
class LostAtTheReturn(DrainingVehicle):
    """A link that saw a pilot take command (POSCTL) after the BATTERY_LOW stop was
    requested: its return is refused unsent, as MavlinkLink's and MavsdkLink's are."""

    async def return_to_launch(self, timeout_s: float = 5.0) -> None:
        self.events.append(("refused", "rtl"))
        raise CommandLostError("mode POSCTL")


async def test_a_loss_the_link_saw_after_the_stop_is_no_failed_return(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = LostAtTheReturn(clock, battery=0.26, drain_per_s=0.02)
    svc, _, _, source = _service(veh, clock, max_duration_s=30.0, return_below_battery_share=0.25)
    assert await _run(svc, source, []) is ExitReason.BATTERY_LOW
    assert veh.events[-1] == ("refused", "rtl")  # and no hold or land after it
    messages = [r.getMessage() for r in caplog.records]
    assert "command lost: mode POSCTL: not commanding rtl" in messages
    assert not [m for m in messages if m.startswith("could not")]


@dataclasses.dataclass
class SwallowingVehicle(DrainingVehicle):
    """A link whose send_attitude loses the first cancel that arrives while it waits, as
    Python 3.11's ``asyncio.wait_for`` did in the MAVSDK link."""

    swallowed: int = 0

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        try:
            await asyncio.sleep(0.02)
        except asyncio.CancelledError:
            if self.swallowed:
                raise
            self.swallowed += 1
        await super().send_attitude(roll_rad, pitch_rad, thrust01)


async def test_a_link_that_loses_the_stop_cancel_still_returns_at_once() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = SwallowingVehicle(clock, battery=0.26, drain_per_s=0.02)
    svc, _, _, source = _service(veh, clock, max_duration_s=30.0, return_below_battery_share=0.25)
    assert await _run(svc, source, []) is ExitReason.BATTERY_LOW
    assert veh.events[-1] == ("mode", MODE_RTL)
    assert veh.battery > 0.24  # returned at the threshold, not flown on
    assert veh.swallowed == 1  # the stop's cancel was lost once, and raised again


async def test_after_a_loss_seen_once_the_stop_was_requested_nothing_is_commanded() -> None:
    """BATTERY_LOW came first (its exit reason stands), then the telemetry showed a
    pilot's POSCTL before the group ended: no return, no hold, no land."""
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = DrainingVehicle(clock)
    state = ServiceState(ServiceConfig(return_below_battery_share=0.25))
    state.airborne = state.tracking = True
    state.request_stop(ExitReason.BATTERY_LOW)
    state.lose_command("mode POSCTL")
    await leave_vehicle_safe(state, veh, clock)  # type: ignore[arg-type]
    assert state.exit_reason is ExitReason.BATTERY_LOW and state.command_lost == "mode POSCTL"
    assert not veh.events  # nothing commanded


@pytest.mark.parametrize(
    ("share", "battery"),
    [(0.0, 0.1), (0.25, math.nan)],  # turned off / not reported: never stops for it
)
async def test_no_return_when_off_or_not_reported(share: float, battery: float) -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = DrainingVehicle(clock, battery=battery, drain_per_s=0.0)
    svc, _, _, source = _service(veh, clock, max_duration_s=2.0, return_below_battery_share=share)
    assert await _run(svc, source, []) is ExitReason.STOPPED
    assert veh.events[-1] == ("mode", MODE_HOLD)


# ------------------------------------------------------------ against sim-vehicle

SPEED = 2.0


async def _fly_until_battery_low(link: Any, sink: MemoryStatusSink) -> tuple[ExitReason, Any]:
    config = ServiceConfig(
        start_alt_m=12.0,
        origin_mode="fixed",
        origin=HOME,
        max_duration_s=120.0,
        return_below_battery_share=0.25,
        status_rate_hz=2.0,
    )
    clock = ScaledClock(speed=SPEED, anchor_s=time.time())
    source = LeadFixSource(clock, HOME)  # the tracker takes off at its first admitted fix
    svc = TrackerService(
        Tracker(TrackerParams(), np.random.default_rng(0)),
        link,
        source,
        FixGate(GateConfig(allow=("*",))),
        sink,
        config,
        clock,
    )
    source.admitted = svc.state.fix_admitted.is_set
    reason = await asyncio.wait_for(svc.run(), timeout=240.0)
    await link.next_telemetry(5.0)
    return reason, link.latest_telemetry()


# 3 Ah at ~30 A: about 0.28 % per simulated second; from 27.5 % it crosses 25 % some 9 s
# after the climb, well before PX4's own low (15 %) and critical (7 %) levels
SIM_BATTERY = ("--battery-mah", "3000", "--battery-share", "0.275")


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("sim", PERSONALITIES, ids=lambda p: p.name)
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_sim_vehicle_battery_low_hands_back_with_rtl(
    backend: str, sim: SimPersonality, caplog: pytest.LogCaptureFixture
) -> None:
    sink = MemoryStatusSink()
    async with sim_vehicle(SPEED, *SIM_BATTERY, *sim.args) as port:
        if backend == "mavsdk":
            try:
                from gcs_tracker.service.adapters.mavsdk.link import MavsdkLink, MavsdkLinkConfig
            except ImportError as exc:
                pytest.skip(f"mavsdk unavailable: {exc!r}")
            link: Any = MavsdkLink(f"udpout:127.0.0.1:{port}", MavsdkLinkConfig(speed=SPEED))
        else:
            link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        async with link:
            reason, snap = await _fly_until_battery_low(link, sink)
    assert reason is ExitReason.BATTERY_LOW
    assert snap.mode == sim.rtl_mode and snap.armed  # the autopilot is flying it home
    # ... and the link saw the return confirmed in that mode (no failed hand-back)
    assert not [r for r in caplog.records if r.getMessage().startswith("could not rtl")]
    tracked = [d for d in sink.docs if d["tracking"]]
    assert tracked, "the battery ran low before tracking began"
    shares = [d["battery_remaining_share"] for d in sink.docs if d["battery_remaining_share"]]
    assert shares[0] <= 0.275 and min(shares) >= 0.24  # left above the threshold, barely
    assert all(a >= b for a, b in itertools.pairwise(shares))  # only drains
