"""The port's shared input checks: what every adapter refuses before sending."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.errors import InputError
from gcs_tracker.service.adapters.fake.link import FakeLink
from gcs_tracker.service.ports import (
    check_attitude_setpoint,
    check_takeoff_altitude,
    takeoff_tolerance_m,
)

HALF_PI = 0.5 * math.pi
angle_in = st.floats(-HALF_PI, HALF_PI, exclude_min=True, exclude_max=True)
thrust_in = st.floats(0.0, 1.0)
bad_number = st.sampled_from([math.nan, math.inf, -math.inf])


@settings(max_examples=100, deadline=None)
@given(angle_in, angle_in, thrust_in)
def test_setpoints_inside_the_box_pass(roll: float, pitch: float, thrust: float) -> None:
    check_attitude_setpoint(roll, pitch, thrust)


@settings(max_examples=100, deadline=None)
@given(
    angle_in,
    angle_in,
    thrust_in,
    st.integers(0, 2),
    st.booleans(),
    st.one_of(bad_number, st.floats(0.0, 1e6)),
)
def test_one_value_out_of_the_box_is_refused(
    roll: float, pitch: float, thrust: float, which: int, upper: bool, excess: float
) -> None:
    vals = [roll, pitch, thrust]
    if not math.isfinite(excess):
        vals[which] = excess
    elif which < 2:  # |angle| >= pi/2
        vals[which] = (1.0 if upper else -1.0) * (HALF_PI + excess)
    else:  # thrust above 1 or below 0
        vals[which] = 1.0 + 1e-9 + excess if upper else -1e-9 - excess
    with pytest.raises(InputError, match="attitude setpoint out of range"):
        check_attitude_setpoint(*vals)


def test_takeoff_tolerance_is_half_a_metre_or_five_percent() -> None:
    assert takeoff_tolerance_m(5.0) == 0.5  # 5 % of 5 m is 0.25 m
    assert takeoff_tolerance_m(10.0) == 0.5
    assert takeoff_tolerance_m(30.0) == pytest.approx(1.5)
    assert takeoff_tolerance_m(30.0, 2.0, 0.01) == 2.0


def test_takeoff_altitude() -> None:
    check_takeoff_altitude(0.1)
    for bad in (0.0, -5.0, math.nan, math.inf):
        with pytest.raises(InputError, match="takeoff altitude must be finite and > 0 m"):
            check_takeoff_altitude(bad)


async def test_an_adapter_counts_a_refused_setpoint_and_sends_nothing() -> None:
    link = FakeLink()
    await link.connect()
    with pytest.raises(InputError, match="out of range"):
        await link.send_attitude(0.0, HALF_PI, 0.5)
    assert link.counters().setpoints_rejected == 1 and link.counters().setpoints_sent == 0
    assert link.sent_setpoints == ()
    with pytest.raises(InputError, match="takeoff altitude"):
        await link.takeoff(math.nan)
    assert link.counters().commands_sent == 0
    await link.close()
