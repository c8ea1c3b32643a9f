"""Geodesy: WGS84 <-> local east/north/up round trip and a known point."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic, geodetic_to_enu

WGS84_A = 6378137.0
WGS84_F = 1 / 298.257223563


@settings(max_examples=100)
@given(
    st.floats(-80.0, 80.0),
    st.floats(-180.0, 180.0),
    st.floats(-10_000.0, 10_000.0),
    st.floats(-10_000.0, 10_000.0),
    st.floats(-200.0, 2000.0),
)
def test_round_trip(lat0, lon0, east, north, up) -> None:
    origin = GeoOrigin(lat0, lon0, 50.0)
    geo = enu_to_geodetic(origin, [east, north, up])
    back = geodetic_to_enu(origin, geo[0], geo[1], geo[2])
    np.testing.assert_allclose(back, [east, north, up], atol=1e-6)


def test_known_point_one_arcminute_north_and_east() -> None:
    # independent: meridian and prime-vertical radii of curvature of WGS84 at 45 deg
    lat = math.radians(45.0)
    e2 = WGS84_F * (2 - WGS84_F)
    w = math.sqrt(1 - e2 * math.sin(lat) ** 2)
    m_radius = WGS84_A * (1 - e2) / w**3
    n_radius = WGS84_A / w
    origin = GeoOrigin(45.0, 7.0)
    d = 1.0 / 60.0  # one arc-minute
    north = geodetic_to_enu(origin, 45.0 + d, 7.0)
    east = geodetic_to_enu(origin, 45.0, 7.0 + d)
    assert north[1] == pytest.approx(m_radius * math.radians(d), rel=1e-5)  # ~1852 m
    assert abs(north[0]) < 1e-6
    assert east[0] == pytest.approx(n_radius * math.cos(lat) * math.radians(d), rel=1e-5)
    # a parallel bends poleward of the tangent plane's east axis by x^2 tan(lat) / (2 N),
    # and drops below it by about x^2 / (2 N)
    x = east[0]
    assert east[1] == pytest.approx(x**2 * math.tan(lat) / (2 * n_radius), rel=1e-2)
    assert east[2] == pytest.approx(-(x**2) / (2 * n_radius), rel=1e-2)


def test_vectorised_shapes() -> None:
    origin = GeoOrigin(10.0, 20.0)
    lat = np.full((3, 4), 10.001)
    lon = np.full((3, 4), 20.001)
    enu = geodetic_to_enu(origin, lat, lon)
    assert enu.shape == (3, 4, 3)
    assert enu_to_geodetic(origin, enu).shape == (3, 4, 3)
    with pytest.raises(ValueError):
        enu_to_geodetic(origin, np.zeros((3, 2)))


def test_origin_validation() -> None:
    for bad in [(91.0, 0.0), (0.0, 181.0), (math.nan, 0.0)]:
        with pytest.raises(ValueError):
            GeoOrigin(*bad)
