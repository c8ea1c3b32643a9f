"""Round trip (TIMESYNC) estimation, telemetry age, the delays handed to the core, limits."""

from __future__ import annotations

import asyncio

import pytest
from sim_vehicle_process import sim_vehicle

from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mavlink.timesync import RttEstimator
from gcs_tracker.service.app.link_health import (
    LinkHealth,
    degraded_reason,
    link_status,
    step_delays,
)
from sim_vehicle.link_delay import DelayRelay

MS = 1_000_000  # ns


def test_round_trip_is_the_median_of_matched_answers() -> None:
    rtt = RttEstimator(window=5)
    assert rtt.rtt_s is None
    for i, delay_ms in enumerate((100, 102, 98, 2500, 101)):  # one late outlier
        ts1 = rtt.request(i * 1000 * MS)
        assert rtt.on_answer(7, ts1, ts1 + delay_ms * MS)
    assert rtt.rtt_s == pytest.approx(0.101)


def test_answers_to_requests_we_never_sent_are_ignored() -> None:
    rtt = RttEstimator()
    ts1 = rtt.request(5 * MS)
    assert not rtt.on_answer(7, ts1 + 1, ts1 + 50 * MS)  # not ours
    assert not rtt.on_answer(0, ts1, ts1 + 50 * MS)  # a request, not an answer
    assert rtt.on_answer(7, ts1, ts1 + 50 * MS)
    assert not rtt.on_answer(7, ts1, ts1 + 60 * MS)  # a duplicate
    assert rtt.counters["unmatched"] == 3 and rtt.rtt_s == pytest.approx(0.05)


def test_too_late_answers_are_dropped_and_requests_are_unique() -> None:
    rtt = RttEstimator(max_rtt_s=1.0)
    a, b = rtt.request(10), rtt.request(10)  # same clock reading: still distinct
    assert a != b
    assert not rtt.on_answer(1, a, a + 2000 * MS)
    assert rtt.counters["too_late"] == 1 and rtt.rtt_s is None


def test_delays_for_the_core_and_the_status_section() -> None:
    h = LinkHealth(rtt_s=0.2, telemetry_rx_t=10.0)
    age, delay = step_delays(h, 10.05, speed=2.0)
    assert age == pytest.approx(2.0 * (0.05 + 0.1)) and delay == pytest.approx(0.2)
    assert link_status(h, 10.05) == {
        "rtt_ms": 200.0,
        "one_way_delay_ms": 100.0,
        "telemetry_age_ms": 150.0,
        "degraded": None,
    }
    assert step_delays(LinkHealth(), 10.0, 1.0) == (0.0, 0.0)
    assert link_status(LinkHealth(), 1.0)["rtt_ms"] is None


def test_limits_name_what_is_beyond_them() -> None:
    ok = LinkHealth(rtt_s=1.0, telemetry_rx_t=0.0)
    assert degraded_reason(ok, 0.1, 1.0, 0.6, 1.5) is None
    why = degraded_reason(LinkHealth(rtt_s=1.4, telemetry_rx_t=0.0), 0.0, 1.0, 0.6, 1.5)
    assert why is not None and why.startswith("one-way delay 700 ms")
    why = degraded_reason(LinkHealth(rtt_s=0.1, telemetry_rx_t=0.0), 2.0, 1.0, 0.6, 1.5)
    assert why is not None and why.startswith("telemetry age 2050 ms")
    # scaled: at 4x a 0.2 s wall one-way delay is 0.8 s of vehicle time
    assert degraded_reason(LinkHealth(rtt_s=0.4), 0.0, 4.0, 0.6, 1.5) is not None


@pytest.mark.integration
@pytest.mark.timeout(60)
async def test_the_link_measures_the_round_trip_through_a_delaying_relay() -> None:
    one_way_s = 0.15  # wall
    async with sim_vehicle(1.0) as port:
        relay = DelayRelay(("127.0.0.1", port), one_way_s)
        relay_port = await relay.start()
        try:
            async with MavlinkLink(f"udpout:127.0.0.1:{relay_port}", MavlinkLinkConfig()) as link:
                await link.connect()
                for _ in range(200):
                    if link.round_trip_s() is not None:
                        break
                    await asyncio.sleep(0.05)
                rtt = link.round_trip_s()
        finally:
            relay.close()
    assert rtt is not None
    assert rtt >= 2 * one_way_s  # the relay holds each datagram that long
    assert rtt < 2 * one_way_s + 2.0  # and the median is not some stray late answer
    assert relay.counts["up"] > 0 and relay.counts["down"] > 0
