"""Rotation matrices R = R_Z(kappa) R_Y(phi) R_X(omega) (the calibration paper (Rodrigues,
"Aspectos teóricos da calibração geométrica em órbita de sensores remotos imageadores lineares
do tipo pushbroom") Eq. 21) and their derivatives.

Sense: the elementary rotations are *active* (right-handed, counter-clockwise for a
positive angle when looking down the axis towards the origin):

    R_X(w) = [[1, 0, 0], [0, cos w, -sin w], [0, sin w, cos w]]
    R_Y(p) = [[cos p, 0, sin p], [0, 1, 0], [-sin p, 0, cos p]]
    R_Z(k) = [[cos k, -sin k, 0], [sin k, cos k, 0], [0, 0, 1]]

R maps vectors given in the camera frame into the object frame; R^T maps object-frame
vectors into the camera frame, as in the calibration paper Eq. 20: (x_c, y_c, -f) = lambda R^T (X - X_S).
All functions are vectorised over leading dimensions of the angles.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def _elementary(axis: int, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Active rotation about `axis` (0, 1, 2) with cos c and sin s, shape (..., 3, 3).
    With (c, s) = (-sin, cos) and the axis entry 0 it is the derivative w.r.t. the angle."""
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    M = np.zeros(c.shape + (3, 3))
    M[..., i, i] = c
    M[..., j, j] = c
    M[..., i, j] = -s
    M[..., j, i] = s
    return M


def _with_derivative(axis: int, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(angle), np.sin(angle)
    R = _elementary(axis, c, s)
    R[..., axis, axis] = 1.0
    return R, _elementary(axis, -s, c)


def rotation_zyx(omega: npt.ArrayLike, phi: npt.ArrayLike, kappa: npt.ArrayLike) -> np.ndarray:
    """R = R_Z(kappa) R_Y(phi) R_X(omega) (the calibration paper Eq. 21). Angles broadcast; returns (..., 3, 3)."""
    R, _ = rotation_zyx_with_derivatives(omega, phi, kappa)
    return R


def rotation_zyx_with_derivatives(omega: npt.ArrayLike, phi: npt.ArrayLike,
                                  kappa: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """R (..., 3, 3) and dR/d(omega, phi, kappa) stacked as (..., 3, 3, 3) (last axis: angle).

    Derivatives of the elementary rotations are taken analytically:
    dR_X/dw = R_X(w + pi/2) with the constant row and column zeroed, and likewise for Y, Z.
    """
    omega, phi, kappa = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (omega, phi, kappa)))
    (Rx, dRx), (Ry, dRy), (Rz, dRz) = (_with_derivative(axis, a) for axis, a in enumerate((omega, phi, kappa)))
    RyRx = Ry @ Rx
    R = Rz @ RyRx
    dR = np.stack([Rz @ (Ry @ dRx), Rz @ (dRy @ Rx), dRz @ RyRx], -1)
    return R, dR


def angles_from_rotation(R: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of rotation_zyx: (omega, phi, kappa) of R = R_Z R_Y R_X, phi in (-pi/2, pi/2).

    R[2,0] = -sin(phi); R[2,1] = cos(phi) sin(omega); R[2,2] = cos(phi) cos(omega);
    R[1,0] = sin(kappa) cos(phi); R[0,0] = cos(kappa) cos(phi).
    """
    R = np.asarray(R, dtype=float)
    phi = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    omega = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    kappa = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return omega, phi, kappa
