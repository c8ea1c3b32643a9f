"""Target estimator: finite-difference accelerations, derived velocity, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.params import EstimatorParams
from gcs_tracker.core.target_estimator import (
    UNKNOWN_COURSE_STD_RAD,
    ParticleInputs,
    TargetEstimate,
    new_estimate,
    stack_estimates,
    update_estimate,
)
from gcs_tracker.errors import InputError

PARAMS = EstimatorParams(window_n=10, min_speed_m_s=0.05)


def _run(
    fixes: list[tuple[float, tuple[float, float], float | None, float | None]],
) -> TargetEstimate:
    t0, p0, v0, c0 = fixes[0]
    est = new_estimate(t0, p0, v0, c0, PARAMS)
    for t, p, v, c in fixes[1:]:
        est = update_estimate(est, t, p, v, c, PARAMS)
    return est


def test_straight_line_positions_only() -> None:
    # 7 m/s on a course of 30 deg from north; speed and course derived from positions
    v, psi = 7.0, math.radians(30.0)
    fixes = [
        (float(k), (v * k * math.sin(psi), v * k * math.cos(psi)), None, None) for k in range(8)
    ]
    est = _run(fixes)
    assert est.speed_m_s == pytest.approx(v)
    assert est.cog_rad == pytest.approx(psi)
    assert est.a_lon_acc.mean == pytest.approx(0.0, abs=1e-9)
    assert est.a_lat_acc.mean == pytest.approx(0.0, abs=1e-9)
    assert est.speed_acc.std == pytest.approx(0.0, abs=1e-9)
    assert est.n_fixes == 8
    # first fix has no velocity, the second gives the first derived one: a_lon from the third
    assert est.a_lon_acc.n == 6


def test_circle_gives_centripetal_lateral_acceleration() -> None:
    # clockwise circle (seen from above) of radius R at speed v: course increases,
    # a_lat = +v^2 / R (independent: centripetal acceleration)
    r_m, v = 40.0, 5.0
    omega = v / r_m
    fixes = []
    for k in range(12):
        t = 0.5 * k
        ang = omega * t  # course angle clockwise from north
        pos = (r_m * (1 - math.cos(ang)), r_m * math.sin(ang))  # start at origin heading north
        fixes.append((t, pos, v, ang % (2 * math.pi)))
    est = _run(fixes)
    assert est.a_lat_acc.mean == pytest.approx(v**2 / r_m, rel=1e-9)
    assert est.a_lon_acc.mean == pytest.approx(0.0, abs=1e-12)


def test_accelerating_target() -> None:
    a = 0.8
    fixes = [(float(k), (0.0, 2.0 * k + 0.4 * k * k), 2.0 + a * k, 0.0) for k in range(6)]
    est = _run(fixes)
    assert est.a_lon_acc.mean == pytest.approx(a)
    assert est.a_lon_acc.std == pytest.approx(0.0, abs=1e-12)
    assert est.speed_acc.mean == pytest.approx(np.mean([2.0 + a * k for k in range(6)]))


def test_course_difference_is_wrapped_across_north() -> None:
    v = 10.0
    courses = [358.0, 0.0, 2.0, 4.0]
    fixes = [(float(k), (0.0, 10.0 * k), v, math.radians(c)) for k, c in enumerate(courses)]
    est = _run(fixes)
    # +2 deg per second at 10 m/s: a_lat = 10 * radians(2) / 1
    assert est.a_lat_acc.mean == pytest.approx(v * math.radians(2.0))
    assert est.course_acc.mean == pytest.approx(math.radians(1.0))
    assert est.course_acc.std == pytest.approx(np.std(np.radians([-2.0, 0, 2, 4]), ddof=1))


def test_stationary_target_holds_course() -> None:
    est = new_estimate(0.0, (0.0, 0.0), 3.0, math.radians(90.0), PARAMS)
    est = update_estimate(est, 1.0, (3.0, 0.0), 3.0, math.radians(90.0), PARAMS)
    n_course = est.course_acc.n
    # GPS noise while standing: course reports jump around, speed is tiny
    for k, noisy in enumerate([10.0, 250.0, 170.0]):
        est = update_estimate(
            est, 2.0 + k, (3.0 + 0.01 * k, 0.0), 0.01, math.radians(noisy), PARAMS
        )
    assert est.cog_rad == pytest.approx(math.radians(90.0))
    assert est.course_acc.n == n_course
    assert est.a_lat_acc.mean == pytest.approx(0.0)  # stopped: zero lateral acceleration
    # derived (no speed/course in the fix) jitter of a few mm is also below min_speed
    est2 = update_estimate(est, 10.0, (3.02, 0.001), None, None, PARAMS)
    assert est2.cog_rad == est.cog_rad


def test_rejects_non_newer_and_non_finite_fixes() -> None:
    est = new_estimate(5.0, (1.0, 2.0), 1.0, 0.5, PARAMS)
    snapshot = (est.t_s, est.pos_m.copy(), est.speed_acc, est.n_fixes)
    bad = [
        (5.0, (1.0, 2.0), 1.0, 0.5),  # same time
        (4.0, (1.0, 2.0), 1.0, 0.5),  # older
        (6.0, (math.nan, 2.0), 1.0, 0.5),
        (6.0, (1.0, 2.0), math.inf, 0.5),
        (6.0, (1.0, 2.0), -1.0, 0.5),
        (6.0, (1.0, 2.0), 1.0, math.nan),
        (math.nan, (1.0, 2.0), 1.0, 0.5),
        (6.0, (1.0, 2.0, 3.0), 1.0, 0.5),
    ]
    for t, p, v, c in bad:
        with pytest.raises(InputError):
            update_estimate(est, t, p, v, c, PARAMS)
    assert (est.t_s, est.speed_acc, est.n_fixes) == (snapshot[0], snapshot[2], snapshot[3])
    np.testing.assert_array_equal(est.pos_m, snapshot[1])
    with pytest.raises(ValueError):
        est.pos_m[0] = 3.0  # read-only
    with pytest.raises(InputError):
        new_estimate(0.0, (math.inf, 0.0), None, None, PARAMS)


def test_stack_estimates_layout() -> None:
    a = _run(
        [(0.0, (0.0, 0.0), 2.0, 0.1), (1.0, (0.0, 2.0), 2.5, 0.2), (2.0, (0.0, 4.5), 2.0, 0.1)]
    )
    b = new_estimate(1.5, (10.0, -3.0), None, None, PARAMS)
    inp = stack_estimates([a, b])
    assert isinstance(inp, ParticleInputs)
    assert inp.n_targets == 2
    np.testing.assert_allclose(inp.pos_m, [[0.0, 4.5], [10.0, -3.0]])
    np.testing.assert_allclose(inp.t_fix_s, [2.0, 1.5])
    # order (a_lat, a_lon, v0, psi0)
    assert inp.mean[0, 1] == pytest.approx(0.0)  # +0.5 then -0.5
    assert inp.std[0, 1] == pytest.approx(np.std([0.5, -0.5], ddof=1))
    assert inp.mean[0, 2] == 2.0 and inp.mean[0, 3] == pytest.approx(0.1)
    assert inp.std[0, 2] == pytest.approx(np.std([2.0, 2.5, 2.0], ddof=1))
    assert inp.std[1, 3] == UNKNOWN_COURSE_STD_RAD
    assert stack_estimates([]).mean.shape == (0, 4)
    with pytest.raises(InputError):
        ParticleInputs(inp.pos_m, inp.t_fix_s, inp.mean, -inp.std - 1.0)


fix_steps = st.lists(
    st.tuples(
        st.floats(0.05, 5.0),  # dt
        st.floats(-50.0, 50.0),  # de
        st.floats(-50.0, 50.0),  # dn
        st.one_of(st.none(), st.floats(0.0, 40.0)),
        st.one_of(st.none(), st.floats(-10.0, 10.0)),
    ),
    min_size=1,
    max_size=25,
)


@settings(max_examples=60)
@given(fix_steps)
def test_any_valid_sequence_gives_sane_state(
    steps: list[tuple[float, float, float, float | None, float | None]],
) -> None:
    est = new_estimate(0.0, (0.0, 0.0), None, None, PARAMS)
    t, e, n = 0.0, 0.0, 0.0
    for dt, de, dn, v, c in steps:
        t, e, n = t + dt, e + de, n + dn
        est = update_estimate(est, t, (e, n), v, c, PARAMS)
    assert 0.0 <= est.cog_rad < 2 * math.pi
    assert 0.0 <= est.course_acc.mean < 2 * math.pi
    assert est.course_known or est.cog_rad == 0.0  # finite, 0 rad while unknown
    inp = stack_estimates([est])
    assert np.all(np.isfinite(inp.mean)) and np.all(inp.std >= 0.0)
    assert est.n_fixes == len(steps) + 1
