"""What a plan needs from a particle prediction, computed without integrating every particle.

A plan (eq. 2.7 and its altitude) uses the particle means over the horizon and the
particles at ``t + H`` only, and the mean of a cumulative trapezoid is the cumulative
trapezoid of the mean velocity. So :func:`predict_summary` evaluates the velocities of
eq. 2.1-2.3 (the trigonometry, the irreducible part) with the kernels of
:mod:`gcs_tracker.core.particle_predictor`, averages them over the particles first (one
matrix-vector product per target), integrates only the mean (a cumulative sum), and gets
each particle's position at the ``t + H`` of ``n_offsets`` later steps from one weighted
sum over the nodes per offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import HorizonParams
from gcs_tracker.core.particle_predictor import (
    DEFAULT_MIN_SPEED_M_S,
    ParticleCoefficients,
    fix_offsets_s,
    sample_inputs,
    velocity_from_affine,
)
from gcs_tracker.core.target_estimator import ParticleInputs
from gcs_tracker.errors import InputError

F32 = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]

#: elements (nodes x particles) per block of predict_summary: one target's nodes fit in L2
_SUMMARY_BLOCK_ELEMENTS = 1 << 16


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
    offsets = fix_offsets_s(inputs, t_now_s)
    c = ParticleCoefficients.from_samples(
        *sample_inputs(inputs, n_particles, rng, draws), v_floor=min_speed_m_s
    )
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
    c: ParticleCoefficients,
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
        velocity_from_affine(psi, speed, trig[:nb], fb[:, 0], fb[:, 1], rb)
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
