"""S^-1 of the reduced system of the structured solve (graphs.adjustment.reduced.ReducedFactor,
the factor SchurSystem uses; its dense form: LAPACK dpotri on the scaled Cholesky factor,
mirrored in row blocks) against numpy's inverse of S, for sizes below, at and across the
256-row blocks; exactly symmetric; its selected blocks and solves agree with it. (tests/test_schur.py checks the
covariances of whole adjustments against GTSAM's.)"""

import numpy as np
import pytest
import scipy.sparse as sp

from pbcal.graphs.adjustment.reduced import IndeterminateSystem, factor_reduced


def _inverse(S):
    """The full S^-1 of reduced.factor_reduced(S)."""
    return factor_reduced(S).full_inverse()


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


def test_selected_inverse_and_solve_agree_with_the_full_inverse():
    """inverse(idx), inverse_blocks and solve of a sparse S (a banded matrix given as CSR)
    against the full inverse."""
    rng = np.random.default_rng(3)
    n = 40
    A = np.diag(4.0 + rng.uniform(size=n)) + np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)
    f = factor_reduced(sp.csr_matrix(A), border=np.arange(n - 3, n))
    X = np.linalg.inv(A)
    idx = np.array([5, 6, 30])
    np.testing.assert_allclose(f.inverse(idx), X[np.ix_(idx, idx)], rtol=1e-12, atol=1e-15)
    (B,) = f.inverse_blocks([(np.array([3, 4]), np.array([4, 5]))])
    np.testing.assert_allclose(B, X[np.ix_([3, 4], [4, 5])], rtol=1e-12, atol=1e-15)
    b = rng.normal(size=(n, 2))
    np.testing.assert_allclose(f.solve(b), X @ b, rtol=1e-11, atol=1e-14)
    assert f.n == n


def test_not_positive_definite_is_indeterminate():
    with pytest.raises(IndeterminateSystem, match="not positive definite"):
        factor_reduced(np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(IndeterminateSystem, match="singular"):
        factor_reduced(np.array([[0.0, 0.0], [0.0, 1.0]]))
