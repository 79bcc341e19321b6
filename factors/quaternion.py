"""Attitude given as quaternions (seed 2 Eq. 30-31).

Eq. 31: Q(q0, q1, q2, q3) with q0 the scalar part. Eq. 30 gives roll, pitch, yaw from Q
for the rotation R_Z(yaw) R_Y(pitch) R_X(roll); it is printed with indices that belong to
the X-Y-Z order (R = -asin Q23, P = atan Q13/Q33, Y = atan Q21/Q22); pbcal reads the angles
of its own R_Z R_Y R_X order with rotation.angles_from_rotation, so that
rotation_zyx(*rpy_from_quaternion(q)) == quaternion_matrix(q) exactly.
"""

import numpy as np

from .rotation import angles_from_rotation


def quaternion_matrix(q):
    """Rotation matrix (..., 3, 3) of unit quaternions q (..., 4), scalar first (Eq. 31)."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(np.abs(norm - 1.0) > 1e-6):
        raise ValueError("quaternions must have unit norm (to 1e-6)")
    q0, q1, q2, q3 = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)], -1),
        np.stack([2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)], -1),
        np.stack([2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)], -1)], -2)


def rpy_from_quaternion(q):
    """(roll, pitch, yaw) of R = R_Z(yaw) R_Y(pitch) R_X(roll) = quaternion_matrix(q)."""
    return angles_from_rotation(quaternion_matrix(q))
