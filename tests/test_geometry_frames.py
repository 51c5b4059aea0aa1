"""Properties of fgloc.base.geometry.frames: geodetic <-> ECEF <-> ENU."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.geometry.frames import (
    GeodeticOrigin,
    ecef_to_geodetic,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
    rotation_ecef_to_enu,
)

SETTINGS = settings(max_examples=int(os.environ.get("FGLOC_HYPOTHESIS_EXAMPLES", 200)), deadline=None)

latitudes = st.floats(-90.0, 90.0)
longitudes = st.floats(-180.0, 180.0)
heights = st.floats(-1000.0, 1e5)
origins = st.builds(GeodeticOrigin, latitudes, longitudes, st.floats(-500.0, 5000.0))
# A survey flight: within a few km of the origin and a few hundred metres up or down.
offsets = st.tuples(st.floats(-5000.0, 5000.0), st.floats(-5000.0, 5000.0), st.floats(-500.0, 1000.0)).map(np.array)


def _ecef_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(geodetic_to_ecef(*a) - geodetic_to_ecef(*b)))


@SETTINGS
@given(latitudes, longitudes, heights)
def test_ecef_geodetic_round_trip(lat: float, lon: float, h: float) -> None:
    back = ecef_to_geodetic(geodetic_to_ecef(lat, lon, h))
    assert abs(back[0] - lat) < 1e-9 and abs(back[2] - h) < 1e-6
    if abs(lat) < 90.0 - 1e-9:  # longitude is undefined at the poles
        assert abs((back[1] - lon + 180.0) % 360.0 - 180.0) < 1e-9
    # pymap3d's ecef2geodetic: a few nm below 10 km, up to ~1.4 um at 100 km (its closed form).
    assert _ecef_distance(back, np.array([lat, lon, h])) < (1e-8 if h < 1e4 else 1e-5)


@SETTINGS
@given(origins, offsets)
def test_enu_geodetic_round_trip(origin: GeodeticOrigin, enu: np.ndarray) -> None:
    geodetic = enu_to_geodetic(enu, origin)
    np.testing.assert_allclose(geodetic_to_enu(geodetic, origin), enu, atol=1e-6)


@SETTINGS
@given(origins)
def test_origin_is_zero_and_axes_point_east_north_up(origin: GeodeticOrigin) -> None:
    np.testing.assert_allclose(geodetic_to_enu(np.array([origin.latitude, origin.longitude, origin.height]), origin), 0.0, atol=1e-6)
    R = rotation_ecef_to_enu(origin)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1.0) < 1e-14
    # 10 m straight up along the ellipsoid normal is +10 m in "up" exactly.
    up = geodetic_to_enu(np.array([origin.latitude, origin.longitude, origin.height + 10.0]), origin)
    np.testing.assert_allclose(up, [0.0, 0.0, 10.0], atol=1e-6)
    if abs(origin.latitude) < 89.0:
        # A small step north (east) in latitude (longitude) moves along +y (+x), about 111 km/deg.
        north = geodetic_to_enu(np.array([origin.latitude + 1e-5, origin.longitude, origin.height]), origin)
        east = geodetic_to_enu(np.array([origin.latitude, origin.longitude + 1e-5, origin.height]), origin)
        assert north[1] > 1.0 and abs(north[0]) < 1e-6 and abs(north[2]) < 1e-3
        assert east[0] > 0.0 and abs(east[1]) < 1e-3 and abs(east[2]) < 1e-3


def test_known_values() -> None:
    # WGS-84: the equator at Greenwich is (a, 0, 0); the pole is (0, 0, b).
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [6378137.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0), [0.0, 0.0, 6356752.314245179], atol=1e-6)
    # One arc-second of latitude at 45 deg is about 30.87 m.
    origin = GeodeticOrigin(45.0, 7.0, 0.0)
    north = geodetic_to_enu(np.array([45.0 + 1.0 / 3600.0, 7.0, 0.0]), origin)
    assert abs(north[1] - 30.87) < 0.01


def test_arrays_broadcast() -> None:
    origin = GeodeticOrigin(46.5, 7.25, 612.0)
    enu = np.random.default_rng(3).uniform(-1000, 1000, (4, 5, 3))
    geodetic = enu_to_geodetic(enu, origin)
    assert geodetic.shape == (4, 5, 3)
    np.testing.assert_allclose(geodetic_to_enu(geodetic, origin), enu, atol=1e-6)
