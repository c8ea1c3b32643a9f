"""Core checks each aimed at one plausible bug: R per channel, the T_d clamp, argmax past
an inactive slot, the rejection metrics' normalisation, an inactive target in the plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tracker.core.mpc import apply_limits, build_mpc, mpc_gain_step
from gcs_tracker.core.params import (
    AltitudeParams,
    CameraParams,
    HorizonParams,
    MpcWeights,
    RejectionParams,
    TrackerParams,
    VehicleParams,
)
from gcs_tracker.core.rejection import RejectionState, score_targets, update_rejection
from gcs_tracker.core.trajectory import plan_trajectory
from gcs_tracker.core.vehicle_model import NX, U_PHI_RATE, U_THETA_RATE, U_THRUST, Z

VEH = VehicleParams()


def _ref(ny: int, n_steps: int, x_m: float, y_m: float, z_m: float) -> np.ndarray:
    block = [x_m, y_m, z_m, 0.0, 0.0] + ([] if ny == 5 else [x_m, y_m])
    return np.tile(block, n_steps)


@pytest.mark.parametrize("gimbaled", [True, False])
def test_x_and_y_steps_are_mirror_images_channel_by_channel(gimbaled: bool) -> None:
    """A y step asks pitch rate exactly what the same x step asks roll rate (R per channel)."""
    tables = build_mpc(TrackerParams(camera=CameraParams(gimbaled=gimbaled)))
    x_k = np.zeros(NX)
    x_k[Z] = 50.0
    u_x = mpc_gain_step(tables, x_k, _ref(tables.ny, tables.n_steps, 30.0, 0.0, 50.0), 50.0)
    u_y = mpc_gain_step(tables, x_k, _ref(tables.ny, tables.n_steps, 0.0, 30.0, 50.0), 50.0)
    assert abs(u_x[U_PHI_RATE]) > 1e-3
    assert u_y[U_THETA_RATE] == pytest.approx(u_x[U_PHI_RATE], rel=1e-9)
    assert u_x[U_THETA_RATE] == pytest.approx(0.0, abs=1e-12)
    assert u_y[U_PHI_RATE] == pytest.approx(0.0, abs=1e-12)


def test_each_input_weight_lands_on_its_own_channel() -> None:
    w = MpcWeights(r_rate=3.0, r_thrust=17.0)
    tables = build_mpc(TrackerParams(weights=w))
    r = tables.r_diag.reshape(tables.n_steps, 3)
    np.testing.assert_array_equal(r[:, U_PHI_RATE], 3.0)
    np.testing.assert_array_equal(r[:, U_THETA_RATE], 3.0)
    np.testing.assert_array_equal(r[:, U_THRUST], 17.0)
    # a heavier rate weight makes the y step's first pitch rate smaller
    x_k = np.zeros(NX)
    x_k[Z] = 50.0
    heavy = build_mpc(TrackerParams(weights=MpcWeights(r_rate=20.0)))
    y_ref = _ref(5, tables.n_steps, 0.0, 30.0, 50.0)
    light_u = mpc_gain_step(build_mpc(TrackerParams()), x_k, y_ref, 50.0)
    heavy_u = mpc_gain_step(heavy, x_k, y_ref, 50.0)
    assert 0.0 < heavy_u[U_THETA_RATE] < light_u[U_THETA_RATE]


@pytest.mark.parametrize("t_d", [-3.0, -1.5, -0.9])
def test_t_d_is_clamped_before_the_tilt_feed_forward(t_d: float) -> None:
    """At 40 deg of roll, T_d below the floor is first clamped to it, then divided by cos."""
    tilt = math.radians(40.0)
    cmd = apply_limits(np.array([0.0, 0.0, t_d]), tilt, 0.0, 0.1, VEH)
    assert float(cmd.phi_rad) == pytest.approx(tilt)
    expected = (1.0 + VEH.thrust_min) / math.cos(tilt) - 1.0  # -0.739, above the floor
    assert expected > VEH.thrust_min + 0.05
    assert float(cmd.thrust) == pytest.approx(expected, rel=1e-12)


def test_t_d_above_the_ceiling_is_clamped_then_saturates() -> None:
    tilt = math.radians(40.0)
    cmd = apply_limits(np.array([0.0, 0.0, 0.1]), 0.0, tilt, 0.1, VEH)
    assert float(cmd.thrust) == pytest.approx(1.1 / math.cos(tilt) - 1.0)
    cmd = apply_limits(np.array([0.0, 0.0, 5.0]), 0.0, tilt, 0.1, VEH)
    assert float(cmd.thrust) == VEH.thrust_max


def test_scores_normalise_each_metric_by_its_active_maximum() -> None:
    """Known values: each metric divided by its maximum over the *active* targets."""
    # targets 1..3 active, on a line; target 0 inactive and far away with a huge edge count
    pos = np.array([[5000.0, 0.0], [0.0, 0.0], [30.0, 0.0], [90.0, 0.0]])
    cog = np.array([math.pi, 0.0, 0.0, math.pi / 2])
    edges = np.array([1000, 10, 40, 20])
    active = np.array([False, True, True, True])
    params = RejectionParams(w_distance=1.0, w_course=2.0, w_edge=0.5)
    scores = score_targets(pos, cog, edges, active, params)
    # leave-one-out distances: |0 - 60| = 60, |30 - 45| = 15, |90 - 15| = 75 -> / 75
    dist = np.array([60.0, 15.0, 75.0]) / 75.0
    # course: the others' circular mean; 1: mean(0, pi/2) = pi/4, 2: pi/4, 3: 0 -> / (pi/2)
    course = np.array([math.pi / 4, math.pi / 4, math.pi / 2]) / (math.pi / 2)
    edge = np.array([10.0, 40.0, 20.0]) / 40.0
    np.testing.assert_allclose(scores[1:], dist + 2.0 * course + 0.5 * edge, rtol=1e-12)
    assert scores[0] == -math.inf


def _near_ceiling_steps(
    state: RejectionState, pos: np.ndarray, cog: np.ndarray, active: np.ndarray, n: int
) -> list[int]:
    out = []
    for i in range(n):
        state, d = update_rejection(
            state, 0.1 * i, 0.1, 199.0, 199.0, 200.0, np.zeros(len(pos), dtype=bool), pos, cog,
            RejectionParams(), active,
        )  # fmt: skip
        if d is not None:
            out.append(d.target_index)
            assert np.isfinite(d.scores[d.target_index])
    return out


def test_argmax_skips_an_inactive_slot_before_the_rogue() -> None:
    """Slot 0 is stale (not active), the rogue is slot 3: the index returned is the slot's."""
    pos = np.array([[-900.0, 0.0], [0.0, 0.0], [10.0, 5.0], [400.0, 300.0], [5.0, 10.0]])
    cog = np.array([math.pi, 0.1, 0.0, math.pi, 0.05])
    active = np.array([False, True, True, True, True])
    rejected = _near_ceiling_steps(RejectionState.initial(5), pos, cog, active, 21)
    assert rejected == [3]


def test_inactive_target_outside_the_active_rectangle_changes_nothing() -> None:
    """An inactive target far outside the active ones moves neither centre nor altitude."""
    hz = HorizonParams(horizon_s=1.0, dt_s=0.1)
    t = hz.dt_s * np.arange(hz.n_points)
    cam = CameraParams(fov_h_rad=math.radians(70), fov_v_rad=math.radians(50))
    alt = AltitudeParams(z_min_m=1e-3, z_max_m=1e6)
    active_means = [
        np.stack([0.0 + 2.0 * t, 0.0 * t], axis=-1),
        np.stack([40.0 + 2.0 * t, 20.0 + 0.0 * t], axis=-1),
    ]
    far = np.stack([900.0 + 0.0 * t, -700.0 + 0.0 * t], axis=-1)
    lo = np.array([[-1.0, -1.0], [41.0, 19.0], [890.0, -710.0]])
    hi = np.array([[3.0, 1.0], [43.0, 21.0], [910.0, -690.0]])
    means = np.stack([active_means[0], active_means[1], far])
    act = np.array([True, True, False])
    plan = plan_trajectory(means, lo, hi, act, cam, alt)
    only = plan_trajectory(means[:2], lo[:2], hi[:2], act[:2], cam, alt)
    np.testing.assert_array_equal(plan.xy_m, only.xy_m)
    assert float(plan.z_m) == float(only.z_m)
    # and the numbers are the active rectangle's: centre x = (0 + 40) / 2 + 2 t, y = 10
    np.testing.assert_allclose(plan.xy_m[:, 0], 20.0 + 2.0 * t)
    np.testing.assert_allclose(plan.xy_m[:, 1], 10.0)
    half = (22.0 - (-1.0), 21.0 - 10.0)  # largest offsets from the centre at H = (22, 10)
    z_expected = max(half[0] / math.tan(cam.fov_h_rad / 2), half[1] / math.tan(cam.fov_v_rad / 2))
    assert float(plan.z_m) == pytest.approx(z_expected, rel=1e-9)
    # the same with the inactive slot first (a mask applied by position would fail here)
    order = [2, 0, 1]
    swapped = plan_trajectory(means[order], lo[order], hi[order], act[order], cam, alt)
    np.testing.assert_array_equal(swapped.xy_m, plan.xy_m)
    assert float(swapped.z_m) == float(plan.z_m)
