"""Bulk linearisation: the GaussianFactorGraph of an assembled adjustment built from the
batches' vectorised residuals and Jacobians, without a Python callback per observation.

What gtsam.CustomFactor.linearize produces for one collinearity observation i
(factors.collinearity_factor, isotropic sigma_i) is the JacobianFactor

    0.5 |A_i dx - b_i|^2,   A_i = s_i J_i / sigma_i,   b_i = -s_i r_i / sigma_i   (no noise model),

with r_i (2,) the residual, J_i = dr_i/dx its Jacobian blocks (image blocks, the blocks of
its own CCD and own band (the per-observation families), the ground point), s_i = 1, or under a robust kernel (gtsam mEstimator, block
reweighting) s_i = sqrt(w(|r_i| / sigma_i)) with w the kernel's weight function. Here the rows of all observations of one ground point (over all
images) are stacked into ONE JacobianFactor over the point and the union of the non-point
keys of those observations (zero blocks where an observation does not read a key):

    0.5 sum_i |A_i dx - b_i|^2 = 0.5 |A_p dx - b_p|^2,   A_p = [A_i]_i,  b_p = [b_i]_i,

so the linear graph has the same error, the same dense Jacobian up to a row permutation
(`row_order`) and the same normal equations, hence the same elimination and covariance.
One factor per point is the fastest construction measured on bench/strip.py (~10,000
factors instead of ~45,000 for one per observation). Every row of a factor touches one
point, as estimability.check_rank expects. The prior factors (GCP survey priors,
parameter priors, joint priors) are linearised by GTSAM (priors.linearize) and follow.
diag(A'A) per key (LM's damping) comes from the same whitened blocks.

The structure (which buffer entry each Jacobian element goes to) is computed once; each
linearisation scatters the whitened blocks into a preallocated buffer holding every
point's augmented matrix [A_p | b_p] (column-major), and hands each to GTSAM as a
VerticalBlockMatrix (the constructor copies it). GaussianConditional is the one Python
constructor of a JacobianFactor taking any number of keys; as a factor it is a
JacobianFactor (its error, Jacobian and elimination are the factor's).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import gtsam
import numpy as np

from .optimizer import hessian_diagonal, key_dimensions

if TYPE_CHECKING:
    from pbcal.factors.collinearity_factor import ImageObservations

    from .robust import MEstimator

# (kind, slot, key, dim, rows or None) of _sources: slot and key depend on the kind (slot a
# variable role's index, key an int; of "family" slot (family, index); of "knot" slot the
# support slot 0..3, key the (N,) knot keys), which mypy cannot follow: Any
Source = tuple[str, Any, Any, int, np.ndarray | None]


def _sources(batch: ImageObservations) -> list[Source]:
    """Jacobian sources of a batch: [(kind, slot, key, dim, rows or None (all))]; kind
    "image" (slot: variable role), a per-observation family (slot: (family, index)) or a
    jitter support slot s (0..3), kind "knot", with `key` the (N,) knot keys of its
    observations."""
    src: list[Source] = [("image", s, int(batch.blocks[role][1]), batch.blocks[role][0].n_variables, None)
           for s, role in enumerate(batch.variable_roles)]
    for f, fam in batch.family_blocks.items():
        for c, (block, key) in enumerate(fam):
            rows = np.flatnonzero((batch.selector[f] == c) & batch.reads[f])
            if key is not None and rows.size:
                src.append(("family", (f, c), int(key), block.n_variables, rows))
    if batch.knot_keys is not None:
        src += [("knot", s, batch.knot_keys[:, s], batch.knot_index.size, None) for s in range(4)]
    return src


def observation_weights(batch: ImageObservations, values: gtsam.Values,
                        robust: gtsam.noiseModel.mEstimator.Base | None = None) -> np.ndarray:
    """(N,) row weights of a batch's observations: 1 / sigma_i, times sqrt(w(|r_i / sigma_i|))
    under a robust kernel (GTSAM's block reweighting of the whitened rows)."""
    w = 1.0 / batch.sigma
    if robust is not None:
        kernel = cast("MEstimator", robust)
        w = w * np.sqrt([kernel.weight(x) for x in batch.whitened_norms(values).tolist()])
    return w


def _codes(code_of: Mapping[int, int], keys: np.ndarray) -> np.ndarray:
    """Codes (n,) of an array of keys."""
    return np.array([code_of[k] for k in keys.tolist()], dtype=np.int64)


class BulkLinearization:
    """Linear graph of `batches` [(name, ImageObservations, rows)] plus `priors` (a
    NonlinearFactorGraph) from the vectorised evaluation (module docstring)."""

    def __init__(self, batches: Sequence[tuple[str, ImageObservations, np.ndarray]],
                 priors: gtsam.NonlinearFactorGraph, robust: gtsam.noiseModel.mEstimator.Base | None = None) -> None:
        self.batches = [b for _, b, _ in batches]
        self.priors = priors
        self.robust = robust
        self.dims: Mapping[int, int] | None = None
        self._built = False
        self._last: tuple[gtsam.GaussianFactorGraph, dict[int, np.ndarray]] | None = None

    def _build(self) -> None:
        """Layout: per point, its rows in observation order; columns: the point block, then
        the non-point blocks by first appearance, then b; stored column-major."""
        pkeys = np.concatenate([np.asarray(b.point_keys, dtype=np.uint64) for b in self.batches])
        n_obs = pkeys.size
        starts = np.cumsum([0] + [len(b.point_keys) for b in self.batches])
        points, pidx = np.unique(pkeys, return_inverse=True)
        order = np.argsort(pidx, kind="stable")
        m = np.bincount(pidx, minlength=points.size)              # observations per point
        first = np.concatenate([[0], np.cumsum(m)[:-1]])
        j = np.empty(n_obs, dtype=np.int64)                        # index of an observation in its point
        j[order] = np.arange(n_obs) - first[pidx[order]]
        sources = [_sources(b) for b in self.batches]
        # (point, block) entries: the point's own block has code 0, non-point key n code n + 1
        code_of: dict[int, int] = {}
        dim_of = [3]
        ent_p, ent_k = [pidx], [np.zeros(n_obs, dtype=np.int64)]
        for bi, src in enumerate(sources):
            for kind, _, key, d, rows in src:
                for k in (np.unique(key).tolist() if kind == "knot" else [key]):
                    if k not in code_of:
                        code_of[k] = len(code_of) + 1
                        dim_of.append(d)
                o = starts[bi] + (np.arange(len(self.batches[bi].point_keys)) if rows is None else rows)
                ent_p.append(pidx[o])
                ent_k.append(_codes(code_of, key) if kind == "knot" else np.full(o.size, code_of[key]))
        ncode = len(code_of) + 1
        codes = np.unique(np.concatenate(ent_p) * ncode + np.concatenate(ent_k))
        bp, bk = codes // ncode, codes % ncode
        bd = np.asarray(dim_of)[bk]
        bounds = np.searchsorted(bp, np.arange(points.size + 1))
        ends = np.cumsum(bd)
        col0 = ends - bd - np.repeat(np.concatenate([[0], ends])[bounds[:-1]], np.diff(bounds))
        ncols = np.add.reduceat(bd, bounds[:-1]) + 1               # + the b column
        size = 2 * m * ncols
        base = np.concatenate([[0], np.cumsum(size)[:-1]])
        self.buf = np.zeros(int(size.sum()))

        def dest(o: np.ndarray, code: int | np.ndarray, d: int) -> np.ndarray:
            """(n, 2 d) buffer indices of the (2, d) blocks (row-major) of observations o."""
            p = pidx[o]
            c0 = col0[np.searchsorted(codes, p * ncode + code)]
            a, c = np.divmod(np.arange(2 * d), d)
            return base[p][:, None] + (c0[:, None] + c[None, :]) * (2 * m[p])[:, None] + 2 * j[o][:, None] + a

        self.scatter = []
        for bi, (b, src) in enumerate(zip(self.batches, sources)):
            o = starts[bi] + np.arange(len(b.point_keys))
            p = pidx[o]
            image = [(slot, key, dest(o, code_of[key], d)) for kind, slot, key, d, _ in src if kind == "image"]
            fam = [(slot, cast(np.ndarray, rows), key, dest(o[rows], code_of[key], d))    # a family source has rows
                   for kind, slot, key, d, rows in src if kind == "family"]
            bdest = (base[p] + (ncols[p] - 1) * 2 * m[p] + 2 * j[o])[:, None] + np.arange(2)
            knots = [(slot, *np.unique(key, return_inverse=True), dest(o, _codes(code_of, key), d))
                     for kind, slot, key, d, _ in src if kind == "knot"]
            self.scatter.append((image, fam, knots, dest(o, 0, 3), bdest, p))
        self.row_order = np.empty(2 * n_obs, dtype=np.int64)
        for a in range(2):
            self.row_order[2 * (first[pidx] + j) + a] = 2 * np.arange(n_obs) + a
        key_of = [0] * ncode
        for k, c in code_of.items():
            key_of[c] = k
        self.points = points
        self.factors = []
        keys_all, dims_all = [key_of[c] for c in bk.tolist()], bd.tolist()
        lo, hi = bounds[:-1].tolist(), bounds[1:].tolist()
        for p, (pk, rows, cols, b0, e0, e1) in enumerate(zip(points.tolist(), (2 * m).tolist(), ncols.tolist(),
                                                          base.tolist(), lo, hi)):
            M = self.buf[b0:b0 + rows * cols].reshape(cols, rows).T
            self.factors.append(([pk] + keys_all[e0 + 1:e1], dims_all[e0:e1], M))
        self._built = True

    def fill(self, values: gtsam.Values) -> dict[int, np.ndarray]:
        """Scatter A_i = J_i / sigma_i and b_i = -r_i / sigma_i of every observation at
        `values` into the factor buffer; returns diag(A'A) of the observation rows per key
        ({key: (d,)}, the column sums of squares)."""
        if not self._built:
            self._build()
        diag: dict[int, np.ndarray] = {}

        def add(key: int, A: np.ndarray) -> None:
            d = np.einsum("nac,nac->c", A, A)
            diag[key] = diag[key] + d if key in diag else d

        P = np.zeros((self.points.size, 3))
        for b, (image, fam, knots, pdest, bdest, pidx) in zip(self.batches, self.scatter):
            r, (Ji, family, Jp, Jk) = b.evaluate(values)
            w = observation_weights(b, values, self.robust)
            for slot, key, d in image:
                A = Ji[slot] * w[:, None, None]
                self.buf[d] = A.reshape(w.size, -1)
                add(key, A)
            for (f, c), rows, key, d in fam:
                A = family[f][rows][:, :, b.family_blocks[f][c][0].variable_index] * w[rows, None, None]
                self.buf[d] = A.reshape(rows.size, -1)
                add(key, A)
            for slot, keys, inverse, d in knots:
                A = Jk[:, :, 3 * slot + b.knot_index] * w[:, None, None]
                self.buf[d] = A.reshape(w.size, -1)
                per_key = np.zeros((keys.size, b.knot_index.size))
                np.add.at(per_key, inverse, np.einsum("nac,nac->nc", A, A))
                for k, v in zip(keys.tolist(), per_key):
                    diag[k] = diag[k] + v if k in diag else v
            A = Jp * w[:, None, None]
            self.buf[pdest] = A.reshape(w.size, -1)
            np.add.at(P, pidx, np.einsum("nac,nac->nc", A, A))
            self.buf[bdest] = -r * w[:, None]
        diag.update(zip((int(k) for k in self.points), P))
        return diag

    def linearize(self, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
        """GaussianFactorGraph at `values`: one factor per ground point, then the priors.
        Keeps diag(A'A) per key of the graph it returns (`diagonal`)."""
        diag = self.fill(values)
        graph = gtsam.GaussianFactorGraph()
        make, block = gtsam.GaussianConditional, gtsam.VerticalBlockMatrix
        for keys, dims, M in self.factors:
            graph.push_back(make(keys, 1, block(dims, M, True)))
        priors = self.priors.linearize(values)
        graph.push_back(priors)
        if priors.size():
            if self.dims is None:
                self.dims = key_dimensions(values)
            for k, d in hessian_diagonal(priors, self.dims).items():
                diag[k] = diag[k] + d if k in diag else d
        self._last = (graph, diag)
        return graph

    def diagonal(self, linear: gtsam.GaussianFactorGraph) -> dict[int, np.ndarray] | None:
        """diag(A'A) per key of `linear` when it is the last graph made here, else None."""
        return self._last[1] if self._last is not None and self._last[0] is linear else None
