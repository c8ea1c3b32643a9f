"""The vectorised estimator (core.estimate_bank) against the scalar reference, bit for bit.

:class:`EstimateBank` folds many (run, slot) fixes in at once; every slot's estimate must
equal what :func:`new_estimate` / :func:`update_estimate` make from the same fixes in the
same order (refusals included), and the arrays the predictor and the nominal paths read
must equal :func:`stack_estimates` of those estimates. Runs and slots differ in number
(3 x 4) so that a run/slot index swap cannot go unnoticed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tracker.core.accumulators import (
    Accumulator,
    CircularAccumulator,
    push_arrays,
    push_circular_arrays,
    std_arrays,
)
from gcs_tracker.core.estimate_bank import (
    ACCEPTED,
    BAD_COURSE,
    BAD_POSITION,
    BAD_SAMPLE,
    BAD_SPEED,
    BAD_TIME,
    NOT_NEWER,
    REFUSALS,
    EstimateBank,
)
from gcs_tracker.core.params import EstimatorParams, TrackerParams
from gcs_tracker.core.target_estimator import (
    TargetEstimate,
    new_estimate,
    stack_estimates,
    update_estimate,
)
from gcs_tracker.core.tracking_cycle import TrackingCycle
from gcs_tracker.errors import InputError

PARAMS = EstimatorParams(window_n=4, min_speed_m_s=0.5)  # a short window: forgetting soon
N_B, N_T = 3, 4

Key = tuple[int, int]


def _fields(e: TargetEstimate) -> tuple[object, ...]:
    return (
        e.t_s, tuple(e.pos_m.tolist()), e.speed_m_s, e.cog_rad, e.speed_acc, e.course_acc,
        e.a_lon_acc, e.a_lat_acc, e.n_fixes, e.speed_known, e.course_known,
    )  # fmt: skip


def _reference(
    ref: dict[Key, TargetEstimate],
    key: Key,
    fix: tuple[float, np.ndarray, float | None, float | None],
) -> bool:
    """Fold one fix into the scalar reference; False if it refuses it."""
    t, pos, v, c = fix
    try:
        if not np.all(np.isfinite(pos)):
            raise InputError("position")
        old = ref.get(key)
        if old is None:
            ref[key] = new_estimate(t, pos, v, c, PARAMS)
        else:
            ref[key] = update_estimate(old, t, pos, v, c, PARAMS)
    except InputError:
        return False
    return True


def _random_call(
    rng: np.random.Generator, clock: np.ndarray, where: np.ndarray, reported: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """A call's fixes: moving, stopping, turning across north, and every kind of bad one."""
    k = int(rng.integers(1, 9))
    rows = rng.integers(0, N_B, k)
    cols = rng.integers(0, N_T, k)  # duplicates happen: a slot's fixes in their order
    t = np.empty(k)
    pos = np.empty((k, 2))
    for i in range(k):
        b, j = rows[i], cols[i]
        tiny = 1e-6 if reported else 1e-300  # a derived speed over 1e-300 s is infinite
        step = rng.choice([1.0, 0.7, 0.0, -0.5, tiny], p=[0.6, 0.2, 0.08, 0.07, 0.05])
        clock[b, j] += step  # 0 and -0.5: a fix from the past
        t[i] = clock[b, j]
        where[b, j] += rng.normal(0.0, 4.0, 2) * rng.choice([1.0, 0.01])  # 0.01: stationary
        pos[i] = where[b, j]
    t[rng.random(k) < 0.03] = math.nan
    pos[rng.random(k) < 0.03, 1] = math.inf
    if not reported:
        return rows, cols, t, pos, None, None
    speed = np.abs(rng.normal(3.0, 3.0, k)) * rng.choice([1.0, 0.05], k)  # some below the floor
    speed[rng.random(k) < 0.04] = -1.0
    speed[rng.random(k) < 0.03] = math.nan
    cog = rng.uniform(-1.0, 8.0, k)  # outside [0, 2 pi): wrapped
    cog[rng.random(k) < 0.5] = rng.choice([0.01, 2 * math.pi - 0.01])  # crossing north
    cog[rng.random(k) < 0.03] = math.inf
    return rows, cols, t, pos, speed, cog


def _check_bank(bank: EstimateBank, ref: dict[Key, TargetEstimate]) -> None:
    for b in range(N_B):
        for j in range(N_T):
            got, want = bank.estimate(b, j), ref.get((b, j))
            assert (got is None) == (want is None), (b, j)
            if got is not None and want is not None:
                assert _fields(got) == _fields(want), (b, j)
    keys = sorted(ref)
    if keys:
        rows, cols = (np.array(a, dtype=np.intp) for a in zip(*keys, strict=True))
        got_in, want_in = bank.particle_inputs(rows, cols), stack_estimates([ref[k] for k in keys])
        for name in ("pos_m", "t_fix_s", "mean", "std"):
            np.testing.assert_array_equal(getattr(got_in, name), getattr(want_in, name), name)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_bank_folds_fixes_in_as_the_scalar_estimator_does(seed: int) -> None:
    rng = np.random.default_rng(seed)
    bank = EstimateBank(N_B, N_T, PARAMS)
    ref: dict[Key, TargetEstimate] = {}
    clock, where = np.zeros((N_B, N_T)), np.zeros((N_B, N_T, 2))
    refused = accepted = 0
    for call in range(150):
        if call == 90:  # a slot given up and reused: its next fix starts afresh
            bank.clear(1, 2)
            ref.pop((1, 2), None)
        rows, cols, t, pos, v, c = _random_call(rng, clock, where, reported=call % 3 != 0)
        codes = bank.update(rows, cols, t, pos, v, c)
        for i in range(rows.size):
            fix = (float(t[i]), pos[i], None if v is None else float(v[i]),
                   None if c is None else float(c[i]))  # fmt: skip
            ok = _reference(ref, (int(rows[i]), int(cols[i])), fix)
            assert (codes[i] == ACCEPTED) == ok, (call, i, codes[i])
            accepted, refused = accepted + ok, refused + (not ok)
        _check_bank(bank, ref)
    assert accepted > 300 and refused > 40  # both paths, every kind of refusal, exercised


def test_each_refusal_has_its_code_and_changes_nothing() -> None:
    bank = EstimateBank(2, 1, PARAMS)
    assert bank.update(
        [0, 1], [0, 0], [1.0, 0.0], [[0.0, 0.0], [5.0, 5.0]], [2.0, 2.0], [0.1, 0.2]
    ).tolist() == [0, 0]
    before = [_fields(e) for e in (bank.estimate(0, 0), bank.estimate(1, 0)) if e is not None]
    cases = [
        (2.0, [math.nan, 0.0], 2.0, 0.1, BAD_POSITION),
        (math.inf, [1.0, 0.0], 2.0, 0.1, BAD_TIME),
        (2.0, [1.0, 0.0], -0.1, 0.1, BAD_SPEED),
        (2.0, [1.0, 0.0], 2.0, math.nan, BAD_COURSE),
        (1.0, [1.0, 0.0], 2.0, 0.1, NOT_NEWER),  # the same time
        (0.5, [1.0, 0.0], 2.0, 0.1, NOT_NEWER),  # from the past
    ]
    for t, pos, v, c, code in cases:
        assert bank.update([0], [0], [t], [pos], [v], [c]).tolist() == [code]
    # a derived speed over a vanishing interval is infinite: refused
    assert bank.update([1], [0], [1e-310], [[9.0, 9.0]]).tolist() == [BAD_SAMPLE]
    after = [_fields(e) for e in (bank.estimate(0, 0), bank.estimate(1, 0)) if e is not None]
    assert after == before
    assert len(REFUSALS) == BAD_SAMPLE + 1


def test_a_batch_through_the_cycle_is_the_live_path_fix_by_fix() -> None:
    """add_fixes of many runs' fixes = add_fix one at a time (the live tracker's path)."""
    rng = np.random.default_rng(7)
    params = TrackerParams(estimator=PARAMS)
    batch = TrackingCycle(params, N_T, [np.random.default_rng(i) for i in range(N_B)])
    single = TrackingCycle(params, N_T, [np.random.default_rng(i) for i in range(N_B)])
    clock, where = np.zeros((N_B, N_T)), np.zeros((N_B, N_T, 2))
    for call in range(60):
        rows, cols, t, pos, v, c = _random_call(rng, clock, where, reported=call % 2 == 0)
        batch.set_stale(int(rows[0]), int(cols[0]))
        single.set_stale(int(rows[0]), int(cols[0]))
        codes = batch.add_fixes(rows, cols, t, pos, v, c)
        for i in range(rows.size):
            vi, ci = (None if a is None else float(a[i]) for a in (v, c))
            try:
                single.add_fix(int(rows[i]), int(cols[i]), float(t[i]), pos[i], vi, ci)
                assert codes[i] == ACCEPTED
            except InputError as exc:
                assert str(exc).startswith(REFUSALS[codes[i]])
        np.testing.assert_array_equal(batch.n_bad_fixes, single.n_bad_fixes)
        np.testing.assert_array_equal(batch.stale, single.stale)
        np.testing.assert_array_equal(batch.known, single.known)
        for b in range(N_B):
            for j in range(N_T):
                e1, e2 = batch.estimate(b, j), single.estimate(b, j)
                assert (e1 is None and e2 is None) or (
                    e1 is not None and e2 is not None and _fields(e1) == _fields(e2)
                )
    assert batch.n_bad_fixes.sum() > 5


def test_a_bad_position_shape_is_refused_and_counted() -> None:
    cyc = TrackingCycle(TrackerParams(), 1, [np.random.default_rng(0)])
    with pytest.raises(InputError, match="2 finite numbers"):
        cyc.add_fix(0, 0, 1.0, np.zeros(3), 1.0, 0.0)
    assert cyc.n_bad_fixes.tolist() == [1] and cyc.estimate(0, 0) is None


def test_the_accumulator_arrays_push_as_the_scalar_accumulators_do() -> None:
    """Many accumulators well past the window (the forgetting branch squares as ``**``)."""
    rng = np.random.default_rng(3)
    n_acc, window = 2000, 5
    scalars = [Accumulator(window) for _ in range(n_acc)]
    circles = [CircularAccumulator(window) for _ in range(n_acc)]
    n = np.zeros(n_acc, np.int64)
    mean, m = np.zeros(n_acc), np.zeros(n_acc)
    cn, cmean, cm, coff = (
        np.zeros(n_acc, np.int64),
        np.zeros(n_acc),
        np.zeros(n_acc),
        np.zeros(n_acc),
    )
    for _ in range(14):
        x = rng.normal(0.0, 3.0, n_acc) * 10.0 ** rng.uniform(-3, 3, n_acc)
        psi = rng.uniform(-10.0, 10.0, n_acc)
        n, mean, m = push_arrays(window, n, mean, m, x)
        cn, cmean, cm, coff = push_circular_arrays(window, cn, cmean, cm, coff, psi)
        scalars = [a.push(float(xi)) for a, xi in zip(scalars, x, strict=True)]
        circles = [a.push(float(pi)) for a, pi in zip(circles, psi, strict=True)]
        assert [(a.n, a.mean, a.m) for a in scalars] == list(
            zip(n.tolist(), mean.tolist(), m.tolist(), strict=True)
        )
        want = [(a.n, a.mean, a.m, a.last_offset_rad) for a in circles]
        assert want == list(
            zip(cn.tolist(), cmean.tolist(), cm.tolist(), coff.tolist(), strict=True)
        )
        assert std_arrays(window, n, m).tolist() == [a.std for a in scalars]
