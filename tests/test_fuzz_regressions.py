"""Defects ``gcs-tracker fuzz`` found, each pinned by the smallest input that shows it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.core.particle_predictor import ParticleCoefficients, velocity_from_affine
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink

F32 = np.float32


def test_a_fast_decelerating_particle_keeps_a_finite_velocity() -> None:
    # fuzz (fix, seed 1): fixes 500 m apart 0.1 s apart derive ~5 km/s and huge
    # decelerations; v_floor / v0 - 1 rounded to -1 in float32, log1p(-1) = -inf, and the
    # tracker's command became NaN
    c = ParticleCoefficients.from_samples(F32([[0.5]]), F32([[-2e6]]), F32([[1e8]]),
                                          F32([[0.0]]), 0.05)  # fmt: skip
    assert float(c.lo[0, 0]) > -1.0
    t = F32([[1.0, 50.0, 100.0]])
    psi, speed = c.k * t, c.a_lon * t + c.v0
    trig, east, north = np.empty_like(psi), np.empty_like(psi), np.empty_like(psi)
    velocity_from_affine(psi, speed, trig, east, north, c)
    assert np.all(np.isfinite(east)) and np.all(np.isfinite(north))
    assert np.all(speed[:, 1:] == 0.0)  # it has stopped; it does not reverse


def _link_with_telemetry() -> tuple[MavlinkLink, mavlink2.MAVLink]:
    link = MavlinkLink("udpout:127.0.0.1:14550")
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    link._on_bytes(mav.heartbeat_encode(2, 12, 129, 0, 4, 3).pack(mav))
    link._on_bytes(mav.attitude_encode(10, 0.1, -0.1, math.pi, 0, 0, 0).pack(mav))
    link._on_bytes(mav.local_position_ned_encode(10, 1, 2, -3, 0, 0, 0).pack(mav))
    assert link.latest_telemetry() is not None
    return link, mav


@pytest.mark.parametrize(
    "fields",
    [(0.1, 0.0, 1e6), (4.0, 0.0, 0.0), (0.0, 1.6, 0.0), (-3.2, 0.0, 0.0), (0.0, 0.0, -1e30)],
)
def test_an_attitude_outside_its_range_is_a_bad_packet_and_changes_nothing(
    fields: tuple[float, float, float],
) -> None:
    # fuzz (mavlink-tracker, seed 1): a valid frame with yaw 1e6 rad became telemetry
    link, mav = _link_with_telemetry()
    before, bad = link.latest_telemetry(), link.counters().bad_packets
    link._on_bytes(mav.attitude_encode(20, *fields, 0, 0, 0).pack(mav))
    assert link.counters().bad_packets == bad + 1
    assert link.latest_telemetry() is before


@pytest.mark.parametrize(
    "fields", [(3.4e38, 0, 0, 0, 0, 0), (0, 0, -2e7, 0, 0, 0), (0, 0, 0, 0, -1001.0, 0)]
)
def test_a_local_position_beyond_any_vehicle_is_a_bad_packet(fields: tuple[float, ...]) -> None:
    link, mav = _link_with_telemetry()
    before, bad = link.latest_telemetry(), link.counters().bad_packets
    link._on_bytes(mav.local_position_ned_encode(20, *fields).pack(mav))
    assert link.counters().bad_packets == bad + 1
    assert link.latest_telemetry() is before


def test_the_range_limits_keep_every_real_value() -> None:
    link, mav = _link_with_telemetry()  # yaw pi (float32 rounds it up) was accepted
    link._on_bytes(mav.attitude_encode(30, -math.pi, -math.pi / 2, -math.pi, 0, 0, 0).pack(mav))
    link._on_bytes(mav.local_position_ned_encode(30, 9e6, -9e6, -500, 300, -300, 50).pack(mav))
    snap = link.latest_telemetry()
    assert snap is not None and link.counters().bad_packets == 0
    assert snap.pos_ned_m[0] == pytest.approx(9e6) and snap.pitch_rad == pytest.approx(-math.pi / 2)
