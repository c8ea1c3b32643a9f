"""The tracker's per-target predictions at t + H (core/tracker.py, core/prediction_store.py).

What the operator's page draws as each target's prediction must be what the plan framed:
the plan's last centre is the centre of the rectangle bounding the predicted means
(eq. 2.7), each box holds its mean, a stale target has none, and hovering gives none.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs_tracker.core.params import EstimatorParams, TrackerParams
from gcs_tracker.core.tracker import Tracker, VehicleObservation


def _obs(t_s: float) -> VehicleObservation:
    return VehicleObservation(t_s, np.array([0.0, 0.0, 30.0]), np.zeros(3), 0.0, 0.0)


def _tracker(noise: bool) -> Tracker:
    tracker = Tracker(
        TrackerParams(estimator=EstimatorParams(n_particles=100)), np.random.default_rng(3)
    )
    rng = np.random.default_rng(1)
    for k in range(6):
        jitter = rng.normal(0.0, 1.0, 2) if noise else np.zeros(2)
        tracker.add_fix("a", float(k), np.array([10.0 + 1.2 * k, 5.0]) + jitter)
        tracker.add_fix("b", float(k), np.array([-10.0, 5.0 - 0.8 * k]) + jitter)
        tracker.add_fix("c", float(k), np.array([3.0, 20.0]) + jitter)
    return tracker


@pytest.mark.parametrize("noise", [False, True])
def test_the_plan_frames_the_predicted_means(noise: bool) -> None:
    tracker = _tracker(noise)
    for i in range(12):  # later steps slice the stored prediction
        out = tracker.step(_obs(6.0 + 0.1 * i))
        assert out.plan is not None
        preds = {p.target_id: p for p in out.predictions}
        assert sorted(preds) == ["a", "b", "c"]
        means = np.array([p.mean_m for p in preds.values()])
        centre = 0.5 * (means.min(axis=0) + means.max(axis=0))
        np.testing.assert_allclose(out.plan.xy_m[-1], centre, atol=1e-6)
        for p in preds.values():
            assert np.all(np.array(p.lo_m) <= np.array(p.mean_m) + 1e-4)  # the extremes are float32
            assert np.all(np.array(p.mean_m) <= np.array(p.hi_m) + 1e-4)  # the extremes are float32
    if noise:  # a noisy track has a spread
        assert all(p.hi_m[0] - p.lo_m[0] > 0.1 for p in out.predictions)


def test_the_prediction_moves_with_the_target() -> None:
    tracker = _tracker(False)
    first = {p.target_id: p for p in tracker.step(_obs(6.0)).predictions}
    later = {p.target_id: p for p in tracker.step(_obs(6.5)).predictions}
    # a walks east at 1.2 m/s: its t + H moves east 0.6 m in 0.5 s; c stands still
    assert later["a"].mean_m[0] - first["a"].mean_m[0] == pytest.approx(0.6, abs=0.05)
    assert later["c"].mean_m == pytest.approx(first["c"].mean_m, abs=0.05)


def test_stale_and_hovering_have_no_prediction() -> None:
    tracker = _tracker(False)
    tracker.mark_stale("b")
    out = tracker.step(_obs(6.0))
    assert sorted(p.target_id for p in out.predictions) == ["a", "c"]
    for tid in ("a", "c"):
        tracker.mark_stale(tid)
    out = tracker.step(_obs(6.1))
    assert out.hovering and out.predictions == ()
