"""Target rejection (section 2.5, eq. 2.28-2.29)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs_tracker.core.params import RejectionParams
from gcs_tracker.core.rejection import (
    RejectionState,
    ceiling_dwell_s,
    score_targets,
    target_metrics,
    update_rejection,
)

PARAMS = RejectionParams()


def _loop_metrics(pos: np.ndarray, cog: np.ndarray, active: np.ndarray) -> tuple[list, list]:
    """Straightforward per-target loops, for comparison."""
    dist, course = [], []
    idx = [i for i in range(len(pos)) if active[i]]
    for j in range(len(pos)):
        if not active[j]:
            dist.append(0.0)
            course.append(0.0)
            continue
        others = [i for i in idx if i != j]
        cx = sum(pos[i][0] for i in others) / len(others)
        cy = sum(pos[i][1] for i in others) / len(others)
        dist.append(math.sqrt((pos[j][0] - cx) ** 2 + (pos[j][1] - cy) ** 2))
        mean = math.atan2(
            sum(math.sin(cog[i]) for i in others), sum(math.cos(cog[i]) for i in others)
        )
        d = (cog[j] - mean + math.pi) % (2 * math.pi) - math.pi
        course.append(abs(d))
    return dist, course


@settings(max_examples=60, deadline=None)
@given(
    pos=arrays(np.float64, (6, 2), elements=st.floats(-500, 500)),
    cog=arrays(np.float64, (6,), elements=st.floats(0, 2 * math.pi)),
    active=arrays(np.bool_, (6,)),
)
def test_metrics_match_loops(pos: np.ndarray, cog: np.ndarray, active: np.ndarray) -> None:
    if active.sum() < 2:
        active[:2] = True
    dist, course = target_metrics(pos, cog, active)
    d_ref, c_ref = _loop_metrics(pos, cog, active)
    np.testing.assert_allclose(dist, d_ref, atol=1e-9)
    # where the others' resultant vanishes the mean course is undefined: skip those
    for j in range(6):
        s = sum(math.sin(cog[i]) for i in range(6) if active[i] and i != j)
        c = sum(math.cos(cog[i]) for i in range(6) if active[i] and i != j)
        if math.hypot(s, c) > 1e-6:
            assert course[j] == pytest.approx(c_ref[j], abs=1e-9)


def test_course_difference_wraps() -> None:
    pos = np.zeros((3, 2))
    cog = np.radians([359.0, 1.0, 0.5])
    _, course = target_metrics(pos, cog, np.ones(3, dtype=bool))
    assert math.degrees(course[0]) == pytest.approx(1.75, abs=1e-6)  # not 358.25


@settings(max_examples=60, deadline=None)
@given(
    pos=arrays(np.float64, (5, 2), elements=st.floats(-500, 500)),
    cog=arrays(np.float64, (5,), elements=st.floats(0, 2 * math.pi)),
    edges=arrays(np.int64, (5,), elements=st.integers(0, 100)),
    active=arrays(np.bool_, (5,)),
    seed=st.integers(0, 1000),
)
def test_scores_bounded_and_permutation_equivariant(
    pos: np.ndarray, cog: np.ndarray, edges: np.ndarray, active: np.ndarray, seed: int
) -> None:
    scores = score_targets(pos, cog, edges, active, PARAMS)
    assert np.all(np.isneginf(scores[~active]))
    w_sum = PARAMS.w_distance + PARAMS.w_course + PARAMS.w_edge
    assert np.all((scores[active] >= -1e-12) & (scores[active] <= w_sum + 1e-9))
    perm = np.random.default_rng(seed).permutation(5)
    permuted = score_targets(pos[perm], cog[perm], edges[perm], active[perm], PARAMS)
    np.testing.assert_allclose(permuted, scores[perm], atol=1e-9)


def _group(rng: np.random.Generator, n: int, rogue: int | None) -> tuple[np.ndarray, np.ndarray]:
    pos = rng.normal(scale=15.0, size=(n, 2))
    cog = np.radians(90.0 + rng.normal(scale=5.0, size=n))
    if rogue is not None:
        pos[rogue] = [-180.0, 250.0]
        cog[rogue] = np.radians(90.0 + 165.0)
    return pos, cog


def _dwell(
    state: RejectionState,
    pos: np.ndarray,
    cog: np.ndarray,
    n_steps: int,
    z_vehicle: float = 195.0,
    z_planned: float = 200.0,
    t0: float = 0.0,
    active: np.ndarray | None = None,
) -> tuple[RejectionState, list]:
    decisions = []
    for k in range(n_steps):
        state, d = update_rejection(
            state,
            t0 + 0.1 * k,
            0.1,
            z_vehicle,
            z_planned,
            200.0,
            np.zeros(len(pos), dtype=bool),
            pos,
            cog,
            PARAMS,
            active,
        )
        if d is not None:
            decisions.append(d)
    return state, decisions


@pytest.mark.parametrize("rogue", [0, 2, 4])
def test_picks_the_rogue_after_the_dwell(rogue: int) -> None:
    rng = np.random.default_rng(rogue)
    pos, cog = _group(rng, 5, rogue)
    state, decisions = _dwell(RejectionState.initial(5), pos, cog, 19)  # 1.9 s
    assert decisions == []
    state, decisions = _dwell(state, pos, cog, 2, t0=1.9)
    assert len(decisions) == 1
    d = decisions[0]
    assert d.target_index == rogue and state.rejected[rogue] and state.rejected.sum() == 1
    assert d.distance[rogue] > 250.0 and math.degrees(d.course[rogue]) > 150.0
    assert f"target {rogue} rejected" in d.reason and "deg" in d.reason and " m," in d.reason
    named = d.reason_for("walker-7")
    assert named.startswith("target walker-7 rejected at t=") and named.count("walker-7") == 1
    assert named.split(" rejected", 1)[1] == d.reason.split(" rejected", 1)[1]


def test_edge_count_decides_when_motion_is_alike() -> None:
    pos = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    cog = np.zeros(4)
    state = RejectionState(0.0, np.array([0, 0, 40, 0]), np.zeros(4, dtype=bool))
    state, decisions = _dwell(state, pos, cog, 21)
    assert [d.target_index for d in decisions] == [2]


def test_no_rejection_at_min_active() -> None:
    pos, cog = _group(np.random.default_rng(7), 2, 1)
    _, decisions = _dwell(RejectionState.initial(2), pos, cog, 100)
    assert decisions == []
    # three tracked, one of them stale (inactive): still only two to choose from
    pos, cog = _group(np.random.default_rng(8), 3, 2)
    active = np.array([True, True, False])
    _, decisions = _dwell(RejectionState.initial(3), pos, cog, 100, active=active)
    assert decisions == []


def test_no_second_rejection_while_descending() -> None:
    pos, cog = _group(np.random.default_rng(9), 5, 3)
    state, decisions = _dwell(RejectionState.initial(5), pos, cog, 25)
    assert [d.target_index for d in decisions] == [3]
    # the plan for the remaining four drops to 120 m; the vehicle is still up high
    state, decisions = _dwell(state, pos, cog, 100, z_vehicle=195.0, z_planned=120.0)
    assert decisions == [] and state.near_ceiling_s == 0.0
    # ... and the vehicle leaving the ceiling band also resets the dwell
    state, decisions = _dwell(state, pos, cog, 100, z_vehicle=170.0, z_planned=200.0)
    assert decisions == []
    # if the remaining group again needs the ceiling, a second rejection is allowed
    state, decisions = _dwell(state, pos, cog, 25)
    assert len(decisions) == 1 and decisions[0].target_index != 3
    assert state.rejected.sum() == 2


def test_disabled_never_rejects_and_edges_count_only_active() -> None:
    pos, cog = _group(np.random.default_rng(10), 4, 0)
    state = RejectionState(0.0, np.zeros(4, dtype=np.int64), np.array([False, True, False, False]))
    for _ in range(50):
        state, d = update_rejection(
            state,
            0.0,
            0.1,
            199.0,
            200.0,
            200.0,
            np.ones(4, dtype=bool),
            pos,
            cog,
            RejectionParams(enabled=False),
        )
        assert d is None
    assert list(state.edge_counts) == [50, 0, 50, 50]


def test_bad_shapes_are_refused() -> None:
    pos, cog = _group(np.random.default_rng(11), 3, None)
    with pytest.raises(ValueError, match="expected 3 targets"):
        update_rejection(
            RejectionState.initial(3), 0, 0.1, 0, 0, 200, np.zeros(2, bool), pos, cog, PARAMS
        )


alt = st.floats(0.0, 300.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 10.0), alt, alt), min_size=1, max_size=12))
def test_ceiling_dwell_grows_only_while_vehicle_and_plan_are_near_the_ceiling(
    rows: list[tuple[float, float, float]],
) -> None:
    z_max_m, dt_s = 200.0, 0.1  # within 10 %: at or above 180 m
    dwell0, z_veh, z_plan = (np.array(c) for c in zip(*rows, strict=True))
    got = ceiling_dwell_s(dwell0, z_veh, z_plan, z_max_m, dt_s, PARAMS)
    for i, (d, zv, zp) in enumerate(rows):
        assert got[i] == (d + dt_s if zv >= 180.0 and zp >= 180.0 else 0.0)
    assert float(ceiling_dwell_s(1.0, 190.0, math.nan, z_max_m, dt_s, PARAMS)) == 0.0
