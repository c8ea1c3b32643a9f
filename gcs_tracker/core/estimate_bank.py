"""The target estimates of ``B`` runs x ``T`` slots as arrays, many fixes folded in at once.

The tracking cycle's estimator. :meth:`EstimateBank.update` applies
:func:`core.target_estimator.new_estimate` (a slot's first fix) and
:func:`core.target_estimator.update_estimate` (every later one) to any set of
(run, slot) fixes in one pass of array operations, the accumulators of eq. 2.4-2.6 held
as arrays (:func:`core.accumulators.push_arrays`). The scalar functions are the
reference the bank reproduces bit for bit (``tests/test_estimate_bank.py``); the live
tracker (one run, one fix at a time) and the offline batch (every run's fixes of a
step at once) go through the same :meth:`~EstimateBank.update`.

A fix is refused, and changes nothing, for the same reasons as the scalar functions
raise ``InputError``: a non-finite position or time, a negative or non-finite speed, a
non-finite course, a time not newer than the slot's previous fix, or a derived sample
that is not finite (a speed from a displacement over a vanishing interval).
:meth:`~EstimateBank.update` returns a code per fix (:data:`REFUSALS` names them).
Several fixes of one slot in one call are folded in their order.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.accumulators import (
    Accumulator,
    CircularAccumulator,
    push_arrays,
    std_arrays,
    unwrap_arrays,
    wrap_2pi_array,
    wrap_pi_array,
)
from gcs_tracker.core.params import EstimatorParams
from gcs_tracker.core.target_estimator import (
    UNKNOWN_COURSE_STD_RAD,
    ParticleInputs,
    TargetEstimate,
)
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntpArray = npt.NDArray[np.intp]
Codes = npt.NDArray[np.int8]

#: the accumulators of a slot (first axis of the accumulator arrays)
SPEED, COURSE, A_LON, A_LAT = 0, 1, 2, 3
#: refusal codes of :meth:`EstimateBank.update` (0: accepted), by what :data:`REFUSALS` says
ACCEPTED, BAD_POSITION, BAD_TIME, BAD_SPEED, BAD_COURSE, NOT_NEWER, BAD_SAMPLE = range(7)
REFUSALS = (
    "accepted",
    "a fix position must be 2 finite numbers",
    "a fix time must be finite",
    "speed_m_s must be finite and >= 0",
    "cog_rad must be finite",
    "the fix is not newer than the slot's previous fix",
    "a speed or acceleration derived from the fix is not finite",
)

# the derived speed and course with the scalar reference's math.hypot and math.atan2
_HYPOT = np.frompyfunc(math.hypot, 2, 1)
_ATAN2 = np.frompyfunc(math.atan2, 2, 1)


def _occurrence(key: IntpArray) -> IntpArray:
    """For each element, how many equal elements come before it."""
    order = np.argsort(key, kind="stable")
    k = key[order]
    start = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    rank_sorted = np.arange(k.size) - np.repeat(start, np.diff(np.r_[start, k.size]))
    rank: IntpArray = np.empty_like(rank_sorted)
    rank[order] = rank_sorted
    return rank


class EstimateBank:
    """Estimates of ``n_runs`` x ``n_targets`` slots (module docstring).

    Attributes
    ----------
    known : ndarray of bool, shape (B, T)
        Slots with an estimate.
    t_s, speed_m_s, cog_rad : ndarray, shape (B, T)
        Latest fix time (NaN: none), speed and course (0 while unknown).
    pos_m : ndarray, shape (B, T, 2)
        Latest fix position (0 where none).
    n_fixes : ndarray of int, shape (B, T)
    speed_known, course_known : ndarray of bool, shape (B, T)
    acc_n, acc_mean, acc_m : ndarray, shape (4, B, T)
        The accumulators ``SPEED, COURSE, A_LON, A_LAT`` (``n``, ``mean``, ``M``).
    course_offset_rad : ndarray, shape (B, T)
        The course accumulator's ``last_offset_rad``.
    """

    def __init__(self, n_runs: int, n_targets: int, params: EstimatorParams) -> None:
        self.params = params
        shape = (n_runs, n_targets)
        self.known: BoolArray = np.zeros(shape, np.bool_)
        self.t_s: FloatArray = np.full(shape, np.nan)
        self.pos_m: FloatArray = np.zeros((*shape, 2))
        self.speed_m_s: FloatArray = np.zeros(shape)
        self.cog_rad: FloatArray = np.zeros(shape)
        self.n_fixes: npt.NDArray[np.int64] = np.zeros(shape, np.int64)
        self.speed_known: BoolArray = np.zeros(shape, np.bool_)
        self.course_known: BoolArray = np.zeros(shape, np.bool_)
        self.acc_n: npt.NDArray[np.int64] = np.zeros((4, *shape), np.int64)
        self.acc_mean: FloatArray = np.zeros((4, *shape))
        self.acc_m: FloatArray = np.zeros((4, *shape))
        self.course_offset_rad: FloatArray = np.zeros(shape)

    _FIELDS = (
        ("known", 1, False),
        ("t_s", 1, np.nan),
        ("pos_m", 1, 0.0),
        ("speed_m_s", 1, 0.0),
        ("cog_rad", 1, 0.0),
        ("n_fixes", 1, 0),
        ("speed_known", 1, False),
        ("course_known", 1, False),
        ("acc_n", 2, 0),
        ("acc_mean", 2, 0.0),
        ("acc_m", 2, 0.0),
        ("course_offset_rad", 1, 0.0),
    )  # fmt: skip  (name, slot axis, empty value)

    def add_slots(self, n_new: int) -> None:
        """``n_new`` more (empty) slots in every run."""
        for name, axis, fill in self._FIELDS:
            a = getattr(self, name)
            pad = [(0, 0)] * a.ndim
            pad[axis] = (0, n_new)
            setattr(self, name, np.pad(a, pad, constant_values=fill))

    def clear(self, run: int, target: int) -> None:
        """Forget a slot's estimate."""
        for name, axis, fill in self._FIELDS:
            a = getattr(self, name)
            a[(slice(None),) * (axis - 1) + (run, target)] = fill

    # ---------------------------------------------------------------- update
    def update(
        self,
        runs: npt.ArrayLike,
        targets: npt.ArrayLike,
        t_s: npt.ArrayLike,
        pos_m: npt.ArrayLike,
        speed_m_s: npt.ArrayLike | None = None,
        cog_rad: npt.ArrayLike | None = None,
    ) -> Codes:
        """Fold fixes ``i`` (run ``runs[i]``, slot ``targets[i]``) in; a refusal code per fix.

        Parameters
        ----------
        runs, targets : array_like of int, shape (K,)
        t_s : array_like, shape (K,)
            GPS times of the fixes.
        pos_m : array_like, shape (K, 2)
            Positions (east, north).
        speed_m_s, cog_rad : array_like, shape (K,), or None
            The reported speeds and courses; None: not reported (derived, as by
            :func:`~core.target_estimator.update_estimate` given None).

        Returns
        -------
        ndarray of int8, shape (K,)
            0 for an accepted fix, else the index of its reason in :data:`REFUSALS`
            (the slot is unchanged by it).
        """
        rows, cols = np.asarray(runs, np.intp).ravel(), np.asarray(targets, np.intp).ravel()
        k = rows.size
        t = _per_fix(t_s, k)
        pos = np.asarray(pos_m, np.float64)
        speed = None if speed_m_s is None else _per_fix(speed_m_s, k)
        cog = None if cog_rad is None else _per_fix(cog_rad, k)
        if pos.shape != (k, 2) or cols.size != k:
            raise InputError(f"{k} fixes need targets (K,) and pos_m (K, 2), got {pos.shape}")
        rank = _occurrence(rows * self.known.shape[1] + cols) if k > 1 else np.zeros(k, np.intp)
        if not rank.any():
            return self._update_unique(rows, cols, t, pos, speed, cog)
        codes = np.zeros(k, np.int8)
        for r in range(int(rank.max()) + 1):  # a slot's fixes in their order
            sel = np.flatnonzero(rank == r)
            codes[sel] = self._update_unique(
                rows[sel], cols[sel], t[sel], pos[sel],
                None if speed is None else speed[sel], None if cog is None else cog[sel],
            )  # fmt: skip
        return codes

    def _update_unique(
        self,
        rows: IntpArray,
        cols: IntpArray,
        t: FloatArray,
        pos: FloatArray,
        speed: FloatArray | None,
        cog: FloatArray | None,
    ) -> Codes:
        """:meth:`update` for fixes of distinct slots."""
        code = np.zeros(rows.size, np.int8)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            checks = [
                (BAD_POSITION, ~np.all(np.isfinite(pos), axis=1)),
                (BAD_TIME, ~np.isfinite(t)),
                (BAD_SPEED, None if speed is None else ~(np.isfinite(speed) & (speed >= 0.0))),
                (BAD_COURSE, None if cog is None else ~np.isfinite(cog)),
                (NOT_NEWER, self.known[rows, cols] & ~(t - self.t_s[rows, cols] > 0.0)),
            ]
            for c, bad in checks:
                if bad is not None:
                    code[(code == ACCEPTED) & bad] = c
            old = self.known[rows, cols]
            first = np.flatnonzero((code == ACCEPTED) & ~old)
            if first.size:
                self._first_fixes(rows[first], cols[first], t[first], pos[first],
                                  _sub(speed, first), _sub(cog, first))  # fmt: skip
            later = np.flatnonzero((code == ACCEPTED) & old)
            if later.size:
                ok = self._later_fixes(rows[later], cols[later], t[later], pos[later],
                                       _sub(speed, later), _sub(cog, later))  # fmt: skip
                code[later[~ok]] = BAD_SAMPLE
        return code

    def _push(self, rows: IntpArray, cols: IntpArray, x: FloatArray, push: BoolArray) -> None:
        """Push ``x[a, k]`` into accumulator ``a`` of slot ``k`` where ``push[a, k]``.

        One :func:`~core.accumulators.push_arrays` for the four accumulators (the course
        sample unwrapped first, :func:`~core.accumulators.unwrap_arrays`).
        """
        at = (slice(None), rows, cols)
        n, mean, m = self.acc_n[at], self.acc_mean[at], self.acc_m[at]
        offset = self.course_offset_rad[rows, cols]
        x[COURSE] = unwrap_arrays(n[COURSE], mean[COURSE], offset, x[COURSE])
        n_new, mean_new, m_new = push_arrays(self.params.window_n, n, mean, m, x)
        offset_new = x[COURSE] - mean_new[COURSE]
        mean_new[COURSE] = wrap_2pi_array(mean_new[COURSE])
        self.acc_n[at] = np.where(push, n_new, n)
        self.acc_mean[at] = np.where(push, mean_new, mean)
        self.acc_m[at] = np.where(push, m_new, m)
        self.course_offset_rad[rows, cols] = np.where(push[COURSE], offset_new, offset)

    def _first_fixes(
        self,
        rows: IntpArray,
        cols: IntpArray,
        t: FloatArray,
        pos: FloatArray,
        speed: FloatArray | None,
        cog: FloatArray | None,
    ) -> None:
        """:func:`~core.target_estimator.new_estimate` for empty slots."""
        self.acc_n[:, rows, cols], self.acc_mean[:, rows, cols] = 0, 0.0
        self.acc_m[:, rows, cols], self.course_offset_rad[rows, cols] = 0.0, 0.0
        has_speed = speed is not None
        v = np.zeros(rows.size) if speed is None else speed
        psi = np.zeros(rows.size) if cog is None else cog
        # a course measured while (nearly) stationary is noise: leave it unknown
        course = (v >= self.params.min_speed_m_s) & (has_speed and cog is not None)
        push = np.zeros((4, rows.size), np.bool_)
        push[SPEED], push[COURSE] = has_speed, course
        self._push(rows, cols, np.array([v, psi, v, v]), push)
        self.t_s[rows, cols], self.pos_m[rows, cols], self.speed_m_s[rows, cols] = t, pos, v
        self.cog_rad[rows, cols] = np.where(course, wrap_2pi_array(psi), 0.0)
        self.n_fixes[rows, cols], self.known[rows, cols] = 1, True
        self.speed_known[rows, cols], self.course_known[rows, cols] = has_speed, course

    def _later_fixes(
        self,
        rows: IntpArray,
        cols: IntpArray,
        t: FloatArray,
        pos: FloatArray,
        speed: FloatArray | None,
        cog: FloatArray | None,
    ) -> BoolArray:
        """:func:`~core.target_estimator.update_estimate`; False where a sample is not finite."""
        p = self.params
        at = (rows, cols)
        dt = t - self.t_s[at]
        disp = pos - self.pos_m[at]
        if speed is None:
            speed = np.asarray(_HYPOT(disp[:, 0], disp[:, 1]), np.float64) / dt
        moving = speed >= p.min_speed_m_s
        if cog is None:  # clockwise from north: atan2(east, north)
            cog = np.asarray(_ATAN2(disp[:, 0], disp[:, 1]), np.float64)
        prev_v, prev_psi = self.speed_m_s[at], self.cog_rad[at]
        new_cog = np.where(moving, wrap_2pi_array(cog), prev_psi)
        a_lon = (speed - prev_v) / dt  # finite difference of v
        v_mid = 0.5 * (speed + prev_v)
        turning = moving & (prev_v >= p.min_speed_m_s)  # else stopped or starting: no turn
        a_lat = np.where(turning, v_mid * wrap_pi_array(new_cog - prev_psi) / dt, 0.0)
        with_lon = self.speed_known[at]
        with_lat = with_lon & self.course_known[at]
        bad = ~np.isfinite(speed) | (with_lon & ~np.isfinite(a_lon))
        bad |= with_lat & ~np.isfinite(a_lat)
        ok = ~bad
        push = np.array([ok, ok & moving, ok & with_lon, ok & with_lat])
        self._push(rows, cols, np.array([speed, new_cog, a_lon, a_lat]), push)
        r, c = rows[ok], cols[ok]
        self.t_s[r, c], self.pos_m[r, c], self.speed_m_s[r, c] = t[ok], pos[ok], speed[ok]
        self.cog_rad[r, c], self.n_fixes[r, c] = new_cog[ok], self.n_fixes[r, c] + 1
        self.speed_known[r, c] = True
        self.course_known[r, c] |= moving[ok]
        return ok

    # ----------------------------------------------------------------- reads
    def particle_inputs(self, rows: IntpArray, cols: IntpArray) -> ParticleInputs:
        """:func:`~core.target_estimator.stack_estimates` of the slots ``(rows[i], cols[i])``."""
        n_w, at = self.params.window_n, (rows, cols)
        n, m = self.acc_n[:, rows, cols], self.acc_m[:, rows, cols]
        std = np.empty((rows.size, 4))
        std[:, 0] = std_arrays(n_w, n[A_LAT], m[A_LAT])
        std[:, 1] = std_arrays(n_w, n[A_LON], m[A_LON])
        std[:, 2] = std_arrays(n_w, n[SPEED], m[SPEED])
        course_std = std_arrays(n_w, n[COURSE], m[COURSE])
        std[:, 3] = np.where(self.course_known[at], course_std, UNKNOWN_COURSE_STD_RAD)
        return ParticleInputs(
            pos_m=self.pos_m[at], t_fix_s=self.t_s[at], mean=self.mean_inputs(rows, cols), std=std
        )

    def mean_inputs(self, rows: IntpArray, cols: IntpArray) -> FloatArray:
        """``(a_lat, a_lon, v0, psi0)`` means of the slots, (K, 4), as ``ParticleInputs.mean``."""
        at = (rows, cols)
        mean = np.empty((rows.size, 4))
        mean[:, 0], mean[:, 1] = self.acc_mean[(A_LAT, *at)], self.acc_mean[(A_LON, *at)]
        mean[:, 2], mean[:, 3] = self.speed_m_s[at], self.cog_rad[at]
        return mean

    def estimate(self, run: int, target: int) -> TargetEstimate | None:
        """The slot's estimate as a :class:`TargetEstimate` (None if it has none)."""
        if not self.known[run, target]:
            return None
        n_w, at = self.params.window_n, (run, target)
        n, mean, m = self.acc_n[:, run, target], self.acc_mean[:, run, target], self.acc_m
        acc = [Accumulator(n_w, int(n[i]), float(mean[i]), float(m[(i, *at)])) for i in range(4)]
        pos = self.pos_m[at].copy()
        pos.flags.writeable = False
        course = CircularAccumulator(
            n_w, acc[COURSE].n, acc[COURSE].mean, acc[COURSE].m, float(self.course_offset_rad[at])
        )
        return TargetEstimate(
            t_s=float(self.t_s[at]), pos_m=pos, speed_m_s=float(self.speed_m_s[at]),
            cog_rad=float(self.cog_rad[at]), speed_acc=acc[SPEED], course_acc=course,
            a_lon_acc=acc[A_LON], a_lat_acc=acc[A_LAT], n_fixes=int(self.n_fixes[at]),
            speed_known=bool(self.speed_known[at]), course_known=bool(self.course_known[at]),
        )  # fmt: skip

    def set_estimate(self, run: int, target: int, est: TargetEstimate) -> None:
        """Put a scalar estimate into a slot (its window must be the bank's)."""
        at = (run, target)
        self.known[at], self.t_s[at], self.pos_m[at] = True, est.t_s, est.pos_m
        self.speed_m_s[at], self.cog_rad[at] = est.speed_m_s, est.cog_rad
        self.n_fixes[at] = est.n_fixes
        self.speed_known[at], self.course_known[at] = est.speed_known, est.course_known
        accs: tuple[Accumulator | CircularAccumulator, ...] = (
            est.speed_acc,
            est.course_acc,
            est.a_lon_acc,
            est.a_lat_acc,
        )  # fmt: skip  (the order of SPEED, COURSE, A_LON, A_LAT)
        for i, acc in enumerate(accs):
            self.acc_n[(i, *at)], self.acc_mean[(i, *at)] = acc.n, acc.mean
            self.acc_m[(i, *at)] = acc.m
        self.course_offset_rad[at] = est.course_acc.last_offset_rad


def _per_fix(values: npt.ArrayLike, k: int) -> FloatArray:
    """One float per fix (a single value is every fix's)."""
    a = np.asarray(values, np.float64)
    out: FloatArray = a if a.shape == (k,) else np.broadcast_to(a, (k,))
    return out


def _sub(a: FloatArray | None, idx: IntpArray) -> FloatArray | None:
    return None if a is None else a[idx]
