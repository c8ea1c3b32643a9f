"""Piecewise Gauss-Lobatto quadrature of a particle's velocity (eq. 2.1-2.2 integrated).

The velocity of eq. 2.1-2.3 is smooth (``v(t)`` affine, ``psi(t)`` a logarithm of
``t``), so it is sampled at few nodes and integrated as a piecewise polynomial: the time
from a target's fix to the end of the horizon is cut into panels of at most
``PANEL_S`` seconds; each panel carries ``LOBATTO_N`` Gauss-Lobatto nodes (its two ends,
shared with the neighbours, and ``LOBATTO_N - 2`` inner ones); the velocity is
interpolated on each panel by the polynomial of degree ``LOBATTO_N - 1`` through its
nodes, and a position at any output time is the exact integral of that interpolant from
the fix. Every position is therefore a fixed linear combination of the node velocities,
``x(t_j) - x(0) = sum_i W[j, i] f(t_i)``, which the predictors apply as one matrix
product.

Two stretches:

- the lead, from the fix to ``t_now`` (only its total is needed), in
  :func:`lead_panels` equal panels of ``offset / n`` s; its last node is the first
  horizon node;
- the horizon, ``t_now + [0, dt, ..., (S - 1) dt]``, in :func:`horizon_panels` equal
  panels; its weights do not depend on ``t_now`` or the fix (:func:`horizon_weights`,
  computed once per horizon).

The rule is 6 nodes on panels of at most 1.5 s (a quintic interpolant): 21 velocity
nodes over a 6 s prediction, 26 over 7 s. The error of one panel is of order
``h^7 max|f^(6)|`` where the velocity is smooth (sub-millimetre over the estimator's
ranges); where it is not (the clamp of the speed at 0, the freeze of the course at
``v_floor``) it is of order ``h^2`` times the jump in acceleration, as for any rule
without a node at the kink, and that term sets the panel length. Measured over the
estimator's ranges: a particle that stops inside a panel is off by up to about 5 cm at
``t + H`` (17 cm for the sharpest guard cases), the particle means by at most about a
millimetre more than the paper's trapezoid at ``dt``. Other rules, same measure: 4 nodes
on 0.5 s panels (37 nodes over 6 s) a third of that particle error, means below the
trapezoid's; 5 nodes on 1 s (25 nodes) about 0.7 times; 5 nodes on 1.5 s (17 nodes) 1.5
times; 6 nodes on 2 s (19 nodes) 1.5-2 times, and 3 times on the means.
``tests/test_panel_quadrature.py`` bounds both against a dense float64 reference over
the estimator's parameter ranges.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt
from numpy.polynomial import legendre as leg
from numpy.polynomial import polynomial as poly

FloatArray = npt.NDArray[np.float64]

#: nodes per panel, its two ends included (polynomial degree LOBATTO_N - 1)
LOBATTO_N = 6
#: longest panel, s (the kinks of the guards set it: module docstring)
PANEL_S = 1.5


@functools.lru_cache(maxsize=8)
def lobatto_unit(n_nodes: int) -> tuple[FloatArray, FloatArray]:
    """Gauss-Lobatto nodes on [0, 1] and the antiderivatives of their Lagrange basis.

    Returns
    -------
    nodes : ndarray, shape (n,)
        0, the roots of ``P'_{n-1}`` mapped to (0, 1), 1.
    antiderivative : ndarray, shape (n, n + 1)
        Row ``i``: power-series coefficients (increasing) of ``A_i(s) = int_0^s L_i``,
        ``L_i`` the Lagrange polynomial of node ``i``; ``A_i(1)`` is node ``i``'s
        quadrature weight on the unit panel.
    """
    if n_nodes < 2:
        raise ValueError(f"a Lobatto panel needs >= 2 nodes, got {n_nodes}")
    inner: FloatArray = np.zeros(0)
    if n_nodes > 2:  # the roots of P'_{n-1} on (-1, 1)
        inner = np.sort(leg.legroots(leg.legder(np.eye(n_nodes)[n_nodes - 1])))
    nodes = np.concatenate([[0.0], (inner + 1.0) / 2.0, [1.0]])
    # Lagrange basis in power form: columns of the inverse Vandermonde matrix
    basis = np.linalg.inv(np.vander(nodes, increasing=True)).T  # (n, n): L_i coefficients
    anti = np.stack([poly.polyint(row) for row in basis])  # A_i(0) = 0
    nodes.setflags(write=False)
    anti.setflags(write=False)
    return nodes, anti


def panel_count(span_s: float, panel_s: float = PANEL_S) -> int:
    """Equal panels of at most ``panel_s`` covering ``span_s`` (0 for an empty span)."""
    if not span_s > 0.0:
        return 0
    return max(1, math.ceil(span_s / panel_s - 1e-9))


def lead_panels(
    offset_s: FloatArray, max_panels: int, panel_s: float = PANEL_S
) -> npt.NDArray[np.intp]:
    """Per target, the number of panels from its fix to ``t_now`` (0 when the fix is now).

    At most ``max_panels`` (at least 1): a fix older than ``max_panels * panel_s`` gets
    longer panels rather than more nodes.
    """
    n = np.ceil(offset_s / panel_s - 1e-9).astype(np.intp)
    n = np.minimum(np.maximum(n, 1), max(max_panels, 1))
    out: npt.NDArray[np.intp] = np.where(offset_s > 0.0, n, 0)
    return out


def lead_nodes(
    offset_s: FloatArray, n_panels: int, n_nodes: int = LOBATTO_N
) -> tuple[FloatArray, FloatArray]:
    """Nodes and weights of the lead ``[0, offset]`` in ``n_panels`` equal panels.

    Parameters
    ----------
    offset_s : ndarray, shape (T,)
        Time from each target's fix to ``t_now`` (zero gives nodes at 0 of weight 0).
    n_panels : int
        Panels per target (0: no lead).
    n_nodes : int
        Lobatto nodes per panel, ends included.

    Returns
    -------
    t_s : ndarray, shape (T, n_panels (N - 1))
        Node times from the fix, ``t_now`` itself excluded (it is the horizon's first).
    weights : ndarray, shape (T, n_panels (N - 1) + 1)
        ``x(t_now) - x(0) = sum_i weights[i] f(t_i)``, the last weight on ``t_now``.
    """
    nodes, anti = lobatto_unit(n_nodes)
    q = n_nodes - 1
    w_unit = poly.polyval(1.0, anti.T)  # (N,) the panels' quadrature weights
    u = (np.arange(n_panels)[:, None] + nodes[None, :q]).ravel()  # (n q,) in panel units
    w = np.zeros(n_panels * q + 1)
    for p in range(n_panels):
        w[p * q : p * q + n_nodes] += w_unit
    h = offset_s / max(n_panels, 1)
    return h[:, None] * u[None, :], h[:, None] * w[None, :]


def horizon_panels(n_points: int, dt_s: float, panel_s: float = PANEL_S) -> int:
    """Panels over the horizon ``[0, (n_points - 1) dt]``."""
    return panel_count((n_points - 1) * dt_s, panel_s)


@functools.lru_cache(maxsize=32)
def horizon_weights(
    n_points: int, dt_s: float, panel_s: float = PANEL_S, n_nodes: int = LOBATTO_N
) -> tuple[FloatArray, FloatArray]:
    """Nodes and cumulative weights of the horizon ``t_now + j dt``, ``j < n_points``.

    Returns
    -------
    t_s : ndarray, shape (M,)
        Node times after ``t_now``, ``M = n_panels (N - 1) + 1`` (0 and the end included).
    weights : ndarray, shape (n_points, M)
        ``x(t_now + j dt) - x(t_now) = sum_i weights[j, i] f(t_i)``: the exact integral
        of the piecewise interpolant (read-only, cached per horizon).
    """
    nodes, anti = lobatto_unit(n_nodes)
    q = n_nodes - 1
    n_pan = horizon_panels(n_points, dt_s, panel_s)
    if n_pan == 0:  # a one-point horizon: its only node, weight 0
        t0, w0 = np.zeros(1), np.zeros((n_points, 1))
        t0.setflags(write=False)
        w0.setflags(write=False)
        return t0, w0
    h = (n_points - 1) * dt_s / n_pan
    t_nodes = h * np.concatenate([(np.arange(n_pan)[:, None] + nodes[None, :q]).ravel(), [n_pan]])
    w_unit = poly.polyval(1.0, anti.T)
    w = np.zeros((n_points, n_pan * q + 1))
    for j in range(n_points):
        # the panel holding t_j (its last panel for the end point), and s in [0, 1] in it
        p = min(int(j * dt_s / h + 1e-9), n_pan - 1)
        s = min(max((j * dt_s - p * h) / h, 0.0), 1.0)
        for full in range(p):
            w[j, full * q : full * q + n_nodes] += h * w_unit
        w[j, p * q : p * q + n_nodes] += h * poly.polyval(s, anti.T)
    t_nodes.setflags(write=False)
    w.setflags(write=False)
    return t_nodes, w


def panel_weights(
    offset_s: FloatArray, n_lead: int, n_points: int, dt_s: float
) -> tuple[FloatArray, FloatArray]:
    """Nodes from each target's fix and the weights of its positions over the horizon.

    Parameters
    ----------
    offset_s : ndarray, shape (T,)
        Time from each target's fix to ``t_now``, s.
    n_lead : int
        Lead panels (:func:`lead_panels`), common to the T targets.
    n_points : int
        S, output points ``t_now + j dt``.
    dt_s : float

    Returns
    -------
    t_s : ndarray, shape (T, M)
        Node times from the fix: ``n_lead (N - 1)`` lead nodes, then the horizon's.
    weights : ndarray, shape (T, S, M), or (1, S, M) without a lead (shared)
        ``x(t_now + j dt) - x(fix) = sum_i weights[., j, i] f(t_i)``.
    """
    t_h, w_h = horizon_weights(n_points, dt_s)
    t_l, w_l = lead_nodes(offset_s, n_lead)
    n_l = t_l.shape[1]
    t_nodes = np.concatenate([t_l, offset_s[:, None] + t_h[None, :]], axis=1)
    if n_l == 0:
        return t_nodes, w_h[None]
    w = np.zeros((offset_s.shape[0], n_points, n_l + t_h.size))
    w[:, :, n_l:] = w_h
    w[:, :, : n_l + 1] += w_l[:, None, :]  # the lead's integral, added to every point
    return t_nodes, w
