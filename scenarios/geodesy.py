"""Coordinate reference systems of the PRISM scenario (pyproj), SIRGAS 2000 / GRS80.

- geocentric (ECEF): EPSG:4988 (SIRGAS 2000), treated as the ITRF frame of the models;
- geodetic 3D: EPSG:4989 (lat, lon, ellipsoidal height);
- projected: EPSG:31982 (SIRGAS 2000 / UTM zone 22S) with ellipsoidal heights;
- local geodetic frame: PROJ topocentric (factors.frames.TopocentricFrame).
"""

import numpy as np
from pyproj import CRS, Transformer

GEOCENTRIC = CRS.from_epsg(4988)
GEODETIC_3D = CRS.from_epsg(4989)
UTM_22S = CRS.from_epsg(31982)


def to_ecef(crs, x, y, z):
    """Coordinates in `crs` (EPSG code, PROJ string or CRS; 2D projected/geographic CRSs take
    z as ellipsoidal height) -> ECEF (N, 3) in SIRGAS 2000 geocentric."""
    crs = CRS.from_user_input(crs)
    if crs.is_geocentric:
        return np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, z))), -1)
    if crs.is_projected:
        lon, lat = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True).transform(x, y)
        crs, x, y = crs.geodetic_crs, lon, lat
    tr = Transformer.from_crs(crs.to_3d(), GEOCENTRIC, always_xy=True)
    X, Y, Z = tr.transform(x, y, z)
    return np.stack([X, Y, Z], -1)


def from_ecef(crs, P):
    """ECEF (N, 3) -> (x, y, z) arrays in `crs` (z: ellipsoidal height for non-geocentric)."""
    crs = CRS.from_user_input(crs)
    P = np.asarray(P, dtype=float)
    if crs.is_geocentric:
        return P[..., 0], P[..., 1], P[..., 2]
    geo = crs.geodetic_crs.to_3d() if crs.is_projected else crs.to_3d()
    lon, lat, h = Transformer.from_crs(GEOCENTRIC, geo, always_xy=True).transform(P[..., 0], P[..., 1], P[..., 2])
    if crs.is_projected:
        e, n = Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True).transform(lon, lat)
        return np.asarray(e), np.asarray(n), np.asarray(h)
    return np.asarray(lon), np.asarray(lat), np.asarray(h)
