"""Rank check of a design before solving: which parameters a singular design cannot determine.

The whitened Jacobian at the initial values is column-normalised and decomposed by SVD;
singular values below `tol` times the largest span the null space, and each null vector
is reported by the names of the parameters that carry it. Dense: meant for single images
and other designs with up to a few thousand unknowns.
"""

import numpy as np

DENSE_LIMIT = 3000


class SingularDesignError(ValueError):
    pass


def column_names(linear, names_by_key, dims):
    names = []
    for k in sorted(linear.keyVector()):
        names.extend(names_by_key.get(k) or [f"{k}[{i}]" for i in range(dims[k])])
    return names


def check_rank(linear, names_by_key, dims, tol=1e-11):
    """Raise SingularDesignError naming the undetermined parameters; return the condition
    number of the column-normalised Jacobian otherwise."""
    A, _ = linear.jacobian()
    if A.shape[1] > DENSE_LIMIT:
        return float("nan")
    names = column_names(linear, names_by_key, dims)
    norms = np.linalg.norm(A, axis=0)
    zero = norms == 0
    if np.any(zero):
        raise SingularDesignError("no observation constrains: " + ", ".join(np.array(names)[zero][:12]))
    U, s, Vt = np.linalg.svd(A / norms, full_matrices=False)
    null = s < tol * s[0]
    if A.shape[0] < A.shape[1] or np.any(null):
        vecs = Vt[null] if np.any(null) else Vt[A.shape[0]:]
        involved = []
        for v in vecs:
            big = np.abs(v) > 0.25 * np.abs(v).max()
            involved.append("{" + ", ".join(np.array(names)[big]) + "}")
        raise SingularDesignError(
            f"the design is singular ({int(np.sum(null))} undetermined direction(s)); "
            f"these parameters cannot be separated: {'; '.join(involved[:5])}")
    return float(s[0] / s[-1])
