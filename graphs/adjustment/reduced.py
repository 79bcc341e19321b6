"""The reduced (Schur complement) system S of the non-point unknowns: its factorisation, its
solve and its selected inverse.

S (n x n, symmetric) is scaled to unit diagonal, Ss = D S D with D = diag(S)^-1/2, and
factorised Ss = L L' (Cholesky), so that S^-1 = D Ss^-1 D. Two paths, one rule
(`factor_reduced`):

- dense: LAPACK (scipy cho_factor / cho_solve; the inverse by dpotri), for small or dense S;
- sparse: CHOLMOD's supernodal Cholesky (scikit-sparse, SuiteSparse) of P Ss P' with a
  fill-reducing ordering P of the image columns (CHOLMOD's AMD/METIS choice, run on the
  matrix without the `border`) followed by the `border` columns (orbit arcs, interiors: they
  couple with every image, so they are eliminated last and make the dense last block of L).

The covariance blocks come from the selected inverse: the entries of Z = Ss^-1 on the
pattern of L, by the recurrence of Takahashi, Fukuda & Hiroshi (1973) / Erisman & Tinney
("On computing certain elements of the inverse of a sparse matrix", CACM 18(3), 1975), here
per supernode (a run of columns J with one row structure R below them): from Z L = L^-T
(upper triangular),

    Z_RJ = -Z_RR L_RJ L_JJ^-1,      Z_JJ = L_JJ^-T L_JJ^-1 - Z_RJ' L_RJ L_JJ^-1,

from the last supernode to the first; Z_RR lies in the pattern (R is a clique of the filled
graph), so the recurrence never leaves it. It costs about as much as the factorisation, in
dense BLAS products of supernode size. Entries of S^-1 outside the pattern of L are solves
against unit vectors; the whole S^-1 is made only by `ReducedFactor.full_inverse`.

What was tried (bench/reduced.py; timings there and in the module's last paragraph):
CHOLMOD (supernodal, via scikit-sparse), GTSAM's multifrontal elimination of one
HessianFactor per block pair, scipy's splu (no sparse Cholesky in scipy), dense LAPACK.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze

if TYPE_CHECKING:
    import numpy.typing as npt


class IndeterminateSystem(RuntimeError):
    """Indeterminate linear system: a point block or the reduced system is not positive
    definite (the message starts like GTSAM's, which optimizer.levenberg_marquardt explains)."""


SINGULAR = "Indeterminate linear system: the reduced system of the non-point blocks is singular"
NOT_FINITE = "Indeterminate linear system: the reduced system of the non-point blocks has non-finite entries"
NOT_PD = "Indeterminate linear system: the reduced system of the non-point blocks is not positive definite"

DENSE_MAX_N = 1500          # below this many unknowns the dense LAPACK path is used (bench/reduced.py)
DENSE_MIN_FILL = 0.25       # nor when S has this share of non-zero entries


def factor_reduced(S: np.ndarray | sp.spmatrix | sp.sparray, border: np.ndarray | None = None) -> ReducedFactor:
    """The factor of S (n x n, symmetric, both triangles given) scaled to unit diagonal: dense (LAPACK) when
    n < DENSE_MAX_N or when S has at least DENSE_MIN_FILL n^2 non-zero entries, else sparse
    (CHOLMOD) with the `border` columns (indices into S) ordered last. IndeterminateSystem
    when an entry is not finite, a diagonal entry is not > 0 (singular) or S is not positive
    definite."""
    A: np.ndarray | sp.csc_matrix = sp.csc_matrix(S, dtype=float) if sp.issparse(S) else np.asarray(S, dtype=float)
    n = A.shape[0]
    if A.ndim != 2 or A.shape[1] != n:
        raise ValueError(f"the reduced system must be square, not {A.shape}")
    if not np.all(np.isfinite(A if isinstance(A, np.ndarray) else A.data)):
        raise IndeterminateSystem(NOT_FINITE)
    d = np.asarray(A.diagonal(), dtype=float)
    if np.any(~(d > 0)):
        raise IndeterminateSystem(SINGULAR)
    s = 1.0 / np.sqrt(d)
    nnz = np.count_nonzero(A) if isinstance(A, np.ndarray) else A.nnz
    if n < DENSE_MAX_N or nnz >= DENSE_MIN_FILL * n * n:
        return _DenseFactor(A if isinstance(A, np.ndarray) else A.toarray(), s)
    Sc = sp.csc_matrix(A, copy=True)
    Sc.data *= s[Sc.indices] * np.repeat(s, np.diff(Sc.indptr))
    perm = _ordering(Sc, np.zeros(0, np.int64) if border is None else np.asarray(border, np.int64))
    P = sp.csc_matrix(Sc[perm][:, perm])
    try:
        chol = analyze(P, mode="supernodal", ordering_method="natural").cholesky(P)
    except CholmodNotPositiveDefiniteError:
        raise IndeterminateSystem(NOT_PD) from None
    return _SparseFactor(chol, perm, s)


def _ordering(Ss: sp.csc_matrix, border: np.ndarray) -> np.ndarray:
    """The fill-reducing permutation (new -> old) of CHOLMOD's default choice (AMD, METIS
    when it does better) on the unknowns outside `border`, then `border` in its order."""
    n = Ss.shape[0]
    inner = np.setdiff1d(np.arange(n), border)
    if inner.size == 0:
        return border.copy()
    A = sp.csc_matrix(Ss[inner][:, inner])
    return np.concatenate([inner[analyze(A, mode="simplicial").P()], border])


class ReducedFactor(ABC):
    """The factor of S (n x n) made by factor_reduced: solves, selected inverse, full inverse."""

    n: int
    s: np.ndarray               # the scale D = diag(S)^-1/2

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """S^-1 rhs for rhs (n,) or (n, k)."""
        rhs = np.asarray(rhs, dtype=float)
        if rhs.shape[:1] != (self.n,):
            raise ValueError(f"right-hand side of {rhs.shape[0] if rhs.ndim else 0} rows for {self.n} unknowns")
        sc = self.s if rhs.ndim == 1 else self.s[:, None]
        return sc * self._solve_scaled(sc * rhs) if self.n else rhs.copy()

    def inverse(self, idx: npt.ArrayLike) -> np.ndarray:
        """S^-1[idx][:, idx] (dense), for any indices."""
        i = np.asarray(idx, dtype=np.int64).ravel()
        return self.inverse_blocks([(i, i)])[0]

    def inverse_blocks(self, pairs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]) -> list[np.ndarray]:
        """S^-1[rows][:, cols] for each (rows, cols): from the selected inverse where every
        entry of the block is on the pattern of the factor, else from solves against the unit
        vectors of `cols` (one solve of all such columns)."""
        blocks = [(np.asarray(r, dtype=np.int64).ravel(), np.asarray(c, dtype=np.int64).ravel()) for r, c in pairs]
        for r, c in blocks:
            if (r.size and (r.min() < 0 or r.max() >= self.n)) or (c.size and (c.min() < 0 or c.max() >= self.n)):
                raise IndexError(f"indices outside the {self.n} unknowns of the reduced system")
        out: list[np.ndarray | None] = [self._selected(r, c) if self.on_pattern(r, c) else None for r, c in blocks]
        missing = [k for k, b in enumerate(out) if b is None]
        if missing:
            cols = np.unique(np.concatenate([blocks[k][1] for k in missing]))
            E = np.zeros((self.n, cols.size))
            E[cols, np.arange(cols.size)] = 1.0
            X = self.solve(E)
            for k in missing:
                r, c = blocks[k]
                out[k] = X[np.ix_(r, np.searchsorted(cols, c))]
        return [b for b in out if b is not None]

    @abstractmethod
    def full_inverse(self) -> np.ndarray:
        """The whole S^-1 (n x n, dense; exactly symmetric)."""
        ...

    @abstractmethod
    def on_pattern(self, rows: np.ndarray, cols: np.ndarray) -> bool:
        """Every entry of S^-1[rows][:, cols] lies on the pattern of the factor (is in the
        selected inverse)."""
        ...

    @abstractmethod
    def _solve_scaled(self, rhs: np.ndarray) -> np.ndarray:
        """Ss^-1 rhs of the scaled system."""
        ...

    @abstractmethod
    def _selected(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """S^-1[rows][:, cols] from the selected inverse (the block lies on its pattern)."""
        ...


class _DenseFactor(ReducedFactor):
    """LAPACK Cholesky of the scaled S; its selected inverse is the whole inverse (dpotri)."""

    def __init__(self, S: np.ndarray, s: np.ndarray) -> None:
        self.n, self.s = S.shape[0], s
        self._inv: np.ndarray | None = None
        if self.n == 0:
            self.chol: tuple[np.ndarray, bool] = (np.zeros((0, 0)), True)
            return
        try:
            self.chol = sla.cho_factor(S * s[:, None] * s[None, :], lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            raise IndeterminateSystem(NOT_PD) from None

    def _solve_scaled(self, rhs: np.ndarray) -> np.ndarray:
        return np.asarray(sla.cho_solve(self.chol, rhs, check_finite=False))

    def full_inverse(self) -> np.ndarray:
        """S^-1 from the scaled factor L (LAPACK dpotri: the inverse of L L' in the lower
        triangle, about a third of the flops of solving against the identity), mirrored and
        unscaled in place, in row blocks (no full temporary); computed once."""
        if self._inv is None:
            n, s = self.n, self.s
            inv = sla.lapack.dpotri(self.chol[0], lower=True)[0] if n else np.zeros((0, 0))
            inv *= s[:, None]
            inv *= s[None, :]
            for a in range(0, n, 256):
                b = min(a + 256, n)
                d = inv[a:b, a:b]
                d[...] = np.tril(d) + np.tril(d, -1).T
                inv[a:b, b:] = inv[b:, a:b].T
            self._inv = inv
        return self._inv

    def on_pattern(self, rows: np.ndarray, cols: np.ndarray) -> bool:
        return True

    def _selected(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return self.full_inverse()[np.ix_(rows, cols)]


@dataclass
class _Supernodes:
    """The supernodes of a factor pattern (permuted order): supernode K holds the columns
    first[K]:first[K+1] and the rows rows[rowptr[K]:rowptr[K+1]] (its own columns, then R);
    its dense block (rows x columns) is the slice at offset[K] of a flat array, row-major."""

    first: np.ndarray
    rowptr: np.ndarray
    rows: np.ndarray
    offset: np.ndarray
    of_column: np.ndarray       # supernode of each column
    keys: np.ndarray            # sorted (K * n + row) of every (supernode, row): the entry lookup


def _supernodes(L: sp.csc_matrix) -> _Supernodes:
    """Fundamental supernodes of the lower-triangular L (sorted row indices): column j + 1
    joins column j when its structure is column j's without j (j + 1 is j's parent in the
    elimination tree and has one entry less)."""
    n = L.shape[0]
    ptr, ind = L.indptr, L.indices
    count = np.diff(ptr)
    nxt = np.full(n, -1)
    has = count > 1
    nxt[has] = ind[ptr[:-1][has] + 1]
    joins = (nxt[:-1] == np.arange(1, n)) & (count[1:] == count[:-1] - 1)
    first = np.concatenate([[0], np.flatnonzero(~joins) + 1, [n]]).astype(np.int64)
    width = np.diff(first)
    height = count[first[:-1]]
    rowptr = np.concatenate([[0], np.cumsum(height)]).astype(np.int64)
    rows = np.concatenate([ind[ptr[f]:ptr[f + 1]] for f in first[:-1]]) if n else np.zeros(0, np.int64)
    offset = np.concatenate([[0], np.cumsum(height * width)]).astype(np.int64)
    of_column = np.repeat(np.arange(width.size), width)
    keys = np.repeat(np.arange(width.size, dtype=np.int64), height) * n + rows
    return _Supernodes(first, rowptr, rows.astype(np.int64), offset, of_column, keys)


class _SparseFactor(ReducedFactor):
    """CHOLMOD's factor of P Ss P' (perm: new -> old) and its selected inverse (module docstring)."""

    def __init__(self, chol: Any, perm: np.ndarray, s: np.ndarray) -> None:
        self.n, self.s, self.chol, self.perm = perm.size, s, chol, perm
        self.iperm = np.empty_like(perm)
        self.iperm[perm] = np.arange(perm.size)
        self._Z: tuple[_Supernodes, np.ndarray] | None = None

    def _solve_scaled(self, rhs: np.ndarray) -> np.ndarray:
        x = self.chol.solve_A(rhs[self.perm])
        out = np.empty_like(rhs)
        out[self.perm] = x
        return out

    def full_inverse(self) -> np.ndarray:
        """S^-1 by solves against the identity in column blocks, exactly symmetric."""
        n = self.n
        inv = np.empty((n, n))
        for a in range(0, n, 1024):
            b = min(a + 1024, n)
            E = np.zeros((n, b - a))
            E[np.arange(a, b), np.arange(b - a)] = 1.0
            inv[:, a:b] = self.solve(E)
        inv += inv.T
        inv *= 0.5
        return inv

    def selected_inverse(self) -> tuple[_Supernodes, np.ndarray]:
        """Z = Ss^-1 (scaled, permuted) on the supernodal pattern of L, as the flat array of
        its supernode blocks (module docstring's recurrence); computed once."""
        if self._Z is None:
            L = sp.csc_matrix(self.chol.L())
            L.sort_indices()
            sn = _supernodes(L)
            Z = np.empty(int(sn.offset[-1]))
            height, width = np.diff(sn.rowptr), np.diff(sn.first)
            Zb = [Z[sn.offset[K]:sn.offset[K + 1]].reshape(height[K], width[K]) for K in range(width.size)]
            for K in range(width.size - 1, -1, -1):
                w, blk = width[K], _block(L, sn.first[K], width[K], height[K])
                Linv = sla.solve_triangular(blk[:w], np.eye(w), lower=True, check_finite=False)
                R = sn.rows[sn.rowptr[K] + w:sn.rowptr[K + 1]]
                M = blk[w:] @ Linv                                         # L_RJ L_JJ^-1
                ZRJ = -_clique(sn, Zb, R) @ M
                ZJJ = Linv.T @ Linv - ZRJ.T @ M
                Zb[K][:w] = 0.5 * (ZJJ + ZJJ.T)
                Zb[K][w:] = ZRJ
            self._Z = (sn, Z)
        return self._Z

    def on_pattern(self, rows: np.ndarray, cols: np.ndarray) -> bool:
        sn = self.selected_inverse()[0]
        pr, pc = self.iperm[np.asarray(rows, np.int64)], self.iperm[np.asarray(cols, np.int64)]
        return bool(np.all(_entries(sn, pr, pc, self.n)[1])) if pr.size and pc.size else True

    def _selected(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        sn, Z = self.selected_inverse()
        pos = _entries(sn, self.iperm[rows], self.iperm[cols], self.n)[0]
        return Z[pos].reshape(rows.size, cols.size) * self.s[rows][:, None] * self.s[cols][None, :]


def _block(L: sp.csc_matrix, first: int, w: int, h: int) -> np.ndarray:
    """The dense block (h rows x w columns) of L's supernode of columns first:first + w (column
    first + t holds rows t: of the supernode's h rows)."""
    B = np.zeros((w, h))
    B[np.triu(np.ones((w, h), dtype=bool))] = L.data[L.indptr[first]:L.indptr[first + w]]
    return B.T


def _entries(sn: _Supernodes, pr: np.ndarray, pc: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(flat positions, found) of the entries (pr[a], pc[b]) of a supernodal array: the
    lower-triangle entry (max, min) of each pair, looked up in its supernode's rows."""
    hi = np.maximum(pr[:, None], pc[None, :]).ravel()
    lo = np.minimum(pr[:, None], pc[None, :]).ravel()
    K = sn.of_column[lo]
    g = np.searchsorted(sn.keys, K * n + hi)
    g = np.minimum(g, sn.keys.size - 1)
    found = sn.keys[g] == K * n + hi
    width = sn.first[K + 1] - sn.first[K]
    pos = sn.offset[K] + (g - sn.rowptr[K]) * width + (lo - sn.first[K])
    return pos, found


def _clique(sn: _Supernodes, Zb: list[np.ndarray], R: np.ndarray) -> np.ndarray:
    """Z[R][:, R] (dense, symmetric) for the rows R below a supernode (sorted): by the
    supernodes that hold R's columns, each a slice of its block (R's rows from that column on
    are among its rows: the pattern is closed)."""
    G = np.empty((R.size, R.size))
    K = sn.of_column[R]
    starts = np.flatnonzero(np.concatenate([[True], K[1:] != K[:-1]])) if R.size else np.zeros(0, np.int64)
    for u, v in zip(starts, np.append(starts[1:], R.size)):
        k = K[u]
        own = sn.rows[sn.rowptr[k]:sn.rowptr[k + 1]]
        pos = np.searchsorted(own, R[u:])
        if not np.array_equal(own[np.minimum(pos, own.size - 1)], R[u:]):
            raise AssertionError("the factor's pattern is not closed (an entry of the recurrence is missing)")
        B = Zb[k][pos][:, R[u:v] - sn.first[k]]
        G[u:, u:v] = B
        G[u:v, v:] = B[v - u:].T
    return G
