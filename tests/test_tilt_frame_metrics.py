"""Tilt statistics, the frame centre on the ground and the mean frame error."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.camera import frame_centre_m, image_coords
from gcs_tracker.core.params import CameraParams
from gcs_tracker.sim.metrics import mean_frame_error_m, tilt_statistics

FIXED = CameraParams(gimbaled=False)


def test_tilt_over_40_sums_the_intervals_that_start_at_40_deg_or_more() -> None:
    t = np.array([0.0, 0.1, 0.3, 0.4, 1.4, 1.5])
    tilt = np.radians([10.0, 40.0, 45.0, 39.9, 50.0, 60.0])
    p95, steep = tilt_statistics(tilt, t)
    # samples 1 (0.2 s), 2 (0.1 s) and 4 (0.1 s); the last sample holds for no time
    assert float(steep) == pytest.approx(0.4)
    assert float(p95) == pytest.approx(float(np.percentile([10, 40, 45, 39.9, 50, 60], 95)))


def test_tilt_statistics_batch() -> None:
    t = np.arange(101) * 0.1
    tilt = np.radians(np.stack([np.linspace(0.0, 100.0, 101), np.full(101, 41.0)]))
    p95, steep = tilt_statistics(tilt, t)
    np.testing.assert_allclose(p95, [95.0, 41.0])
    np.testing.assert_allclose(steep, [6.0, 10.0])  # 40, 41, ..., 99 deg: 60 intervals


@settings(max_examples=50, deadline=None)
@given(
    phi=st.floats(-0.7, 0.7),
    theta=st.floats(-0.7, 0.7),
    z=st.floats(5.0, 500.0),
)
def test_frame_centre_projects_to_the_image_centre(phi: float, theta: float, z: float) -> None:
    veh = np.array([12.0, -7.0, z])
    c = frame_centre_m(veh, phi, theta, FIXED)
    np.testing.assert_allclose(image_coords(c[None, :], veh, phi, theta, FIXED)[0], 0, atol=1e-9)
    gimbaled = frame_centre_m(veh, phi, theta, CameraParams(gimbaled=True))
    np.testing.assert_allclose(gimbaled, veh[:2])


def test_frame_centre_of_a_20_deg_roll_at_100_m_is_36_m_west() -> None:
    c = frame_centre_m(np.array([0.0, 0.0, 100.0]), math.radians(20.0), 0.0, FIXED)
    np.testing.assert_allclose(c, [-100.0 * math.tan(math.radians(20.0)), 0.0], atol=1e-12)


def test_mean_frame_error_is_a_time_mean_over_the_samples_with_a_plan() -> None:
    t = np.array([0.0, 1.0, 2.0, 4.0])
    centre = np.zeros((4, 2))
    plan = np.array([[3.0, 4.0], [0.0, 1.0], [0.0, 3.0], [np.nan, np.nan]])
    # distances 5, 1, 3, (none): trapezoids over [0, 1] and [1, 2] only
    assert float(mean_frame_error_m(centre, plan, t)) == pytest.approx((3.0 + 2.0) / 2.0)
    none = np.full((4, 2), np.nan)
    assert math.isnan(float(mean_frame_error_m(centre, none, t)))
    batch = mean_frame_error_m(np.zeros((2, 4, 2)), np.stack([plan, plan[::-1][::-1]]), t)
    np.testing.assert_allclose(batch, 2.5)
