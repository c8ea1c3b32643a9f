"""The paper's metrics against hand-computed cases; footprint tests against geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from gcs_tracker.core.params import CameraParams
from gcs_tracker.errors import InputError
from gcs_tracker.sim.metrics import (
    compute_metrics,
    in_frame_mask,
    summarize,
    tilt_rad,
    time_average,
)

T5 = np.arange(5.0)
ALT5 = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
THRUST5 = np.array([0.5, 0.5, 0.6, 0.6, 0.5])
TILT5 = np.full(5, 0.1)
# target 0 always in frame, target 1 from t = 2 s on
INSIDE5 = np.array([[1, 0], [1, 0], [1, 1], [1, 1], [1, 1]], dtype=bool)


def test_hand_computed_case() -> None:
    m = summarize(T5, INSIDE5, ALT5, TILT5, THRUST5)
    # out share per sample 0.5, 0.5, 0, 0, 0 -> trapezoid (0.5 + 0.25) / 4
    assert m.out_of_frame_pct == pytest.approx(18.75)
    # mean thrust (0.5 + 0.55 + 0.6 + 0.55) / 4 = 0.55
    assert m.normalized_flight_time_pct == pytest.approx(100 * 0.5 / 0.55)
    assert m.mean_altitude_m == pytest.approx(30.0)
    assert m.peak_altitude_m == pytest.approx(50.0)
    assert m.mean_tilt_deg == pytest.approx(math.degrees(0.1))
    assert m.time_to_frame_all_s == pytest.approx(2.0)
    # target 1: (0 + 0.5 + 1 + 1) / 4
    assert np.allclose(m.per_target_in_frame_pct, [100.0, 62.5])
    d = m.to_dict()
    assert set(d) == {
        "out_of_frame_pct",
        "normalized_flight_time_pct",
        "mean_altitude_m",
        "mean_tilt_deg",
        "time_to_frame_all_s",
        "peak_altitude_m",
        "per_target_in_frame_pct",
    }
    assert isinstance(d["out_of_frame_pct"], float) and d["per_target_in_frame_pct"] == [
        100.0,
        62.5,
    ]


def test_rejected_target_counts_outside_from_rejection_on() -> None:
    m = summarize(T5, INSIDE5, ALT5, TILT5, THRUST5, rejected_at_s=[np.inf, 3.0])
    # target 1 seen only at t = 2: (0 + 0.5 + 0.5 + 0) / 4
    assert np.allclose(m.per_target_in_frame_pct, [100.0, 25.0])
    # out share 0.5, 0.5, 0, 0.5, 0.5 -> (0.5 + 0.25 + 0.25 + 0.5) / 4
    assert m.out_of_frame_pct == pytest.approx(37.5)
    assert m.time_to_frame_all_s == pytest.approx(2.0)
    # rejection before target 1 was ever framed: all remaining targets framed at t = 1
    m2 = summarize(T5, INSIDE5, ALT5, TILT5, THRUST5, rejected_at_s=[np.nan, 1.0])
    assert m2.time_to_frame_all_s == pytest.approx(1.0)


def test_never_all_framed_is_nan_and_uneven_times_weighted() -> None:
    inside = np.array([[1, 0], [1, 0], [0, 1]], dtype=bool)
    t = np.array([0.0, 1.0, 3.0])
    m = summarize(t, inside, [0.0, 10.0, 10.0], np.zeros(3), np.full(3, 0.5))
    assert math.isnan(float(m.time_to_frame_all_s))
    # altitude: (5 * 1 + 10 * 2) / 3
    assert m.mean_altitude_m == pytest.approx(25.0 / 3.0)
    # out share 0.5 everywhere
    assert m.out_of_frame_pct == pytest.approx(50.0)
    assert m.normalized_flight_time_pct == pytest.approx(100.0)


def test_batch_equals_individual_runs() -> None:
    a = summarize(T5, INSIDE5, ALT5, TILT5, THRUST5)
    b = summarize(T5, INSIDE5[::-1], ALT5[::-1], TILT5 * 2, THRUST5[::-1], [np.inf, 3.0])
    both = summarize(
        T5,
        np.stack([INSIDE5, INSIDE5[::-1]]),
        np.stack([ALT5, ALT5[::-1]]),
        np.stack([TILT5, TILT5 * 2]),
        np.stack([THRUST5, THRUST5[::-1]]),
        np.array([[np.inf, np.inf], [np.inf, 3.0]]),
    )
    for key, value in both.to_dict().items():
        assert np.allclose(value[0], a.to_dict()[key], equal_nan=True)
        assert np.allclose(value[1], b.to_dict()[key], equal_nan=True)
    mean = both.mean()
    assert mean.out_of_frame_pct == pytest.approx(
        0.5 * (float(a.out_of_frame_pct) + float(b.out_of_frame_pct))
    )


@settings(max_examples=50, deadline=None)
@given(
    inside=arrays(np.bool_, st.tuples(st.integers(2, 30), st.integers(1, 6))),
    data=st.data(),
)
def test_property_out_of_frame_complements_per_target(
    inside: np.ndarray, data: st.DataObject
) -> None:
    n, n_t = inside.shape
    t = np.cumsum(data.draw(arrays(np.float64, n, elements=st.floats(0.1, 5.0))))
    rej = data.draw(arrays(np.float64, n_t, elements=st.floats(0.0, 200.0) | st.just(np.inf)))
    m = summarize(t, inside, np.ones(n), np.zeros(n), np.full(n, 0.5), rejected_at_s=rej)
    assert float(m.out_of_frame_pct) + float(np.mean(m.per_target_in_frame_pct)) == pytest.approx(
        100.0
    )
    assert -1e-9 <= float(m.out_of_frame_pct) <= 100.0 + 1e-9


@settings(max_examples=50, deadline=None)
@given(c=st.floats(-1e3, 1e3), n=st.integers(2, 40))
def test_property_time_average_of_constant(c: float, n: int) -> None:
    t = np.sort(np.random.default_rng(n).uniform(0, 100, n)) + np.arange(n)
    assert time_average(np.full(n, c), t) == pytest.approx(c, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(roll=st.floats(-1.2, 1.2), pitch=st.floats(-1.2, 1.2), yaw=st.floats(-math.pi, math.pi))
def test_property_tilt_matches_rotation_matrix(roll: float, pitch: float, yaw: float) -> None:
    body_z = Rotation.from_euler("ZYX", [yaw, pitch, roll]).apply([0.0, 0.0, 1.0])
    expect = math.atan2(math.hypot(body_z[0], body_z[1]), body_z[2])  # well-conditioned
    assert float(tilt_rad(roll, pitch)) == pytest.approx(expect, abs=1e-12)


def test_bad_inputs_raise_input_error() -> None:
    with pytest.raises(InputError):
        summarize(T5, INSIDE5[:4], ALT5, TILT5, THRUST5)
    with pytest.raises(InputError):
        summarize(T5[::-1], INSIDE5, ALT5, TILT5, THRUST5)
    with pytest.raises(InputError):
        summarize(T5, INSIDE5, ALT5, TILT5, np.array([0.5, np.nan, 0.5, 0.5, 0.5]))
    with pytest.raises(InputError):
        summarize(T5, INSIDE5, ALT5, TILT5, THRUST5, rejected_at_s=[1.0])
    with pytest.raises(InputError):
        in_frame_mask(
            np.zeros((2, 5, 2)), np.zeros((4, 3)), np.zeros(4), np.zeros(4), CameraParams()
        )
    with pytest.raises(InputError):
        in_frame_mask(
            np.zeros((2, 5, 3)), np.zeros((5, 3)), np.zeros(5), np.zeros(5), CameraParams()
        )


# ------------------------------------------------------------- the true footprint


def _one_sample(
    points: list[tuple[float, float]], alt_m: float, roll: float, pitch: float, camera: CameraParams
) -> np.ndarray:
    tp = np.asarray(points, dtype=float)[:, None, :]  # (T, 1, 2)
    return in_frame_mask(tp, [[0.0, 0.0, alt_m]], [roll], [pitch], camera)[0]


def test_gimbaled_footprint_is_nadir_square() -> None:
    cam = CameraParams(gimbaled=True, fov_h_rad=math.radians(70), fov_v_rad=math.radians(70))
    half = 100.0 * math.tan(math.radians(35.0))  # 70.02 m
    pts = [(half - 1, 0), (half + 1, 0), (half - 1, -(half - 1)), (0, -(half + 1))]
    for roll, pitch in ((0.0, 0.0), (0.4, -0.3)):  # the gimbal ignores the attitude
        assert list(_one_sample(pts, 100.0, roll, pitch, cam)) == [True, False, True, False]


def test_fixed_camera_roll_looks_west_pitch_up_looks_north() -> None:
    """Paper: x_cam = x - z phi, y_cam = y - z theta, with phi = roll, theta = -pitch.

    Points on the tilt plane at angle alpha from the optical axis (tilt 20 deg, half-FOV
    35 deg): in frame iff alpha < 35 deg."""
    cam = CameraParams(gimbaled=False, fov_h_rad=math.radians(70), fov_v_rad=math.radians(70))
    z = 100.0
    tan = lambda deg: z * math.tan(math.radians(deg))  # noqa: E731
    tilt = math.radians(20.0)
    # MAVLink roll +20 deg: the axis points 20 deg west of nadir
    west = [(-tan(54), 0), (-tan(56), 0), (tan(14), 0), (tan(16), 0)]
    assert list(_one_sample(west, z, tilt, 0.0, cam)) == [True, False, True, False]
    # MAVLink pitch +20 deg (nose up, accelerates south): the axis points north of nadir
    north = [(0, tan(54)), (0, tan(56)), (0, -tan(14)), (0, -tan(16))]
    assert list(_one_sample(north, z, 0.0, tilt, cam)) == [True, False, True, False]


def test_compute_metrics_end_to_end() -> None:
    n = 11
    t = np.arange(n, dtype=float)
    vehicle = np.stack([np.zeros(n), np.zeros(n), np.full(n, 50.0)], -1)
    half = 50.0 * math.tan(math.radians(35.0))
    targets = np.zeros((2, n, 2))
    targets[1, :, 0] = np.linspace(0.0, 2.2 * half, n)  # walks out of the frame after t = 4 s
    cam = CameraParams(gimbaled=True)
    m = compute_metrics(t, vehicle, np.zeros(n), np.zeros(n), np.full(n, 0.5), targets, cam)
    inside1 = (np.linspace(0.0, 2.2 * half, n) <= half).astype(float)  # t = 0..4 s
    expect_t1 = 100 * time_average(inside1, t)
    assert np.allclose(m.per_target_in_frame_pct, [100.0, expect_t1])
    assert m.out_of_frame_pct == pytest.approx(50.0 * (1 - float(time_average(inside1, t))))
    assert m.normalized_flight_time_pct == pytest.approx(100.0)
    assert m.mean_altitude_m == pytest.approx(50.0) and m.time_to_frame_all_s == 0.0
    # batched: two identical runs
    mb = compute_metrics(
        t,
        np.stack([vehicle, vehicle]),
        np.zeros((2, n)),
        np.zeros((2, n)),
        np.full((2, n), 0.5),
        np.stack([targets, targets]),
        cam,
    )
    assert np.allclose(mb.out_of_frame_pct, m.out_of_frame_pct)
