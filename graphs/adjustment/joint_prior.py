"""A multi-key Gaussian prior: selected entries of several vector variables, jointly.

Priors from a previous calibration run (graphs.jobs.apply_priors) carry that run's full
covariance of the selected camera parameters, which lie in several blocks (interior, per-CCD,
mounting: one gtsam Vector variable each). One factor over the distinct keys holds them all:

    error = x_sel - mean,    x_sel[r] = values.atVector(key_r)[index_r]
    noise = gtsam.noiseModel.Gaussian.Covariance(covariance)

The Jacobian with respect to each key is a row selection: row r has a 1 in column index_r of
the block of key_r and zeros elsewhere. Used alone on a graph, the factor reproduces the given
covariance as the marginal covariance of the selected entries.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING

import gtsam
import numpy as np
import numpy.typing as npt

from .keys import key_name, parameter_label

if TYPE_CHECKING:
    from pbcal.factors.parameters import ParameterBlock


def joint_prior_factor(entries: Iterable[tuple[int, int]], mean: npt.ArrayLike,
                       covariance: npt.ArrayLike) -> gtsam.CustomFactor:
    """gtsam.CustomFactor: Gaussian prior with `mean` and `covariance` (n x n, positive definite)
    on the n entries [(gtsam key, index within that key's Vector variable), ...]."""
    entries = [(int(k), int(i)) for k, i in entries]
    mean = np.asarray(mean, dtype=float).reshape(-1)
    cov = np.asarray(covariance, dtype=float)
    n = len(entries)
    if n == 0:
        raise ValueError("a joint prior needs at least one entry")
    if len(set(entries)) != n:
        raise ValueError("a joint prior names an entry twice")
    if mean.shape != (n,) or cov.shape != (n, n):
        raise ValueError(f"a joint prior on {n} entries needs a mean of {n} and a {n} x {n} covariance, got "
                         f"{mean.shape} and {cov.shape}")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ValueError("the joint prior's mean and covariance must be finite")
    if any(i < 0 for _, i in entries):
        raise ValueError("a joint prior's entry index must be non-negative")
    cov = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError("the joint prior's covariance is not positive definite") from None
    keys = list(dict.fromkeys(k for k, _ in entries))             # distinct, in order of appearance
    rows = {k: [(r, i) for r, (kk, i) in enumerate(entries) if kk == k] for k in keys}

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        x = np.empty(n)
        dims: dict[int, int] = {}
        for k in keys:
            v = values.atVector(k)
            dims[k] = v.size
            for r, i in rows[k]:
                if i >= v.size:
                    raise ValueError(f"joint prior entry {i} outside variable {key_name(k)} "
                                     f"of size {v.size}")
                x[r] = v[i]
        if H is not None:
            for j, k in enumerate(keys):
                J = np.zeros((n, dims[k]))
                for r, i in rows[k]:
                    J[r, i] = 1.0
                H[j] = J
        return x - mean

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(cov), keys, error)


def joint_prior_entries(names: Sequence[str], labels: Mapping[int, str],
                        blocks: Mapping[int, ParameterBlock]) -> list[tuple[int, int]]:
    """(gtsam key, variable index) of each parameter name "label.parameter", given the keys'
    labels ({key: label}) and parameter blocks ({key: ParameterBlock}), e.g. those of
    graphs.adjustment.variables.Variables. A name whose parameter is no variable is an error.
    Names are matched whole (keys.parameter_label of each variable), never taken apart."""
    entry = {parameter_label(labels[k], n): (k, i) for k, b in blocks.items() for i, n in enumerate(b.variable_names)}
    missing = [n for n in names if n not in entry]
    if missing:
        raise ValueError(f"joint prior parameter {missing[0]} is not a variable of the adjustment")
    return [entry[n] for n in names]
