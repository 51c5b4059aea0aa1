"""Geodetic (WGS-84) <-> ECEF <-> local-level ENU conversions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_A = 6378137.0  # WGS-84 semi-major axis (m)
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the local ENU frame G: latitude, longitude (deg) and ellipsoidal height (m)."""

    latitude: float
    longitude: float
    height: float


def geodetic_to_ecef(latitude: np.ndarray, longitude: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Geodetic (deg, deg, m) to ECEF (m), arrays broadcast, result (..., 3)."""
    lat, lon = np.radians(latitude), np.radians(longitude)
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    return np.stack(
        [
            (n + height) * np.cos(lat) * np.cos(lon),
            (n + height) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - _E2) + height) * np.sin(lat),
        ],
        axis=-1,
    )


def ecef_to_geodetic(ecef: np.ndarray) -> np.ndarray:
    """ECEF (..., 3) to geodetic (..., 3) = (lat deg, lon deg, h m), by Bowring's iteration."""
    ecef = np.asarray(ecef, dtype=float)
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - _E2))
    for _ in range(6):
        h = _height(p, z, lat)
        n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        lat = np.arctan2(z, p * (1.0 - _E2 * n / (n + h)))
    return np.stack([np.degrees(lat), np.degrees(lon), _height(p, z, lat)], axis=-1)


def _height(p: np.ndarray, z: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Ellipsoidal height at latitude ``lat`` of a point at distance ``p`` from the axis and ``z``.
    ``p cos + z sin - a^2 / N`` instead of ``p / cos - N``, which loses millimetres near the poles."""
    sin, cos = np.sin(lat), np.cos(lat)
    return p * cos + z * sin - _A * np.sqrt(1.0 - _E2 * sin * sin)


def rotation_ecef_to_enu(origin: GeodeticOrigin) -> np.ndarray:
    """``R_GE``: rotates ECEF vectors into the ENU frame at the origin."""
    lat, lon = np.radians(origin.latitude), np.radians(origin.longitude)
    return np.array(
        [
            [-np.sin(lon), np.cos(lon), 0.0],
            [-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)],
            [np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)],
        ]
    )


def geodetic_to_enu(geodetic: np.ndarray, origin: GeodeticOrigin) -> np.ndarray:
    """Geodetic (..., 3) (lat deg, lon deg, h m) to ENU (..., 3) metres about the origin."""
    ecef = geodetic_to_ecef(geodetic[..., 0], geodetic[..., 1], geodetic[..., 2])
    ecef0 = geodetic_to_ecef(origin.latitude, origin.longitude, origin.height)
    return (ecef - ecef0) @ rotation_ecef_to_enu(origin).T


def enu_to_geodetic(enu: np.ndarray, origin: GeodeticOrigin) -> np.ndarray:
    """ENU (..., 3) metres about the origin to geodetic (..., 3)."""
    ecef0 = geodetic_to_ecef(origin.latitude, origin.longitude, origin.height)
    return ecef_to_geodetic(ecef0 + enu @ rotation_ecef_to_enu(origin))
