"""graphs.adjustment.reduced (factor_reduced, ReducedFactor) against numpy's dense solution
and inverse: on random sparse SPD block systems with a dense border (bench/reduced.py's
block_system: passes of images, neighbour couplings, orbit-arc and interior border), on the
real reduced systems of the triplet strip and of a small block of passes
(SchurSystem.reduced()), on the dense and on the sparse path, which agree; the selected
inverse on the pattern of the factor and the solves off it; the refusals.

Differences are measured on the correlation scale, |X - X_ref|_ij / sqrt(ref_ii ref_jj) (S
mixes rad, m and ppm: entries differ by orders of magnitude), solutions relative to their
largest entry."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gtsam
import numpy as np
import pytest
import scipy.sparse as sp

from pbcal.graphs.adjustment import reduced
from pbcal.graphs.adjustment.keys import ATTITUDE_KEY, INTERIOR_KEY, TRAJECTORY_KEY
from pbcal.graphs.adjustment.reduced import IndeterminateSystem, factor_reduced
from pbcal.graphs.builders.strip import block_job, build_strip, strip_adjustment, triplet_job
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.scenarios.block import simulate_block
from pbcal.scenarios.triplet import simulate_triplet_strip

REL = 1e-10
_spec = importlib.util.spec_from_file_location("bench_reduced", Path(__file__).parents[1] / "bench" / "reduced.py")
assert _spec is not None and _spec.loader is not None
bench_reduced = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_reduced)


def _synthetic():
    S, border, images = bench_reduced.block_system(n_images=90, unknowns=6, passes=3, seed=4)
    return S, border, images


def _real(asm):
    """(S, border columns (orbit arcs, interiors), columns of each image's attitude block) of
    the assembled job's reduced system at its initial values."""
    system = asm.schur.linearize(asm.values)
    S = system.reduced()[1]
    schur = system.schur
    cols = {k: np.arange(schur.offset[k], schur.offset[k] + schur.dims[k]) for k in schur.nonpoint_keys}
    kind = {k: chr(gtsam.Symbol(k).chr()) for k in schur.nonpoint_keys}
    border = np.concatenate([c for k, c in cols.items() if kind[k] in (TRAJECTORY_KEY, INTERIOR_KEY)])
    images = [c for k, c in cols.items() if kind[k] == ATTITUDE_KEY]
    return S, border, images


def _strip():
    return _real(build_strip(triplet_job(simulate_triplet_strip(0, n_points=300), "rich", "shared", interior="free")))


def _block():
    return _real(assemble(strip_adjustment(block_job(simulate_block(seed=0, n_passes=3, n_scenes=4,
                                                                    points_per_pass=600)))))


CASES = {"synthetic block": _synthetic, "triplet strip": _strip, "block of 3 passes": _block}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    S, border, images = CASES[request.param]()
    Sd = S.toarray() if sp.issparse(S) else S
    return S, border, images, np.linalg.inv(Sd)


def _factor(S, border, path, monkeypatch):
    """factor_reduced on the dense or the sparse path (the size rule moved out of the way)."""
    monkeypatch.setattr(reduced, "DENSE_MAX_N", 10 ** 9 if path == "dense" else 0)
    monkeypatch.setattr(reduced, "DENSE_MIN_FILL", 2.0)
    F = factor_reduced(S, border)
    assert F.n == S.shape[0]
    assert isinstance(F, reduced._DenseFactor if path == "dense" else reduced._SparseFactor)
    return F


def _close_cov(X, ref_full, rows, cols):
    sd = np.sqrt(np.diag(ref_full))
    ref = ref_full[np.ix_(rows, cols)]
    assert X.shape == ref.shape
    err = np.abs(X - ref) / np.outer(sd[rows], sd[cols])
    assert err.max(initial=0.0) < REL, err.max()


def _far_pair(images):
    return np.concatenate([images[0], images[-1]])


@pytest.mark.parametrize("path", ["dense", "sparse"])
def test_solve_and_inverse_against_dense(case, path, monkeypatch):
    S, border, images, ref = case
    F = _factor(S, border, path, monkeypatch)
    n = S.shape[0]
    rng = np.random.default_rng(0)
    b = rng.standard_normal((n, 3))
    x_ref = ref @ b
    for rhs, want in ((b, x_ref), (b[:, 0], x_ref[:, 0])):
        x = F.solve(rhs)
        assert x.shape == want.shape
        assert np.abs(x - want).max() <= REL * np.abs(want).max()
    blocks = [(c, c) for c in images] + [(border, border), (images[0], border), (border, images[-1]),
                                          (_far_pair(images), _far_pair(images))]
    for (r, c), X in zip(blocks, F.inverse_blocks(blocks)):
        _close_cov(X, ref, r, c)
    idx = np.concatenate([images[len(images) // 2], border[::3]])
    _close_cov(F.inverse(idx), ref, idx, idx)
    full = F.full_inverse()
    np.testing.assert_array_equal(full, full.T)
    _close_cov(full, ref, np.arange(n), np.arange(n))


def test_paths_agree(case, monkeypatch):
    S, border, images, _ = case
    dense, sparse = (_factor(S, border, p, monkeypatch) for p in ("dense", "sparse"))
    blocks = [(c, c) for c in images] + [(border, border)]
    for A, B in zip(dense.inverse_blocks(blocks), sparse.inverse_blocks(blocks)):
        sd = np.sqrt(np.diag(A))
        assert np.max(np.abs(A - B) / np.outer(sd, sd)) < REL


def test_selected_inverse_on_the_pattern(case, monkeypatch):
    """Every entry of the selected inverse (the whole pattern of the factor) against the
    dense inverse; each image's own block and the border block lie on the pattern, two far
    images' joint block does not (served by solves, still exact: the test above)."""
    S, border, images, ref = case
    F = _factor(S, border, "sparse", monkeypatch)
    sn, Z = F.selected_inverse()
    n = F.n
    pos, found = reduced._entries(sn, np.arange(n), np.arange(n), n)
    assert found.sum() == 2 * (sn.offset[-1] - np.sum(np.diff(sn.first) * (np.diff(sn.first) - 1) // 2)) - n
    Zref = (ref[np.ix_(F.perm, F.perm)] / np.outer(F.s[F.perm], F.s[F.perm])).ravel()
    sd = np.sqrt(np.diag(ref)[F.perm] / F.s[F.perm] ** 2)
    err = np.abs(Z[pos[found]] - Zref[found]) / np.outer(sd, sd).ravel()[found]
    assert err.max() < REL
    assert all(F.on_pattern(c, c) for c in images) and F.on_pattern(border, border)
    if len(images) > 20:
        assert not F.on_pattern(*(2 * (_far_pair(images),)))


def test_border_ordered_last():
    S, border, _ = _synthetic()
    F = factor_reduced(S, border)
    assert isinstance(F, reduced._SparseFactor) or S.shape[0] < reduced.DENSE_MAX_N
    perm = reduced._ordering(sp.csc_matrix(S), border)
    np.testing.assert_array_equal(perm[-border.size:], border)
    np.testing.assert_array_equal(np.sort(perm), np.arange(S.shape[0]))


@pytest.mark.parametrize("path", ["dense", "sparse"])
def test_indeterminate_systems(path, monkeypatch):
    """A zero diagonal entry (an unknown no observation reaches), an indefinite system with a
    positive diagonal, a non-finite entry: IndeterminateSystem with GTSAM's opening words."""
    S, border, _ = _synthetic()
    S = S.tolil()
    singular, indefinite, nonfinite = S.copy(), S.copy(), S.copy()
    singular[5, 5] = 0.0
    i, j = 3, 4
    indefinite[i, j] = indefinite[j, i] = 2.0 * np.sqrt(S[i, i] * S[j, j])
    nonfinite[7, 2] = nonfinite[2, 7] = np.nan
    for A, words in ((singular, "is singular"), (indefinite, "is not positive definite"),
                     (nonfinite, "has non-finite entries")):
        for given in (A.tocsc(), A.toarray()):
            with pytest.raises(IndeterminateSystem, match=f"^Indeterminate linear system: .*{words}$"):
                _factor(given, border, path, monkeypatch)


def test_bad_input_one_line():
    F = factor_reduced(np.eye(3) * 2.0)
    with pytest.raises(ValueError, match="must be square"):
        factor_reduced(np.ones((3, 2)))
    with pytest.raises(ValueError, match="right-hand side of 2 rows for 3 unknowns"):
        F.solve(np.ones(2))
    with pytest.raises(IndexError, match="outside the 3 unknowns"):
        F.inverse(np.array([0, 3]))
    S, border, _ = _synthetic()
    for bad in (np.array([S.shape[0]]), np.array([1, 1]), np.array([0.5])):
        with pytest.raises(ValueError, match="^the border must be distinct column indices of the 606 unknowns$"):
            factor_reduced(S, bad)


def test_no_unknowns():
    F = factor_reduced(np.zeros((0, 0)))
    assert F.n == 0 and F.solve(np.zeros(0)).shape == (0,) and F.full_inverse().shape == (0, 0)
    assert F.inverse(np.zeros(0, np.int64)).shape == (0, 0)
