"""sim-vehicle's gimbal: the rate-limited model, its frames, its manager over MAVLink.

Unit tests drive :class:`sim_vehicle.gimbal.Gimbal` tick by tick and the command handler
with decoded messages; the integration test runs the endpoint on real UDP loopback and
checks, from the streamed GIMBAL_DEVICE_ATTITUDE_STATUS (simulated ``time_boot_ms``), that
the gimbal reaches nadir no faster than its rate limit allows, and no later than it must.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2
from test_sim_vehicle_mavlink import running_vehicle

from sim_vehicle.attitude_math import quaternion_to_euler
from sim_vehicle.autopilot import Autopilot, AutopilotParams
from sim_vehicle.errors import ParamError
from sim_vehicle.geo import Home
from sim_vehicle.gimbal import (
    FLAG_PITCH_LOCK,
    FLAG_ROLL_LOCK,
    FLAG_YAW_IN_EARTH_FRAME,
    FLAG_YAW_IN_VEHICLE_FRAME,
    FLAG_YAW_LOCK,
    Gimbal,
    GimbalParams,
    GimbalResult,
)
from sim_vehicle.gimbal_manager import GimbalManager
from sim_vehicle.mavlink_commands import CommandHandler
from sim_vehicle.stream_schedule import StreamSchedule

NAN = math.nan
DT = 0.02
ME = (245, 190)
LOCKED = float(FLAG_ROLL_LOCK | FLAG_PITCH_LOCK)


def _in_control(rate: float = 45.0) -> Gimbal:
    g = Gimbal(GimbalParams(rate_max_deg_s=rate))
    assert g.configure(ME, *ME).result is GimbalResult.ACCEPTED
    return g


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


# ------------------------------------------------------------------ the model
def test_pitch_slews_at_the_rate_limit_and_stops_at_nadir() -> None:
    g = _in_control(rate=45.0)
    assert g.pitch_yaw(ME, -90.0, 0.0, NAN, NAN, LOCKED).result is GimbalResult.ACCEPTED
    pitches = []
    for _ in range(150):  # 3 s
        g.tick(DT, 0.0, 0.0)
        pitches.append(g.pitch_deg)
    steps = np.diff([0.0, *pitches])
    assert np.all(np.abs(steps) <= 45.0 * DT + 1e-9)  # never faster than the limit
    assert pitches[98] > -90.0 and pitches[99] == pytest.approx(-90.0)  # 90 / 45 = 2 s
    assert pitches[-1] == -90.0  # and no overshoot


def test_a_slower_commanded_rate_is_honoured_a_faster_one_is_clamped() -> None:
    g = _in_control(rate=45.0)
    g.pitch_yaw(ME, -90.0, 0.0, 10.0, NAN, LOCKED)
    g.tick(DT, 0.0, 0.0)
    assert g.pitch_deg == pytest.approx(-10.0 * DT)
    g.pitch_yaw(ME, -90.0, 0.0, 500.0, NAN, LOCKED)
    g.tick(DT, 0.0, 0.0)
    assert g.pitch_rate_deg_s == pytest.approx(-45.0)


def test_yaw_follows_the_heading_unless_locked_and_the_frames_compose() -> None:
    g = _in_control(rate=1e5)
    heading = math.radians(30.0)
    g.pitch_yaw(ME, -45.0, 0.0, NAN, NAN, LOCKED)  # yaw 0 from the heading
    g.tick(DT, 0.0, heading)
    assert g.device_flags() & FLAG_YAW_IN_VEHICLE_FRAME
    assert not g.device_flags() & FLAG_YAW_IN_EARTH_FRAME
    _, pitch_v, yaw_v = quaternion_to_euler(g.quaternion_vehicle())
    _, pitch_e, yaw_e = quaternion_to_euler(g.quaternion_earth())
    assert (math.degrees(pitch_v), math.degrees(yaw_v)) == pytest.approx((-45.0, 0.0))
    assert (math.degrees(pitch_e), math.degrees(yaw_e)) == pytest.approx((-45.0, 30.0))
    q_delta = (math.cos(g.delta_yaw_rad / 2), 0.0, 0.0, math.sin(g.delta_yaw_rad / 2))
    assert _qmul(q_delta, g.quaternion_vehicle()) == pytest.approx(g.quaternion_earth())
    g.pitch_yaw(ME, -45.0, 10.0, NAN, NAN, LOCKED + FLAG_YAW_LOCK)  # 10 deg from north
    g.tick(DT, 0.0, heading)
    assert g.device_flags() & FLAG_YAW_IN_EARTH_FRAME and g.device_flags() & FLAG_YAW_LOCK
    assert g.yaw_deg == pytest.approx(-20.0)  # 10 from north = -20 from a 30 deg heading
    assert math.degrees(quaternion_to_euler(g.quaternion_earth())[2]) == pytest.approx(10.0)


def test_pitch_without_lock_is_relative_to_the_body() -> None:
    g = _in_control(rate=1e5)
    g.pitch_yaw(ME, -20.0, 0.0, NAN, NAN, float(FLAG_ROLL_LOCK))
    g.tick(DT, math.radians(10.0), 0.0)
    assert g.pitch_deg == pytest.approx(-10.0)
    g.pitch_yaw(ME, -20.0, 0.0, NAN, NAN, LOCKED)
    g.tick(DT, math.radians(10.0), 0.0)
    assert g.pitch_deg == pytest.approx(-20.0)


def test_only_the_primary_controller_is_obeyed() -> None:
    g = Gimbal(GimbalParams())
    out = g.pitch_yaw(ME, -90.0, 0.0, NAN, NAN, LOCKED)
    assert out.result is GimbalResult.DENIED and "0/0" in out.reason  # nobody at boot
    g.configure(ME, *ME)
    stranger = (77, 190)
    out = g.pitch_yaw(stranger, -90.0, 0.0, NAN, NAN, LOCKED)
    assert out.result is GimbalResult.DENIED and "77/190 not in control" in out.reason
    g.tick(DT, 0.0, 0.0)
    assert g.pitch_deg == 0.0  # the refused command moved nothing
    g.configure(stranger, -3, -3)  # a release by someone not in control changes nothing
    assert g.primary == ME
    g.configure(ME, -3, -3)
    assert g.primary == (0, 0)
    assert g.counters["pitchyaw_denied_not_in_control"] == 2


@pytest.mark.parametrize(
    ("pitch", "yaw", "rate", "flags", "why"),
    [
        (-120.0, 0.0, NAN, LOCKED, "pitch -120 deg outside"),
        (45.0, 0.0, NAN, LOCKED, "pitch 45 deg outside"),
        (-90.0, 200.0, NAN, LOCKED, "yaw 200 deg outside"),
        (math.inf, 0.0, NAN, LOCKED, "pitch inf"),
        (-90.0, 0.0, math.inf, LOCKED, "rate inf"),
        (-90.0, 0.0, NAN, 0.5, "flags 0.5"),
    ],
)
def test_bad_commands_are_denied_with_the_reason(
    pitch: float, yaw: float, rate: float, flags: float, why: str
) -> None:
    g = _in_control()
    out = g.pitch_yaw(ME, pitch, yaw, rate, NAN, flags)
    assert out.result is GimbalResult.DENIED and why in out.reason
    g.tick(DT, 0.0, 0.0)
    assert g.pitch_deg == 0.0


def test_params_are_checked() -> None:
    with pytest.raises(ParamError, match="rate limit"):
        GimbalParams(rate_max_deg_s=0.0)
    with pytest.raises(ParamError, match="pitch range"):
        GimbalParams(pitch_min_deg=10.0, pitch_max_deg=0.0)


# ------------------------------------------------------------ the MAVLink manager
def _handler() -> tuple[CommandHandler, mav2.MAVLink]:
    ap = Autopilot(AutopilotParams(), np.random.default_rng(0))
    mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    schedule = StreamSchedule({}, 0.02)
    handler = CommandHandler(ap, Home(), mav, schedule, {})
    handler.gimbal = GimbalManager(Gimbal(GimbalParams(), (1, 1)), mav, ap)
    return handler, mav


def _command(mav: mav2.MAVLink, sender: tuple[int, int], cmd: int, *params: float) -> Any:
    out = mav2.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1])
    msg = out.command_long_encode(1, 1, cmd, 0, *params, *(0.0,) * (7 - len(params)))
    return mav2.MAVLink(None).decode(bytearray(msg.pack(out)))


def test_handler_acks_configure_and_pitchyaw_and_refuses_a_stranger() -> None:
    handler, mav = _handler()
    cfg = _command(mav, ME, 1001, 245.0, 190.0, -1.0, -1.0)
    (ack,) = handler.handle(cfg)
    assert (ack.command, ack.result, ack.target_system) == (1001, 0, 245)
    stranger = _command(mav, (77, 1), 1000, -90.0, 0.0, NAN, NAN, LOCKED)
    ack, text = handler.handle(stranger)
    assert (ack.command, ack.result) == (1000, 2)
    assert "77/1 not in control" in text.text
    mine = _command(mav, ME, 1000, -90.0, 0.0, NAN, NAN, LOCKED)
    (ack,) = handler.handle(mine)
    assert (ack.command, ack.result) == (1000, 0)
    bad_device = _command(mav, ME, 1000, -90.0, 0.0, NAN, NAN, LOCKED, 0.0, 154.0)
    ack, text = handler.handle(bad_device)
    assert ack.result == 2 and "device 154" in text.text


def test_handler_serves_the_gimbal_messages_on_request() -> None:
    handler, mav = _handler()
    ack, info = handler.handle(_command(mav, ME, 512, 280.0))
    assert ack.result == 0 and info.get_type() == "GIMBAL_MANAGER_INFORMATION"
    assert info.gimbal_device_id == 1 and info.pitch_min == pytest.approx(-math.pi / 2)
    ack, status = handler.handle(_command(mav, ME, 512, 281.0))
    assert status.get_type() == "GIMBAL_MANAGER_STATUS" and status.primary_control_sysid == 0
    ack, dev = handler.handle(_command(mav, ME, 512, 283.0))  # the manager is the device
    assert dev.get_type() == "GIMBAL_DEVICE_INFORMATION" and dev.gimbal_device_id == 1
    ack, att = handler.handle(_command(mav, ME, 512, 285.0))
    assert att.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" and list(att.q) == [1, 0, 0, 0]
    assert att.flags & FLAG_YAW_IN_VEHICLE_FRAME


def test_without_a_gimbal_the_commands_are_unsupported() -> None:
    handler, mav = _handler()
    handler.gimbal = None
    ack, _ = handler.handle(_command(mav, ME, 1001, 245.0, 190.0))
    assert ack.result == 3
    ack, _ = handler.handle(_command(mav, ME, 512, 280.0))
    assert ack.result == 3


# ------------------------------------------------------------- over real UDP
@contextlib.contextmanager
def _vehicle(speed: float, rate: float) -> Iterator[int]:
    """sim-vehicle with a gimbal slewing at ``rate`` deg/s; its UDP port."""
    with running_vehicle(speed, endpoint={"gimbal": GimbalParams(rate_max_deg_s=rate)}) as ep:
        assert ep.local_address is not None
        yield ep.local_address[1]


def _ack(conn: Any, command: int, timeout_s: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if msg is not None and msg.command == command:
            return msg
    raise AssertionError(f"no COMMAND_ACK for {command}")


@pytest.mark.integration
def test_over_udp_the_gimbal_reaches_nadir_as_its_rate_limit_allows() -> None:
    rate, speed = 60.0, 4.0
    with _vehicle(speed, rate) as port:
        me = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=ME[0], source_component=ME[1]
        )
        stranger = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=77, source_component=190
        )
        try:
            for conn in (me, stranger):
                conn.mav.heartbeat_send(18, 8, 0, 0, 0)
            me.mav.command_long_send(1, 1, 512, 0, 280, 0, 0, 0, 0, 0, 0)
            info = me.recv_match(type="GIMBAL_MANAGER_INFORMATION", blocking=True, timeout=10)
            assert info is not None and info.gimbal_device_id == 1
            stranger.mav.command_long_send(1, 1, 1000, 0, -90, 0, NAN, NAN, LOCKED, 0, 0)
            assert _ack(stranger, 1000).result == mav2.MAV_RESULT_DENIED
            me.mav.command_long_send(1, 1, 1001, 0, ME[0], ME[1], -1, -1, 0, 0, 0)
            assert _ack(me, 1001).result == mav2.MAV_RESULT_ACCEPTED
            status = me.recv_match(type="GIMBAL_DEVICE_ATTITUDE_STATUS", blocking=True, timeout=5)
            assert status is not None and status.q[0] == pytest.approx(1.0)  # level: refused
            me.mav.command_long_send(1, 1, 1000, 0, -90, 0, NAN, NAN, LOCKED, 0, 0)
            assert _ack(me, 1000).result == mav2.MAV_RESULT_ACCEPTED
            samples: list[tuple[float, float]] = []  # (time_boot s, pitch deg)
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline:
                m = me.recv_match(type="GIMBAL_DEVICE_ATTITUDE_STATUS", blocking=True, timeout=1)
                if m is None:
                    continue
                pitch = math.degrees(quaternion_to_euler(tuple(m.q))[1])
                samples.append((m.time_boot_ms / 1000.0, pitch))
                if pitch <= -89.9:  # float32 q: asin near -90 loses ~0.02 deg
                    break
        finally:
            me.close()
            stranger.close()
    t = np.array([s[0] for s in samples])
    p = np.array([s[1] for s in samples])
    assert p[-1] <= -89.9, f"never reached nadir: {samples[-3:]}"
    assert np.all(np.abs(np.diff(p)) <= rate * np.diff(t) + 0.05)  # never faster
    start = t[p > -0.01][-1] if np.any(p > -0.01) else t[0] - 0.1  # last level sample
    # the slew takes 90 / rate s; the status is sampled every 0.1 s
    assert 90.0 / rate - 0.1 - 1e-6 <= t[-1] - start <= 90.0 / rate + 0.2
