"""The tracker points sim-vehicle's gimbal at nadir over real UDP (gimbal protocol v2).

The real ``python -m sim_vehicle`` (``--gimbal-rate-deg-s 45``, 4x) and the pymavlink link
with its :class:`MavlinkGimbal`, driven by the service's own ``run_gimbal`` task:

* the PITCHYAW is acknowledged, and the gimbal reaches nadir *no faster* than 45 deg/s
  allows and no later than the slew plus two status periods, both read from the streamed
  GIMBAL_DEVICE_ATTITUDE_STATUS's own time (``time_boot_ms``), not the host's clock;
* a second ground station (another system id) that did not take primary control is
  refused (COMMAND_ACK DENIED, with the manager's reason), and the gimbal does not move;
* releasing control at the end leaves nobody in control (GIMBAL_MANAGER_STATUS);
* a vehicle without a gimbal (``--no-gimbal``) is reported ``absent``, not fatal.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from typing import Any

import pytest
from sim_vehicle_process import sim_vehicle

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.app.gimbal_pointing import release_gimbal, run_gimbal
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.gimbal_report import (
    GimbalPointingConfig,
    GimbalReport,
    GimbalState,
)

pytestmark = pytest.mark.integration

SPEED = 4.0
RATE_DEG_S = 45.0
STATUS_PERIOD_S = 0.1  # sim-vehicle's GIMBAL_DEVICE_ATTITUDE_STATUS, vehicle s


def _link(port: int, sysid: int, backend: str = "pymavlink") -> Any:
    if backend == "mavsdk":
        mavsdk_link = pytest.importorskip("gcs_tracker.service.adapters.mavsdk.link")
        mcfg = mavsdk_link.MavsdkLinkConfig(speed=SPEED, source_system=sysid)
        return mavsdk_link.MavsdkLink(f"udpout:127.0.0.1:{port}", mcfg)
    cfg = MavlinkLinkConfig(source_system=sysid, speed=SPEED, command_attempt_s=0.5)
    return MavlinkLink(f"udpout:127.0.0.1:{port}", cfg)


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_the_gimbal_is_commanded_to_nadir_within_its_rate_limit(backend: str) -> None:
    args = ("--gimbal-rate-deg-s", str(RATE_DEG_S))
    async with sim_vehicle(SPEED, *args) as port:
        link, stranger = _link(port, 1, backend), _link(port, 77)
        async with link, stranger:
            await link.connect(timeout_s=10.0)
            await stranger.connect(timeout_s=10.0)
            clock = ScaledClock(speed=SPEED, anchor_s=time.time())
            state = ServiceState(ServiceConfig(), clock.now_s)
            state.link_up.set()
            report = GimbalReport()
            seen: list[tuple[float, float]] = []  # (vehicle s, pitch deg) of every status

            async def record() -> None:
                while True:
                    att = await link.gimbal.next_attitude(10.0)
                    seen.append((att.t_s, att.pitch_deg))

            recorder = asyncio.create_task(record())
            task = asyncio.create_task(
                run_gimbal(state, link.gimbal, GimbalPointingConfig(), report, clock)
            )
            async with asyncio.timeout(30.0):
                while report.state is not GimbalState.AT_NADIR:
                    assert not task.done(), report
                    await asyncio.sleep(0.01)
            # a stranger's PITCHYAW while we hold primary control: refused, nothing moves
            await stranger.gimbal.discover(5.0)
            with pytest.raises(LinkError, match="MAV_RESULT_DENIED"):
                await stranger.gimbal.point(0.0, 0.0, 5.0)
            # the manager's reason follows the ACK as a STATUSTEXT (its own datagram)
            async with asyncio.timeout(10.0):
                while "77/191 not in control" not in str(stranger._state.status_text):
                    await asyncio.sleep(0.01)
            n = len(seen)
            async with asyncio.timeout(10.0):
                while len(seen) < n + 5:
                    await asyncio.sleep(0.01)
            assert all(abs(p + 90.0) < 0.5 for _, p in seen[n:]), seen[n:]
            task.cancel()
            recorder.cancel()
            await asyncio.gather(task, recorder, return_exceptions=True)
            await release_gimbal(link.gimbal, report, clock, 5.0)
            async with asyncio.timeout(10.0):
                while link.gimbal.primary_control() != (0, 0):
                    await asyncio.sleep(0.01)
    assert report.state is GimbalState.RELEASED
    assert report.history[:4] == ["discovering", "commanding", "slewing", "at_nadir"]
    assert report.ack_wall_s is not None and report.ack_wall_s < 5.0
    slew_s = 90.0 / RATE_DEG_S
    assert report.nadir_after_s is not None
    # no faster than the limit: the reported time, and every step between two statuses
    assert slew_s - STATUS_PERIOD_S - 2.0 / RATE_DEG_S <= report.nadir_after_s
    assert report.nadir_after_s <= slew_s + 2 * STATUS_PERIOD_S
    steps = [(p1 - p0) / (t1 - t0) for (t0, p0), (t1, p1) in itertools.pairwise(seen) if t1 > t0]
    assert steps and min(steps) >= -RATE_DEG_S - 0.5, min(steps)
    print(
        f"gimbal ({backend}): ACK after {report.ack_wall_s * 1e3:.1f} ms wall; at nadir "
        f"{report.nadir_after_s:.2f} s (vehicle) after the ACK; 90 deg at "
        f"{RATE_DEG_S:g} deg/s takes {slew_s:.2f} s"
    )


async def test_a_vehicle_without_a_gimbal_is_reported_not_fatal() -> None:
    async with sim_vehicle(SPEED, "--no-gimbal") as port:
        link = _link(port, 1)
        async with link:
            await link.connect(timeout_s=10.0)
            clock = ScaledClock(speed=SPEED, anchor_s=time.time())
            state = ServiceState(ServiceConfig(), clock.now_s)
            state.link_up.set()
            report = GimbalReport()
            cfg = GimbalPointingConfig(discovery_timeout_s=2.0)
            async with asyncio.timeout(20.0):
                await run_gimbal(state, link.gimbal, cfg, report, clock)
    assert report.state is GimbalState.ABSENT and state.exit_reason is None
    assert math.isclose(cfg.discovery_timeout_s, 2.0)
