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


def check_rank(linear, names_by_key, dims, tol=TOL):
    """Raise SingularDesignError naming the undetermined parameters; return the condition
    number of the column-normalised Jacobian otherwise."""
    A, _ = linear.jacobian()
    if A.shape[1] > DENSE_LIMIT:
        return float("nan")
    names = np.array(column_names(linear, names_by_key, dims))
    norms = np.linalg.norm(A, axis=0)
    zero = norms == 0
    if np.any(zero):
        raise SingularDesignError("no observation constrains: " + ", ".join(names[zero][:12]))
    _, s, Vt = np.linalg.svd(A / norms)          # full: Vt spans the null space when rows < columns
    rank = int(np.sum(s >= tol * s[0]))
    if rank < A.shape[1]:
        involved = []
        for v in Vt[rank:]:
            big = np.abs(v) > 0.25 * np.abs(v).max()
            involved.append("{" + ", ".join(names[big]) + "}")
        raise SingularDesignError(
            f"the design is singular ({A.shape[1] - rank} undetermined direction(s) at relative "
            f"tolerance {tol:g}); these parameters cannot be separated: {'; '.join(involved[:5])}")
    return float(s[0] / s[-1])
