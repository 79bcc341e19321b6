"""Object frames of the physical models, and intersection of rays with the ellipsoid.

- ``EcefFrame``: Earth-centred Earth-fixed Cartesian (ITRF ~ SIRGAS 2000, GRS80 ellipsoid).
- ``TopocentricFrame``: local geodetic frame (E, N, U), origin on/near the ground
  (the PRISM paper (Rodrigues, Mitishita & Ferreira, "Orientação de imagens PRISM-ALOS
  utilizando diferentes modelos de plataforma") section 5.1: the mean of the GCPs). Conversions
  by PROJ's ``topocentric``
  operation; the frame is a rigid transform, so its rotation matrix is read off PROJ by
  transforming the origin and unit offsets.

Geodetic heights are ellipsoidal heights above GRS80, computed by PROJ (``cart`` inverse).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pyproj import Transformer

from .constants import A_E, F_GRS80
from .domain import ModelDomainError

ELLPS = "GRS80"
_CART = Transformer.from_pipeline(f"+proj=cart +ellps={ELLPS}")


def ecef_to_geodetic(P: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF (..., 3) -> (lon_deg, lat_deg, h_m) arrays."""
    P = np.asarray(P, dtype=float)
    lon, lat, h = _CART.transform(P[..., 0], P[..., 1], P[..., 2], direction="INVERSE")
    return np.asarray(lon), np.asarray(lat), np.asarray(h)


def geodetic_to_ecef(lon_deg: npt.ArrayLike, lat_deg: npt.ArrayLike, h: npt.ArrayLike) -> np.ndarray:
    """ECEF (..., 3) of geodetic longitudes, latitudes [deg] and ellipsoidal heights [m]."""
    x, y, z = _CART.transform(lon_deg, lat_deg, h)
    return np.stack(np.broadcast_arrays(x, y, z), -1).astype(float)


def ellipsoid_normal(lon_deg: npt.ArrayLike, lat_deg: npt.ArrayLike) -> np.ndarray:
    """Unit outward normals (..., 3) of the GRS80 ellipsoid at geodetic longitudes, latitudes [deg]."""
    lon, lat = np.radians(lon_deg), np.radians(lat_deg)
    return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1)


def enu_axes(P: npt.ArrayLike) -> np.ndarray:
    """(N, 3, 3): the columns are the geodetic east, north and up unit vectors (ECEF) at the
    points P (N, 3): e = (-sin lon, cos lon, 0), n = (-sin lat cos lon, -sin lat sin lon,
    cos lat), u = ellipsoid_normal. A vector d (ECEF) has E, N, U components axes^T d."""
    lon, lat, _ = ecef_to_geodetic(np.atleast_2d(np.asarray(P, dtype=float)))
    lo, la = np.radians(lon), np.radians(lat)
    e = np.stack([-np.sin(lo), np.cos(lo), np.zeros_like(lo)], -1)
    n = np.stack([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)], -1)
    return np.stack([e, n, ellipsoid_normal(lon, lat)], -1)


class EcefFrame:
    name = "ECEF"
    origin = np.zeros(3)
    rotation = np.eye(3)          # frame -> ECEF

    def to_ecef(self, P: npt.ArrayLike) -> np.ndarray:
        return np.asarray(P, dtype=float)

    def from_ecef(self, P: npt.ArrayLike) -> np.ndarray:
        return np.asarray(P, dtype=float)


class TopocentricFrame:
    """Local geodetic frame E, N, U at `origin_ecef` (PROJ ``topocentric``)."""

    def __init__(self, origin_ecef: npt.ArrayLike) -> None:
        self.origin = np.asarray(origin_ecef, dtype=float).reshape(3)
        x, y, z = (float(c) for c in self.origin)
        self._tr = Transformer.from_pipeline(
            f"+proj=topocentric +ellps={ELLPS} +X_0={x!r} +Y_0={y!r} +Z_0={z!r}")
        lon, lat, h = ecef_to_geodetic(self.origin)
        self.name = f"topocentric(lat={float(lat):.6f}, lon={float(lon):.6f}, h={float(h):.1f})"
        # columns: the E, N, U unit vectors in ECEF
        unit = self.to_ecef(np.vstack([np.zeros(3), 1.0e6 * np.eye(3)]))
        self.rotation = (unit[1:] - unit[0]).T / 1.0e6

    def from_ecef(self, P: npt.ArrayLike) -> np.ndarray:
        P = np.asarray(P, dtype=float)
        e, n, u = self._tr.transform(P[..., 0], P[..., 1], P[..., 2])
        return np.stack([e, n, u], -1)

    def to_ecef(self, P: npt.ArrayLike) -> np.ndarray:
        P = np.asarray(P, dtype=float)
        x, y, z = self._tr.transform(P[..., 0], P[..., 1], P[..., 2], direction="INVERSE")
        return np.stack([x, y, z], -1)


def intersect_height(origin: npt.ArrayLike, direction: npt.ArrayLike, height: npt.ArrayLike,
                     tol: float = 1e-6, max_iter: int = 20) -> np.ndarray:
    """Points (N, 3) ECEF where the rays origin + s * direction (s > 0) reach the geodetic
    (ellipsoidal) height `height` (N,) or scalar.

    Start: the ray with the ellipsoid of semi-axes (a + h, b + h), then Newton steps on s
    with dh/ds = n . d (n the ellipsoid normal at the current point) until |dh| < tol metres.
    ModelDomainError (factors.domain) when a ray misses the ellipsoid of that height or the
    Newton steps do not reach `tol` in `max_iter`.
    """
    o = np.atleast_2d(np.asarray(origin, dtype=float))
    d = np.atleast_2d(np.asarray(direction, dtype=float))
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    h = np.broadcast_to(np.asarray(height, dtype=float), o.shape[:1])
    a = A_E
    b = a * (1.0 - F_GRS80)
    w = np.stack([1.0 / (a + h), 1.0 / (a + h), 1.0 / (b + h)], -1) ** 2
    qa = np.sum(w * d * d, -1)
    qb = 2.0 * np.sum(w * o * d, -1)
    qc = np.sum(w * o * o, -1) - 1.0
    disc = qb * qb - 4 * qa * qc
    if np.any(disc < 0):
        raise ModelDomainError(f"{int(np.sum(disc < 0))} ray(s) miss the ellipsoid at the requested height")
    s = (-qb - np.sqrt(disc)) / (2 * qa)
    for _ in range(max_iter):
        P = o + s[:, None] * d
        lon, lat, hp = ecef_to_geodetic(P)
        dh = hp - h
        if np.max(np.abs(dh)) < tol:
            return P
        s = s - dh / np.sum(ellipsoid_normal(lon, lat) * d, -1)
    raise ModelDomainError("ray/height intersection did not converge")


def intersect_plane_z(origin: npt.ArrayLike, direction: npt.ArrayLike, z: npt.ArrayLike) -> np.ndarray:
    """Points where rays (in a local frame) reach the plane Z = z (N,) or scalar."""
    o = np.atleast_2d(np.asarray(origin, dtype=float))
    d = np.atleast_2d(np.asarray(direction, dtype=float))
    s = (np.asarray(z, dtype=float) - o[:, 2]) / d[:, 2]
    return o + s[:, None] * d
