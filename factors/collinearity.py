"""Collinearity of a ground point, the projection centre and the image point (seed 2 Eq. 20).

    (x, y, -f) = lambda R^T (X - X_S)   =>   x = -f u_x / u_z,  y = -f u_y / u_z,
    u = R^T (X - X_S),  R = R_Z(kappa) R_Y(phi) R_X(omega).

``project`` is vectorised over N observations and returns the predicted focal-plane
coordinates (N, 2) with their Jacobians w.r.t. the ground point X (N, 2, 3), the
projection centre X_S (N, 2, 3) and the angles (omega, phi, kappa) (N, 2, 3).
"""

import numpy as np


def project(X, XS, R, dR, f):
    D = X - XS
    u = np.einsum("nji,nj->ni", R, D)                 # R^T D
    du_dang = np.einsum("njik,nj->nik", dR, D)        # (N, 3, 3): d u / d angle_k
    inv = 1.0 / u[:, 2]
    xy = -f * u[:, :2] * inv[:, None]
    P = np.zeros((u.shape[0], 2, 3))                  # d xy / d u
    P[:, 0, 0] = -f * inv
    P[:, 1, 1] = -f * inv
    P[:, :, 2] = f * u[:, :2] * (inv * inv)[:, None]
    J_X = P @ np.swapaxes(R, 1, 2)
    return xy, J_X, -J_X, P @ du_dang, u


def ray_direction(R, x_c, y_c, f):
    """Object-frame direction R (x_c, y_c, -f) of the ray through a corrected image point."""
    d_cam = np.stack([x_c, y_c, np.full_like(x_c, -f)], -1)
    return np.einsum("nij,nj->ni", R, d_cam)
