"""A height prior on a ground point: its ellipsoidal height tied to a DEM's.

The prior of Ames Stereo Pipeline's bundle_adjust --heights-from-dem: a tie point X (object
frame) is pulled towards the height h_ref [m] of a DEM (above the GRS80/WGS84 ellipsoid,
the geoid undulation added by scenarios.dem) with sigma s [m], one row per point,

    r(X) = h(X) - h_ref,    sigma s,

h(X) the ellipsoidal height of the point (frames.ecef_to_geodetic of its ECEF position). The
horizontal position stays free: the prior is 1-D, along the ellipsoid normal. Its Jacobian
is the normal: the gradient of the ellipsoidal height with respect to ECEF is the outward unit
normal u of the ellipsoid at the point (the height changes only along the normal, at rate 1),

    d r / d X = u^T R,

R the object frame's rotation to ECEF (frames.EcefFrame: identity). The factor touches one
point only, so the structured Schur solve (graphs.adjustment.schur.PointSchur) takes it.
"""

from __future__ import annotations

import gtsam
import numpy as np

from .frames import EcefFrame, TopocentricFrame, ecef_to_geodetic, ellipsoid_normal


def height_residual(X: np.ndarray, h_ref: float,
                    frame: EcefFrame | TopocentricFrame) -> tuple[float, np.ndarray]:
    """(h(X) - h_ref [m], d/dX (1, 3)) of an object-frame point X (module docstring)."""
    lon, lat, h = ecef_to_geodetic(frame.to_ecef(np.asarray(X, dtype=float).reshape(1, 3)))
    u = ellipsoid_normal(lon, lat).reshape(3)
    return float(np.asarray(h).reshape(-1)[0]) - h_ref, (u @ frame.rotation).reshape(1, 3)


def height_prior_factor(key: int, h_ref: float, sigma_m: float,
                        frame: EcefFrame | TopocentricFrame) -> gtsam.CustomFactor:
    """gtsam.CustomFactor on the Point3 `key`: ellipsoidal height h_ref [m] +- sigma_m [m]."""
    if not sigma_m > 0:
        raise ValueError(f"a height prior needs a positive sigma, got {sigma_m}")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        r, J = height_residual(values.atPoint3(key), h_ref, frame)
        if H is not None:
            H[0] = J
        return np.array([r])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma_m), [key], error)
