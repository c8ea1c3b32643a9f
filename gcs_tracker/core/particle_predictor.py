"""Particle prediction of target motion over the planning horizon (eq. 2.1-2.3).

Each particle draws the four unknowns of eq. 2.1-2.3, ``(a_lat, a_lon, v0, psi0)``,
from independent Gaussians (``ParticleInputs.mean`` / ``.std``) and is integrated by
cumulative trapezoid from its target's latest fix to ``t_now + [0, dt, ..., H]``:

    xdot = (a_lon t + v0) sin psi(t)                          # eq. 2.1 (east)
    ydot = (a_lon t + v0) cos psi(t)                          # eq. 2.2 (north)
    psi(t) = psi0 + (a_lat / a_lon) ln((v0 + a_lon t) / v0)   # eq. 2.3, a_lon != 0
    psi(t) = psi0 + a_lat t / v0                              # eq. 2.3, a_lon ~ 0

Guards (PAPER-NOTES "Targets and the particle filter"):

- a sampled ``v0 < 0`` is clamped to 0 (speed is a magnitude);
- speed ``v0 + a_lon t`` is clamped at 0: a stopping target stops, it never reverses;
- the turn rate ``a_lat / v`` is evaluated with ``v >= v_floor`` (``min_speed_m_s``):
  the log of eq. 2.3 is clamped at ``ln(v_floor / v0)``, so a decelerating particle's
  course freezes when its speed falls below ``v_floor`` (instead of spinning up to
  infinity as ``v -> 0``) and a particle starting below ``v_floor`` turns as if it
  started at ``v_floor``;
- both branches of eq. 2.3 are one formula: ``|a_lon|`` is raised to at least
  ``A_LON_EPS`` inside the log term (``log1p`` keeps the small-``a_lon`` case exact to
  float32 precision), so no per-particle branch and no float64 log is needed.

Formulation for speed (about 10 ns per particle-step on one core, see ``bench.py``):
everything per node is float32 and in place in preallocated buffers, in blocks of
targets small enough for the L2 cache. ``psi`` costs one multiply, clamp, ``log1p``,
multiply and add; speed one multiply, add and clamp; then ``sin`` and ``cos`` and two
multiplies. The cumulative trapezoid over all nodes, plus the fix position, is one
matrix product per target with precomputed weights (BLAS sgemm), which is much cheaper
than numpy's cumulative sum. The result is stored planar, (T, P, 2, S), and returned as
a (T, P, S, 2) strided view.

A plan needs less than every particle at every node (eq. 2.7 and the altitude use the
particle means over the horizon and the particles at ``t + H`` only), and the mean of a
cumulative trapezoid is the cumulative trapezoid of the mean velocity. So
:func:`predict_summary` evaluates the velocities (the trigonometry, the irreducible
part), averages them over the particles first (one matrix-vector product per target) and
integrates only the mean (a cumulative sum), and gets each particle's position at the
``t + H`` of ``n_offsets`` later steps from one weighted sum over the nodes per offset.
Drawing is split from integrating (:func:`standard_draws`, ``draws=``) so that a caller
can assemble one call from several generators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import HorizonParams
from gcs_tracker.core.target_estimator import ParticleInputs
from gcs_tracker.errors import InputError

F32 = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]

#: smallest |a_lon| (m/s^2) inside the log term of eq. 2.3 (float32 kernel; the relative
#: error against the a_lon ~ 0 branch is about A_LON_EPS * t / (2 v0), below 1e-7)
A_LON_EPS = 1e-9
_A_LON_EPS_F64 = 1e-13
#: elements (targets x particles x points) per block of the horizon integration
_BLOCK_ELEMENTS = 1 << 16
#: elements (nodes x particles) per block of predict_summary: one target's nodes fit in L2
_SUMMARY_BLOCK_ELEMENTS = 1 << 16
#: default speed floor of the turn-rate guard, m/s (EstimatorParams.min_speed_m_s)
DEFAULT_MIN_SPEED_M_S = 0.05


def course_rad(
    a_lat: npt.ArrayLike,
    a_lon: npt.ArrayLike,
    v0: npt.ArrayLike,
    psi0: npt.ArrayLike,
    t_s: npt.ArrayLike,
    min_speed_m_s: float = DEFAULT_MIN_SPEED_M_S,
) -> FloatArray:
    """Course at time ``t_s`` after the fix: eq. 2.3 with the guards of this module.

    All arguments broadcast; float64. This is the reference form of what
    ``predict_particles`` evaluates in float32.
    """
    a_lat_ = np.asarray(a_lat, dtype=np.float64)
    a_lon_ = np.asarray(a_lon, dtype=np.float64)
    t = np.asarray(t_s, dtype=np.float64)
    v0e = np.maximum(np.maximum(np.asarray(v0, dtype=np.float64), 0.0), min_speed_m_s)
    a_eff = np.copysign(np.maximum(np.abs(a_lon_), _A_LON_EPS_F64), a_lon_)
    # ln((v0 + a_lon t) / v0), clamped at ln(v_floor / v0): course freezes below v_floor
    log_ratio = np.log1p(np.maximum(a_eff * t / v0e, min_speed_m_s / v0e - 1.0))
    out: FloatArray = np.asarray(psi0, dtype=np.float64) + (a_lat_ / a_eff) * log_ratio
    return out


def standard_draws(n_targets: int, n_particles: int, rng: np.random.Generator) -> F32:
    """The standard normals of one prediction: what ``predict_*(..., rng)`` would draw.

    Drawing is split from integration so that a caller can assemble one prediction call
    from several generators (e.g. one per Monte-Carlo run, concatenated along the targets
    axis) and pass it as ``draws=``.

    Returns
    -------
    ndarray, shape (4, T, P), float32
        Row order (a_lat, a_lon, v0, psi0), as ``ParticleInputs.mean``'s columns.
    """
    z: F32 = rng.standard_normal((4, n_targets, n_particles), dtype=np.float32)
    return z


def _sample(
    inputs: ParticleInputs,
    n_particles: int,
    rng: np.random.Generator | None,
    draws: npt.NDArray[np.float32] | None,
) -> tuple[F32, F32, F32, F32]:
    """(a_lat, a_lon, v0, psi0), each (T, P) float32: ``mean + std * z`` per target."""
    n_t = inputs.n_targets
    if draws is None:
        if rng is None:
            raise InputError("a prediction needs either rng or draws")
        z = standard_draws(n_t, n_particles, rng)
    else:
        z = np.asarray(draws)
        if z.dtype != np.float32 or z.shape != (4, n_t, n_particles):
            raise InputError(
                f"draws must be float32 of shape (4, {n_t}, {n_particles}), got {z.dtype} {z.shape}"
            )
    mean = inputs.mean.T.astype(np.float32)[:, :, None]
    std = inputs.std.T.astype(np.float32)[:, :, None]
    x = z * std  # a new array: the caller's draws are never modified
    x += mean
    return x[0], x[1], x[2], x[3]


@dataclass(frozen=True)
class _Coefficients:
    """Per-particle constants of eq. 2.1-2.3, float32 arrays of one common shape."""

    k: F32  # a_lon / v0, so that log1p(k t) = ln((v0 + a_lon t) / v0)
    lo: F32  # clamp of k t: the course freezes once the speed falls below v_floor
    g: F32  # a_lat / a_lon of eq. 2.3
    psi0: F32
    v0: F32  # clamped at 0: a speed is never negative
    a_lon: F32

    @classmethod
    def from_samples(
        cls, a_lat: F32, a_lon: F32, v0: F32, psi0: F32, v_floor: float
    ) -> _Coefficients:
        v0c = np.maximum(v0, np.float32(0.0))
        v0e = np.maximum(v0c, np.float32(v_floor))
        a_eff = np.copysign(np.maximum(np.abs(a_lon), np.float32(A_LON_EPS)), a_lon)
        f32 = np.float32
        return cls(
            k=(a_eff / v0e).astype(f32, copy=False),
            lo=(f32(v_floor) / v0e - f32(1.0)).astype(f32, copy=False),
            g=(a_lat / a_eff).astype(f32, copy=False),
            psi0=psi0,
            v0=v0c,
            a_lon=a_lon,
        )

    def block(self, sl: slice | npt.NDArray[np.intp]) -> _Coefficients:
        """The coefficients of a block of targets (leading axis)."""
        return _Coefficients(*(getattr(self, f.name)[sl] for f in fields(self)))

    def reshaped(self, shape: tuple[int, ...]) -> _Coefficients:
        """The same coefficients as views of another (broadcastable) shape."""
        return _Coefficients(*(getattr(self, f.name).reshape(shape) for f in fields(self)))


def _velocity_into(east: F32, north: F32, work: F32, t: F32, c: _Coefficients) -> None:
    """``east, north = v(t) sin psi(t), v(t) cos psi(t)`` for every particle and node.

    ``east`` and ``north`` (T, P, M) may be strided views; ``t`` is (T, 1, M), the
    coefficients (T, P, 1); ``work`` is float32 scratch of shape ``(3, T, P, M)``
    (or the same with the particle and node axes swapped: any broadcasting layout).
    """
    psi, trig, speed = work[0], work[1], work[2]
    np.multiply(c.k, t, out=psi)  # k t = a_lon t / v0
    np.multiply(c.a_lon, t, out=speed)
    np.add(speed, c.v0, out=speed)  # a_lon t + v0
    _velocity_from_affine(psi, speed, trig, east, north, c)


def _velocity_from_affine(
    psi: F32, speed: F32, trig: F32, east: F32, north: F32, c: _Coefficients
) -> None:
    """Eq. 2.1-2.3 from the two affine maps of ``t``, in place (both kernels' common part).

    ``psi`` holds ``k t`` and ``speed`` holds ``a_lon t + v0`` on entry (overwritten by
    the course and the clamped speed); ``trig`` is scratch of the same shape; the
    coefficients broadcast against them.
    """
    # eq. 2.3 (guarded): psi = psi0 + (a_lat / a_lon) log1p(max(a_lon t / v0, lo))
    np.maximum(psi, c.lo, out=psi)
    np.log1p(psi, out=psi)
    np.multiply(psi, c.g, out=psi)
    np.add(psi, c.psi0, out=psi)
    # speed a_lon t + v0, clamped at 0: a stopping target stops, it does not reverse
    np.maximum(speed, np.float32(0.0), out=speed)
    np.sin(psi, out=trig)
    np.multiply(trig, speed, out=east)  # eq. 2.1: xdot = v sin psi
    np.cos(psi, out=trig)
    np.multiply(trig, speed, out=north)  # eq. 2.2: ydot = v cos psi


def trapezoid_weights(t_nodes: FloatArray, n_out: int) -> FloatArray:
    """Cumulative-trapezoid weights: ``x(t_m) - x(t_0) = sum_i W[m, i] f(t_i)``.

    Parameters
    ----------
    t_nodes : ndarray, shape (..., M)
        Increasing node times.
    n_out : int
        Number of trailing nodes whose integrals are wanted.

    Returns
    -------
    ndarray, shape (..., n_out, M)
        Row ``j`` integrates from node 0 to node ``M - n_out + j``.
    """
    h = np.diff(t_nodes, axis=-1)  # (..., M-1)
    zero = np.zeros((*h.shape[:-1], 1))
    h_left = np.concatenate([zero, h], axis=-1)  # interval ending at node i
    h_right = np.concatenate([h, zero], axis=-1)  # interval starting at node i
    n_m = t_nodes.shape[-1]
    m = np.arange(n_m - n_out, n_m)[:, None]
    i = np.arange(n_m)[None, :]
    # node i < m is the right end of interval i-1 and the left end of interval i;
    # node i = m only the right end of interval m-1
    w = 0.5 * (h_left[..., None, :] * (i <= m) + h_right[..., None, :] * (i < m))
    out: FloatArray = w
    return out


def _time_offsets(inputs: ParticleInputs, t_now_s: float | npt.ArrayLike) -> FloatArray:
    t_now = np.broadcast_to(np.asarray(t_now_s, dtype=np.float64), (inputs.n_targets,))
    if not np.all(np.isfinite(t_now)):
        raise InputError("t_now_s must be finite")
    # a fix newer than t_now (clock skew) is treated as taken at t_now
    offsets: FloatArray = np.maximum(t_now - inputs.t_fix_s, 0.0)
    return offsets


def predict_particles(
    inputs: ParticleInputs,
    t_now_s: float | npt.ArrayLike,
    horizon: HorizonParams,
    n_particles: int,
    rng: np.random.Generator | None,
    min_speed_m_s: float = DEFAULT_MIN_SPEED_M_S,
    *,
    draws: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.float32]:
    """Sample particles and integrate eq. 2.1-2.3 over the horizon.

    Parameters
    ----------
    inputs : ParticleInputs
        Per-target fix position and time, Gaussian means and stds, T targets.
    t_now_s : float or ndarray, shape (T,)
        Planning time; positions are returned at ``t_now + [0, dt, ..., H]``.
        Each target is integrated from its own fix time ``inputs.t_fix_s``.
    horizon : HorizonParams
        ``H`` and ``dt``: S = H / dt + 1 output points.
    n_particles : int
        P, particles per target.
    rng : numpy.random.Generator or None
        The only source of randomness (unused, may be None, when ``draws`` is given).
    min_speed_m_s : float
        Speed floor of the turn-rate guard (module docstring).
    draws : ndarray, shape (4, T, P), float32, optional
        Standard normals to use instead of drawing from ``rng``
        (:func:`standard_draws`; ``rng`` would draw exactly these).

    Returns
    -------
    ndarray, shape (T, P, S, 2), float32
        Particle positions (east, north) in metres (a strided view of a planar
        (T, P, 2, S) buffer; ``np.ascontiguousarray`` it if a layout matters).

    Notes
    -----
    The horizon itself is integrated by cumulative trapezoid with step ``dt`` (the
    paper's method). The stretch from the fix to ``t_now`` (no output is needed there)
    uses composite Simpson on an even number of equal sub-steps of at most ``2 dt``
    (at most ``K`` sub-steps, i.e. longer ones for fixes older than about ``2 H``):
    more accurate than the trapezoid and half the nodes.
    """
    if n_particles < 1:
        raise InputError(f"n_particles must be >= 1, got {n_particles}")
    if not min_speed_m_s > 0.0:
        raise InputError(f"min_speed_m_s must be > 0, got {min_speed_m_s!r}")
    n_t, n_s, dt = inputs.n_targets, horizon.n_points, horizon.dt_s
    offsets = _time_offsets(inputs, t_now_s)
    c = _Coefficients.from_samples(*_sample(inputs, n_particles, rng, draws), v_floor=min_speed_m_s)

    # nodes from the fix: n_sub (even) sub-steps of h0 = offset / n_sub <= 2 dt up to
    # t_now, then the horizon t_now + j dt; one set of quadrature weights per target
    max_off = float(offsets.max()) if n_t else 0.0
    n_sub = 2 * math.ceil(max_off / (4 * dt) - 1e-9) if max_off > 0 else 0
    n_sub = min(n_sub, 2 * (horizon.n_steps // 2))
    n_m = n_sub + n_s
    t_nodes = np.concatenate(
        [
            offsets[:, None] * np.arange(n_sub)[None, :] / max(n_sub, 1),
            offsets[:, None] + dt * np.arange(n_s)[None, :],
        ],
        axis=1,
    )
    # (T, M + 1, S): trapezoid weights, and a last row of ones that adds the fix position
    weights = np.ones((n_t, n_m + 1, n_s), np.float32)
    quad = trapezoid_weights(t_nodes, n_s)  # (T, S, M)
    if n_sub > 0:
        # composite Simpson on the sub-steps instead of their trapezoids: h0/3 (1 4 2 ... 4 1)
        # minus h0/2 (1 2 2 ... 2 1); node n_sub keeps its trapezoid half-weight of the horizon
        h0 = offsets / n_sub
        simpson = np.where(np.arange(n_sub + 1) % 2 == 1, 4.0, 2.0)
        simpson[[0, -1]] = 1.0
        trap = np.full(n_sub + 1, 2.0)
        trap[[0, -1]] = 1.0
        quad[:, :, : n_sub + 1] += (h0[:, None] * (simpson / 3 - trap / 2))[:, None, :]
    weights[:, :n_m, :] = np.swapaxes(quad, 1, 2)
    t32 = t_nodes.astype(np.float32)[:, None, :]
    c_tp = c.reshaped((n_t, n_particles, 1))

    # planar output: out[t, p, 0 or 1, s]; returned as a (T, P, S, 2) view
    out = np.empty((n_t, n_particles, 2, n_s), np.float32)
    block = max(1, _BLOCK_ELEMENTS // (n_particles * n_m))
    f = np.empty((min(block, n_t), n_particles, 2, n_m + 1), np.float32)
    work = np.empty((3, min(block, n_t), n_particles, n_m), np.float32)
    for lo in range(0, n_t, block):
        sl = slice(lo, min(lo + block, n_t))
        nb = sl.stop - sl.start
        fb = f[:nb]
        _velocity_into(fb[:, :, 0, :n_m], fb[:, :, 1, :n_m], work[:, :nb], t32[sl], c_tp.block(sl))
        fb[:, :, :, n_m] = inputs.pos_m[sl, None, :]
        # cumulative trapezoid (and + fix position) as one matrix product per target
        np.matmul(
            fb.reshape(nb, n_particles * 2, n_m + 1),
            weights[sl],
            out=out[sl].reshape(nb, n_particles * 2, n_s),
        )
    return np.swapaxes(out, 2, 3)


def _n_sub_steps(offset_s: FloatArray, dt_s: float, n_steps: int) -> npt.NDArray[np.intp]:
    """Even number of Simpson sub-steps (each <= 2 dt, at most ``n_steps``) up to ``t_now``."""
    n = 2 * np.ceil(offset_s / (4 * dt_s) - 1e-9).astype(np.intp)
    n = np.where(offset_s > 0, np.maximum(n, 2), 0)
    out: npt.NDArray[np.intp] = np.minimum(n, 2 * (n_steps // 2))
    return out


def _simpson_weights(offset_s: FloatArray, n_sub: int) -> FloatArray:
    """(T, n_sub + 1): composite Simpson ``h0/3 (1 4 2 ... 4 1)``, ``h0 = offset / n_sub``."""
    if n_sub == 0:
        return np.zeros((offset_s.shape[0], 1))
    simpson = np.where(np.arange(n_sub + 1) % 2 == 1, 4.0, 2.0)
    simpson[[0, -1]] = 1.0
    w: FloatArray = (offset_s / n_sub)[:, None] * (simpson / 3.0)[None, :]
    return w


@dataclass(frozen=True)
class PredictionSummary:
    """What a plan needs from a prediction (eq. 2.7 and the altitude), not the particles.

    Attributes
    ----------
    mean_m : ndarray, shape (T, S + n_offsets - 1, 2), float64
        Particle-mean positions (the expected positions of Fig. 2.2) at
        ``t_now + j dt``, ``j = 0 .. K + n_offsets - 1``.
    endpoints_m : ndarray, shape (T, P, n_offsets, 2), float32
        Every particle's position at ``t_now + H + m dt``, ``m = 0 .. n_offsets - 1``:
        the ``t + H`` of the plan made ``m`` steps after ``t_now``.
    """

    mean_m: FloatArray
    endpoints_m: F32


def predict_summary(
    inputs: ParticleInputs,
    t_now_s: float | npt.ArrayLike,
    horizon: HorizonParams,
    n_particles: int,
    rng: np.random.Generator | None,
    *,
    n_offsets: int = 1,
    draws: npt.NDArray[np.float32] | None = None,
    min_speed_m_s: float = DEFAULT_MIN_SPEED_M_S,
) -> PredictionSummary:
    """The particle means over the horizon and the particles at ``t + H``, directly.

    The same particles as :func:`predict_particles` over the extended horizon
    ``H + (n_offsets - 1) dt`` (same draws, same nodes, eq. 2.1-2.3), reduced before
    integrating. With ``f_p(t_i)`` particle ``p``'s velocity at node ``i`` and ``w_i``
    the quadrature weights of the cumulative trapezoid:

    - mean position: ``(1/P) sum_p sum_i w_i f_p(t_i) = sum_i w_i (1/P) sum_p f_p(t_i)``,
      so the velocities are averaged over the particles first (float64) and only the
      mean is integrated (a cumulative sum: P times cheaper than integrating every
      particle);
    - positions at ``t_now + H + m dt``: one weighted sum over the nodes per particle
      and offset (a (2P, M) x (M, n_offsets) matrix product), no cumulative matrix.

    Parameters
    ----------
    inputs : ParticleInputs
        T targets.
    t_now_s : float or ndarray, shape (T,)
        Prediction time.
    horizon : HorizonParams
        The plan's horizon ``H`` (K steps of ``dt``).
    n_particles : int
        P.
    rng : numpy.random.Generator or None
        Source of the draws (unused, may be None, when ``draws`` is given).
    n_offsets : int
        How many later plans the summary serves: offsets ``m = 0 .. n_offsets - 1``
        steps after ``t_now``.
    draws : ndarray, shape (4, T, P), float32, optional
        Standard normals (:func:`standard_draws`) instead of drawing from ``rng``.
    min_speed_m_s : float
        Speed floor of the turn-rate guard (module docstring).

    Returns
    -------
    PredictionSummary

    Notes
    -----
    Nodes as in :func:`predict_particles`, except that each target's number of Simpson
    sub-steps up to ``t_now`` depends on its own fix age only (targets are integrated
    in groups of equal sub-step counts), so a target's summary is the same, bit for
    bit, whichever other targets share the call.
    """
    if n_particles < 1:
        raise InputError(f"n_particles must be >= 1, got {n_particles}")
    if n_offsets < 1:
        raise InputError(f"n_offsets must be >= 1, got {n_offsets}")
    if not min_speed_m_s > 0.0:
        raise InputError(f"min_speed_m_s must be > 0, got {min_speed_m_s!r}")
    n_t, dt, k = inputs.n_targets, horizon.dt_s, horizon.n_steps
    n_s = k + n_offsets  # output points t_now + [0, ..., K + n_offsets - 1] dt
    offsets = _time_offsets(inputs, t_now_s)
    c = _Coefficients.from_samples(*_sample(inputs, n_particles, rng, draws), v_floor=min_speed_m_s)
    mean = np.empty((n_t, n_s, 2))
    ends = np.empty((n_t, 2, n_offsets, n_particles), np.float32)  # planar
    # cumulative-trapezoid weights of the horizon nodes for the n_offsets endpoints,
    # (n_s, n_offsets): endpoint m integrates horizon nodes 0 .. K + m
    r = np.arange(n_s)[:, None]
    last = (k + np.arange(n_offsets))[None, :]
    w_hor = 0.5 * dt * (np.where(r <= last, 1.0, 0.0) + np.where((r > 0) & (r < last), 1.0, 0.0))
    subs = _n_sub_steps(offsets, dt, n_s - 1)
    for n_sub in np.unique(subs).tolist():
        sel = np.flatnonzero(subs == n_sub)
        _summary_group(inputs, offsets, c, sel, n_sub, dt, w_hor, mean, ends, n_particles)
    return PredictionSummary(mean_m=mean, endpoints_m=ends.transpose(0, 3, 2, 1))


def _summary_group(
    inputs: ParticleInputs,
    offsets: FloatArray,
    c: _Coefficients,
    sel: npt.NDArray[np.intp],
    n_sub: int,
    dt: float,
    w_hor: FloatArray,
    mean: FloatArray,
    ends: F32,
    n_p: int,
) -> None:
    """``predict_summary`` for the targets ``sel``, which share ``n_sub`` sub-steps."""
    n_s, n_off = w_hor.shape
    n_m = n_sub + n_s
    off = offsets[sel]
    n_g = sel.size
    t_nodes = np.concatenate(
        [
            off[:, None] * np.arange(n_sub)[None, :] / max(n_sub, 1),
            off[:, None] + dt * np.arange(n_s),
        ],
        axis=1,
    )
    pre = _simpson_weights(off, n_sub)  # (G, n_sub + 1) on nodes 0 .. n_sub
    # (G, 1, n_off, M) float32 endpoint weights: Simpson up to t_now, then the trapezoid
    w_end = np.zeros((n_g, 1, n_off, n_m))
    w_end[:, 0, :, n_sub:] = w_hor.T
    w_end[:, 0, :, : n_sub + 1] += pre[:, None, :]
    w_end32 = w_end.astype(np.float32)
    if n_sub == 0:
        w_end32 = w_end32[:1]  # one set of weights for every target: broadcast
    # particles on the last (contiguous) axis, nodes in rows. The two affine maps of t,
    # k t (eq. 2.3) and the speed a_lon t + v0, are (M, 2) x (2, P) products per
    # target: rows [t, 1] times columns [k, 0] and [a_lon, v0]
    t_aff = np.stack([t_nodes, np.ones_like(t_nodes)], axis=-1).astype(np.float32)
    cg = c.block(sel)
    lin_c = np.zeros((2, n_g, 2, n_p), np.float32)
    lin_c[0, :, 0], lin_c[1, :, 0], lin_c[1, :, 1] = cg.k, cg.a_lon, cg.v0
    rows = cg.reshaped((n_g, 1, n_p))
    block = max(1, _SUMMARY_BLOCK_ELEMENTS // (n_p * n_m))
    f = np.empty((min(block, n_g), 2, n_m, n_p), np.float32)
    lin = np.empty((2, min(block, n_g), n_m, n_p), np.float32)
    trig = np.empty((min(block, n_g), n_m, n_p), np.float32)
    inv_p = np.full(n_p, 1.0 / n_p, np.float32)
    mv = np.empty((n_g, 2, n_m))
    e_g = np.empty((n_g, 2, n_off, n_p), np.float32)
    for lo in range(0, n_g, block):
        sl = slice(lo, min(lo + block, n_g))
        nb = sl.stop - sl.start
        fb = f[:nb]
        rb = rows.block(sl)
        psi, speed = lin[0, :nb], lin[1, :nb]
        np.matmul(t_aff[sl], lin_c[0, sl], out=psi)  # k t
        np.matmul(t_aff[sl], lin_c[1, sl], out=speed)  # a_lon t + v0
        _velocity_from_affine(psi, speed, trig[:nb], fb[:, 0], fb[:, 1], rb)
        # mean velocity over the particles, per node (one matrix-vector product each)
        mv[sl] = np.matmul(fb.reshape(nb, 2 * n_m, n_p), inv_p).reshape(nb, 2, n_m)
        # each particle's positions at t_now + H + m dt: one weighted sum per offset
        np.matmul(w_end32[sl] if n_sub else w_end32[0], fb, out=e_g[sl])
    e_g += inputs.pos_m[sel].astype(np.float32)[:, :, None, None]
    ends[sel] = e_g
    # mean positions: Simpson up to t_now (eq. 2.1-2.2 integrated), then the cumulative
    # trapezoid of the mean velocity over the horizon nodes
    start = inputs.pos_m[sel] + np.einsum("gan,gn->ga", mv[:, :, : n_sub + 1], pre)
    g = mv[:, :, n_sub:]
    cum = np.zeros((n_g, 2, n_s))
    np.cumsum(0.5 * dt * (g[:, :, 1:] + g[:, :, :-1]), axis=-1, out=cum[:, :, 1:])
    mean[sel] = np.swapaxes(start[:, :, None] + cum, 1, 2)


def expected_positions(particles: npt.NDArray[np.floating]) -> FloatArray:
    """Particle mean per target and horizon point (the expected positions of Fig. 2.2).

    Parameters
    ----------
    particles : ndarray, shape (..., T, P, S, 2)

    Returns
    -------
    ndarray, shape (..., T, S, 2), float64
    """
    if particles.ndim < 4 or particles.shape[-1] != 2:
        raise InputError(f"particles must have shape (..., T, P, S, 2), got {particles.shape}")
    mean: FloatArray = particles.mean(axis=-3, dtype=np.float64)
    return mean
