"""Cleaning, resampling and kinematics of recorded GPS tracks.

Real consumer-GPS tracks (data/traces/MANIFEST.md) contain repeated fixes,
single-fix glitches, permanent jumps, gaps and stationary spells. This module turns a
raw, time-stamped list of local-plane positions into clean segments on a uniform
time grid, and derives what the paper's estimator measures (section 2.1): ground
speed, course over ground (0 = north, clockwise), longitudinal acceleration (finite
difference of speed) and lateral acceleration ``a_lat = v * dpsi/dt`` (finite
difference of the angle-wrapped course, docs/MODEL.md, "Target estimator").

Nothing here reads files: :mod:`gcs_tracker.sim.trace_readers` does the I/O.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from gcs_tracker.errors import TraceError

FloatArray = npt.NDArray[np.float64]

KINDS = ("walk", "bike", "car")

# Fastest plausible ground speed per kind; a fix that implies more is a glitch or a jump.
# The MANIFEST's p95 speeds are 2.8 (walk), 13.3 (bike) and 28.8 (car) m/s; its glitches
# are 14.9 m/s (a walk), 20-25 m/s repeated-fix spikes (a bike) and > 45 m/s (a car).
SPEED_LIMIT_M_S = MappingProxyType({"walk": 8.0, "bike": 20.0, "car": 45.0})

# Per-sample flags of a resampled trace (bit mask, uint8).
FLAG_BRIDGED = 1  # the sample lies inside a bridged gap (interpolated over > 2.5 grid steps)
FLAG_GLITCH = 2  # the sample lies where glitch fixes were removed
FLAG_REPEAT = 4  # the sample lies where repeated (stuck) fixes were removed


@dataclass(frozen=True)
class CleaningOptions:
    """Thresholds of :func:`clean_fixes`.

    Attributes
    ----------
    speed_limit_m_s : float
        A fix implying a faster motion from the previous kept fix is a glitch (if a
        later fix returns within the limit) or a jump (the track is split there).
    max_burst : int
        Most consecutive glitch fixes looked across before declaring a jump.
    max_repeat_s : float
        Runs of identical positions lasting up to this long are device repeats (all but
        the first dropped); longer runs are stationary spells (first and last kept).
    max_gap_s : float
        Gaps up to this long are bridged by interpolation; longer ones split the track,
        unless the target barely moved across them (``stationary_gap_m``).
    stationary_gap_m : float
        A longer gap whose two ends lie closer than this is a stop without logging:
        bridged, not split.
    """

    speed_limit_m_s: float = 45.0
    max_burst: int = 10
    max_repeat_s: float = 3.0
    max_gap_s: float = 30.0
    stationary_gap_m: float = 25.0

    @classmethod
    def for_kind(cls, kind: str) -> CleaningOptions:
        """Defaults with the speed limit of ``kind`` ("walk", "bike" or "car")."""
        if kind not in SPEED_LIMIT_M_S:
            raise TraceError(f"unknown target kind {kind!r}; expected one of {KINDS}")
        return cls(speed_limit_m_s=SPEED_LIMIT_M_S[kind])


@dataclass(frozen=True)
class CleaningReport:
    """What :func:`clean_fixes` removed, bridged and split (counts of raw fixes)."""

    n_raw: int
    n_not_increasing: int  # time stamps not after the previous one
    n_repeated: int  # stuck fixes dropped
    n_glitch: int  # glitch fixes dropped
    n_jumps: int  # permanent jumps (the track was split there)
    n_gaps_bridged: int
    n_gaps_split: int
    max_bridged_gap_s: float
    n_segments: int

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class CleanSegment:
    """One continuous run of kept fixes, with the intervals where fixes were removed.

    ``t_s`` (m,), ``pos_m`` (m, 2); ``glitch_spans`` and ``repeat_spans`` (k, 2) hold
    [t_start, t_end] of the intervals around removed fixes.
    """

    t_s: FloatArray
    pos_m: FloatArray
    glitch_spans: FloatArray
    repeat_spans: FloatArray


def _as_spans(spans: list[tuple[float, float]]) -> FloatArray:
    return np.asarray(spans, dtype=np.float64).reshape(-1, 2)


def clean_fixes(
    t_s: npt.ArrayLike, pos_m: npt.ArrayLike, options: CleaningOptions
) -> tuple[list[CleanSegment], CleaningReport]:
    """Remove repeated fixes and glitches, split at jumps and long gaps.

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Fix times in seconds (any origin); non-increasing stamps are dropped.
    pos_m : array_like, shape (n, 2)
        East/north positions in metres.
    options : CleaningOptions

    Returns
    -------
    segments : list of CleanSegment
        Continuous pieces (at least 2 fixes each), in time order.
    report : CleaningReport

    Raises
    ------
    TraceError
        If the arrays are malformed or fewer than two usable fixes remain.
    """
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(pos_m, dtype=np.float64)
    if t.ndim != 1 or p.shape != (t.size, 2):
        raise TraceError(f"need t_s (n,) and pos_m (n, 2), got {t.shape} and {p.shape}")
    finite = np.isfinite(t) & np.all(np.isfinite(p), axis=1)
    t, p = t[finite], p[finite]
    n_raw = int(finite.size)

    # 1. strictly increasing time stamps (drop duplicates and back-steps)
    keep = np.ones(t.size, dtype=bool)
    last = -np.inf
    for i in range(t.size):
        if t[i] <= last:
            keep[i] = False
        else:
            last = t[i]
    n_not_increasing = int(np.count_nonzero(~keep))
    t, p = t[keep], p[keep]
    if t.size < 2:
        raise TraceError(f"fewer than two usable fixes ({t.size} of {n_raw})")

    # 2. repeated (stuck) positions: short runs are device repeats, long runs are stops
    keep = np.ones(t.size, dtype=bool)
    repeat_spans: list[tuple[float, float]] = []
    same = np.all(p[1:] == p[:-1], axis=1)
    i = 0
    while i < same.size:
        if not same[i]:
            i += 1
            continue
        j = i
        while j < same.size and same[j]:
            j += 1
        # fixes i..j share one position
        if t[j] - t[i] <= options.max_repeat_s:
            keep[i + 1 : j + 1] = False
            end = t[j + 1] if j + 1 < t.size else t[j]
            repeat_spans.append((float(t[i]), float(end)))
        else:
            keep[i + 1 : j] = False
        i = j
    n_repeated = int(np.count_nonzero(~keep))
    t, p = t[keep], p[keep]

    # 3. glitches and jumps against the speed limit (greedy, anchored on the last kept fix)
    pieces: list[list[int]] = [[0]]
    glitch_spans: list[tuple[float, float]] = []
    n_glitch = n_jumps = 0
    j = 1
    while j < t.size:
        a = pieces[-1][-1]
        if _speed(t, p, a, j) <= options.speed_limit_m_s:
            pieces[-1].append(j)
            j += 1
            continue
        back = next(
            (
                m
                for m in range(j + 1, min(j + 1 + options.max_burst, t.size))
                if _speed(t, p, a, m) <= options.speed_limit_m_s
            ),
            None,
        )
        if back is None:  # a permanent jump: start a new piece at j
            n_jumps += 1
            pieces.append([j])
            j += 1
        else:
            n_glitch += back - j
            glitch_spans.append((float(t[a]), float(t[back])))
            j = back

    # 4. gaps: bridge short ones (and stops without logging), split at long ones
    segments_idx: list[list[int]] = []
    n_bridged = n_split = 0
    max_bridged = 0.0
    nominal_dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    for piece in pieces:
        current = [piece[0]]
        for a, b in itertools.pairwise(piece):
            gap = t[b] - t[a]
            if gap > 2.5 * max(nominal_dt, 1.0):
                dist = float(np.hypot(*(p[b] - p[a])))
                if gap <= options.max_gap_s or dist <= options.stationary_gap_m:
                    n_bridged += 1
                    max_bridged = max(max_bridged, float(gap))
                else:
                    n_split += 1
                    segments_idx.append(current)
                    current = []
            current.append(b)
        segments_idx.append(current)

    segments = [
        CleanSegment(
            t_s=t[idx],
            pos_m=p[idx],
            glitch_spans=_as_spans(
                [s for s in glitch_spans if t[idx[0]] <= s[0] and s[1] <= t[idx[-1]]]
            ),
            repeat_spans=_as_spans(
                [s for s in repeat_spans if t[idx[0]] <= s[0] and s[1] <= t[idx[-1]]]
            ),
        )
        for idx in segments_idx
        if len(idx) >= 2
    ]
    if not segments:
        raise TraceError("no segment of two or more fixes survives cleaning")
    report = CleaningReport(
        n_raw=n_raw,
        n_not_increasing=n_not_increasing,
        n_repeated=n_repeated,
        n_glitch=n_glitch,
        n_jumps=n_jumps,
        n_gaps_bridged=n_bridged,
        n_gaps_split=n_split,
        max_bridged_gap_s=max_bridged,
        n_segments=len(segments),
    )
    return segments, report


def _speed(t: FloatArray, p: FloatArray, a: int, b: int) -> float:
    return float(np.hypot(*(p[b] - p[a])) / (t[b] - t[a]))


def resample(
    segment: CleanSegment, dt_s: float = 1.0
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.uint8]]:
    """Linear interpolation of a clean segment onto a uniform grid.

    The grid is ``t0, t0 + dt, ...`` with ``t0 = ceil(t_first / dt) * dt``, ending at
    or before the last fix.

    Returns
    -------
    t_s : ndarray, shape (n,)
    pos_m : ndarray, shape (n, 2)
    flags : ndarray of uint8, shape (n,)
        ``FLAG_BRIDGED | FLAG_GLITCH | FLAG_REPEAT`` bits (bridged: bracketing fixes more
        than 2.5 grid steps apart).
    """
    if not dt_s > 0:
        raise TraceError(f"dt_s must be > 0, got {dt_s!r}")
    t0 = np.ceil(segment.t_s[0] / dt_s - 1e-9) * dt_s
    n = int(np.floor((segment.t_s[-1] - t0) / dt_s + 1e-9)) + 1
    if n < 2:
        raise TraceError(f"segment of {segment.t_s[-1] - segment.t_s[0]:.1f} s is too short")
    grid = t0 + dt_s * np.arange(n)
    pos = np.stack([np.interp(grid, segment.t_s, segment.pos_m[:, k]) for k in range(2)], axis=-1)
    flags = np.zeros(n, dtype=np.uint8)
    # a grid point is bridged when its bracketing fixes are more than 2.5 dt apart
    k = np.clip(np.searchsorted(segment.t_s, grid, side="right"), 1, segment.t_s.size - 1)
    wide = (segment.t_s[k] - segment.t_s[k - 1]) > 2.5 * dt_s + 1e-9
    flags[wide] |= FLAG_BRIDGED
    for spans, bit in ((segment.glitch_spans, FLAG_GLITCH), (segment.repeat_spans, FLAG_REPEAT)):
        for lo, hi in spans:
            flags[(grid > lo) & (grid < hi)] |= bit
    return grid, pos, flags


@dataclass(frozen=True)
class Kinematics:
    """Finite-difference kinematics of a uniformly sampled track, all shape (n,)."""

    speed_m_s: FloatArray
    cog_rad: FloatArray  # 0 = north, clockwise, in [0, 2 pi)
    a_lon_m_s2: FloatArray
    a_lat_m_s2: FloatArray


def wrap_pi(angle_rad: npt.ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return np.asarray((a + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def kinematics(pos_m: npt.ArrayLike, dt_s: float, min_speed_m_s: float = 0.2) -> Kinematics:
    """Speed, course and accelerations from positions on a uniform grid.

    Velocity is the central finite difference of position (one-sided at the ends).
    Course is ``atan2(v_east, v_north)`` (0 = north, clockwise); below
    ``min_speed_m_s`` the course is held from the last moving sample (a standing target
    has no course). ``a_lon = d v / d t`` (section 2.1) and ``a_lat = v * d psi / d t``
    with the course difference wrapped to [-pi, pi).

    Parameters
    ----------
    pos_m : array_like, shape (n, 2)
        East/north positions, n >= 2.
    dt_s : float
        Grid step.
    min_speed_m_s : float
        Speed below which the course is held.
    """
    p = np.asarray(pos_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
        raise TraceError(f"pos_m must have shape (n >= 2, 2), got {p.shape}")
    vel = np.gradient(p, dt_s, axis=0)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    raw_cog = np.arctan2(vel[:, 0], vel[:, 1]) % (2.0 * np.pi)
    moving = speed >= min_speed_m_s
    if np.any(moving):
        # hold the last moving course; before the first movement use the first one
        idx = np.where(moving, np.arange(speed.size), 0)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(moving))
        idx[: first + 1] = first
        cog = raw_cog[idx]
    else:
        cog = np.zeros_like(speed)
    a_lon = np.gradient(speed, dt_s)
    dpsi = np.zeros_like(speed)
    dpsi[1:-1] = wrap_pi(cog[2:] - cog[:-2]) / (2.0 * dt_s)
    dpsi[0] = wrap_pi(cog[1] - cog[0]) / dt_s
    dpsi[-1] = wrap_pi(cog[-1] - cog[-2]) / dt_s
    return Kinematics(speed_m_s=speed, cog_rad=cog, a_lon_m_s2=a_lon, a_lat_m_s2=speed * dpsi)
