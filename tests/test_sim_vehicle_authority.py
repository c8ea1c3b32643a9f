"""Command authority and signing against the real sim-vehicle over UDP: a stranger (a
pymavlink station with another system id) takes command with SET_MODE or a forced
disarm; the tracker notices within 0.5 s on the scaled clock, stops streaming (counted
at the vehicle: the truth log's ``setpoints_rx``), exits COMMAND_LOST and commands
nothing. With signing on, the stranger's SET_MODE, disarm and setpoints are refused."""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from sim_vehicle_process import sim_vehicle
from test_sim_vehicle_peers import station

from gcs_tracker.clock import ScaledClock
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig

SPEED = 5.0
POSCTL = 3 << 16  # PX4 custom_mode main mode 3
FORCE_DISARM = 21196.0
KEY = bytes(range(32))


@dataclass(frozen=True)
class _Cmd:
    phi_rad: float = 0.0
    theta_rad: float = 0.0
    thrust: float = 0.0


@dataclass(frozen=True)
class _Out:
    command: _Cmd = _Cmd()
    plan: Any = None
    z_plan_m: float = float("nan")
    predicted_in_frame: float = float("nan")
    rejections: tuple[Any, ...] = ()


@dataclass
class HoverTracker:
    """The tracking core's interface, commanding level hover (no targets here)."""

    steps: list[float] = field(default_factory=list)

    def add_fix(self, *a: Any, **kw: Any) -> None: ...
    def mark_stale(self, target_id: str) -> None: ...
    def drop(self, target_id: str) -> None: ...

    def step(self, obs: Any) -> _Out:
        self.steps.append(time.perf_counter())
        return _Out()


class _Sink:
    async def publish(self, status: dict[str, Any]) -> None:
        pass


def _truth(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


async def _fly(port: int, clock: ScaledClock, key: bytes | None) -> tuple[TrackerService, Any]:
    cfg = MavlinkLinkConfig(speed=SPEED, signing_key=key)
    link = MavlinkLink(f"udp:127.0.0.1:{port}", cfg)
    config = ServiceConfig(start_alt_m=10.0, max_duration_s=40.0, command_timeout_s=5.0)
    svc = TrackerService(
        HoverTracker(), link, MemoryFixSource(), FixGate(GateConfig()), _Sink(), config, clock
    )
    run = asyncio.create_task(svc.run())
    async with asyncio.timeout(60.0):
        while not svc.tracking:
            assert not run.done(), run.result()
            await asyncio.sleep(0.01)
    await clock.sleep(2.0)  # tracking for a while
    return svc, run


@pytest.mark.parametrize("how", ["set_mode", "disarm"])
async def test_a_stranger_takes_command_and_the_tracker_stops_at_once(
    tmp_path: Path, how: str
) -> None:
    anchor = time.time()
    clock = ScaledClock(speed=SPEED, anchor_s=anchor)
    log = tmp_path / "truth.jsonl"
    extra = ("--log", str(log), "--log-rate", "50", "--clock-anchor", str(anchor))
    async with sim_vehicle(SPEED, *extra) as port:
        svc, run = await _fly(port, clock, None)
        stranger, beating = await station(port, 77)  # not us, not trusted by anyone
        try:
            if how == "set_mode":
                msg = stranger.mav.set_mode_encode(1, 1, POSCTL)
            else:
                msg = stranger.mav.command_long_encode(
                    1, 1, 400, 0, 0.0, FORCE_DISARM, 0, 0, 0, 0, 0
                )
            t_sent = clock.now_s()
            stranger.send(msg)
            async with asyncio.timeout(10.0):
                while svc.state.tracking_reason is None:
                    await asyncio.sleep(0.002)
            t_noticed = clock.now_s()
            reason = await asyncio.wait_for(run, 30.0)
            await clock.sleep(2.0)  # the vehicle logs on: any late setpoint would show
        finally:
            beating.cancel()
            stranger.transport.close()
    assert reason is ExitReason.COMMAND_LOST
    status = svc.status()
    assert status["tracking"] is False
    assert status["tracking_reason"] == (
        "command lost: mode POSCTL" if how == "set_mode" else "command lost: disarmed"
    )
    print(f"{how}: noticed {t_noticed - t_sent:.3f} scaled s after the stranger's command")
    assert t_noticed - t_sent <= 0.5
    rows = _truth(log)
    # counted at the vehicle: no setpoint arrived once the tracker had noticed (0.05
    # scaled s for datagrams already in flight on loopback)
    after = [r for r in rows if r["t_unix_s"] >= t_noticed + 0.05]
    assert len(after) > 50, len(after)
    assert after[0]["setpoints_rx"] == after[-1]["setpoints_rx"], (after[0], after[-1])
    before = [r for r in rows if r["t_unix_s"] <= t_sent]
    assert before[-1]["setpoints_rx"] > 100  # it was streaming before
    # nothing commanded by the tracker afterwards: the stranger's state stands
    if how == "set_mode":
        assert rows[-1]["mode"] == "POSCTL", rows[-1]
    else:
        assert rows[-1]["armed"] is False
