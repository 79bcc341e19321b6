"""A joint Gaussian prior over parameters spread across several blocks.

    e(x) = x_sel - mean,   x_sel = (x_{k_1}[i_1], ..., x_{k_n}[i_n]),   noise N(0, Sigma)

with (k, i) the key and the index into that key's variable vector of each selected
parameter. Unlike one prior per parameter (the diagonal of Sigma), it keeps the
correlations: e.g. a previous calibration run's estimates with their full covariance.
The Jacobian with respect to each key is a row selection of the identity.
"""

import gtsam
import numpy as np


def joint_prior_factor(entries, mean, covariance):
    """gtsam.CustomFactor of the module docstring; entries: [(key, index)] (n), mean (n,),
    covariance (n, n) symmetric positive definite."""
    mean = np.asarray(mean, dtype=float).reshape(-1)
    cov = np.asarray(covariance, dtype=float)
    n = len(entries)
    if mean.shape != (n,) or cov.shape != (n, n):
        raise ValueError(f"joint prior: {n} parameters, mean {mean.shape}, covariance {cov.shape}")
    if not (np.all(np.isfinite(cov)) and np.allclose(cov, cov.T, rtol=1e-10, atol=0.0)):
        raise ValueError("joint prior: the covariance must be finite and symmetric")
    if np.linalg.eigvalsh(cov).min() <= 0:
        raise ValueError("joint prior: the covariance is not positive definite")
    keys = list(dict.fromkeys(int(k) for k, _ in entries))
    rows = {k: [(r, i) for r, (kk, i) in enumerate(entries) if int(kk) == k] for k in keys}

    def error(this, values, H):
        x = np.empty(n)
        for k in keys:
            v = values.atVector(k)
            for r, i in rows[k]:
                x[r] = v[i]
        if H is not None:
            for j, k in enumerate(keys):
                Hk = np.zeros((n, values.atVector(k).size))
                for r, i in rows[k]:
                    Hk[r, i] = 1.0
                H[j] = Hk
        return x - mean

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(cov), keys, error)
