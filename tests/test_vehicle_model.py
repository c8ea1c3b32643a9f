"""Linear model (eq. 2.9-2.20): structure, physics, exact ZOH, altitude bands."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.params import G_M_S2, AltitudeParams, VehicleParams
from gcs_tracker.core.vehicle_model import (
    NU,
    NX,
    PHI,
    PHI_C,
    THETA,
    THETA_C,
    THRUST,
    VX,
    VY,
    VZ,
    X,
    Y,
    Z,
    altitude_bands,
    band_index,
    continuous_model,
    discretize_zoh,
    output_matrix,
    thrust_response,
)

VEH = VehicleParams()


def _rhs(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The model's equations written out longhand (docs/MODEL.md), independent of A/B."""
    g, cd, cdz = G_M_S2, G_M_S2 * math.tan(math.radians(45)) / 22.0, G_M_S2 * 0.06
    d = np.zeros(NX)
    d[PHI] = 5.0 * (x[PHI_C] - x[PHI])
    d[THETA] = 5.0 * (x[THETA_C] - x[THETA])
    d[THRUST] = 2.0 * (u[2] - x[THRUST])
    d[X], d[Y], d[Z] = x[VX], x[VY], x[VZ]
    d[VX] = g * x[PHI] - cd * x[VX]
    d[VY] = g * x[THETA] - cd * x[VY]
    d[VZ] = g * x[THRUST] - cdz * x[VZ]
    d[PHI_C], d[THETA_C] = u[0], u[1]
    return d


def test_continuous_model_matches_longhand_equations() -> None:
    a, b = continuous_model(VEH)
    assert a.shape == (NX, NX) and b.shape == (NX, NU)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, u = rng.normal(size=NX), rng.normal(size=NU)
        np.testing.assert_allclose(a @ x + b @ u, _rhs(x, u), rtol=1e-12, atol=1e-12)


def test_drag_gives_the_papers_terminal_speed() -> None:
    # steady state of xddot = g phi - c_d' xdot at the tilt limit, with tan(phi) for phi
    # (docs/MODEL.md: c_d' = g tan(phi_max) / v_max makes v_max the terminal speed)
    assert VEH.c_d_per_s == pytest.approx(0.4458, abs=1e-3)
    assert G_M_S2 * math.tan(VEH.tilt_max_rad) / VEH.c_d_per_s == pytest.approx(22.0)
    a, _ = continuous_model(VEH)
    assert a[VX, VX] < 0 and a[VY, VY] < 0 and a[VZ, VZ] < 0  # drag opposes velocity


def test_output_matrix_rows() -> None:
    x = np.arange(1.0, NX + 1.0)
    cg = output_matrix(True, 100.0)
    np.testing.assert_array_equal(cg @ x, [x[X], x[Y], x[Z], x[PHI], x[THETA]])
    cf = output_matrix(False, 80.0)
    assert cf.shape == (7, NX)
    np.testing.assert_allclose(
        cf @ x,
        [x[X], x[Y], x[Z], x[PHI], x[THETA], x[X] - 80.0 * x[PHI], x[Y] - 80.0 * x[THETA]],
    )
    with pytest.raises(ValueError, match="finite"):
        output_matrix(False, math.nan)


def test_zoh_matches_numerical_integration() -> None:
    a, b = continuous_model(VEH)
    dt = 0.1
    ad, bd = discretize_zoh(a, b, dt)
    rng = np.random.default_rng(2)
    x0, u = rng.normal(size=NX), rng.normal(size=NU)
    sol = scipy.integrate.solve_ivp(lambda _t, x: _rhs(x, u), (0.0, dt), x0, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(ad @ x0 + bd @ u, sol.y[:, -1], rtol=1e-8, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(dt=st.floats(1e-3, 2.0))
def test_zoh_equals_expm_and_integral(dt: float) -> None:
    a, b = continuous_model(VEH)
    ad, bd = discretize_zoh(a, b, dt)
    # independent: Ad = expm(A dt), Bd = int_0^dt expm(A s) ds B (adaptive quadrature)
    np.testing.assert_allclose(ad, scipy.linalg.expm(a * dt), rtol=1e-10, atol=1e-12)
    integral, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(a * s), 0.0, dt)
    np.testing.assert_allclose(bd, integral @ b, rtol=1e-7, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(dt1=st.floats(1e-3, 1.0), dt2=st.floats(1e-3, 1.0))
def test_zoh_semigroup(dt1: float, dt2: float) -> None:
    a, b = continuous_model(VEH)
    ad1, bd1 = discretize_zoh(a, b, dt1)
    ad2, bd2 = discretize_zoh(a, b, dt2)
    ad12, bd12 = discretize_zoh(a, b, dt1 + dt2)
    np.testing.assert_allclose(ad12, ad2 @ ad1, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(bd12, ad2 @ bd1 + bd2, rtol=1e-9, atol=1e-11)


def test_zoh_validates() -> None:
    a, b = continuous_model(VEH)
    with pytest.raises(ValueError, match="dt_s"):
        discretize_zoh(a, b, 0.0)
    with pytest.raises(ValueError, match="square"):
        discretize_zoh(a[:3], b, 0.1)
    with pytest.raises(ValueError, match="rows"):
        discretize_zoh(a, b[:3], 0.1)


def test_altitude_bands_are_log_spaced() -> None:
    edges, z_rep = altitude_bands(AltitudeParams(z_min_m=10.0, z_max_m=1000.0, n_bands=10))
    assert edges.shape == (11,) and z_rep.shape == (10,)
    assert edges[0] == pytest.approx(10.0) and edges[-1] == pytest.approx(1000.0)
    np.testing.assert_allclose(edges[1:] / edges[:-1], 10**0.2)
    assert np.all((edges[:-1] < z_rep) & (z_rep < edges[1:]))


@settings(max_examples=100, deadline=None)
@given(z=st.floats(-50.0, 5000.0))
def test_band_index_scalar(z: float) -> None:
    edges, _ = altitude_bands(AltitudeParams())
    i = band_index(z, edges)
    assert isinstance(i, int)
    if z < edges[0]:
        assert i == 0
    elif z >= edges[-1]:
        assert i == len(edges) - 2
    else:
        assert edges[i] <= z < edges[i + 1]


def test_band_index_array_matches_scalar() -> None:
    edges, _ = altitude_bands(AltitudeParams())
    z = np.random.default_rng(3).uniform(0.0, 300.0, size=(4, 5))
    idx = band_index(z, edges)
    assert idx.shape == (4, 5)
    assert [band_index(float(v), edges) for v in z.ravel()] == list(idx.ravel())
    with pytest.raises(ValueError, match="finite"):
        band_index(np.array([1.0, math.inf]), edges)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-0.8, 1.0),
    st.floats(-0.8, 1.0),
    st.floats(0.0, 3.0),
    st.floats(0.5, 5.0),
)
def test_thrust_response_integrates_eq_2_11_row_3(t0, t_cmd, elapsed_s, tau_t) -> None:
    veh = VehicleParams(thrust_rate_per_s=tau_t)
    sol = scipy.integrate.solve_ivp(
        lambda _t, y: [tau_t * (t_cmd - y[0])], (0.0, elapsed_s), [t0], rtol=1e-10, atol=1e-12
    )
    want = float(sol.y[0, -1])
    assert thrust_response(t0, t_cmd, elapsed_s, veh) == pytest.approx(want, abs=1e-8)
    batch = thrust_response(np.array([t0, t_cmd]), np.array([t_cmd, t_cmd]), elapsed_s, veh)
    np.testing.assert_allclose(batch, [want, t_cmd], atol=1e-8)
