"""Geodesy: latitude and longitude to east and north metres in the plane tangent to WGS-84 at
an origin, and back.
"""

from __future__ import annotations

import math

import numpy as np

from lapsim.errors import TrackError

__all__ = ["local_tangent_plane", "latlon_from_tangent_plane"]

WGS84_A = 6378137.0                 # m, semi-major axis
WGS84_F = 1.0 / 298.257223563       # flattening


def local_tangent_plane(lat_deg, lon_deg, lat0=None, lon0=None):
    """East and north [m] of each point in the plane tangent to WGS-84 at (lat0, lon0).

    Exact ECEF rotation (heights taken as zero); the origin defaults to the first point.
    """
    lat = np.asarray(lat_deg, dtype=float).reshape(-1)
    lon = np.asarray(lon_deg, dtype=float).reshape(-1)
    if lat.shape != lon.shape or lat.size == 0:
        raise TrackError(f"latitude and longitude must have the same, nonzero length ({lat.size}, {lon.size})")
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise TrackError("latitude/longitude contain NaN or inf")
    if np.any(np.abs(lat) > 90):
        raise TrackError(f"latitude must be within +-90 deg (got {lat[np.abs(lat) > 90][0]!r})")
    if (lat0 is None) != (lon0 is None):
        raise TrackError("give both lat0 and lon0, or neither")
    lat0 = lat[0] if lat0 is None else float(lat0)
    lon0 = lon[0] if lon0 is None else float(lon0)
    e2 = WGS84_F * (2.0 - WGS84_F)

    def ecef(phi, lam):
        prime_vertical = WGS84_A / np.sqrt(1.0 - e2 * np.sin(phi) ** 2)
        return (prime_vertical * np.cos(phi) * np.cos(lam),
                prime_vertical * np.cos(phi) * np.sin(lam),
                prime_vertical * (1.0 - e2) * np.sin(phi))

    phi0, lam0 = math.radians(lat0), math.radians(lon0)
    X, Y, Z = ecef(np.radians(lat), np.radians(lon))
    X0, Y0, Z0 = ecef(phi0, lam0)
    dX, dY, dZ = X - X0, Y - Y0, Z - Z0
    east = -math.sin(lam0) * dX + math.cos(lam0) * dY
    north = (-math.sin(phi0) * math.cos(lam0) * dX - math.sin(phi0) * math.sin(lam0) * dY
             + math.cos(phi0) * dZ)
    return east, north


def latlon_from_tangent_plane(east_m, north_m, lat0: float, lon0: float):
    """Inverse of :func:`local_tangent_plane` about (lat0, lon0), to well under a millimetre.

    Starts from the local meridian and prime-vertical radii and corrects with the exact
    forward projection; two corrections suffice for a circuit-sized area.
    """
    east = np.asarray(east_m, dtype=float).reshape(-1)
    north = np.asarray(north_m, dtype=float).reshape(-1)
    e2 = WGS84_F * (2.0 - WGS84_F)
    phi0 = math.radians(lat0)
    meridian = WGS84_A * (1.0 - e2) / (1.0 - e2 * math.sin(phi0) ** 2) ** 1.5
    prime_vertical = WGS84_A / math.sqrt(1.0 - e2 * math.sin(phi0) ** 2)
    lat = lat0 + np.degrees(north / meridian)
    lon = lon0 + np.degrees(east / (prime_vertical * math.cos(phi0)))
    for _ in range(3):
        e, n = local_tangent_plane(lat, lon, lat0, lon0)
        lat = lat + np.degrees((north - n) / meridian)
        lon = lon + np.degrees((east - e) / (prime_vertical * math.cos(phi0)))
    return lat, lon
