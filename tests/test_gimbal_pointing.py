"""The tracker's gimbal: the pointing sequence (with a fake manager) and the decoding.

The fake :class:`FakeGimbal` is a gimbal manager in memory: it answers discovery (or not),
reports who is in control, refuses what it is told to, and after an accepted PITCHYAW
yields attitude statuses every 0.1 vehicle s, slewing at ``rate_deg_s`` toward the pitch
(or stalling at ``stall_deg``). The clock runs 50x so the bounds are short in wall time.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from types import SimpleNamespace
from typing import Any

import pytest

from gcs_tracker.clock import ScaledClock
from gcs_tracker.errors import InputError, LinkError
from gcs_tracker.service.adapters.mavlink.gimbal import (
    decode_attitude_status,
    pitch_yaw_deg,
    quaternion_multiply,
)
from gcs_tracker.service.app.gimbal_pointing import release_gimbal, run_gimbal
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.gimbal_report import (
    GimbalAttitude,
    GimbalManagerInfo,
    GimbalPointingConfig,
    GimbalReport,
    GimbalState,
)

OURS = (245, 191)
SPEED = 50.0


class FakeGimbal:
    """ports.GimbalControl in memory (see module doc)."""

    def __init__(
        self,
        present: bool = True,
        primary: tuple[int, int] | None = (0, 0),
        refuse: str | None = None,
        rate_deg_s: float = 60.0,
        stall_deg: float | None = None,
    ) -> None:
        self.present = present
        self.primary = primary
        self.refuse = refuse  # "take" or "point"
        self.rate_deg_s = rate_deg_s
        self.stall_deg = stall_deg
        self.calls: list[str] = []
        self.pitch_deg = 0.0
        self.goal_deg: float | None = None
        self.t_s = 5.0
        self.take_over_at_s: float | None = None

    @property
    def ours(self) -> tuple[int, int]:
        return OURS

    async def discover(self, timeout_s: float) -> GimbalManagerInfo | None:
        self.calls.append("discover")
        if not self.present:
            await asyncio.sleep(timeout_s)
            return None
        return GimbalManagerInfo(1, -90.0, 30.0)

    def primary_control(self) -> tuple[int, int] | None:
        return self.primary

    async def take_control(self, timeout_s: float) -> None:
        self.calls.append("take")
        if self.refuse == "take":
            raise LinkError("gimbal: take primary control: refused, MAV_RESULT_DENIED")
        self.primary = OURS

    async def point(self, pitch_deg: float, yaw_deg: float, timeout_s: float) -> float:
        self.calls.append(f"point {pitch_deg:g} {yaw_deg:g}")
        if self.refuse == "point" or self.primary != OURS:
            raise LinkError("gimbal: pitch -90 deg: refused, MAV_RESULT_DENIED")
        self.goal_deg = pitch_deg
        return 0.004

    async def release(self, timeout_s: float) -> None:
        self.calls.append("release")
        self.primary = (0, 0)

    def attitude(self) -> GimbalAttitude:
        return GimbalAttitude(self.t_s, self.pitch_deg, 0.0)

    async def next_attitude(self, timeout_s: float) -> GimbalAttitude:
        await asyncio.sleep(0.1 / SPEED)
        self.t_s += 0.1
        if self.goal_deg is not None:
            goal = self.goal_deg if self.stall_deg is None else self.stall_deg
            step = self.rate_deg_s * 0.1
            self.pitch_deg += max(min(goal - self.pitch_deg, step), -step)
        if self.take_over_at_s is not None and self.t_s >= self.take_over_at_s:
            self.primary = (1, 1)
        return self.attitude()


def _state() -> tuple[ServiceState, ScaledClock]:
    clock = ScaledClock(speed=SPEED, anchor_s=time.time())
    state = ServiceState(ServiceConfig(), clock.now_s)
    state.link_up.set()
    return state, clock


async def _point(
    fake: FakeGimbal, config: GimbalPointingConfig | None = None, until: GimbalState | None = None,
    wall_s: float = 2.0,
) -> tuple[GimbalReport, ServiceState]:  # fmt: skip
    """Run the task until the report reaches ``until`` (or the task ends, or ``wall_s``)."""
    state, clock = _state()
    report = GimbalReport()
    task = asyncio.create_task(
        run_gimbal(state, fake, config or GimbalPointingConfig(), report, clock)
    )
    deadline = time.monotonic() + wall_s
    while not task.done() and time.monotonic() < deadline:
        if until is not None and report.state is until:
            break
        await asyncio.sleep(0.002)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    return report, state


async def test_takes_control_commands_nadir_and_reports_the_slew() -> None:
    fake = FakeGimbal(rate_deg_s=45.0)
    report, state = await _point(fake, until=GimbalState.AT_NADIR)
    assert fake.calls == ["discover", "take", "point -90 0"]  # control first, then the angle
    assert report.history == ["discovering", "commanding", "slewing", "at_nadir"]
    assert report.ack_wall_s == 0.004
    assert report.nadir_after_s == pytest.approx(2.0, abs=0.1 + 1e-9)  # 90 deg at 45 deg/s
    assert report.pitch_deg is not None and abs(report.pitch_deg + 90.0) <= 2.0
    assert state.exit_reason is None
    status = report.to_status()
    assert status["state"] == "at_nadir" and status["ack_ms"] == 4.0


async def test_no_gimbal_manager_is_reported_and_not_fatal(caplog: Any) -> None:
    caplog.set_level(logging.WARNING)
    report, state = await _point(FakeGimbal(present=False))
    assert report.state is GimbalState.ABSENT and "no gimbal manager" in report.detail
    assert state.exit_reason is None
    assert "nadir assumed, not known" in caplog.text


async def test_no_gimbal_manager_stops_the_service_when_required() -> None:
    report, state = await _point(FakeGimbal(present=False), GimbalPointingConfig(control="require"))
    assert report.state is GimbalState.ABSENT
    assert state.exit_reason is ExitReason.HANDSHAKE_FAILED


async def test_a_gimbal_held_by_someone_else_is_left_alone() -> None:
    fake = FakeGimbal(primary=(255, 190))
    report, state = await _point(fake)
    assert state.exit_reason is None
    assert report.state is GimbalState.HELD_BY_OTHER and "255/190" in report.detail
    assert fake.calls == ["discover"]  # neither taken nor commanded
    await release_gimbal(fake, report, _state()[1], 1.0)
    assert fake.calls == ["discover"]


@pytest.mark.parametrize("step", ["take", "point"])
async def test_a_refusal_is_reported_and_the_flight_goes_on(step: str) -> None:
    report, state = await _point(FakeGimbal(refuse=step))
    assert report.state is GimbalState.REFUSED and "MAV_RESULT_DENIED" in report.detail
    assert state.exit_reason is None


async def test_a_gimbal_that_never_gets_there_is_reported_and_watched_on(caplog: Any) -> None:
    caplog.set_level(logging.WARNING)
    fake = FakeGimbal(stall_deg=-40.0)
    config = GimbalPointingConfig(nadir_timeout_s=3.0)
    report, state = await _point(fake, config, until=GimbalState.NOT_AT_NADIR)
    assert report.state is GimbalState.NOT_AT_NADIR
    assert "after 3 s (pitch -40.0 deg)" in report.detail
    assert 3.0 - 1e-6 <= fake.t_s - 5.0 <= 3.0 + 0.3  # not before the bound (vehicle time)
    assert state.exit_reason is None  # flies on, reported
    assert "not where the model assumes" in caplog.text


async def test_not_declared_late_when_it_is_there_in_time() -> None:
    """At 60 deg/s the slew takes 1.5 s: a 2 s bound must not report it missing."""
    report, _ = await _point(FakeGimbal(rate_deg_s=60.0), GimbalPointingConfig(nadir_timeout_s=2.0),
                             until=GimbalState.AT_NADIR)  # fmt: skip
    assert "not_at_nadir" not in report.history


async def test_a_takeover_is_not_fought_and_not_released() -> None:
    fake = FakeGimbal(rate_deg_s=90.0)
    fake.take_over_at_s = 7.0
    report, _ = await _point(fake, until=GimbalState.TAKEN_OVER)
    assert report.state is GimbalState.TAKEN_OVER and "1/1" in report.detail
    assert fake.calls.count("point -90 0") == 1  # commanded once, never again
    await release_gimbal(fake, report, _state()[1], 1.0)
    assert "release" not in fake.calls


async def test_no_release_when_someone_took_it_just_before_the_end() -> None:
    fake = FakeGimbal()
    report, _ = await _point(fake, until=GimbalState.AT_NADIR)
    fake.primary = (255, 190)  # taken after the last status the task saw
    await release_gimbal(fake, report, _state()[1], 1.0)
    assert "release" not in fake.calls and report.state is GimbalState.AT_NADIR


async def test_control_is_released_at_the_end() -> None:
    fake = FakeGimbal()
    report, _ = await _point(fake, until=GimbalState.AT_NADIR)
    await release_gimbal(fake, report, _state()[1], 1.0)
    assert fake.calls[-1] == "release" and report.state is GimbalState.RELEASED


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="command, require or off"):
        GimbalPointingConfig(control="maybe")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="nadir_timeout_s"):
        GimbalPointingConfig(nadir_timeout_s=0.0)


# ---------------------------------------------------------------- decoding
def _q(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    r, p, y = (math.radians(v) / 2 for v in (roll_deg, pitch_deg, yaw_deg))
    return (
        math.cos(r) * math.cos(p) * math.cos(y) + math.sin(r) * math.sin(p) * math.sin(y),
        math.sin(r) * math.cos(p) * math.cos(y) - math.cos(r) * math.sin(p) * math.sin(y),
        math.cos(r) * math.sin(p) * math.cos(y) + math.sin(r) * math.cos(p) * math.sin(y),
        math.cos(r) * math.cos(p) * math.sin(y) - math.sin(r) * math.sin(p) * math.cos(y),
    )


def _status(q: Any, flags: int, delta_yaw: float = math.nan) -> Any:
    return SimpleNamespace(q=list(q), flags=flags, delta_yaw=delta_yaw, time_boot_ms=1500)


def test_vehicle_frame_status_is_turned_to_north_by_the_heading() -> None:
    att = decode_attitude_status(_status(_q(0, -30, 10), 4 | 8 | 32, math.radians(25.0)), None)
    assert att.t_s == 1.5
    assert att.pitch_deg == pytest.approx(-30.0)
    assert att.yaw_deg == pytest.approx(35.0)  # 10 from the heading + a 25 deg heading
    # without delta_yaw the vehicle's own yaw (ATTITUDE) is used
    att = decode_attitude_status(_status(_q(0, -30, 10), 32), math.radians(-5.0))
    assert att.yaw_deg == pytest.approx(5.0)
    assert decode_attitude_status(_status(_q(0, -30, 10), 32), None).q_earth is None


def test_earth_frame_and_the_legacy_yaw_lock_rule() -> None:
    earth = decode_attitude_status(_status(_q(0, -30, 10), 64, math.radians(25.0)), None)
    assert earth.yaw_deg == pytest.approx(10.0)  # already from north: delta_yaw not added
    legacy = decode_attitude_status(_status(_q(0, -30, 10), 16, math.radians(25.0)), 0.3)
    assert legacy.yaw_deg == pytest.approx(10.0)  # YAW_LOCK alone: earth frame
    legacy_v = decode_attitude_status(_status(_q(0, -30, 10), 0), math.radians(20.0))
    assert legacy_v.yaw_deg == pytest.approx(30.0)  # neither: vehicle frame


def test_pitch_at_nadir_is_exact_from_a_float32_quaternion() -> None:
    import numpy as np

    q32 = tuple(float(v) for v in np.asarray(_q(0, -90, 0), dtype=np.float32))
    assert pitch_yaw_deg(q32)[0] == pytest.approx(-90.0, abs=1e-4)


def test_a_bad_quaternion_is_refused() -> None:
    for q in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0, 0, 0], [2.0, 0, 0, 0]):
        with pytest.raises(InputError, match="not a rotation"):
            decode_attitude_status(_status(q, 32), 0.0)


def test_quaternion_product_composes_yaws() -> None:
    q = quaternion_multiply(_q(0, 0, 30), _q(0, -45, 15))
    assert pitch_yaw_deg(q) == pytest.approx((-45.0, 45.0))
