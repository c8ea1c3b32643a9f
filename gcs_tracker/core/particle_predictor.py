"""Particle prediction of target motion over the planning horizon (eq. 2.1-2.3).

Each particle draws the four unknowns of eq. 2.1-2.3, ``(a_lat, a_lon, v0, psi0)``,
from independent Gaussians (``ParticleInputs.mean`` / ``.std``) and is integrated from
its target's latest fix to ``t_now + [0, dt, ..., H]``:

    xdot = (a_lon t + v0) sin psi(t)                          # eq. 2.1 (east)
    ydot = (a_lon t + v0) cos psi(t)                          # eq. 2.2 (north)
    psi(t) = psi0 + (a_lat / a_lon) ln((v0 + a_lon t) / v0)   # eq. 2.3, a_lon != 0
    psi(t) = psi0 + a_lat t / v0                              # eq. 2.3, a_lon ~ 0

The integration (:mod:`gcs_tracker.core.panel_quadrature`; docs/MODEL.md, departures):
the velocity is evaluated at 6 Gauss-Lobatto nodes on panels of at most 1.5 s, from the
fix to ``t_now`` and over the horizon, and each position is the exact integral of its
piecewise-quintic interpolant: a fixed weighted sum of the node velocities. The paper
integrates by cumulative trapezoid at ``dt``; the panels need 26 velocity nodes over a
7 s prediction instead of 71 and are closer to the exact integral except at the kinks
of the guards below (there a particle is off by centimetres, the means by about a
millimetre more than the trapezoid's; :mod:`gcs_tracker.core.panel_quadrature`).

Guards (docs/MODEL.md, "Particle predictor", departures):

- a sampled ``v0 < 0`` is clamped to 0 (speed is a magnitude);
- speed ``v0 + a_lon t`` is clamped at 0: a stopping target stops, it never reverses;
- the turn rate ``a_lat / v`` is evaluated with ``v >= v_floor`` (``min_speed_m_s``):
  the log of eq. 2.3 is clamped at ``ln(v_floor / v0)``, so a decelerating particle's
  course freezes when its speed falls below ``v_floor`` (instead of spinning up to
  infinity as ``v -> 0``) and a particle starting below ``v_floor`` turns as if it
  started at ``v_floor``;
- both branches of eq. 2.3 are one formula: ``|a_lon|`` is raised to at least
  ``A_LON_EPS`` inside the log term (a ``log1p``, :func:`log1p_into`, keeps the
  small-``a_lon`` case exact to float32 precision), so no per-particle branch and no
  float64 log is needed.

Formulation for speed (about 9 ns per particle-node on one core, see ``bench.py``):
everything per node is float32 and in place in preallocated buffers, in blocks of
targets small enough for the L2 cache. ``psi`` costs one multiply, clamp, ``log1p``
(from numpy's vectorised ``log``: its float32 ``log1p`` is several times slower),
multiply and add; speed one multiply, add and clamp; then ``sin`` and ``cos`` and two
multiplies. The weighted sums over all nodes, plus the fix position, are one matrix
product per target with precomputed weights (BLAS sgemm). The result is stored planar,
(T, P, 2, S), and returned as a (T, P, S, 2) strided view.

What a plan keeps of a prediction (the particle means and the particles at ``t + H``)
is computed without integrating every particle by
:mod:`gcs_tracker.core.prediction_summary`, from the same draws and kernels.
Drawing is split from integrating (:func:`standard_draws`, ``draws=``) so that a caller
can assemble one call from several generators.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.panel_quadrature import horizon_panels, lead_panels, panel_weights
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
#: the least clamp of ``k t``: the float32 just above -1, where log1p is still finite
_LO_MIN_F32 = np.nextafter(np.float32(-1.0), np.float32(0.0))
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


def sample_inputs(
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
class ParticleCoefficients:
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
    ) -> ParticleCoefficients:
        v0c = np.maximum(v0, np.float32(0.0))
        v0e = np.maximum(v0c, np.float32(v_floor))
        a_eff = np.copysign(np.maximum(np.abs(a_lon), np.float32(A_LON_EPS)), a_lon)
        f32 = np.float32
        return cls(
            k=(a_eff / v0e).astype(f32, copy=False),
            # above -1 in float32 whatever v0 (log1p(-1) = -inf would make the course NaN)
            lo=np.maximum(f32(v_floor) / v0e - f32(1.0), _LO_MIN_F32).astype(f32, copy=False),
            g=(a_lat / a_eff).astype(f32, copy=False),
            psi0=psi0,
            v0=v0c,
            a_lon=a_lon,
        )

    def block(self, sl: slice | npt.NDArray[np.intp]) -> ParticleCoefficients:
        """The coefficients of a block of targets (leading axis)."""
        return ParticleCoefficients(*(getattr(self, name)[sl] for name in _COEFFICIENTS))

    def reshaped(self, shape: tuple[int, ...]) -> ParticleCoefficients:
        """The same coefficients as views of another (broadcastable) shape."""
        return ParticleCoefficients(*(getattr(self, n).reshape(shape) for n in _COEFFICIENTS))


#: the fields of ParticleCoefficients, in order (``dataclasses.fields`` is slow per block)
_COEFFICIENTS = tuple(f.name for f in fields(ParticleCoefficients))


def _velocity_into(east: F32, north: F32, work: F32, t: F32, c: ParticleCoefficients) -> None:
    """``east, north = v(t) sin psi(t), v(t) cos psi(t)`` for every particle and node.

    ``east`` and ``north`` (T, P, M) may be strided views; ``t`` is (T, 1, M), the
    coefficients (T, P, 1); ``work`` is float32 scratch of shape ``(3, T, P, M)``
    (or the same with the particle and node axes swapped: any broadcasting layout).
    """
    psi, trig, speed = work[0], work[1], work[2]
    np.multiply(c.k, t, out=psi)  # k t = a_lon t / v0
    np.multiply(c.a_lon, t, out=speed)
    np.add(speed, c.v0, out=speed)  # a_lon t + v0
    velocity_from_affine(psi, speed, trig, east, north, c)


def log1p_into(x: F32, u: F32, err: F32) -> None:
    """``x = log1p(x)`` in place, float32, from the vectorised ``log`` (``x > -1``).

    numpy's float32 ``log1p`` is several times slower than its ``log``. With
    ``u = 1 + x`` rounded, ``log1p(x) = log(u) - ((u - 1) - x) / u`` to first order in
    the rounding error of ``u``: within a few ulps of the float64 ``log1p``, and exactly
    ``x`` for ``|x|`` below half an ulp of 1 (``u = 1``: the ``a_lon ~ 0`` limit of
    eq. 2.3). ``u`` and ``err`` are scratch of ``x``'s shape.
    """
    np.add(x, np.float32(1.0), out=u)
    np.subtract(u, np.float32(1.0), out=err)
    np.subtract(err, x, out=err)  # the rounding error of u
    np.divide(err, u, out=err)
    np.log(u, out=x)
    np.subtract(x, err, out=x)


def velocity_from_affine(
    psi: F32, speed: F32, trig: F32, east: F32, north: F32, c: ParticleCoefficients
) -> None:
    """Eq. 2.1-2.3 from the two affine maps of ``t``, in place (both kernels' common part).

    ``psi`` holds ``k t`` and ``speed`` holds ``a_lon t + v0`` on entry (overwritten by
    the course and the clamped speed); ``trig`` is scratch of the same shape (and so
    are ``east`` and ``north`` until they are written); the coefficients broadcast
    against them.
    """
    # eq. 2.3 (guarded): psi = psi0 + (a_lat / a_lon) log1p(max(a_lon t / v0, lo))
    np.maximum(psi, c.lo, out=psi)
    log1p_into(psi, trig, east)  # east and trig: scratch until written below
    np.multiply(psi, c.g, out=psi)
    np.add(psi, c.psi0, out=psi)
    # speed a_lon t + v0, clamped at 0: a stopping target stops, it does not reverse
    # (a zero per particle: numpy's maximum with a stride-0 scalar is 3x slower)
    np.maximum(speed, np.zeros_like(c.v0), out=speed)
    np.sin(psi, out=trig)
    np.multiply(trig, speed, out=east)  # eq. 2.1: xdot = v sin psi
    np.cos(psi, out=trig)
    np.multiply(trig, speed, out=north)  # eq. 2.2: ydot = v cos psi


def fix_offsets_s(inputs: ParticleInputs, t_now_s: float | npt.ArrayLike) -> FloatArray:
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
    Nodes and weights from :func:`gcs_tracker.core.panel_quadrature.panel_weights`: the
    horizon ``[t_now, t_now + H]`` in equal Lobatto panels of at most 1.5 s, and the
    stretch from the fix to ``t_now`` (no output is needed there) in as many equal
    panels as the oldest fix of the call needs (at most as many as the horizon has:
    longer ones for fixes older than about ``H``).
    """
    if n_particles < 1:
        raise InputError(f"n_particles must be >= 1, got {n_particles}")
    if not min_speed_m_s > 0.0:
        raise InputError(f"min_speed_m_s must be > 0, got {min_speed_m_s!r}")
    n_t, n_s, dt = inputs.n_targets, horizon.n_points, horizon.dt_s
    offsets = fix_offsets_s(inputs, t_now_s)
    c = ParticleCoefficients.from_samples(
        *sample_inputs(inputs, n_particles, rng, draws), v_floor=min_speed_m_s
    )

    # nodes from the fix: Lobatto panels up to t_now (as many as the oldest fix needs),
    # then the horizon's; one set of weights per target (panel_quadrature)
    n_lead = int(lead_panels(offsets, horizon_panels(n_s, dt)).max()) if n_t else 0
    t_nodes, w_pos = panel_weights(offsets, n_lead, n_s, dt)
    n_m = t_nodes.shape[1]
    # (T, M + 1, S): the weights, and a last row of ones that adds the fix position
    weights = np.ones((n_t, n_m + 1, n_s), np.float32)
    weights[:, :n_m, :] = np.swapaxes(w_pos, 1, 2)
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
        # the positions (and + fix position) as one matrix product per target
        np.matmul(
            fb.reshape(nb, n_particles * 2, n_m + 1),
            weights[sl],
            out=out[sl].reshape(nb, n_particles * 2, n_s),
        )
    return np.swapaxes(out, 2, 3)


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
