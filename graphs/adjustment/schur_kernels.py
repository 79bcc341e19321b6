"""Compiled per-point loops of the structured elimination (schur.py): the Schur complement
blocks W' U^-1 W and the point covariances and observation cofactors, read from the
whitened observation rows without storing W or U^-1 W per observation.

Layout (schur.PointSchur._build). Observation o has its whitened rows [A_p | A_c] (2 x
(3 + q_o), row-major) at R[row0[o]:] and its group grp[o]; group g reads q[g] non-point
columns, in segments s in seg_ptr[g]:seg_ptr[g + 1]: its columns seg_gcol[s] + t (t <
seg_len[s]) are the columns seg_kcol[s] + t of the variable block (key) seg_key[s], of
dimension kdim[key]. The observations of point p are obs[ptr[p]:ptr[p + 1]]. The reduced
system is held by key blocks: one dense (kdim[a] x kdim[b]) block, row-major, per pair of
keys a <= b that one point's observations read, block (a, b) at blk[k] for the k in
nbr_ptr[a]:nbr_ptr[a + 1] with nbr[k] = b (nbr sorted per a).

Per point, the loops gather the keys its observations read (their union: the orbit arc and
camera blocks that all of them share are counted once), form W_p = sum_o A_p,o' A_c,o
(3 x the union's columns) and Z_p = L_p^-1 W_p in scratch, and add Z_p' Z_p by key pairs:
3 u^2 / 2 products for a union of u columns, where a sum over the observation pairs would
take 3 q^2 k(k + 1) / 2 for k observations of q columns each. numba.njit(cache=True):
compiled on first call, cached on disk.
"""

from __future__ import annotations

from pbcal.factors.compiled_model import user_cache

user_cache()                  # before numba's import: its disk cache in a user folder

import numba  # noqa: E402
import numpy as np  # noqa: E402


@numba.njit(cache=True)
def _block(nbr_ptr: np.ndarray, nbr: np.ndarray, blk: np.ndarray, a: int, b: int) -> int:
    """Offset of block (a, b), a <= b, in the flat block buffer (binary search of b)."""
    lo, hi = nbr_ptr[a], nbr_ptr[a + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        if nbr[mid] < b:
            lo = mid + 1
        else:
            hi = mid
    return blk[lo]


@numba.njit(cache=True)
def _entry(nbr_ptr: np.ndarray, nbr: np.ndarray, blk: np.ndarray, kdim: np.ndarray, a: int, b: int) -> tuple[int, int, int]:
    """(offset, row step, column step) of the block (a, b) of any two keys: block (a, b)
    when a <= b, else the transpose of block (b, a); entry (r, c) at offset + r row step +
    c column step."""
    if a <= b:
        return _block(nbr_ptr, nbr, blk, a, b), kdim[b], 1
    return _block(nbr_ptr, nbr, blk, b, a), 1, kdim[a]


@numba.njit(cache=True)
def _workspace(ptr: np.ndarray, seg_ptr: np.ndarray, seg_key: np.ndarray,
               kdim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scratch of the per-point loops: (W, Y) (3, n) for the columns of a point's union of
    keys (n bounded by the most observations of a point times the most key columns of a
    group), the union's keys and their first columns, and the slot of each key (-1: not in
    the union)."""
    mmax = 0
    for p in range(ptr.size - 1):
        mmax = max(mmax, ptr[p + 1] - ptr[p])
    smax, cmax = 1, 1
    for g in range(seg_ptr.size - 1):
        smax = max(smax, seg_ptr[g + 1] - seg_ptr[g])
        n = 0
        for s in range(seg_ptr[g], seg_ptr[g + 1]):
            n += kdim[seg_key[s]]
        cmax = max(cmax, n)
    W = np.zeros((3, mmax * cmax + 1))
    keys = np.empty(mmax * smax + 1, dtype=np.int64)
    return W, W.copy(), keys, np.empty(keys.size + 1, dtype=np.int64), np.full(kdim.size, -1, dtype=np.int64)


@numba.njit(cache=True)
def _union(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, obs: np.ndarray, a: int, b: int,
           seg_ptr: np.ndarray, seg_key: np.ndarray, seg_kcol: np.ndarray, seg_len: np.ndarray, seg_gcol: np.ndarray,
           kdim: np.ndarray, M: np.ndarray, W: np.ndarray, Y: np.ndarray, keys: np.ndarray, col0: np.ndarray,
           slot: np.ndarray) -> int:
    """The union of the keys that the observations obs[a:b] of one point read (keys[:u],
    their columns from col0[:u] in W and Y, slot[key] set), W = sum_o A_p,o' A_c,o and
    Y = M W (M 3 x 3: U_p^-1, or L_p^-1 of U_p = L_p L_p') over the union's col0[u] columns;
    returns u."""
    u = 0
    col0[0] = 0
    for k in range(a, b):
        o = obs[k]
        g = grp[o]
        w = 3 + q[g]
        r = row0[o]
        for s in range(seg_ptr[g], seg_ptr[g + 1]):
            key = seg_key[s]
            if slot[key] < 0:
                slot[key], keys[u] = u, key
                col0[u + 1] = col0[u] + kdim[key]
                for i in range(3):
                    W[i, col0[u]:col0[u + 1]] = 0.0
                u += 1
            c0 = col0[slot[key]] + seg_kcol[s]
            g0 = r + 3 + seg_gcol[s]
            for t in range(seg_len[s]):
                for i in range(3):
                    W[i, c0 + t] += R[r + i] * R[g0 + t] + R[r + w + i] * R[g0 + w + t]
    n = col0[u]
    for i in range(3):
        for c in range(n):
            Y[i, c] = M[i, 0] * W[0, c] + M[i, 1] * W[1, c] + M[i, 2] * W[2, c]
    return u


@numba.njit(cache=True)
def schur_blocks(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, ptr: np.ndarray, obs: np.ndarray,
                 seg_ptr: np.ndarray, seg_key: np.ndarray, seg_kcol: np.ndarray, seg_len: np.ndarray,
                 seg_gcol: np.ndarray, kdim: np.ndarray, Linv: np.ndarray, nbr_ptr: np.ndarray, nbr: np.ndarray,
                 blk: np.ndarray, out: np.ndarray) -> None:
    """out[block (a, b)] -= sum over the points p of the (a, b) block of Z_p' Z_p = W_p' U_p^-1
    W_p, Z_p = L_p^-1 W_p with `Linv` the inverses of the Cholesky factors of the point blocks
    (U_p = L_p L_p'; the symmetric form keeps S symmetric to rounding and loses less to
    cancellation than W' (U^-1 W): the band-to-band job's covariances moved 4.7e-9 from
    GTSAM's QR with the latter, under 2e-9 with this), for the keys a <= b of p's union: the
    point terms of S = V - W' U^-1 W."""
    W, Y, keys, col0, slot = _workspace(ptr, seg_ptr, seg_key, kdim)
    for p in range(ptr.size - 1):
        u = _union(R, row0, grp, q, obs, ptr[p], ptr[p + 1], seg_ptr, seg_key, seg_kcol, seg_len, seg_gcol, kdim,
                   Linv[p], W, Y, keys, col0, slot)
        for x in range(u):
            ka = keys[x]
            for y in range(u):
                kb = keys[y]
                if ka > kb:
                    continue
                base, db = _block(nbr_ptr, nbr, blk, ka, kb), kdim[kb]
                c0 = col0[y]
                for r in range(kdim[ka]):
                    cr = col0[x] + r
                    z0, z1, z2 = Y[0, cr], Y[1, cr], Y[2, cr]
                    o = base + r * db
                    for c in range(db):
                        out[o + c] -= z0 * Y[0, c0 + c] + z1 * Y[1, c0 + c] + z2 * Y[2, c0 + c]
        for x in range(u):
            slot[keys[x]] = -1


@numba.njit(cache=True)
def times_nonpoint(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, obs_point: np.ndarray,
                   gcol_ptr: np.ndarray, gcol: np.ndarray, dc: np.ndarray, out: np.ndarray) -> None:
    """out[p] += sum over the observations o of point p of A_p,o' (A_c,o dc[c_o]) (n_points, 3):
    W dc from the rows (the columns c_o of group g at gcol[gcol_ptr[g]:gcol_ptr[g + 1]])."""
    for o in range(obs_point.size):
        g = grp[o]
        n = q[g]
        w = 3 + n
        r = row0[o]
        c0 = gcol_ptr[g]
        s0 = 0.0
        s1 = 0.0
        for c in range(n):
            x = dc[gcol[c0 + c]]
            s0 += R[r + 3 + c] * x
            s1 += R[r + w + 3 + c] * x
        p = obs_point[o]
        for i in range(3):
            out[p, i] += R[r + i] * s0 + R[r + w + i] * s1


@numba.njit(cache=True)
def times_point(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, obs_point: np.ndarray,
                gcol_ptr: np.ndarray, gcol: np.ndarray, dp: np.ndarray, out: np.ndarray) -> None:
    """out[c_o] += A_c,o' (A_p,o dp[p]) summed over the observations o (n_c,): W' dp from the
    rows (times_nonpoint's layout)."""
    for o in range(obs_point.size):
        g = grp[o]
        n = q[g]
        w = 3 + n
        r = row0[o]
        p = obs_point[o]
        s0 = R[r] * dp[p, 0] + R[r + 1] * dp[p, 1] + R[r + 2] * dp[p, 2]
        s1 = R[r + w] * dp[p, 0] + R[r + w + 1] * dp[p, 1] + R[r + w + 2] * dp[p, 2]
        c0 = gcol_ptr[g]
        for c in range(n):
            out[gcol[c0 + c]] += R[r + 3 + c] * s0 + R[r + w + 3 + c] * s1


@numba.njit(cache=True)
def point_cofactors(R: np.ndarray, row0: np.ndarray, grp: np.ndarray, q: np.ndarray, ptr: np.ndarray,
                    obs: np.ndarray, seg_ptr: np.ndarray, seg_key: np.ndarray, seg_kcol: np.ndarray,
                    seg_len: np.ndarray, seg_gcol: np.ndarray, kdim: np.ndarray, Uinv: np.ndarray,
                    nbr_ptr: np.ndarray, nbr: np.ndarray, blk: np.ndarray, Sinv: np.ndarray, C: np.ndarray,
                    H: np.ndarray, with_h: bool) -> None:
    """C[p] = U_p^-1 + Y_p S^-1[c_p, c_p] Y_p' (every point p, c_p its union's columns; Sinv
    holds S^-1 in the key-block layout; C alone reads each key pair of the union once, by the
    symmetry of S^-1); with `with_h` also, per observation o of p (H[o],
    2 x 2), the hat-matrix block A_o Sigma_o A_o' of its joint covariance Sigma_o of (point,
    own columns c_o): Sigma_pp = C_p, Sigma_pc = X_p[:, c_o] with X_p = -Y_p S^-1[c_p, c_p],
    Sigma_cc = S^-1[c_o, c_o]."""
    W, Y, keys, col0, slot = _workspace(ptr, seg_ptr, seg_key, kdim)
    X, T = W.copy(), np.empty((3, 3))
    for p in range(ptr.size - 1):
        a, b = ptr[p], ptr[p + 1]
        u = _union(R, row0, grp, q, obs, a, b, seg_ptr, seg_key, seg_kcol, seg_len, seg_gcol, kdim, Uinv[p], W, Y,
                   keys, col0, slot)
        n = col0[u]
        X[:, :n] = 0.0
        for x in range(u):
            for y in range(x if not with_h else 0, u):
                base, sr, sc = _entry(nbr_ptr, nbr, blk, kdim, keys[x], keys[y])
                # C alone: the pairs x <= y, X_y = -(sum_{x<y} Y_x S^-1_xy + Y_y S^-1_yy / 2), so
                # that C = U^-1 - (Y X' + X Y') (half the products); with H the whole X = -Y S^-1
                h = 0.5 if x == y and not with_h else 1.0
                c0 = col0[y]
                for r in range(kdim[keys[x]]):
                    y0, y1, y2 = h * Y[0, col0[x] + r], h * Y[1, col0[x] + r], h * Y[2, col0[x] + r]
                    rb = base + r * sr
                    for c in range(kdim[keys[y]]):
                        s = Sinv[rb + c * sc]
                        X[0, c0 + c] -= y0 * s
                        X[1, c0 + c] -= y1 * s
                        X[2, c0 + c] -= y2 * s
        for i in range(3):
            for j in range(3):
                t = 0.0
                for c in range(n):
                    t += Y[i, c] * X[j, c]
                T[i, j] = t
        for i in range(3):
            for j in range(3):
                C[p, i, j] = Uinv[p, i, j] - (T[i, j] if with_h else T[i, j] + T[j, i])
        if with_h:
            for k in range(a, b):
                _hat(R, row0[obs[k]], grp[obs[k]], q, seg_ptr, seg_key, seg_kcol, seg_len, seg_gcol, kdim, nbr_ptr,
                     nbr, blk, Sinv, C[p], X, col0, slot, H[obs[k]])
        for x in range(u):
            slot[keys[x]] = -1


@numba.njit(cache=True)
def _hat(R: np.ndarray, r0: int, g: int, q: np.ndarray, seg_ptr: np.ndarray, seg_key: np.ndarray,
         seg_kcol: np.ndarray, seg_len: np.ndarray, seg_gcol: np.ndarray, kdim: np.ndarray, nbr_ptr: np.ndarray,
         nbr: np.ndarray, blk: np.ndarray, Sinv: np.ndarray, Cp: np.ndarray, X: np.ndarray, col0: np.ndarray,
         slot: np.ndarray, H: np.ndarray) -> None:
    """H = A Sigma A' (2 x 2) of one observation (rows at R[r0:], group g) of the point whose
    union is in col0/slot (point_cofactors)."""
    w = 3 + q[g]
    for e in range(2):
        for f in range(2):
            t = 0.0
            for u in range(3):
                for v in range(3):
                    t += R[r0 + e * w + u] * Cp[u, v] * R[r0 + f * w + v]
            for s in range(seg_ptr[g], seg_ptr[g + 1]):
                c0 = col0[slot[seg_key[s]]] + seg_kcol[s]
                g0 = 3 + seg_gcol[s]
                for u in range(3):
                    for t_ in range(seg_len[s]):
                        x = X[u, c0 + t_]
                        t += R[r0 + e * w + u] * x * R[r0 + f * w + g0 + t_]
                        t += R[r0 + f * w + u] * x * R[r0 + e * w + g0 + t_]
            for s1 in range(seg_ptr[g], seg_ptr[g + 1]):
                for s2 in range(seg_ptr[g], seg_ptr[g + 1]):
                    base, sr, sc = _entry(nbr_ptr, nbr, blk, kdim, seg_key[s1], seg_key[s2])
                    base += seg_kcol[s1] * sr + seg_kcol[s2] * sc
                    for c in range(seg_len[s1]):
                        ac = R[r0 + e * w + 3 + seg_gcol[s1] + c]
                        for d in range(seg_len[s2]):
                            t += ac * Sinv[base + c * sr + d * sc] * R[r0 + f * w + 3 + seg_gcol[s2] + d]
            H[e, f] = t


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
