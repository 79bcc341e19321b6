"""Covariance of the non-point blocks from the Bayes tree of the final linearization.

The linear graph is eliminated once with the job's ordering (points first, the image and
interior blocks last, so they sit in the root clique) and QR factorisation, and the joint
marginal covariance of the queried keys is read from the Bayes tree (docs/architecture.md: this
avoids gtsam.Marginals' own COLAMD ordering and Cholesky, which fails on the nearly
collinear position-rotation designs, e.g. omega with Y0 and phi with X0).
The covariance is unscaled (a-priori sigma0 = 1): multiply by sigma0^2 for the scaled one.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import gtsam
import numpy as np


def joint_covariance(linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering,
                     keys: Sequence[int]) -> np.ndarray:
    """Joint covariance (n, n) of `keys` (in that order) from the QR-eliminated Bayes tree."""
    if not keys:
        return np.zeros((0, 0))
    bt = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    return bt.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()


def point_covariances(linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering, nonpoint_keys: Iterable[int],
                      point_keys: Iterable[int]) -> np.ndarray:
    """(n, 3, 3) marginal covariances (object frame, unscaled) of the Point3 keys
    `point_keys`, from one QR elimination. Each is read from the joint marginal with the
    non-point keys: the marginal of a lone point key goes through a Cholesky-like path that
    fails on the nearly collinear ECEF position-rotation designs."""
    bt = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    keys = [int(k) for k in nonpoint_keys]
    return np.array([bt.jointMarginalCovariance(gtsam.KeyVector(keys + [int(k)])).fullMatrix()[-3:, -3:]
                     for k in point_keys]).reshape(-1, 3, 3)
