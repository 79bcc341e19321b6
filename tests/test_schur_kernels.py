"""The compiled per-point loops of the structured solve (graphs.adjustment.schur_kernels, reading
the stored whitened rows) against a dense numpy reference formed independently from the
batches' evaluation (PointSchur.group_rows): W = A_p' A_c scattered per point into dense
(3 x n_c) blocks, S = V - sum_p W_p' U_p^-1 W_p, C_pp = U_p^-1 + U_p^-1 W_p S^-1 W_p' U_p^-1 and
each observation's hat-matrix block A Sigma A'. Scenes where a point is seen by several
groups of one image (CCD and band groups; jitter knot intervals) and a robust kernel. To
1e-11 (S) and 1e-9 (C, H) relative, but on the jitter scene, whose tie points are seen by one
image only (point blocks U_p conditioned up to 2.4e7, heights from the stagger parallax), the
two summation orders differ by eps cond(U_p), amplified in S = V - W'U^-1W: 1e-6 and 3e-6 there
(measured 8.5e-10 on S, 2.5e-7 on C, 1.1e-6 on H)."""

import numpy as np
import pytest

from test_schur import _bands, _jitter, _perturbed, _robust_strip


CASES = {"bands": (_bands, 1e-11, 1e-9), "jitter": (_jitter, 1e-6, 3e-6),
         "robust strip": (_robust_strip, 1e-11, 1e-9)}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    make, rel_s, rel_c = CASES[request.param]
    return _perturbed(make())[2], rel_s, rel_c


def _reference(system):
    """(S, C (n_p, 3, 3), H per batch) from dense W blocks (module docstring)."""
    sc = system.schur
    n_p, nc = len(sc.point_keys), sc.nc
    Wd = np.zeros((n_p, 3, nc))
    V = system.Vprior.toarray()
    rows = []
    for g, Ap, Ac, _ in sc.group_rows(system.values):
        W = np.einsum("nak,naq->nkq", Ap, Ac)
        np.add.at(Wd, (g["p"][:, None, None], np.arange(3)[None, :, None], g["cols"][None, None, :]), W)
        A2 = Ac.reshape(-1, g["cols"].size)
        V[np.ix_(g["cols"], g["cols"])] += A2.T @ A2
        rows.append((g, Ap, Ac))
    Uinv = np.linalg.inv(system.U)
    Y = Uinv @ Wd
    S = V - np.einsum("pkr,pkc->rc", Wd, Y)
    Sinv = np.linalg.inv(S)
    C = Uinv + np.einsum("pkr,rc,plc->pkl", Y, Sinv, Y)
    H = [np.zeros((len(b.point_keys), 2, 2)) for b in sc.batches]
    for g, Ap, Ac in rows:
        c, p = g["cols"], g["p"]
        Spc = -np.einsum("pkr,rc->pkc", Y[p], Sinv[:, c])
        Hg = Ap @ C[p] @ Ap.transpose(0, 2, 1) + Ap @ Spc @ Ac.transpose(0, 2, 1)
        Hg = Hg + (Ap @ Spc @ Ac.transpose(0, 2, 1)).transpose(0, 2, 1) + Ac @ Sinv[np.ix_(c, c)] @ Ac.transpose(0, 2, 1)
        H[g["batch"]][g["rows"]] = Hg
    return S, C, H


def _close(a, b, rel):
    assert np.abs(a - b).max() <= rel * np.abs(b).max(), np.abs(a - b).max() / np.abs(b).max()


def test_reduced_system_and_cofactors_against_dense_reference(case):
    system, rel_s, rel_c = case
    S0, C0, H0 = _reference(system)
    _close(system.reduced()[1].toarray(), S0, rel_s)
    _close(system.point_covariances(system.schur.point_keys), C0, rel_c)
    H, _ = system.observation_cofactors()
    for a, b in zip(H, H0):
        _close(a, b, rel_c)


@pytest.mark.parametrize("G, n, chunk", [(7, 50, 4), (30, 2000, 100), (5, 10, 1 << 20)])
def test_group_pairs_against_brute_force(G, n, chunk):
    """The pairs of groups seeing a common point (the pattern of S), counted in chunks of
    points, equal the pairs listed point by point."""
    from pbcal.graphs.adjustment.schur import _group_pairs
    rng = np.random.default_rng(G)
    point, group = rng.integers(0, n // 3, n), rng.integers(0, G, n)
    ref = {g * (G + 1) for g in range(G)}
    for p in np.unique(point):
        gs = np.unique(group[point == p])
        ref |= {a * G + b for a in gs for b in gs if a <= b}
    assert _group_pairs(point, group, G, chunk).tolist() == sorted(ref)
