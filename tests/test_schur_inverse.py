"""S^-1 of the structured system (graphs.adjustment.schur.SchurSystem._inverse: LAPACK dpotri
on the scaled Cholesky factor, mirrored in row blocks) against numpy's inverse of S, for sizes
below, at and across the 256-row blocks; exactly symmetric. (tests/test_schur.py checks the
covariances of whole adjustments against GTSAM's.)"""

import numpy as np
import pytest
import scipy.linalg as sla

from pbcal.graphs.adjustment.schur import SchurSystem


def _inverse(S):
    """SchurSystem._inverse of a system whose undamped reduced matrix is S."""
    s = 1.0 / np.sqrt(np.diag(S))
    system = object.__new__(SchurSystem)
    system._undamped = (None, None, sla.cho_factor(S * s[:, None] * s[None, :], lower=True), s, None)
    return system._inverse()


@pytest.mark.parametrize("n", [1, 7, 256, 600])
def test_inverse_of_the_reduced_system(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    d = 10.0 ** rng.uniform(-4, 6, n)                       # unknowns of very different units
    S = d[:, None] ** 0.5 * (A @ A.T + n * np.eye(n)) * d[None, :] ** 0.5
    X = _inverse(S)
    np.testing.assert_array_equal(X, X.T)
    ref = np.linalg.inv(S)
    sd = np.sqrt(np.diag(ref))
    assert np.max(np.abs(X - ref) / np.outer(sd, sd)) < 1e-12     # correlations to 1e-12


def test_no_nonpoint_unknowns():
    assert _inverse(np.zeros((0, 0))).shape == (0, 0)
