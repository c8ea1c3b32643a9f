"""Monte-Carlo target scenarios (the paper's section 3.1; docs/MODEL.md, "Simulation set-up").

For each run a recording of the chosen kind is drawn at random (the real traces of the
catalogue, :mod:`gcs_tracker.sim.traces`, or on request a synthetic track from
:mod:`gcs_tracker.sim.generator`) and five
targets are made from it by small perturbations, all from one seed:

- heading: the track is rotated about its start by ``N(0, 5 deg)``;
- speed: time runs ``N(1, 0.05)`` times as fast along the recording;
- start time: each target starts ``U(0, 5) s`` further along the recording;
- start location: offset by ``N(0, 5 m)`` per axis.

Optionally one target is a rogue (the rejection study, Table 3.2): its heading is turned
by ``U(150, 180) deg`` of random sign against the group (our standard case).

Target ``i`` at scenario time ``tau`` sits where the recording is at
``b = a + s_i (tau + d_i)`` (``a`` the random start of the recording window), rotated by
``delta_i`` about the recording's position at ``a`` and offset by ``o_i``.

Every draw depends on the session length ``duration_s`` (the window must fit the
recording), so a scenario of another length is another session. A ``tail_s`` runs the
grid on beyond ``duration_s`` without changing a draw: the live demo replays
``duration_s`` plus its take-off allowance and so flies the targets that
``gcs-tracker simulate`` flies for ``duration_s``.
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.errors import TraceError
from gcs_tracker.sim.generator import generate_trace
from gcs_tracker.sim.trace_cleaning import KINDS
from gcs_tracker.sim.traces import CatalogueScan, Trace, scan_catalogue

FloatArray = npt.NDArray[np.float64]

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Perturbation:
    """Sizes of the per-target perturbations (docs/MODEL.md, "Simulation set-up")."""

    heading_std_rad: float = math.radians(5.0)
    speed_scale_std: float = 0.05
    start_shift_max_s: float = 5.0
    offset_std_m: float = 5.0
    rogue_turn_rad: tuple[float, float] = (math.radians(150.0), math.radians(180.0))


@dataclass(frozen=True)
class Fixes:
    """GPS fixes drawn from a scenario.

    ``t_fix_s`` (m,) GPS time of each fix (common to all targets); ``t_rx_s`` (m,) when
    it arrives (``t_fix_s + latency``); ``pos_m`` (T, m, 2) measured east/north (truth
    plus noise); ``speed_m_s`` and ``cog_rad`` (T, m) true values at ``t_fix_s``.
    """

    t_fix_s: FloatArray
    t_rx_s: FloatArray
    pos_m: FloatArray
    speed_m_s: FloatArray
    cog_rad: FloatArray


@dataclass(frozen=True)
class Scenario:
    """Truth motion of ``T`` targets on a common uniform grid.

    Attributes
    ----------
    kind, source : str
        Target kind and the recording (with its window) the targets were made from.
    t_s : ndarray, shape (n,)
        ``0, dt, ..., duration``.
    pos_m : ndarray, shape (T, n, 2)
        East/north positions.
    speed_m_s, cog_rad : ndarray, shape (T, n)
        Ground speed and course (0 = north, clockwise, [0, 2 pi)).
    rogue : int or None
        Index of the dissimilar target, if any.
    heading_rad, speed_scale, start_shift_s : ndarray, shape (T,)
        The drawn perturbations (the rogue's heading includes its turn).
    start_offset_m : ndarray, shape (T, 2)
    recording_start_s : float
        ``a``: where on the recording's time axis the scenario starts.
    """

    kind: str
    source: str
    t_s: FloatArray
    pos_m: FloatArray
    speed_m_s: FloatArray
    cog_rad: FloatArray
    rogue: int | None
    heading_rad: FloatArray
    speed_scale: FloatArray
    start_shift_s: FloatArray
    start_offset_m: FloatArray
    recording_start_s: float = 0.0

    @property
    def n_targets(self) -> int:
        return int(self.pos_m.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def sample(self, t_s: npt.ArrayLike) -> FloatArray:
        """True positions at time(s) ``t_s`` (linear interpolation, clamped at the ends).

        Returns shape (T, 2) for a scalar time, (T, m, 2) for times of shape (m,).
        """
        t = np.asarray(t_s, dtype=np.float64)
        flat = np.atleast_1d(t)
        out = np.stack(
            [
                np.stack([np.interp(flat, self.t_s, self.pos_m[i, :, k]) for k in range(2)], -1)
                for i in range(self.n_targets)
            ]
        )
        return out[:, 0] if t.ndim == 0 else out

    def fixes(
        self,
        rate_hz: float = 1.0,
        noise_m: float = 0.0,
        latency_s: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> Fixes:
        """Fixes every ``1 / rate_hz`` s from t = 0, with white position noise (std per
        axis, metres) and a constant latency. ``rng`` is required when ``noise_m > 0``."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if noise_m < 0 or latency_s < 0:
            raise ValueError("noise_m and latency_s must be >= 0")
        m = math.floor(self.duration_s * rate_hz + 1e-9) + 1
        t_fix = self.t_s[0] + np.arange(m) / rate_hz
        pos = self.sample(t_fix)
        if noise_m > 0:
            if rng is None:
                raise ValueError("noise_m > 0 needs a numpy.random.Generator")
            pos = pos + rng.normal(0.0, noise_m, size=pos.shape)
        speed = np.stack([np.interp(t_fix, self.t_s, s) for s in self.speed_m_s])
        cog = np.stack(
            [np.interp(t_fix, self.t_s, np.unwrap(c)) % (2 * np.pi) for c in self.cog_rad]
        )
        return Fixes(t_fix, t_fix + latency_s, pos, speed, cog)


@dataclass(frozen=True)
class ScenarioBatch:
    """``B`` scenarios stacked for the vectorised simulator.

    ``t_s`` (n,), ``pos_m`` (B, T, n, 2), ``speed_m_s`` and ``cog_rad`` (B, T, n),
    ``rogue`` (B,) int (-1: none), ``sources`` (B,) recordings.
    """

    kind: str
    t_s: FloatArray
    pos_m: FloatArray
    speed_m_s: FloatArray
    cog_rad: FloatArray
    rogue: npt.NDArray[np.int64]
    sources: tuple[str, ...]


def _rotate_cw(vec: FloatArray, angle_rad: float) -> FloatArray:
    """Rotate east/north vectors clockwise by ``angle_rad`` (course increases by it)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]], -1)


def make_scenario(
    kind: str,
    rng: np.random.Generator,
    duration_s: float = 300.0,
    rogue: bool = False,
    traces: Sequence[Trace] | None = None,
    n_targets: int = 5,
    dt_s: float = 1.0,
    perturbation: Perturbation | None = None,
    tail_s: float = 0.0,
) -> Scenario:
    """One scenario of ``n_targets`` perturbed copies of a random recording.

    Parameters
    ----------
    kind : str
        "walk", "bike" or "car".
    rng : numpy.random.Generator
        The only source of randomness.
    duration_s : float
        Session length; the grid is ``0, dt_s, ..., duration_s``.
    rogue : bool
        Make one target (a random index) a rogue.
    traces : sequence of Trace, optional
        Recordings to draw from (only those of ``kind`` long enough are used). None
        generates a synthetic recording.
    n_targets : int
    dt_s : float
        Scenario grid step.
    perturbation : Perturbation, optional
    tail_s : float
        The grid runs to ``duration_s + tail_s``; every draw is that of ``duration_s``
        alone, so the first ``duration_s`` are the scenario without a tail. Where a
        recording ends within the tail, its targets stand at its end (speed 0).

    Raises
    ------
    TraceError
        If no given recording of ``kind`` is long enough.
    """
    if kind not in KINDS:
        raise TraceError(f"unknown target kind {kind!r}; expected one of {KINDS}")
    if n_targets < 1 or not duration_s > 0 or not dt_s > 0:
        raise ValueError("need n_targets >= 1, duration_s > 0 and dt_s > 0")
    if not (math.isfinite(tail_s) and tail_s >= 0):
        raise ValueError(f"tail_s must be finite and >= 0, got {tail_s!r}")
    pert = Perturbation() if perturbation is None else perturbation
    heading = rng.normal(0.0, pert.heading_std_rad, n_targets)
    scale = np.maximum(rng.normal(1.0, pert.speed_scale_std, n_targets), 0.5)
    shift = rng.uniform(0.0, pert.start_shift_max_s, n_targets)
    offset = rng.normal(0.0, pert.offset_std_m, (n_targets, 2))
    rogue_idx: int | None = None
    if rogue:
        rogue_idx = int(rng.integers(n_targets))
        turn = rng.uniform(*pert.rogue_turn_rad) * rng.choice((-1.0, 1.0))
        heading[rogue_idx] = turn
    need_s = float(np.max(scale)) * (duration_s + pert.start_shift_max_s) + 2.0

    if traces is None:
        # the tail's track continues the same generator's track, from a copy of it, so
        # that the draws after it (the window's start) are those without a tail
        longer = copy.deepcopy(rng) if tail_s > 0 else None
        base = generate_trace(kind, need_s + 5.0, rng, name=f"synthetic:{kind}")
        window_end_s = float(base.t_s[-1])
        if longer is not None:
            track_s = need_s + 5.0 + float(np.max(scale)) * tail_s
            base = generate_trace(kind, track_s, longer, name=f"synthetic:{kind}")
    else:
        pool = [tr for tr in traces if tr.kind == kind and tr.duration_s >= need_s]
        if not pool:
            raise TraceError(
                f"no {kind} recording of at least {need_s:.0f} s among {len(traces)} given"
            )
        base = pool[int(rng.integers(len(pool)))]
        window_end_s = float(base.t_s[-1])
    a = float(rng.uniform(base.t_s[0], window_end_s - need_s))

    n = math.floor((duration_s + tail_s) / dt_s + 1e-9) + 1
    t = dt_s * np.arange(n, dtype=np.float64)
    anchor = np.array([np.interp(a, base.t_s, base.pos_m[:, k]) for k in range(2)])
    cog_unwrapped = np.unwrap(base.cog_rad)
    pos = np.empty((n_targets, n, 2))
    speed = np.empty((n_targets, n))
    cog = np.empty((n_targets, n))
    for i in range(n_targets):
        b = a + scale[i] * (t + shift[i])
        p = np.stack([np.interp(b, base.t_s, base.pos_m[:, k]) for k in range(2)], -1)
        pos[i] = anchor + _rotate_cw(p - anchor, float(heading[i])) + offset[i]
        speed[i] = np.where(
            b <= base.t_s[-1], scale[i] * np.interp(b, base.t_s, base.speed_m_s), 0.0
        )
        cog[i] = (np.interp(b, base.t_s, cog_unwrapped) + heading[i]) % (2 * np.pi)
    return Scenario(
        kind=kind,
        source=f"{base.source}@{a:.1f}s",
        t_s=t,
        pos_m=pos,
        speed_m_s=speed,
        cog_rad=cog,
        rogue=rogue_idx,
        heading_rad=heading,
        speed_scale=scale,
        start_shift_s=shift,
        start_offset_m=offset,
        recording_start_s=a,
    )


def recordings_scan(
    kind: str, source: str = "auto"
) -> tuple[list[Trace] | None, CatalogueScan | None]:
    """Recordings for :func:`make_scenario` and the catalogue scan they came from.

    ``source``: "real" requires real traces of ``kind`` (TraceError naming where they were
    looked for if there is none); "auto" uses them when there are any, else synthetic
    tracks (logged as a warning); "synthetic" always gives ``(None, None)``. The scan says
    which files were loaded and which were skipped.
    """
    if source == "synthetic":
        return None, None
    if source not in ("auto", "real"):
        raise ValueError(f"source must be 'auto', 'real' or 'synthetic', got {source!r}")
    try:
        scan = scan_catalogue(kind)
        traces = scan.require().traces
    except TraceError as exc:
        if source == "real":
            raise
        _log.warning("%s; using synthetic %s tracks instead", exc, kind)
        return None, None
    if scan.missing:
        _log.info("%s", scan.summary())
    return traces, scan


def recordings(kind: str, source: str = "auto") -> list[Trace] | None:
    """The recordings of :func:`recordings_scan` (None: synthetic tracks)."""
    return recordings_scan(kind, source)[0]


def make_scenarios(
    kind: str,
    n_runs: int,
    seed: int,
    rogue: bool = False,
    duration_s: float = 300.0,
    source: str = "auto",
    traces: Sequence[Trace] | None = None,
    n_targets: int = 5,
    dt_s: float = 1.0,
    perturbation: Perturbation | None = None,
    tail_s: float = 0.0,
) -> list[Scenario]:
    """``n_runs`` independent scenarios; run ``r`` depends only on ``(seed, r)``.

    ``traces`` overrides ``source``; otherwise :func:`recordings` picks them once.
    ``tail_s``: see :func:`make_scenario`.
    """
    pool = recordings(kind, source) if traces is None else list(traces)
    children = np.random.SeedSequence(seed).spawn(n_runs)
    return [
        make_scenario(
            kind,
            np.random.default_rng(child),
            duration_s=duration_s,
            rogue=rogue,
            traces=pool,
            n_targets=n_targets,
            dt_s=dt_s,
            perturbation=perturbation,
            tail_s=tail_s,
        )
        for child in children
    ]


def stack_scenarios(scenarios: Sequence[Scenario]) -> ScenarioBatch:
    """Stack scenarios of one kind, grid and target count into arrays with a batch dim."""
    if not scenarios:
        raise ValueError("no scenarios to stack")
    first = scenarios[0]
    for sc in scenarios[1:]:
        if sc.kind != first.kind or sc.pos_m.shape != first.pos_m.shape:
            raise ValueError("scenarios differ in kind, grid or target count")
        if not np.array_equal(sc.t_s, first.t_s):
            raise ValueError("scenarios differ in their time grid")
    return ScenarioBatch(
        kind=first.kind,
        t_s=first.t_s,
        pos_m=np.stack([sc.pos_m for sc in scenarios]),
        speed_m_s=np.stack([sc.speed_m_s for sc in scenarios]),
        cog_rad=np.stack([sc.cog_rad for sc in scenarios]),
        rogue=np.array([-1 if sc.rogue is None else sc.rogue for sc in scenarios], np.int64),
        sources=tuple(sc.source for sc in scenarios),
    )
