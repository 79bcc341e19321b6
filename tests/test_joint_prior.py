"""The multi-key Gaussian prior (graphs.adjustment.joint_prior): error, Jacobians against finite
differences, and a correlated prior alone reproducing its covariance as the marginal."""

import gtsam
import numpy as np
import pytest

from pbcal.factors.parameters import FREE, ParameterBlock
from pbcal.graphs.adjustment.joint_prior import joint_prior_entries, joint_prior_factor
from pbcal.graphs.adjustment.keys import ccd_key, interior_key, mounting_key

A, B, C = interior_key(0), ccd_key(2), mounting_key(0)


def values(rng):
    v = gtsam.Values()
    v.insert(A, rng.normal(size=3))
    v.insert(B, rng.normal(size=4))
    v.insert(C, rng.normal(size=2))
    return v


def spd(n, rng):
    M = rng.normal(size=(n, n))
    return M @ M.T + n * np.eye(n)


def test_error_and_jacobians_against_finite_differences():
    rng = np.random.default_rng(1)
    entries = [(B, 3), (A, 0), (B, 1), (C, 1), (A, 2)]
    mean = rng.normal(size=5)
    f = joint_prior_factor(entries, mean, spd(5, rng))
    v = values(rng)
    assert list(f.keys()) == [B, A, C]
    x = np.array([v.atVector(k)[i] for k, i in entries])
    assert np.allclose(f.unwhitenedError(v), x - mean)
    Jw, _ = f.linearize(v).jacobian()          # whitened: R J, R the square-root information
    # finite differences of the unwhitened error, columns in the factor's key order
    cols, col = {}, 0
    for k in f.keys():
        cols[k] = (col, col + v.atVector(k).size)
        col += v.atVector(k).size
    J = np.zeros((5, col))
    h = 1e-6
    for k in f.keys():
        for j in range(v.atVector(k).size):
            vp, vm = gtsam.Values(v), gtsam.Values(v)
            e = np.zeros(v.atVector(k).size)
            e[j] = h
            vp.update(k, v.atVector(k) + e)
            vm.update(k, v.atVector(k) - e)
            J[:, cols[k][0] + j] = (f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * h)
    R = f.noiseModel().R()
    assert np.allclose(np.linalg.solve(R, Jw), J, atol=1e-8)
    # exact row selections
    assert np.allclose(J, np.round(J), atol=1e-8) and np.allclose(J.sum(axis=1), 1.0)


def test_two_parameter_correlated_prior_gives_its_covariance_as_marginal():
    cov = np.array([[4.0e-6, -1.5e-6], [-1.5e-6, 1.0e-6]])      # rho = -0.75
    mean = np.array([0.01, -0.02])
    A1, B1 = A, B                          # one-dimensional variables: the prior alone has full rank
    v = gtsam.Values()
    v.insert(A1, np.array([0.01]))
    v.insert(B1, np.array([-0.02]))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(joint_prior_factor([(A1, 0), (B1, 0)], mean, cov))
    assert graph.error(v) == pytest.approx(0.0, abs=1e-20)
    m = gtsam.Marginals(graph, v)
    kv = gtsam.KeyVector()
    kv.append(A1)
    kv.append(B1)
    joint = m.jointMarginalCovariance(kv).fullMatrix()
    assert np.allclose(joint, cov, rtol=1e-9, atol=1e-18)
    assert m.marginalCovariance(A1)[0, 0] == pytest.approx(cov[0, 0], rel=1e-9)


def test_bad_arguments_are_refused():
    cov = np.eye(2)
    with pytest.raises(ValueError, match="positive definite"):
        joint_prior_factor([(A, 0), (B, 0)], [0, 0], [[1, 2], [2, 1]])
    with pytest.raises(ValueError, match="twice"):
        joint_prior_factor([(A, 0), (A, 0)], [0, 0], cov)
    with pytest.raises(ValueError, match="needs a mean of 2"):
        joint_prior_factor([(A, 0), (B, 0)], [0], cov)
    with pytest.raises(ValueError, match="at least one"):
        joint_prior_factor([], [], np.zeros((0, 0)))
    f = joint_prior_factor([(A, 5), (B, 0)], [0, 0], cov)
    v = gtsam.Values()
    v.insert(A, np.zeros(2))
    v.insert(B, np.zeros(2))
    with pytest.raises(ValueError, match="outside variable"):
        f.unwhitenedError(v)


def test_entries_from_labels_and_blocks():
    interior = ParameterBlock(("df", "K1", "K2"), np.zeros(3), ["free", "fixed", "free"])
    ccd = ParameterBlock(("a0", "b0"), np.zeros(2), [FREE, FREE])
    labels, blocks = {A: "interior", B: "ccd2"}, {A: interior, B: ccd}
    assert joint_prior_entries(["ccd2.b0", "interior.K2"], labels, blocks) == [(B, 1), (A, 1)]
    with pytest.raises(ValueError, match="interior.K1 is not a variable"):
        joint_prior_entries(["interior.K1"], labels, blocks)
