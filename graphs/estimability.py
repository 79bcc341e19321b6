"""Rank check of a design before solving: which parameters a singular design cannot determine.

The whitened Jacobian at the initial values is column-normalised and decomposed by SVD;
singular values below `tol` (TOL) times the largest span the (numerical) null space, and
each null vector is reported by the names of the parameters that carry it. Dense: meant for single images
and other designs with up to a few thousand unknowns.
"""

import numpy as np

DENSE_LIMIT = 3000
# Singular values below TOL times the largest count as null: a direction 1e7 times weaker
# than the best determined one is not determined in practice (the PRISM designs of seed 1
# have condition numbers up to ~1e5; a free principal point x0 against phi gives ~1e8).
TOL = 1e-7


class SingularDesignError(ValueError):
    pass


def column_names(linear, names_by_key, dims):
    names = []
    for k in sorted(linear.keyVector()):
        names.extend(names_by_key.get(k) or [f"{k}[{i}]" for i in range(dims[k])])
    return names


def _reduce_points(A, names, point_cols, tol):
    """Eliminate the point columns by a Householder QR per point (each row of a
    collinearity factor or prior touches one point): returns the rows of the reduced
    Jacobian of the other parameters (conditioning preserved: no normal equations) and
    the names of points their own rows cannot determine."""
    other = np.setdiff1d(np.arange(A.shape[1]), np.concatenate(point_cols) if point_cols else [])
    touched = np.zeros(A.shape[0], dtype=bool)
    reduced, bad = [], []
    for cols in point_cols:
        rows = np.flatnonzero(np.any(A[:, cols] != 0, axis=1))
        touched[rows] = True
        sub = np.hstack([A[np.ix_(rows, cols)], A[np.ix_(rows, other)]])
        R = np.linalg.qr(sub, mode="r")
        d = np.abs(np.diag(R[:3, :3])) if R.shape[0] >= 3 else np.zeros(3)
        if d.min() <= tol * max(d.max(), 1e-300):
            bad.append(names[cols[0]].rsplit(".", 1)[0])
        reduced.append(R[3:, 3:])
    reduced.append(A[np.ix_(~touched, other)])
    return np.vstack(reduced), other, bad


def check_rank(linear, names_by_key, dims, tol=TOL, point_keys=()):
    """Raise SingularDesignError naming the undetermined parameters; return the condition
    number of the column-normalised (reduced) Jacobian otherwise.

    With `point_keys`, the ground points are first eliminated (_reduce_points) and the SVD
    runs on the reduced Jacobian of the other parameters: the same null space, far fewer
    columns (the calibration run's 240 points: 0.7 s -> a few ms)."""
    A, _ = linear.jacobian()
    keys = sorted(linear.keyVector())
    names = np.array(column_names(linear, names_by_key, dims))
    norms = np.linalg.norm(A, axis=0)
    zero = norms == 0
    if np.any(zero):
        raise SingularDesignError("no observation constrains: " + ", ".join(names[zero][:12]))
    A = A / norms
    offsets = np.cumsum([0] + [dims[k] for k in keys])
    point_set = set(point_keys)
    point_cols = [np.arange(offsets[i], offsets[i + 1]) for i, k in enumerate(keys) if k in point_set]
    cols = np.arange(A.shape[1])
    if point_cols:
        A, cols, bad = _reduce_points(A, names, point_cols, tol)
        if bad:
            raise SingularDesignError(f"point(s) {', '.join(bad[:10])} are not determined by their observations")
    if A.shape[1] > DENSE_LIMIT:
        return float("nan")
    sub_names = names[cols]
    norms = np.linalg.norm(A, axis=0)
    if np.any(norms == 0):
        raise SingularDesignError("no observation constrains: " + ", ".join(sub_names[norms == 0][:12]))
    _, s, Vt = np.linalg.svd(A / norms)          # full: Vt spans the null space when rows < columns
    rank = int(np.sum(s >= tol * s[0]))
    if rank < A.shape[1]:
        involved = []
        for v in Vt[rank:]:
            big = np.abs(v) > 0.25 * np.abs(v).max()
            involved.append("{" + ", ".join(sub_names[big]) + "}")
        raise SingularDesignError(
            f"the design is singular ({A.shape[1] - rank} undetermined direction(s) at relative "
            f"tolerance {tol:g}); these parameters cannot be separated: {'; '.join(involved[:5])}")
    return float(s[0] / s[-1])
