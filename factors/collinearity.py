"""Collinearity of a ground point, the projection centre and the image point (the calibration
paper (Rodrigues, "Aspectos teóricos da calibração geométrica em órbita de sensores remotos
imageadores lineares do tipo pushbroom") Eq. 20).

    (x, y, -f) = lambda R^T (X - X_S)   =>   x = -f u_x / u_z,  y = -f u_y / u_z,
    u = R^T (X - X_S),  R = R_Z(kappa) R_Y(phi) R_X(omega).

``project`` is vectorised over N observations and returns the predicted focal-plane
coordinates (N, 2), their Jacobian w.r.t. the ground point X (N, 2, 3) (the one w.r.t. X_S
is its negative), and what ``through_rotation`` needs to chain a change of R:
d xy / d u (N, 2, 3) and D = X - X_S.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .domain import ModelDomainError


def project(X: np.ndarray, XS: np.ndarray, R: np.ndarray,
            f: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    D = X - XS
    u = np.einsum("nji,nj->ni", R, D)                 # R^T D
    inv = 1.0 / u[:, 2]
    xy = -f * u[:, :2] * inv[:, None]
    P = np.zeros((u.shape[0], 2, 3))                  # d xy / d u
    P[:, 0, 0] = -f * inv
    P[:, 1, 1] = -f * inv
    P[:, :, 2] = f * u[:, :2] * (inv * inv)[:, None]
    J_X = P @ np.swapaxes(R, 1, 2)
    return xy, J_X, P, D, u


def through_rotation(P: np.ndarray, D: np.ndarray, dR: np.ndarray) -> np.ndarray:
    """d xy / d p (N, 2, n) for a rotation derivative dR = dR/dp (N, 3, 3, n):
    d u / d p_k = dR_k^T D."""
    return P @ np.einsum("njik,nj->nik", dR, D)


def ray_direction(R: np.ndarray, x_c: np.ndarray, y_c: np.ndarray, f: float) -> np.ndarray:
    """Object-frame direction R (x_c, y_c, -f) of the ray through a corrected image point."""
    d_cam = np.stack([x_c, y_c, np.full_like(x_c, -f)], -1)
    return np.einsum("nij,nj->ni", R, d_cam)


def intersect_rays(origins: npt.ArrayLike, directions: npt.ArrayLike) -> np.ndarray:
    """Least-squares intersection of K rays (K, 3) origins and directions: the point with the
    smallest sum of squared distances to the rays (multi-ray forward intersection).
    ModelDomainError when the rays are (nearly) parallel (condition above 1e12)."""
    o = np.asarray(origins, dtype=float)
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    P = np.eye(3) - d[:, :, None] * d[:, None, :]          # projectors orthogonal to each ray
    A = P.sum(axis=0)
    if np.linalg.cond(A) > 1e12:
        raise ModelDomainError("rays are (nearly) parallel: the point cannot be intersected")
    return np.linalg.solve(A, np.einsum("kij,kj->i", P, o))


RAY_CONDITION_LIMIT = 1e12   # sum of ray projectors worse than this: the point cannot be intersected


def intersect_ray_groups(group: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                         n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised intersect_rays for many points: ray k belongs to point
    group[k]; X_p = (sum_k P_k)^-1 sum_k P_k o_k with P_k = I - d_k d_k^T. Returns (n_groups, 3)
    and the condition numbers of sum_k P_k (inf for fewer than two rays)."""
    d = directions
    P = np.eye(3) - d[:, :, None] * d[:, None, :]
    A = np.zeros((n_groups, 3, 3))
    b = np.zeros((n_groups, 3))
    np.add.at(A, group, P)
    np.add.at(b, group, np.einsum("kij,kj->ki", P, origins))
    count = np.bincount(group, minlength=n_groups)
    cond = np.full(n_groups, np.inf)
    ok = count >= 2
    cond[ok] = np.linalg.cond(A[ok])
    good = cond < RAY_CONDITION_LIMIT
    X = np.full((n_groups, 3), np.nan)
    X[good] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
    return X, cond
