"""Compiled per-point loops of the structured elimination (schur.py): the Schur complement
blocks W' U^-1 W and the point covariances and observation cofactors, read from the
whitened observation rows without forming W or U^-1 W per observation.

Layout (schur.PointSchur._build): observation o has its whitened rows [A_p | A_c] (2 x
(3 + q_o), row-major) at R[row0[o]:], its group grp[o] (q_o = q[grp[o]] own non-point
columns); the observations of point p are obs[ptr[p]:ptr[p + 1]]; the blocks of the reduced
system are held per pair of groups (g <= h) that see a common point, block (g, h) (q_g x q_h,
row-major) at blk[k] for the k in nbr_ptr[g]:nbr_ptr[g + 1] with nbr[k] = h (nbr sorted per
g). Each point's W_o = A_p,o' A_c,o (3 x q_o) and Y_o = U_p^-1 W_o are formed in scratch
and dropped after the point. numba.njit(cache=True): compiled on first call, cached on disk.
"""

from __future__ import annotations

from pbcal.factors.compiled_model import user_cache

user_cache()                  # before numba's import: its disk cache in a user folder

import numba  # noqa: E402
import numpy as np  # noqa: E402


@numba.njit(cache=True)
def _block(nbr_ptr: np.ndarray, nbr: np.ndarray, blk: np.ndarray, g: int, h: int) -> int:
    """Offset of block (g, h), g <= h, in the flat block buffer (binary search of h)."""
    lo, hi = nbr_ptr[g], nbr_ptr[g + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        if nbr[mid] < h:
            lo = mid + 1
        else:
            hi = mid
    return blk[lo]


@numba.njit(cache=True)
def _gains(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, obs: np.ndarray, a: int, b: int,
           Uinv: np.ndarray, W: np.ndarray, Y: np.ndarray) -> None:
    """W[k] = A_p' A_c and Y[k] = U_p^-1 W[k] of the observations obs[a + k] of one point."""
    for k in range(b - a):
        o = obs[a + k]
        n = q[grp[o]]
        w = 3 + n
        r = row0[o]
        for i in range(3):
            for c in range(n):
                W[k, i, c] = R[r + i] * R[r + 3 + c] + R[r + w + i] * R[r + w + 3 + c]
        for i in range(3):
            for c in range(n):
                Y[k, i, c] = Uinv[i, 0] * W[k, 0, c] + Uinv[i, 1] * W[k, 1, c] + Uinv[i, 2] * W[k, 2, c]


@numba.njit(cache=True)
def _workspace(q: np.ndarray, ptr: np.ndarray) -> np.ndarray:
    """An array (m, 3, q_max) for the 3 x q blocks of the m observations of one point: m the
    most observations of a point (ptr), q_max the most columns of a group (q)."""
    qmax = q.max() if q.size else 0
    mmax = 0
    for p in range(ptr.size - 1):
        mmax = max(mmax, ptr[p + 1] - ptr[p])
    return np.empty((mmax, 3, qmax))


@numba.njit(cache=True)
def schur_blocks(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, ptr: np.ndarray, obs: np.ndarray,
                 Uinv: np.ndarray, nbr_ptr: np.ndarray, nbr: np.ndarray, blk: np.ndarray, out: np.ndarray) -> None:
    """out[block (g, h)] -= sum over the points p and their observation pairs (i of group g,
    j of group h, g <= h) of W_i' U_p^-1 W_j: the point terms of S = V - W' U^-1 W."""
    W, Y = _workspace(q, ptr), _workspace(q, ptr)
    for p in range(ptr.size - 1):
        a, b = ptr[p], ptr[p + 1]
        _gains(R, row0, grp, q, obs, a, b, Uinv[p], W, Y)
        for i in range(b - a):
            gi = grp[obs[a + i]]
            qi = q[gi]
            for j in range(b - a):
                gj = grp[obs[a + j]]
                if gi > gj:
                    continue
                qj = q[gj]
                base = _block(nbr_ptr, nbr, blk, gi, gj)
                for r in range(qi):
                    w0, w1, w2 = W[i, 0, r], W[i, 1, r], W[i, 2, r]
                    o = base + r * qj
                    for c in range(qj):
                        out[o + c] -= w0 * Y[j, 0, c] + w1 * Y[j, 1, c] + w2 * Y[j, 2, c]


@numba.njit(cache=True)
def point_cofactors(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, ptr: np.ndarray,
                    obs: np.ndarray, Uinv: np.ndarray, nbr_ptr: np.ndarray, nbr: np.ndarray, blk: np.ndarray,
                    Sinv: np.ndarray, C: np.ndarray, H: np.ndarray, with_h: bool) -> None:
    """C[p] = U_p^-1 + sum_ij Y_i S^-1[c_i, c_j] Y_j' (every point p; Sinv holds S^-1 in the
    block layout); with `with_h` also, per observation o of p (H[o], 2 x 2), the hat-matrix
    block A_o Sigma_o A_o' of its joint covariance Sigma_o of (point, own columns c_o):
    Sigma_pp = C_p, Sigma_pc = X_o = -sum_j Y_j S^-1[c_j, c_o], Sigma_cc = S^-1[c_o, c_o]."""
    W, Y = _workspace(q, ptr), _workspace(q, ptr)
    X = _workspace(q, ptr)                  # X[i] = -sum_j Y_j S^-1[c_j, c_i]
    for p in range(ptr.size - 1):
        a, b = ptr[p], ptr[p + 1]
        _gains(R, row0, grp, q, obs, a, b, Uinv[p], W, Y)
        X[:b - a] = 0.0
        for i in range(b - a):
            gi = grp[obs[a + i]]
            qi = q[gi]
            for j in range(b - a):
                gj = grp[obs[a + j]]
                qj = q[gj]
                # S^-1[c_j, c_i]: block (gj, gi), or the transpose of block (gi, gj), row-major
                if gj <= gi:
                    base, step_r, step_c = _block(nbr_ptr, nbr, blk, gj, gi), qi, 1
                else:
                    base, step_r, step_c = _block(nbr_ptr, nbr, blk, gi, gj), 1, qj
                for r in range(qj):
                    for c in range(qi):
                        s = Sinv[base + r * step_r + c * step_c]
                        for k in range(3):
                            X[i, k, c] -= Y[j, k, r] * s
        for u in range(3):
            for v in range(3):
                t = Uinv[p, u, v]
                for i in range(b - a):
                    for c in range(q[grp[obs[a + i]]]):
                        t -= Y[i, u, c] * X[i, v, c]
                C[p, u, v] = t
        if not with_h:
            continue
        for i in range(b - a):
            o = obs[a + i]
            gi = grp[o]
            n = q[gi]
            w = 3 + n
            r0 = row0[o]
            base = _block(nbr_ptr, nbr, blk, gi, gi)
            for e in range(2):
                for f in range(2):
                    t = 0.0
                    for u in range(3):
                        for v in range(3):
                            t += R[r0 + e * w + u] * C[p, u, v] * R[r0 + f * w + v]
                    for u in range(3):
                        for c in range(n):
                            t += R[r0 + e * w + u] * X[i, u, c] * R[r0 + f * w + 3 + c]
                            t += R[r0 + f * w + u] * X[i, u, c] * R[r0 + e * w + 3 + c]
                    for c in range(n):
                        for d in range(n):
                            t += R[r0 + e * w + 3 + c] * Sinv[base + c * n + d] * R[r0 + f * w + 3 + d]
                    H[o, e, f] = t


@numba.njit(cache=True)
def point_blocks(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, ptr: np.ndarray, obs: np.ndarray,
                 U: np.ndarray) -> None:
    """U[p] += sum over the observations o of point p of A_p,o' A_p,o (3 x 3)."""
    for p in range(ptr.size - 1):
        for k in range(ptr[p], ptr[p + 1]):
            o = obs[k]
            r = row0[o]
            w = 3 + q[grp[o]]
            for i in range(3):
                for j in range(3):
                    U[p, i, j] += R[r + i] * R[r + j] + R[r + w + i] * R[r + w + j]
