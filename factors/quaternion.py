"""Attitude given as quaternions (the calibration paper (Rodrigues, "Aspectos teóricos da
calibração geométrica em órbita de sensores remotos imageadores lineares do tipo pushbroom")
Eq. 30-31).

Eq. 31: Q(q0, q1, q2, q3) with q0 the scalar part. Eq. 30 gives roll, pitch, yaw from Q
for the rotation R_Z(yaw) R_Y(pitch) R_X(roll); it is printed with indices that belong to
the X-Y-Z order (R = -asin Q23, P = atan Q13/Q33, Y = atan Q21/Q22); pbcal reads the angles
of its own R_Z R_Y R_X order with rotation.angles_from_rotation, so that
rotation_zyx(*rpy_from_quaternion(q)) == quaternion_matrix(q) exactly.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .rotation import angles_from_rotation


def quaternion_to_rotation(q: npt.ArrayLike, scalar_first: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices (N, 3, 3) of quaternions q (N, 4) and dR/dq (N, 3, 3, 4).

    Active sense: R v = q v q* for the unit quaternion q / |q| (so R = M(q) / |q|^2 with M the
    homogeneous quadratic form, valid for any non-zero q). Components are (w, x, y, z) with
    `scalar_first`, else (x, y, z, w); dR/dq is w.r.t. the components in the given order."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    w, x, y, z = q.T if scalar_first else q[:, [3, 0, 1, 2]].T
    M = np.empty(q.shape[:1] + (3, 3))
    M[:, 0, 0] = w * w + x * x - y * y - z * z
    M[:, 0, 1] = 2 * (x * y - w * z)
    M[:, 0, 2] = 2 * (x * z + w * y)
    M[:, 1, 0] = 2 * (x * y + w * z)
    M[:, 1, 1] = w * w - x * x + y * y - z * z
    M[:, 1, 2] = 2 * (y * z - w * x)
    M[:, 2, 0] = 2 * (x * z - w * y)
    M[:, 2, 1] = 2 * (y * z + w * x)
    M[:, 2, 2] = w * w - x * x - y * y + z * z
    # dM / d(w, x, y, z)
    dM = np.empty(q.shape[:1] + (3, 3, 4))
    dM[:, :, :, 0] = 2 * np.stack([np.stack([w, -z, y], -1), np.stack([z, w, -x], -1), np.stack([-y, x, w], -1)], 1)
    dM[:, :, :, 1] = 2 * np.stack([np.stack([x, y, z], -1), np.stack([y, -x, -w], -1), np.stack([z, w, -x], -1)], 1)
    dM[:, :, :, 2] = 2 * np.stack([np.stack([-y, x, w], -1), np.stack([x, y, z], -1), np.stack([-w, z, -y], -1)], 1)
    dM[:, :, :, 3] = 2 * np.stack([np.stack([-z, -w, x], -1), np.stack([w, -z, y], -1), np.stack([x, y, z], -1)], 1)
    n2 = np.sum(q * q, axis=1)
    if np.any(n2 <= 0):
        raise ValueError("zero quaternion")
    R = M / n2[:, None, None]
    qc = np.stack([w, x, y, z], -1)                  # (w, x, y, z) order for the norm derivative
    dR = dM / n2[:, None, None, None] - M[..., None] * (2 * qc / (n2 * n2)[:, None])[:, None, None, :]
    return R, (dR if scalar_first else dR[..., [1, 2, 3, 0]])   # back to the components' order


def quaternion_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternions q (..., 4), scalar first: Eq. 31, which
    for a unit quaternion equals quaternion_to_rotation's form."""
    q = np.asarray(q, dtype=float)
    if np.any(np.abs(np.linalg.norm(q, axis=-1) - 1.0) > 1e-6):
        raise ValueError("quaternions must have unit norm (to 1e-6)")
    return quaternion_to_rotation(q.reshape(-1, 4))[0].reshape(q.shape[:-1] + (3, 3))


def rpy_from_quaternion(q: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) of R = R_Z(yaw) R_Y(pitch) R_X(roll) = quaternion_matrix(q)."""
    return angles_from_rotation(quaternion_matrix(q))
