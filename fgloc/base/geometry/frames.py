"""Geodetic (WGS-84) <-> ECEF <-> local-level ENU conversions, through pymap3d.

The conversions are pymap3d's (a maintained, widely used implementation); this module only fixes
the project's array convention, ``(..., 3)`` arrays of (lat deg, lon deg, h m) or (east, north, up)
m, and the :class:`GeodeticOrigin` record of flight.yaml's ``origin``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the local ENU frame G: latitude, longitude (deg) and ellipsoidal height (m)."""

    latitude: float
    longitude: float
    height: float


def geodetic_to_ecef(latitude: np.ndarray, longitude: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Geodetic (deg, deg, m) to ECEF (m), arrays broadcast, result (..., 3)."""
    x, y, z = pymap3d.geodetic2ecef(np.asarray(latitude, float), np.asarray(longitude, float), np.asarray(height, float), WGS84)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(ecef: np.ndarray) -> np.ndarray:
    """ECEF (..., 3) to geodetic (..., 3) = (lat deg, lon deg, h m)."""
    ecef = np.asarray(ecef, dtype=float)
    lat, lon, h = pymap3d.ecef2geodetic(ecef[..., 0], ecef[..., 1], ecef[..., 2], WGS84)
    return np.stack(np.broadcast_arrays(lat, lon, h), axis=-1)


def rotation_ecef_to_enu(origin: GeodeticOrigin) -> np.ndarray:
    """``R_GE``: rotates ECEF vectors into the ENU frame at the origin (for velocities and
    attitudes; positions go through :func:`geodetic_to_enu`)."""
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
    geodetic = np.asarray(geodetic, dtype=float)
    e, n, u = pymap3d.geodetic2enu(
        geodetic[..., 0], geodetic[..., 1], geodetic[..., 2], origin.latitude, origin.longitude, origin.height, WGS84
    )
    return np.stack(np.broadcast_arrays(e, n, u), axis=-1)


def enu_to_geodetic(enu: np.ndarray, origin: GeodeticOrigin) -> np.ndarray:
    """ENU (..., 3) metres about the origin to geodetic (..., 3)."""
    enu = np.asarray(enu, dtype=float)
    lat, lon, h = pymap3d.enu2geodetic(enu[..., 0], enu[..., 1], enu[..., 2], origin.latitude, origin.longitude, origin.height, WGS84)
    return np.stack(np.broadcast_arrays(lat, lon, h), axis=-1)
