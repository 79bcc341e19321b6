"""Rank check of a design before solving: which parameters a singular design cannot determine.

The whitened Jacobian at the initial values is column-normalised and decomposed by SVD;
singular values below `tol` (TOL) times the largest span the (numerical) null space, and
each null vector is reported by the names of the parameters that carry it. The ground points
are eliminated first (per point, in GTSAM), so the dense SVD covers only the non-point
parameters: single images, calibration runs and strips alike (up to DENSE_LIMIT non-point
unknowns).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, cast

import gtsam
import numpy as np
import scipy.sparse as sp

if TYPE_CHECKING:
    from .schur import SchurSystem

DENSE_LIMIT = 3000
# Singular values below TOL times the largest count as null: a direction 1e7 times weaker
# than the best determined one is not determined in practice (the PRISM designs of the PRISM paper
# have condition numbers up to ~1e5; a free principal point x0 against phi gives ~1e8).
TOL = 1e-7


class SingularDesignError(ValueError):
    pass


def column_names(keys: Iterable[int], names_by_key: Mapping[int, Sequence[str]], dims: Mapping[int, int]) -> list[str]:
    names: list[str] = []
    for k in keys:
        names.extend(names_by_key.get(k) or [f"{k}[{i}]" for i in range(dims[k])])
    return names


def _column_norms(linear: gtsam.GaussianFactorGraph, n: int) -> np.ndarray:
    """Column norms of the whitened Jacobian of `linear` (columns in sorted key order),
    from its sparse form."""
    _, j, v = linear.sparseJacobian_()
    j = j.astype(int) - 1
    keep = j < n                                 # the last column is the right-hand side
    return np.sqrt(np.bincount(j[keep], weights=v[keep] ** 2, minlength=n))


def _undetermined_points(linear: gtsam.GaussianFactorGraph, point_keys: Sequence[int], dims: Mapping[int, int],
                         names_by_key: Mapping[int, Sequence[str]], tol: float) -> list[str]:
    """Names of the points whose own rows cannot determine them: the smallest singular
    value of the column-normalised (rows x 3) block of a point, from the eigenvalues of
    its 3 x 3 Gram matrix (every row touches at most one point), below tol times the largest."""
    keys = sorted(linear.keyVector())
    offsets = dict(zip(keys, np.cumsum([0] + [dims[k] for k in keys])[:-1]))
    i, j, v = linear.sparseJacobian_()
    i, j = i.astype(int) - 1, j.astype(int) - 1
    start = {offsets[k]: n for n, k in enumerate(point_keys)}
    col_point = np.full(int(j.max()) + 1, -1)
    for o, n in start.items():
        col_point[o:o + 3] = n
    p = col_point[j]
    sel = p >= 0
    i, j, v, p = i[sel], j[sel], v[sel], p[sel]
    c = j - np.array([offsets[point_keys[n]] for n in range(len(point_keys))])[p]
    G = np.zeros((len(point_keys), 3, 3))
    # per row: the (up to 3) entries of its point; Gram = sum over rows of a a^T
    rows = np.zeros((int(i.max()) + 1 if i.size else 0, 3))
    rows[i, c] = v
    owner = np.full(rows.shape[0], -1)
    owner[i] = p
    have = owner >= 0
    np.add.at(G, owner[have], rows[have][:, :, None] * rows[have][:, None, :])
    return _weak_grams(G, point_keys, names_by_key, tol)


def _weak_grams(G: np.ndarray, point_keys: Sequence[int], names_by_key: Mapping[int, Sequence[str]],
                tol: float) -> list[str]:
    """Names of the points whose 3x3 Gram matrix G (n, 3, 3) of their rows, column-normalised,
    has a singular value sqrt(eigenvalue) below tol times its largest."""
    d = np.sqrt(np.clip(np.einsum("nii->ni", G), 1e-300, None))
    ev = np.linalg.eigvalsh(G / d[:, :, None] / d[:, None, :])
    s = np.sqrt(np.clip(ev, 0.0, None))
    bad = np.flatnonzero(s[:, 0] <= tol * np.maximum(s[:, -1], 1e-300))
    return [names_by_key[point_keys[n]][0].rsplit(".", 1)[0] for n in bad.tolist()]


def check_rank(linear: gtsam.GaussianFactorGraph, names_by_key: Mapping[int, Sequence[str]], dims: Mapping[int, int],
               tol: float = TOL, point_keys: Iterable[int] = ()) -> float:
    """Raise SingularDesignError naming the undetermined parameters; return the condition
    number of the column-normalised (reduced) Jacobian otherwise.

    With `point_keys`, each ground point must be determined by its own rows
    (_undetermined_points); the points are then eliminated by GTSAM's QR (a partial
    multifrontal elimination, points first: per point, so it scales to strips) and the
    SVD runs on the reduced Jacobian of the other parameters, column-normalised: the
    same null space, far fewer columns. Scaling the non-point columns commutes with
    eliminating the points, so the reduced Jacobian is normalised after the reduction."""
    keys = sorted(linear.keyVector())
    n = sum(dims[k] for k in keys)
    names = np.array(column_names(keys, names_by_key, dims))
    zero = _column_norms(linear, n) == 0
    if np.any(zero):
        raise SingularDesignError("no observation constrains: " + ", ".join(names[zero][:12]))
    point_keys = [k for k in point_keys if k in set(keys)]
    if point_keys:
        bad = _undetermined_points(linear, point_keys, dims, names_by_key, tol)
        if bad:
            raise SingularDesignError(f"point(s) {', '.join(bad[:10])} are not determined by their observations")
        ordering = gtsam.Ordering()
        for k in point_keys:
            ordering.push_back(k)
        _, linear = linear.eliminatePartialMultifrontal(ordering, gtsam.EliminateQR)
        keys = sorted(linear.keyVector())
    other = [k for k in keys if k not in set(point_keys)]
    sub_names = np.array(column_names(other, names_by_key, dims))
    if sum(dims[k] for k in other) > DENSE_LIMIT or not other:
        return float("nan")
    A, _ = linear.jacobian()
    if A.shape[0] > A.shape[1]:
        A = cast(np.ndarray, np.linalg.qr(A, mode="r"))      # mode "r": R alone
    norms = np.linalg.norm(A, axis=0)
    if np.any(norms == 0):
        raise SingularDesignError("no observation constrains: " + ", ".join(sub_names[norms == 0][:12]))
    _, s, Vt = np.linalg.svd(A / norms)          # full: Vt spans the null space when rows < columns
    rank = int(np.sum(s >= tol * s[0]))
    if rank < A.shape[1]:
        raise _singular(Vt[rank:], sub_names, tol)
    return float(s[0] / s[-1])


def _singular(null_vectors: np.ndarray, names: np.ndarray, tol: float) -> SingularDesignError:
    """The SingularDesignError of a design with these (unit) null vectors (rows): the
    parameters of each undetermined direction (components above a quarter of its largest)."""
    involved: list[str] = []
    for v in null_vectors:
        big = np.abs(v) > 0.25 * np.abs(v).max()
        involved.append("{" + ", ".join(names[big]) + "}")
    return SingularDesignError(
        f"the design is singular ({len(null_vectors)} undetermined direction(s) at relative "
        f"tolerance {tol:g}); these parameters cannot be separated: {'; '.join(involved[:5])}")


def check_rank_structured(system: SchurSystem, names_by_key: Mapping[int, Sequence[str]], tol: float = TOL) -> float:
    """check_rank from the normal equations of schur.SchurSystem (points first): zero columns
    from diag(A'A); each point by its 3x3 block U_p (the Gram matrix of its rows); then the
    reduced system S = V - W' U^-1 W (= R'R of the reduced Jacobian R that check_rank
    decomposes): the singular values of the column-normalised R are the square roots of the
    eigenvalues of S normalised to unit diagonal (the extreme two by Lanczos; the whole
    spectrum, and the null vectors, only for a design found singular). Resolution: eigenvalues carry an absolute
    error ~ 1e-16 |S|, so singular values below ~1e-8 of the largest are rounding (TOL 1e-7
    stays above it: an exact defect is found; a direction 1e-7 weak is at the limit)."""
    sc = system.schur
    zero_p = [names_by_key[sc.point_keys[i // 3]][i % 3] for i in np.flatnonzero(system.diag_p.ravel() == 0).tolist()]
    names_c = np.array([n for k in sc.nonpoint_keys for n in names_by_key[k]])
    zero = zero_p + list(names_c[system.diag_c == 0])
    if zero:
        raise SingularDesignError("no observation constrains: " + ", ".join(zero[:12]))
    bad = _weak_grams(system.U, sc.point_keys, names_by_key, tol)
    if bad:
        raise SingularDesignError(f"point(s) {', '.join(bad[:10])} are not determined by their observations")
    if not sc.nc or sc.nc > DENSE_LIMIT:
        return float("nan")
    S = system.reduced()[1]
    norms = np.sqrt(np.clip(S.diagonal(), 0.0, None))
    if np.any(norms <= 1e-8 * np.sqrt(system.diag_c)):
        raise SingularDesignError("no observation constrains: " + ", ".join(names_c[norms <= 1e-8 * np.sqrt(
            system.diag_c)][:12]))
    extremes = _extreme_eigenvalues(system, S, norms)
    if extremes is not None and np.sqrt(max(extremes[0], 0.0)) >= tol * np.sqrt(extremes[1]):
        return float(np.sqrt(extremes[1] / extremes[0]))
    ev, vec = np.linalg.eigh(S.toarray() / np.outer(norms, norms))   # singular (or nearly): the whole spectrum
    s = np.sqrt(np.clip(ev, 0.0, None))[::-1]
    rank = int(np.sum(s >= tol * s[0]))
    if rank < s.size:
        raise _singular(vec[:, :s.size - rank].T, names_c, tol)
    return float(s[0] / s[-1])


def _extreme_eigenvalues(system: SchurSystem, S: sp.csr_matrix, norms: np.ndarray) -> tuple[float, float] | None:
    """(smallest, largest) eigenvalue of Sn = S / (norms norms'), S the undamped reduced system
    (symmetric positive semidefinite, sparse) and norms the square roots of its diagonal, by
    Lanczos: the largest directly, the smallest as 1 / the largest of Sn^-1 through the
    system's own factor of Sn (SchurSystem.undamped: reduced.factor_reduced scales S to this
    unit diagonal; the solve's factor, not a second one); far cheaper than the whole spectrum
    for the thousands of unknowns of a block. None when Sn is not positive definite to the
    Cholesky factorisation."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    from .reduced import IndeterminateSystem
    n = S.shape[0]
    if n < 3:                                    # Lanczos needs k < n
        ev = np.linalg.eigvalsh(S.toarray() / np.outer(norms, norms))
        return float(ev[0]), float(ev[-1])
    try:
        factor = system.undamped()[1]
    except IndeterminateSystem:
        return None
    v0 = np.ones(n)
    Sn = LinearOperator((n, n), matvec=lambda x: (S @ (x.ravel() / norms)) / norms, dtype=float)
    top = eigsh(Sn, k=1, which="LA", return_eigenvectors=False, tol=1e-13, v0=v0)[0]
    inv = LinearOperator((n, n), matvec=lambda x: norms * factor.solve(norms * x.ravel()), dtype=float)
    mu = eigsh(inv, k=1, which="LA", return_eigenvectors=False, tol=1e-13, v0=v0)[0]
    return float(1.0 / mu), float(top)
