"""Factorisation of the reduced (Schur complement) system S of the non-point unknowns.

Minimal dense implementation of the module's API (the sparse one is written on branch
h-sparse and replaces this file): S, given dense or as a scipy sparse matrix, is scaled to
unit diagonal, D^-1/2 S D^-1/2 = L L', and factorised by LAPACK's dense Cholesky (dpotrf);
its inverse comes from dpotri on the same factor (the inverse of L L' in the lower
triangle, about a third of the flops of solving against the identity), mirrored and
unscaled in row blocks. `border` (the orbit-arc and interior columns, ordered last by a
sparse factorisation) changes nothing in a dense one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp


class IndeterminateSystem(RuntimeError):
    """A point block or the reduced system is not positive definite (the message starts like
    GTSAM's, which optimizer.levenberg_marquardt explains)."""


class ReducedFactor:
    """The Cholesky factor of D^-1/2 S D^-1/2 (lower, LAPACK layout) and the scale D^-1/2."""

    def __init__(self, chol: np.ndarray, scale: np.ndarray) -> None:
        self.chol, self.scale = chol, scale
        self.n = int(scale.size)
        self._inverse: np.ndarray | None = None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """S^-1 rhs for rhs (n,) or (n, k)."""
        if not self.n:
            return rhs.copy()
        s = self.scale if rhs.ndim == 1 else self.scale[:, None]
        return s * sla.cho_solve((self.chol, True), s * rhs, check_finite=False)

    def full_inverse(self) -> np.ndarray:
        """S^-1 (n, n), exactly symmetric (dpotri; module docstring); kept once made."""
        if self._inverse is None:
            n, s = self.n, self.scale
            inv = sla.lapack.dpotri(self.chol, lower=True)[0] if n else np.zeros((0, 0))
            inv *= s[:, None]
            inv *= s[None, :]
            for a in range(0, n, 256):
                b = min(a + 256, n)
                d = inv[a:b, a:b]
                d[...] = np.tril(d) + np.tril(d, -1).T
                inv[a:b, b:] = inv[b:, a:b].T
            self._inverse = inv
        return self._inverse

    def inverse(self, idx: np.ndarray) -> np.ndarray:
        """S^-1[idx][:, idx] (dense)."""
        return self.full_inverse()[np.ix_(idx, idx)]

    def inverse_blocks(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """S^-1[rows][:, cols] for each (rows, cols) of `pairs`."""
        inv = self.full_inverse()
        return [inv[np.ix_(r, c)] for r, c in pairs]


def factor_reduced(S: np.ndarray | sp.spmatrix, border: np.ndarray | None = None) -> ReducedFactor:
    """The ReducedFactor of the symmetric S (dense or sparse); IndeterminateSystem when S has a
    non-positive diagonal or is not positive definite. `border`: see the module docstring."""
    A = cast(np.ndarray, cast(sp.spmatrix, S).toarray()) if sp.issparse(S) else np.array(S, dtype=float)
    d = np.diag(A).copy()
    if np.any(~(d > 0)):
        raise IndeterminateSystem("Indeterminate linear system: the reduced system of the non-point blocks "
                                  "is singular")
    s = 1.0 / np.sqrt(d)
    A *= s[:, None]
    A *= s[None, :]
    try:
        chol = sla.cho_factor(A, lower=True, overwrite_a=True, check_finite=False)[0] if d.size else A
    except np.linalg.LinAlgError:
        raise IndeterminateSystem("Indeterminate linear system: the reduced system of the non-point blocks "
                                  "is not positive definite") from None
    return ReducedFactor(chol, s)
