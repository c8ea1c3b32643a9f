"""What a plan needs from a particle prediction, computed without integrating every particle.

A plan (eq. 2.7 and its altitude) uses the particle means over the horizon and the
particles at ``t + H`` only. Every position is a fixed weighted sum of the velocities
at the quadrature nodes (:mod:`gcs_tracker.core.panel_quadrature`), so the mean
position is the same weighted sum of the mean velocity. :func:`predict_summary`
evaluates the velocities of eq. 2.1-2.3 (the trigonometry, the irreducible part) with
the kernels of :mod:`gcs_tracker.core.particle_predictor`, averages them over the
particles first (one matrix-vector product per target), applies the weights to the
mean only, and gets each particle's position at the ``t + H`` of ``n_offsets`` later
steps from a weighted sum over the nodes per offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.panel_quadrature import horizon_panels, lead_panels, panel_weights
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
    integrating. With ``f_p(t_i)`` particle ``p``'s velocity at node ``i`` and
    ``w_ji`` the weights of the position at ``t_now + j dt`` (Lobatto panels,
    :func:`gcs_tracker.core.panel_quadrature.panel_weights`):

    - mean position: ``(1/P) sum_p sum_i w_ji f_p(t_i) = sum_i w_ji (1/P) sum_p f_p(t_i)``,
      so the velocities are averaged over the particles first and only the mean is
      weighted (float64; P times cheaper than integrating every particle);
    - positions at ``t_now + H + m dt``: weighted sums over the nodes per particle and
      offset; up to the panel holding ``t_now + H`` every offset has the same weights,
      so that part is one sum per particle, the rest one per offset.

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
    Nodes as in :func:`predict_particles`, except that each target's number of panels
    up to ``t_now`` depends on its own fix age only (targets are integrated in groups of
    equal panel counts), so a target's summary is the same, bit for bit, whichever
    other targets share the call.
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
    leads = lead_panels(offsets, horizon_panels(n_s, dt))
    for n_lead in np.unique(leads).tolist():
        sel = np.flatnonzero(leads == n_lead)
        _summary_group(inputs, offsets, c, sel, n_lead, horizon, n_offsets, mean, ends)
    return PredictionSummary(mean_m=mean, endpoints_m=ends.transpose(0, 3, 2, 1))


def _summary_group(
    inputs: ParticleInputs,
    offsets: FloatArray,
    c: ParticleCoefficients,
    sel: npt.NDArray[np.intp],
    n_lead: int,
    horizon: HorizonParams,
    n_off: int,
    mean: FloatArray,
    ends: F32,
) -> None:
    """``predict_summary`` for the targets ``sel``, which share ``n_lead`` lead panels."""
    n_p = c.v0.shape[-1]
    k, n_s = horizon.n_steps, horizon.n_steps + n_off
    n_g = sel.size
    t_nodes, w_pos = panel_weights(offsets[sel], n_lead, n_s, horizon.dt_s)  # (G or 1, S, M)
    n_m = t_nodes.shape[1]
    # each particle's positions at t_now + H + m dt are rows K .. K + n_off - 1 of the
    # weights. Up to node c0 (the panels before t_now + H) the rows are all row K: that
    # part is one row (head); the rest is one row per offset (tail); float32
    w_end = w_pos[:, None, k:, :]  # (G or 1, 1, n_off, M)
    same = np.all(w_end == w_end[:, :, :1], axis=(0, 1, 2))  # (M,)
    c0 = n_m if bool(same.all()) else int(np.argmin(same))
    w_head = w_end[:, :, :1, :c0].astype(np.float32)
    w_tail = w_end[:, :, :, c0:].astype(np.float32)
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
    head = np.empty((n_g, 2, 1, n_p), np.float32)
    every = n_g == ends.shape[0]  # one group, sel = 0 .. T - 1: write into ends
    e_g = ends if every else np.empty((n_g, 2, n_off, n_p), np.float32)
    shared = w_head.shape[0] == 1  # no lead: one set of weights for every target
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
        # each particle's positions at t_now + H + m dt: weighted sums over the nodes
        wh, wt = (w_head[0], w_tail[0]) if shared else (w_head[sl], w_tail[sl])
        np.matmul(wh, fb[:, :, :c0], out=head[sl])
        np.matmul(wt, fb[:, :, c0:], out=e_g[sl])
    head += inputs.pos_m[sel].astype(np.float32)[:, :, None, None]
    e_g += head
    if not every:
        ends[sel] = e_g
    # mean positions: the panel weights applied to the mean velocity (eq. 2.1-2.2
    # integrated from the fix), float64
    mean[sel] = inputs.pos_m[sel][:, None, :] + np.matmul(w_pos, np.swapaxes(mv, 1, 2))
