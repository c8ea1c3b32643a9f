"""The service when command is taken from it (pilot, other station, failsafe), against the
scripted vehicle of ``test_app.py``: tracking ends at once, nothing more is sent, the
service exits COMMAND_LOST and commands no hold or land. The same against the real
sim-vehicle over UDP is in ``test_sim_vehicle_authority.py``."""

from __future__ import annotations

import asyncio
import time
from typing import ClassVar

import pytest
from test_app import ScriptedVehicle, _run, _service

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import CommandLostError
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.status_schema import StatusMessage


class TakenVehicle(ScriptedVehicle):
    """Taken over after ``take_after_setpoints`` setpoints; refuses setpoints after that
    if ``link_knows`` (as MavlinkLink does), else only its telemetry shows it."""

    take_after_setpoints = 10
    change = "mode"
    link_knows = False
    noticed: ClassVar[list[bool]] = []  # per setpoint sent: had the service noticed already?
    service: TrackerService | None = None

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        if self.link_knows and len(self.setpoints) >= self.take_after_setpoints:
            raise CommandLostError("mode POSCTL")
        await super().send_attitude(roll_rad, pitch_rad, thrust01)
        assert self.service is not None
        self.noticed.append(self.service.state.tracking_reason is not None)
        if len(self.setpoints) == self.take_after_setpoints:
            self.events.append(("taken", None))
            if self.change == "mode":
                self.mode = "POSCTL"
            else:
                self.armed = False


@pytest.mark.parametrize(
    ("change", "link_knows"), [("mode", False), ("disarm", False), ("mode", True)]
)
async def test_command_lost_stops_tracking_and_commands_nothing(
    change: str, link_knows: bool
) -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = TakenVehicle(clock)
    veh.change, veh.link_knows, veh.noticed = change, link_knows, []
    svc, _, _, source = _service(veh, clock, max_duration_s=30.0)
    veh.service = svc
    reason = await _run(svc, source, [])
    assert reason is ExitReason.COMMAND_LOST and int(reason) == 8
    kinds = [e[0] for e in veh.events]
    taken = kinds.index("taken")
    # not one setpoint once the service noticed; it noticed within 0.5 scaled s (the
    # setpoints at 20 Hz between the change and the next telemetry sample); the link's
    # own check (link_knows) leaves none at all; and no hold or land afterwards
    after = kinds[taken + 1 :]
    assert not any(veh.noticed)
    assert after.count("setpoint") <= (0 if link_knows else 0.5 * 20), after
    assert "mode" not in after
    status = svc.status()
    assert status["tracking"] is False
    expected = "command lost: " + ("disarmed" if change == "disarm" else "mode POSCTL")
    assert status["tracking_reason"] == expected
    StatusMessage.model_validate(status)


async def test_a_clean_stop_still_holds() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, _, _, source = _service(veh, clock, max_duration_s=1.0)
    assert await _run(svc, source, []) is ExitReason.STOPPED
    assert veh.events[-1] == ("mode", "AUTO.LOITER")
    assert svc.status()["tracking_reason"] is None
    await asyncio.sleep(0)
