"""Earth gravity in the Earth-fixed frame: two-body + J2 (exact form), and its gradient.

docs/models.md (exact J2 form):
    a_x = -GM x / r^3 [1 + 1.5 J2 (a_e/r)^2 (1 - 5 z^2/r^2)],  a_y likewise,
    a_z = -GM z / r^3 [1 + 1.5 J2 (a_e/r)^2 (3 - 5 z^2/r^2)].
Written as a = -GM X / r^3 - A (M X / r^5 - 5 z^2 X / r^7), A = 1.5 J2 GM a_e^2, M = diag(1, 1, 3).
The PRISM paper Eq. 10/12/21 print the Z component with (1 - 5 z^2/r^2); that is not the gradient of
the J2 potential, and we do not use it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .constants import A_E, GM, J2, OMEGA_E

_M = np.array([1.0, 1.0, 3.0])
OMEGA_VEC = np.array([0.0, 0.0, OMEGA_E])


def gravity(X: npt.ArrayLike, j2: bool = True) -> np.ndarray:
    """Gravitational acceleration (..., 3) at ECEF positions X (..., 3)."""
    X = np.asarray(X, dtype=float)
    r2 = np.sum(X * X, axis=-1, keepdims=True)
    r = np.sqrt(r2)
    a = -GM * X / (r2 * r)
    if j2:
        A = 1.5 * J2 * GM * A_E**2
        z2 = X[..., 2:3] ** 2
        a = a - A * (_M * X / (r2 * r2 * r) - 5.0 * z2 * X / (r2**3 * r))
    return a


def gravity_gradient(X: npt.ArrayLike, j2: bool = True) -> np.ndarray:
    """d gravity / d X, shape (..., 3, 3) (symmetric: Hessian of the potential)."""
    X = np.asarray(X, dtype=float)
    r2 = np.sum(X * X, axis=-1)[..., None, None]
    r = np.sqrt(r2)
    I = np.eye(3)
    XXt = X[..., :, None] * X[..., None, :]
    G = -GM * (I / (r2 * r) - 3.0 * XXt / (r2 * r2 * r))
    if j2:
        A = 1.5 * J2 * GM * A_E**2
        z = X[..., 2][..., None, None]
        ez = np.array([0.0, 0.0, 1.0])
        MX = (_M * X)[..., :, None]
        dMX_r5 = np.diag(_M) / (r2 * r2 * r) - 5.0 * MX * X[..., None, :] / (r2**3 * r)
        X_2z_ezT = X[..., :, None] * (2.0 * z * ez)
        dz2X_r7 = X_2z_ezT / (r2**3 * r) + z**2 * I / (r2**3 * r) - 7.0 * z**2 * XXt / (r2**4 * r)
        G = G - A * (dMX_r5 - 5.0 * dz2X_r7)
    return G


def frame_acceleration(X: npt.ArrayLike, V: npt.ArrayLike) -> np.ndarray:
    """Apparent accelerations of the rotating frame: -2 Omega x V - Omega x (Omega x X).

    With Omega = (0, 0, omega_E): (2 omega_E v_y + omega_E^2 x, -2 omega_E v_x + omega_E^2 y, 0).
    (The PRISM paper's Eq. 12 and 19 print +2 Omega u_x in the Y component; the physics has -2 Omega u_x.)
    """
    X = np.asarray(X, dtype=float)
    V = np.asarray(V, dtype=float)
    w = OMEGA_E
    return np.stack([2 * w * V[..., 1] + w * w * X[..., 0],
                     -2 * w * V[..., 0] + w * w * X[..., 1],
                     np.zeros(np.broadcast_shapes(X.shape, V.shape)[:-1])], axis=-1)


# d frame_acceleration / dX and / dV (constant matrices)
FRAME_ACC_DX = np.diag([OMEGA_E**2, OMEGA_E**2, 0.0])
FRAME_ACC_DV = np.array([[0.0, 2 * OMEGA_E, 0.0], [-2 * OMEGA_E, 0.0, 0.0], [0.0, 0.0, 0.0]])
