"""Bulk linearisation: the GaussianFactorGraph of an assembled adjustment built from the
batches' vectorised residuals and Jacobians, without a Python callback per observation.

What gtsam.CustomFactor.linearize produces for one collinearity observation i
(factors.collinearity_factor, isotropic sigma_i, no robust kernel) is the JacobianFactor

    0.5 |A_i dx - b_i|^2,   A_i = J_i / sigma_i,   b_i = -r_i / sigma_i,

with r_i (2,) the residual and J_i = dr_i/dx its Jacobian blocks (image blocks, the CCD
block, the ground point). Here the rows of all observations of one ground point (over all
images) are stacked into ONE JacobianFactor over the point and the union of the non-point
keys of those observations (zero blocks where an observation does not read a key):

    0.5 sum_i |A_i dx - b_i|^2 = 0.5 |A_p dx - b_p|^2,   A_p = [A_i]_i,  b_p = [b_i]_i,

so the linear graph has the same error, the same dense Jacobian up to a row permutation
(`row_order`) and the same normal equations, hence the same elimination and covariance.
One factor per point is the fastest construction measured (bench/strip.py: ~10,000
factors instead of ~45,000; one per observation costs about 2.5x more). Every row of a
factor touches one point, as estimability.check_rank expects. The factors carry a unit
noise model (the rows are whitened already). The prior factors (GCP survey priors,
parameter priors, joint priors) are linearised by GTSAM (priors.linearize) and follow.

The structure (which buffer entry each Jacobian element goes to) is computed once per
assembly; each linearisation scatters the whitened blocks into a preallocated buffer
whose per-factor views are handed to the constructor (which copies them).
"""

import gtsam
import numpy as np

from pbcal.factors.interior import CCD


class BulkLinearization:
    """Linear graph of `batches` [(name, ImageObservations, rows)] plus `priors` (a
    NonlinearFactorGraph) from the vectorised evaluation (module docstring)."""

    def __init__(self, batches, priors):
        self.batches = [b for _, b, _ in batches]
        self.priors = priors
        self._built = False

    def _sources(self):
        """Per batch, its Jacobian sources: [(kind, slot, key per observation (N,), dim)]."""
        out = []
        for b in self.batches:
            n = len(b.point_keys)
            src = []
            for s, role in enumerate(b.variable_roles):
                block, key = b.blocks[role]
                src.append(("image", s, np.full(n, int(key), dtype=np.uint64), block.n_variables, None))
            for c, (block, key) in enumerate(b.ccd_blocks):
                rows = np.flatnonzero(b.ccd == c)
                if key is not None and rows.size:
                    src.append(("ccd", c, np.full(rows.size, int(key), dtype=np.uint64), block.n_variables, rows))
            out.append(src)
        return out

    def _build(self):
        """Factor layout: per point, its rows sorted by observation, the point block then
        the non-point blocks by key; each block stored column-major (d, 2m)."""
        pkeys = np.concatenate([np.asarray(b.point_keys, dtype=np.uint64) for b in self.batches])
        n_obs = pkeys.size
        starts = np.cumsum([0] + [len(b.point_keys) for b in self.batches])
        points, pidx = np.unique(pkeys, return_inverse=True)
        order = np.argsort(pidx, kind="stable")
        m = np.bincount(pidx, minlength=points.size)              # observations per point
        first = np.concatenate([[0], np.cumsum(m)[:-1]])
        j = np.empty(n_obs, dtype=np.int64)                        # row pair of an observation in its point
        j[order] = np.arange(n_obs) - first[pidx[order]]
        sources = self._sources()
        # (point, key) blocks: the point's own block (code 0) and each non-point key (code 1 + index)
        nonpoint, ent_p, ent_k, ent_d = {}, [pidx], [np.zeros(n_obs, dtype=np.int64)], [np.full(n_obs, 3)]
        for bi, src in enumerate(sources):
            for kind, slot, keys, d, rows in src:
                o = starts[bi] + (np.arange(keys.size) if rows is None else rows)
                code = nonpoint.setdefault(int(keys[0]), len(nonpoint) + 1)
                ent_p.append(pidx[o])
                ent_k.append(np.full(o.size, code))
                ent_d.append(np.full(o.size, d))
        ep, ek, ed = np.concatenate(ent_p), np.concatenate(ent_k), np.concatenate(ent_d)
        ncode = len(nonpoint) + 1
        codes, first_ent = np.unique(ep * ncode + ek, return_index=True)
        bp, bk, bd = codes // ncode, codes % ncode, ed[first_ent]
        size = 2 * m[bp] * bd
        base = np.concatenate([[0], np.cumsum(size)[:-1]])
        self.buf = np.zeros(int(size.sum()))
        rstart = np.concatenate([[0], np.cumsum(2 * m)[:-1]])
        self.bbuf = np.zeros(2 * n_obs)
        key_of = np.zeros(ncode, dtype=np.uint64)
        for k, c in nonpoint.items():
            key_of[c] = k

        def dest(o, code, d):
            """(n, 2 d) buffer indices of the (2, d) blocks of observations o (row-major a, c)."""
            b0 = base[np.searchsorted(codes, pidx[o] * ncode + code)]
            a, c = np.divmod(np.arange(2 * d), d)
            return b0[:, None] + 2 * j[o][:, None] + a[None, :] + c[None, :] * (2 * m[pidx[o]])[:, None]

        self.scatter = []
        for bi, (b, src) in enumerate(zip(self.batches, sources)):
            o = starts[bi] + np.arange(len(b.point_keys))
            image, ccd = [], []
            for kind, slot, keys, d, rows in src:
                oo = o if rows is None else o[rows]
                (image if kind == "image" else ccd).append((slot, rows, dest(oo, nonpoint[int(keys[0])], d)))
            bdest = rstart[pidx[o]][:, None] + 2 * j[o][:, None] + np.arange(2)[None, :]
            self.scatter.append((image, ccd, dest(o, 0, 3), bdest))
        self.row_order = np.empty(2 * n_obs, dtype=np.int64)
        for a in range(2):
            self.row_order[2 * (rstart[pidx] // 2 + j) + a] = 2 * np.arange(n_obs) + a
        bounds = np.searchsorted(bp, np.arange(points.size + 1))
        models, self.factors = {}, []
        for p in range(points.size):
            rows = 2 * int(m[p])
            terms = []
            for e in range(bounds[p], bounds[p + 1]):
                key = int(points[p]) if bk[e] == 0 else int(key_of[bk[e]])
                terms.append((key, self.buf[base[e]:base[e] + size[e]].reshape(int(bd[e]), rows).T))
            model = models.get(rows) or models.setdefault(rows, gtsam.noiseModel.Unit.Create(rows))
            self.factors.append((terms, self.bbuf[rstart[p]:rstart[p] + rows], model))
        self._built = True

    def fill(self, values):
        """Scatter the whitened Jacobians J_i / sigma_i and rhs -r_i / sigma_i of every
        observation at `values` into the factor buffers."""
        if not self._built:
            self._build()
        for b, (image, ccd, pdest, bdest) in zip(self.batches, self.scatter):
            r, (Ji, per_ccd, Jp) = b.evaluate(values)
            w = 1.0 / b.sigma
            n = w.size
            for slot, _, d in image:
                self.buf[d] = (Ji[slot] * w[:, None, None]).reshape(n, -1)
            for c, rows, d in ccd:
                idx = b.ccd_blocks[c][0].variable_index
                self.buf[d] = (per_ccd[rows][:, :, idx] * w[rows, None, None]).reshape(rows.size, -1)
            self.buf[pdest] = (Jp * w[:, None, None]).reshape(n, -1)
            self.bbuf[bdest] = -r * w[:, None]

    def linearize(self, values):
        """GaussianFactorGraph at `values`: one factor per ground point, then the priors."""
        self.fill(values)
        graph = gtsam.GaussianFactorGraph()
        make = gtsam.GaussianConditional     # the one Python constructor taking any number of keys
        for terms, b, model in self.factors:
            graph.add(make(terms, 1, b, model))   # add() copies it as a plain JacobianFactor
        graph.push_back(self.priors.linearize(values))
        return graph
