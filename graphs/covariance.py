"""Covariance of the non-point blocks from the Bayes tree of the final linearization.

The linear graph is eliminated once with the job's ordering (points first, the image and
interior blocks last, so they sit in the root clique) and QR factorisation, and the joint
marginal covariance of the queried keys is read from the Bayes tree (docs/architecture.md: this
avoids gtsam.Marginals' own COLAMD ordering and Cholesky, which fails on the nearly
collinear position-rotation designs, e.g. omega with Y0 and phi with X0).
The covariance is unscaled (a-priori sigma0 = 1): multiply by sigma0^2 for the scaled one.
"""

import gtsam
import numpy as np


def joint_covariance(linear, ordering, keys):
    """Joint covariance (n, n) of `keys` (in that order) from the QR-eliminated Bayes tree."""
    if not keys:
        return np.zeros((0, 0))
    bt = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    return bt.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
