"""FakeLink: the in-memory vehicle the service's unit tests fly."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from gcs_tracker import frames
from gcs_tracker.errors import ConfigError, InputError, LinkError
from gcs_tracker.service.adapters.fake.link import (
    G_M_S2,
    FakeLink,
    FakeLinkFaults,
    FakeVehicleParams,
)
from gcs_tracker.service.ports import VehicleLink


def _protocol_members() -> set[str]:
    return {n for n in vars(VehicleLink) if not n.startswith("_") or n in ("__aenter__",)}


def test_fake_has_every_member_of_the_port() -> None:
    link: VehicleLink = FakeLink()  # mypy checks the structure; this checks at run time
    missing = {n for n in _protocol_members() if not callable(getattr(link, n, None))}
    assert not missing


async def _airborne(link: FakeLink, alt_m: float = 20.0) -> None:
    await link.connect()
    await link.arm()
    await link.takeoff(alt_m)


async def test_handshake_takes_off_and_switches_to_offboard() -> None:
    link = FakeLink()
    await _airborne(link, 20.0)
    snap = link.latest_telemetry()
    assert snap is not None and snap.height_m >= 19.0 and snap.armed
    await link.start_attitude_control()
    assert link.mode == "OFFBOARD"
    assert link.counters().commands_sent == 3 and link.counters().setpoints_sent == 1
    assert snap.home is not None
    # lat/lon are the local position seen from home: 0 m east/north at home
    assert (snap.lat_deg, snap.lon_deg) == pytest.approx((snap.home.lat_deg, snap.home.lon_deg))


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.6, 0.6), st.integers(1, 19))  # 19 steps < the 1 s setpoint-loss limit
def test_attitude_follows_a_first_order_lag(roll_c: float, k: int) -> None:
    async def run() -> float:
        link = FakeLink()
        await _airborne(link)
        await link.start_attitude_control(roll_c, 0.0, 0.5)
        link.step(k)
        return link.roll_rad

    p = FakeVehicleParams()
    expected = roll_c * (1.0 - math.exp(-k * p.dt_s / p.attitude_tau_s))
    assert asyncio.run(run()) == pytest.approx(expected, abs=1e-12)


async def test_offboard_response_matches_the_ode() -> None:
    """Position after 3 s of a roll/pitch/thrust step vs scipy on the model's ODE."""
    p = FakeVehicleParams(dt_s=0.002)
    link = FakeLink(p)
    await _airborne(link)
    x0 = np.array([*link.pos_ned_m, *link.vel_ned_m_s])
    roll_c, pitch_c, thr01 = 0.2, -0.1, 0.55
    await link.start_attitude_control(roll_c, pitch_c, thr01)
    n = 1500
    for _ in range(n // 100):  # keep the stream alive (vehicle time 0.2 s < loss 1 s)
        link.step(100)
        await link.send_attitude(roll_c, pitch_c, thr01)

    t_c = 2 * thr01 - 1

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        roll = roll_c * (1 - math.exp(-t / p.attitude_tau_s))
        pitch = pitch_c * (1 - math.exp(-t / p.attitude_tau_s))
        thrust = t_c * (1 - math.exp(-t / p.thrust_tau_s))
        v = x[3:]
        a = [
            -G_M_S2 * pitch - p.drag_1_s * v[0],
            G_M_S2 * roll - p.drag_1_s * v[1],
            -G_M_S2 * thrust - p.drag_z_1_s * v[2],
        ]
        return np.concatenate([v, a])

    sol = solve_ivp(rhs, (0.0, n * p.dt_s), x0, rtol=1e-10, atol=1e-10)
    got = np.array([*link.pos_ned_m, *link.vel_ned_m_s])
    np.testing.assert_allclose(got, sol.y[:, -1], atol=0.02 * np.abs(sol.y[:, -1]).max())


async def test_paper_phi_moves_east_and_paper_theta_moves_north() -> None:
    for phi, theta, axis, sign in ((0.1, 0.0, 1, +1), (0.0, 0.1, 0, +1), (0.0, -0.1, 0, -1)):
        link = FakeLink()
        await _airborne(link)
        start = list(link.pos_ned_m)
        roll, pitch, thr = frames.paper_to_mavlink_attitude(phi, theta, 0.0)
        await link.start_attitude_control(roll, pitch, thr)
        for _ in range(4):
            link.step(10)
            await link.send_attitude(roll, pitch, thr)
        moved = np.subtract(link.pos_ned_m, start)
        assert sign * moved[axis] > 1.0  # NED index 0 north, 1 east
        assert abs(moved[1 - axis]) < 1e-9
        assert abs(moved[2]) < 1e-9  # hover thrust keeps the altitude


async def test_setpoint_loss_falls_back_to_hold_and_brakes() -> None:
    link = FakeLink()
    await _airborne(link)
    await link.start_attitude_control(0.3, 0.0, 0.5)
    link.step(int(1.0 / 0.05))
    assert link.mode == "OFFBOARD"
    link.step(2)
    assert link.mode == "AUTO.LOITER"
    link.step(200)
    assert abs(link.vel_ned_m_s[1]) < 0.01


async def test_land_descends_touches_down_and_disarms() -> None:
    link = FakeLink()
    await _airborne(link, 5.0)
    await link.land()
    link.step(int(6.0 / 0.05))
    snap = link.latest_telemetry()
    assert snap is not None and snap.height_m == 0.0 and not snap.armed
    assert snap.mode == "AUTO.LAND"


async def test_refusals_and_bad_input() -> None:
    link = FakeLink()
    with pytest.raises(LinkError, match="not connected"):
        await link.arm()
    await link.connect()
    with pytest.raises(LinkError, match=r"takeoff: refused.*disarmed"):
        await link.takeoff(10.0)
    await link.arm()
    with pytest.raises(LinkError, match="offboard: refused, no attitude setpoints"):
        await link.set_mode_attitude_control()
    with pytest.raises(InputError):
        await link.send_attitude(0.0, math.inf, 0.5)
    with pytest.raises(InputError):
        await link.takeoff(math.nan)
    c = link.counters()
    assert (c.commands_failed, c.setpoints_rejected) == (2, 1)

    faulty = FakeLink(faults=FakeLinkFaults(refuse=frozenset({"arm"})))
    await faulty.connect()
    with pytest.raises(LinkError, match="arm: refused"):
        await faulty.arm()
    with pytest.raises(LinkError, match="no HEARTBEAT"):
        await FakeLink(faults=FakeLinkFaults(no_heartbeat=True)).connect(0.01)
    with pytest.raises(ConfigError):
        FakeVehicleParams(dt_s=0.0)


async def test_telemetry_silence_and_takeoff_timeout() -> None:
    link = FakeLink(faults=FakeLinkFaults(telemetry_stops_after_s=1.0))
    await link.connect()
    for _ in range(20):
        await link.next_telemetry()
    with pytest.raises(LinkError, match="nothing new"):
        await link.next_telemetry(0.01)
    slow = FakeLink(FakeVehicleParams(climb_speed_m_s=1.0))
    await slow.connect()
    await slow.arm()
    with pytest.raises(LinkError, match="takeoff: not done"):
        await slow.takeoff(50.0, timeout_s=5.0)  # vehicle seconds when stepped on demand


async def test_paced_fake_streams_in_the_background_and_closes() -> None:
    async with FakeLink(speed=20.0) as link:
        await link.connect()
        got = []
        async for snap in link.telemetry():
            got.append(snap.t_s)
            if len(got) == 5:
                break
        assert np.all(np.diff(got) > 0)
        await link.arm()
        await link.takeoff(3.0, timeout_s=5.0)  # 3 m at 3 m/s, 20x: ~0.05 s wall
        assert link.latest_telemetry().height_m >= 2.5  # type: ignore[union-attr]
    with pytest.raises(LinkError, match="closed"):
        await link.next_telemetry()


async def test_unpaced_iterator_yields_exactly_the_stepped_snapshots() -> None:
    link = FakeLink()
    await link.connect()
    got: list[float] = []

    async def consume() -> None:
        async for snap in link.telemetry():
            got.append(snap.t_s)

    task = asyncio.create_task(consume())
    await asyncio.sleep(0.01)
    assert got == []  # nobody stepped: no time passed, nothing yielded
    for _ in range(3):
        link.step()
        await asyncio.sleep(0)
    await link.close()
    await asyncio.wait_for(task, 1.0)
    assert got == pytest.approx([0.05, 0.10, 0.15])
