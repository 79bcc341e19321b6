"""Structured elimination: the ground points first, as batched 3x3 blocks (Schur complement),
then the reduced system of the non-point blocks, assembled sparse by blocks and factorised by
reduced.factor_reduced.

The linear least-squares problem of an assembled adjustment, 0.5 |A dx - b|^2 (A, b whitened:
A_i = J_i / sigma_i, b_i = -r_i / sigma_i per observation, reweighted under a robust kernel as
in bulk_linear, plus the priors linearised by GTSAM), is held as its normal equations,
ordered points first:

    [ U   W ] [dx_p]   [g_p]       U = A_p' A_p      block diagonal, one 3x3 block per point
    [ W'  V ] [dx_c] = [g_c],      W = A_p' A_c,  V = A_c' A_c,  g = A' b.

Every observation row touches one point, and a prior touches either one point (a GCP's
survey prior) or only non-point blocks: that is the structure used (`PointSchur.applies`).
LM damping adds lambda * clamp(diag(A'A)) to the diagonal (the same terms as the damping
rows sqrt(lambda clamp(d)) of optimizer.GraphSystem). Elimination of the points gives the
reduced (Schur complement) system

    S dx_c = g_c - W' U^-1 g_p,   S = V - W' U^-1 W,   then   dx_p = U^-1 (g_p - W dx_c).

What is stored (memory: the design target is a few hundred bytes per observation). Per
observation only its whitened rows [A_p | A_c] (2 x (3 + q), q its own non-point columns:
those of its image, CCD, band and jitter knot blocks; 304 B on a strip and on a block,
q = 16), in one buffer, by observation group (image, CCD, band, knot interval): the LM step
needs them for every damping (S depends on lambda through U^-1), for the back-substitution,
the iterative refinement and the linear error, and the covariances and cofactors read them
again; re-evaluating the model instead would cost an evaluation per use. They are the one
copy of the Jacobians: each batch drops its evaluation's Jacobians once its rows are taken
(ImageObservations.release_jacobians), and the error of a trial step evaluates the residuals
alone (ImageObservations.residuals, Assembled.error). W and U^-1 W
(384 B each) are never stored: every product with W is formed from the rows, W x_c =
A_p'(A_c x_c) and W' x_p = A_c'(A_p x_p), and the per-point loops (schur_kernels, compiled)
form each point's W_p = sum_o A_p,o' A_c,o over the union of the variable blocks its
observations read, and U_p^-1 W_p, in scratch. Per point: U, g_p. The non-point part V and
the reduced system S are held by key blocks: one dense (d_a x d_b) block per pair of
variable blocks (keys a <= b) that the observations of one point read (the pattern of S),
plus the priors' V terms; S is handed to factor_reduced as a scipy CSR matrix whose
structure is computed once. S depends on the
damping through U^-1, so it is formed again for every damped solve (schur_kernels.schur_blocks).

Covariance (unscaled, a-priori sigma0 = 1) from the undamped system at the solution: of the
non-point blocks S^-1 (ReducedFactor.inverse; what a report reads, every key's block and the
blocks of the key pairs S couples, by covariance_blocks from the selected inverse; the whole
S^-1 only for the joint covariance of all non-point keys); of ground point p

    C_pp = U_p^-1 + U_p^-1 W_p S^-1 W_p' U_p^-1,

from the blocks of S^-1 on S's own pattern (ReducedFactor.inverse_blocks, a selected
inverse) in one per-point pass (schur_kernels.point_cofactors), never by inverting the
whole system. The linear error at a step is 0.5 |b|^2 - dx'g + 0.5 dx'(A'A)dx (the same
quadratic as GTSAM's linear graph).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, NotRequired, TypedDict, cast

import gtsam
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from .bulk_linear import _sources, observation_weights
from .reduced import IndeterminateSystem, ReducedFactor, factor_reduced

if TYPE_CHECKING:
    from pbcal.factors.collinearity_factor import ImageObservations

    from .optimizer import LMParams

__all__ = ["IndeterminateSystem", "MIN_SURVEYED_POINTS", "PointSchur", "SchurSystem"]


def _mat(A: np.ndarray) -> np.ndarray:
    """A (..., q) as the matrix (rows, q), also when q = 0 (an image with no variable block)."""
    return A.reshape(int(np.prod(A.shape[:-1])), A.shape[-1])


def _ints(parts: Sequence[np.ndarray]) -> np.ndarray:
    """The arrays `parts` concatenated as int64 (empty when there are none)."""
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)


def _cumsum0(a: npt.ArrayLike) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(a)[:-1]]).astype(np.int64)


def _group_pairs(point: np.ndarray, group: np.ndarray, G: int, chunk: int = 1 << 20) -> np.ndarray:
    """Sorted codes g G + h (g <= h) of the pairs of groups that see a common point, and
    every (g, g), from the point and group of each observation; in chunks of about `chunk`
    distinct (point, group) entries (the pairs of a point are counted within its chunk)."""
    pg = np.unique(point * G + group)                                          # distinct (point, group)
    pp, gg = pg // G, pg % G
    cut = np.searchsorted(pp, pp[np.arange(chunk, pp.size, chunk)])            # chunk bounds at point starts
    codes = [np.arange(G, dtype=np.int64) * (G + 1)]
    for a, b in zip(np.r_[0, cut].tolist(), np.r_[cut, pp.size].tolist()):
        if a == b:
            continue
        p, g = pp[a:b], gg[a:b]
        first = np.searchsorted(p, p)                                          # the point's first entry
        cnt = np.searchsorted(p, p, side="right") - first
        I = np.repeat(np.arange(p.size), cnt)
        J = np.repeat(first, cnt) + np.arange(cnt.sum()) - np.repeat(_cumsum0(cnt), cnt)
        keep = g[I] <= g[J]
        codes.append(np.unique(g[I][keep] * G + g[J][keep]))
    return np.unique(np.concatenate(codes))


MIN_SURVEYED_POINTS = 2000      # a graph of surveyed points only is "large" from here (PointSchur.applies)


class Group(TypedDict):
    """Observations of one batch with the same own blocks (PointSchur._build)."""

    batch: int                      # index of the batch
    family: list[tuple[str, int]]   # (family, index) of the family blocks they read
    rows: np.ndarray                # their rows in the batch
    p: np.ndarray                   # point index of each row
    cols: np.ndarray                # global non-point columns
    vidx: NotRequired[np.ndarray]   # where its V = A_c' A_c entries go in the key blocks (-1: lower triangle)
    start: NotRequired[int]         # their first observation in the rows buffer's order
    offset: NotRequired[int]        # where their rows start in the rows buffer


# (U^-1 of the damped point blocks, the factor of the damped S, the damping terms) (SchurSystem._factor)
Factored = tuple[np.ndarray, ReducedFactor, tuple[np.ndarray, np.ndarray]]


class PointSchur:
    """Normal equations of `batches` [(name, ImageObservations, rows)] plus `priors` with the
    ground points `point_keys` eliminated first (module docstring); `nonpoint_keys` give the
    order of the reduced system's columns, `dims` {key: dimension}; `graph_at(values)` the
    GaussianFactorGraph of the same problem (bulk_linear), made only when one is asked for."""

    def __init__(self, batches: Sequence[tuple[str, ImageObservations, np.ndarray]], priors: gtsam.NonlinearFactorGraph,
                 point_keys: Iterable[int], nonpoint_keys: Iterable[int], dims: Mapping[int, int],
                 robust: gtsam.noiseModel.mEstimator.Base | None = None,
                 graph_at: Callable[[gtsam.Values], gtsam.GaussianFactorGraph] | None = None) -> None:
        self.batches = [b for _, b, _ in batches]
        self.priors = priors
        self.point_keys = [int(k) for k in point_keys]
        self.nonpoint_keys = [int(k) for k in nonpoint_keys]
        self.dims = dims
        self.robust = robust
        self.graph_at = graph_at
        self._groups: list[Group] | None = None

    @staticmethod
    def applies(priors: gtsam.NonlinearFactorGraph, point_keys: Iterable[int], tie_keys: Iterable[int]) -> bool:
        """The one rule: the structure applies when there are tie points (`tie_keys`: ground
        points without a survey prior) or at least MIN_SURVEYED_POINTS points (e.g. tie points
        that carry a DEM height prior), and every prior touches either exactly one point or
        only non-point keys (observation rows always touch one point). Otherwise the graph is
        small (the GCPs of one or a few images): GTSAM's QR elimination costs little there and
        keeps the accuracy that the normal equations lose on the nearly collinear ECEF
        position-rotation designs (correlations 1 - 1e-7: the reduced system's condition is
        squared; the GCP-only calibration field's normal equations were ~1e-7 off). The
        MIN_SURVEYED_POINTS threshold is about speed: a large graph of surveyed points on a K1
        image (2,836 points) gives the same estimates to 1e-6 sigma and sigmas to 1e-4
        relative on both paths."""
        points = set(int(k) for k in point_keys)
        if not points or not (any(int(k) in points for k in tie_keys) or len(points) >= MIN_SURVEYED_POINTS):
            return False
        for i in range(priors.size()):
            keys = set(int(k) for k in priors.at(i).keys())
            if keys & points and len(keys) > 1:
                return False
        return True

    def _build(self) -> None:
        """Observation groups (batch, own blocks): rows, point index per row, global non-point
        columns; an observation's own blocks are the variable blocks of the per-observation
        families it reads (bulk_linear._sources: its CCD's in the reference band, its band's
        alignment in a further band) and, on a jittered image, the 4 knots of its support (the
        first knot's index), so a group is (image, CCD, band, knot interval). Then the layout
        of schur_kernels (its module docstring): the rows buffer, the observations per point,
        and the key blocks with the CSR structure of S (_key_layout); `border`: the columns read by more than one image
        (orbit arcs, camera blocks), ordered last by factor_reduced."""
        self.pindex = {k: n for n, k in enumerate(self.point_keys)}
        self.offset = dict(zip(self.nonpoint_keys, _cumsum0([self.dims[k] for k in self.nonpoint_keys]).tolist()))
        self.nc = sum(self.dims[k] for k in self.nonpoint_keys)
        groups: list[Group] = []
        for bi, b in enumerate(self.batches):
            image_cols = [self.offset[int(b.blocks[role][1])] + np.arange(b.blocks[role][0].n_variables)
                          for role in b.variable_roles]
            sources = [(kind, slot, key, d, rows) for kind, slot, key, d, rows in _sources(b) if kind == "family"]
            own = np.zeros((len(b.point_keys), len(sources) + 1), dtype=np.int64)   # reads source s; first knot
            for s, (_, _, _, _, rows) in enumerate(sources):
                own[rows, s] = 1
            if b.knot_keys is not None:
                knot = {int(k): n for n, (_, k) in enumerate(b.knot_blocks)}
                own[:, -1] = [knot[k] for k in b.knot_keys[:, 0].tolist()]
            code = np.zeros(own.shape[0], dtype=np.int64)       # the rows as mixed-radix numbers (lexicographic)
            for col in range(own.shape[1]):
                code = code * (int(own[:, col].max(initial=0)) + 1) + own[:, col]
            _, first, inverse = np.unique(code, return_index=True, return_inverse=True)
            combos = own[first]
            p = np.array([self.pindex[k] for k in b.point_keys], dtype=np.int64)
            for n, combo in enumerate(combos):
                rows = np.flatnonzero(inverse.ravel() == n)
                read = [sources[s] for s in np.flatnonzero(combo[:-1])]
                parts = image_cols + [self.offset[key] + np.arange(d) for _, _, key, d, _ in read]
                if b.knot_keys is not None:
                    parts += [self.offset[int(k)] + np.arange(b.knot_index.size) for k in b.knot_keys[rows[0]]]
                cols = np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)
                groups.append(Group(batch=bi, family=[slot for _, slot, _, _, _ in read], rows=rows, p=p[rows],
                                   cols=cols))
        G = len(groups)
        n_obs = np.array([g["rows"].size for g in groups], dtype=np.int64)
        self.q = np.array([g["cols"].size for g in groups], dtype=np.int64)
        width = 2 * (3 + self.q)                                               # values per observation
        starts, offsets = _cumsum0(n_obs), _cumsum0(n_obs * width)
        for g, s, o in zip(groups, starts.tolist(), offsets.tolist()):
            g["start"], g["offset"] = s, o
        self.n_rows_buffer = int((n_obs * width).sum())
        self.grp = np.repeat(np.arange(G, dtype=np.int64), n_obs)              # per observation (buffer order)
        self.row0 = np.repeat(offsets, n_obs) + (np.arange(n_obs.sum()) - np.repeat(starts, n_obs)) * \
            np.repeat(width, n_obs)
        self.obs_point = np.concatenate([g["p"] for g in groups]) if groups else np.zeros(0, dtype=np.int64)
        self.obs = np.argsort(self.obs_point, kind="stable").astype(np.int64)  # observations by point
        self.ptr = np.concatenate([[0], np.cumsum(np.bincount(self.obs_point, minlength=len(self.point_keys)))])
        self._key_layout(groups)
        batch_col = np.unique(np.concatenate([g["batch"] * self.nc + g["cols"] for g in groups])) if groups else \
            np.zeros(0, dtype=np.int64)                                        # distinct (batch, column)
        read_by = np.bincount(batch_col % max(self.nc, 1), minlength=self.nc)
        self.border = np.flatnonzero(read_by > 1)
        self._groups = groups

    def _key_layout(self, groups: list[Group]) -> None:
        """The key-block layout of schur_kernels (its module docstring): each group's columns
        as segments of variable blocks (keys, in nonpoint_keys order), the pairs of keys a <= b
        that one point's observations read with their flat block offsets, the CSR structure of
        S from those blocks (`_src`: each CSR entry's place in the flat blocks, the lower
        triangle read from the transposed upper block) and each group's V = A_c' A_c entries
        in the blocks (`vidx`, -1 for the lower triangle of two keys)."""
        K, G = len(self.nonpoint_keys), len(groups)
        self.kdim = np.array([self.dims[k] for k in self.nonpoint_keys], dtype=np.int64)
        self.koff = _cumsum0(self.kdim) if K else np.zeros(0, dtype=np.int64)
        key_of_col = np.repeat(np.arange(K, dtype=np.int64), self.kdim)
        seg_key, seg_kcol, seg_len, seg_gcol, nseg = [], [], [], [], []
        for g in groups:
            c = g["cols"]
            k = key_of_col[c]
            cut = np.flatnonzero((np.diff(k) != 0) | (np.diff(c) != 1)) + 1 if c.size else np.zeros(0, dtype=np.int64)
            first = np.r_[0, cut].astype(np.int64) if c.size else np.zeros(0, dtype=np.int64)
            seg_key.append(k[first])
            seg_kcol.append(c[first] - self.koff[k[first]])
            seg_len.append(np.diff(np.r_[first, c.size]))
            seg_gcol.append(first)
            nseg.append(first.size)
        self.seg_key, self.seg_kcol, self.seg_len, self.seg_gcol = (_ints(seg_key), _ints(seg_kcol), _ints(seg_len),
                                                                    _ints(seg_gcol))
        self.seg_ptr = np.r_[0, np.cumsum(nseg)].astype(np.int64)
        self.gcol = _ints([g["cols"] for g in groups])                           # the groups' columns, flat
        self.gcol_ptr = np.r_[0, np.cumsum(self.q)].astype(np.int64)
        # pairs (a <= b) of keys read by one point's observations: the keys of the pairs of
        # groups that see a common point (far fewer than the points), and every key's (a, a)
        gcode = _group_pairs(self.obs_point, self.grp, G)
        gg, hh = gcode // max(G, 1), gcode % max(G, 1)
        ng, nh = np.diff(self.seg_ptr)[gg], np.diff(self.seg_ptr)[hh]
        pair = np.repeat(np.arange(gcode.size), ng * nh)
        local = np.arange(pair.size) - np.repeat(_cumsum0(ng * nh), ng * nh)
        ka = self.seg_key[self.seg_ptr[gg][pair] + local // nh[pair]]
        kb = self.seg_key[self.seg_ptr[hh][pair] + local % nh[pair]]
        code = np.unique(np.r_[np.minimum(ka, kb) * K + np.maximum(ka, kb), np.arange(K, dtype=np.int64) * (K + 1)])
        pa, pb = code // max(K, 1), code % max(K, 1)
        self.nbr = pb.astype(np.int64)
        self.nbr_ptr = np.searchsorted(pa, np.arange(K + 1)).astype(np.int64)
        size = self.kdim[pa] * self.kdim[pb]
        self.blk = _cumsum0(size)
        self.n_block_values = int(size.sum())
        self.pairs = list(zip(pa.tolist(), pb.tolist()))
        # the CSR structure of S: every block value, and the lower triangle again from the upper
        pair = np.repeat(np.arange(pa.size), size)
        local = np.arange(self.n_block_values) - self.blk[pair]
        r = self.koff[pa][pair] + local // self.kdim[pb][pair]
        c = self.koff[pb][pair] + local % self.kdim[pb][pair]
        off = pa[pair] != pb[pair]
        src = np.r_[np.arange(self.n_block_values), np.flatnonzero(off)]
        entry = np.r_[r * self.nc + c, c[off] * self.nc + r[off]]
        del pair, local, r, c, off
        order = np.argsort(entry, kind="stable")
        entry, self._src = entry[order], src[order]
        er = entry // max(self.nc, 1)
        self._indptr = np.searchsorted(er, np.arange(self.nc + 1)).astype(np.int64)
        self._indices = (entry % max(self.nc, 1)).astype(np.int64)
        for g in groups:                                                       # V of the group in the blocks
            c = g["cols"]
            k, lc = key_of_col[c], c - self.koff[key_of_col[c]]
            a, b = np.repeat(k, c.size), np.tile(k, c.size)
            upper = a <= b
            at = np.searchsorted(code, a[upper] * K + b[upper])
            v = np.full(c.size * c.size, -1, dtype=np.int64)
            v[upper] = self.blk[at] + np.repeat(lc, c.size)[upper] * self.kdim[b[upper]] + np.tile(lc, c.size)[upper]
            g["vidx"] = v

    @property
    def segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(seg_ptr, seg_key, seg_kcol, seg_len, seg_gcol, kdim): the groups' columns as key
        segments, the arguments of schur_kernels' per-point loops (_key_layout)."""
        return self.seg_ptr, self.seg_key, self.seg_kcol, self.seg_len, self.seg_gcol, self.kdim

    @property
    def groups(self) -> list[Group]:
        """The observation groups (_build), made by the first linearize."""
        return cast(list[Group], self._groups)

    def blocks_matrix(self, values: np.ndarray) -> sp.csr_matrix:
        """The symmetric (n_c, n_c) CSR matrix of block values in the key-block layout (_key_layout)."""
        return sp.csr_matrix((values[self._src], self._indices, self._indptr), shape=(self.nc, self.nc))

    def group_rows(self, values: gtsam.Values) -> Iterator[tuple[Group, np.ndarray, np.ndarray, np.ndarray]]:
        """Per observation group, in `groups` order: (group, A_p (n, 2, 3), A_c (n, 2, q), b (n, 2)),
        the whitened (and, under a robust kernel, reweighted) rows of its observations at
        `values`: A = J / sigma, b = -r / sigma (module docstring). Each batch's evaluation
        drops its Jacobians once its groups are given (ImageObservations.release_jacobians)."""
        if self._groups is None:
            self._build()
        for bi, b in enumerate(self.batches):
            r, (Ji, family, Jp, Jk) = b.evaluate(values)
            w = observation_weights(b, values, self.robust)
            for g in (g for g in self.groups if g["batch"] == bi):
                rows = g["rows"]
                wr = w[rows, None, None]
                parts = [Ji[s][rows] for s in range(len(Ji))]
                for f, c in g["family"]:
                    parts.append(family[f][rows][:, :, b.family_blocks[f][c][0].variable_index])
                if Jk is not None:                   # the 4 support knots, in knot_keys order
                    parts += [Jk[rows][:, :, 3 * s + b.knot_index] for s in range(4)]
                Ac = (np.concatenate(parts, axis=2) if parts else np.zeros((rows.size, 2, 0))) * wr
                yield g, Jp[rows] * wr, Ac, -r[rows] * w[rows, None]
            b.release_jacobians()            # its rows are held: no second copy of its Jacobians

    def linearize(self, values: gtsam.Values) -> SchurSystem:
        """The SchurSystem at `values`: one pass over the observation groups stores the whitened
        rows and sums U, g_p, the (g, g) blocks of V and g_c; the priors follow."""
        from . import schur_kernels
        if self._groups is None:
            self._build()
        n = len(self.point_keys)
        U, gp = np.zeros((n, 3, 3)), np.zeros((n, 3))
        Vblocks, gc = np.zeros(self.n_block_values), np.zeros(self.nc)
        R = np.empty(self.n_rows_buffer)
        base = 0.0
        gp_obs = np.empty((self.obs_point.size, 3))                           # A_p' b per observation
        for g, Ap, Ac, bb in self.group_rows(values):
            base += 0.5 * float(np.sum(bb * bb))
            cols, q = g["cols"], g["cols"].size
            slab = R[g["offset"]:g["offset"] + Ap.shape[0] * 2 * (3 + q)].reshape(Ap.shape[0], 2, 3 + q)
            slab[:, :, :3], slab[:, :, 3:] = Ap, Ac
            A2 = _mat(Ac)
            v = g["vidx"]
            upper = v >= 0
            Vblocks[v[upper]] += (A2.T @ A2).ravel()[upper]
            gc[cols] += A2.T @ bb.ravel()
            gp_obs[g["start"]:g["start"] + Ap.shape[0]] = np.einsum("nak,na->nk", Ap, bb)
        for k in range(3):
            gp[:, k] = np.bincount(self.obs_point, weights=gp_obs[:, k], minlength=n)
        del gp_obs
        schur_kernels.point_blocks(R, self.row0, self.grp, self.q, self.ptr, self.obs, U)
        linear = self.priors.linearize(values)
        prior_rows, prior_cols, prior_vals = [], [], []
        for i in range(linear.size()):
            factor = linear.at(i)
            A, bb = factor.jacobian()
            base += 0.5 * float(bb @ bb)
            keys = [int(k) for k in factor.keys()]
            if len(keys) == 1 and keys[0] in self.pindex:
                p = self.pindex[keys[0]]
                U[p] += A.T @ A
                gp[p] += A.T @ bb
            else:
                cols = np.concatenate([self.offset[k] + np.arange(self.dims[k]) for k in keys])
                prior_rows.append(np.repeat(cols, cols.size))
                prior_cols.append(np.tile(cols, cols.size))
                prior_vals.append((A.T @ A).ravel())
                gc[cols] += A.T @ bb
        Vprior = sp.csr_matrix((np.concatenate(prior_vals), (np.concatenate(prior_rows), np.concatenate(prior_cols))),
                               shape=(self.nc, self.nc)) if prior_vals else sp.csr_matrix((self.nc, self.nc))
        return SchurSystem(self, values, U, gp, Vblocks, Vprior, gc, R, base)


class SchurSystem:
    """The normal equations at `values` with their structured solve (module docstring); the
    linear-system interface of optimizer.levenberg_marquardt (like optimizer.GraphSystem).
    `Vblocks`: the observations' V in the key-block layout, `Vprior` the priors' (CSR),
    `R` the whitened observation rows (PointSchur._build)."""

    def __init__(self, schur: PointSchur, values: gtsam.Values, U: np.ndarray, gp: np.ndarray, Vblocks: np.ndarray,
                 Vprior: sp.csr_matrix, gc: np.ndarray, R: np.ndarray, base: float) -> None:
        self.schur, self.values = schur, values
        self.U, self.gp, self.gc, self.R = U, gp, gc, R
        self.Vblocks, self.Vprior = Vblocks, Vprior
        self.Vmat = schur.blocks_matrix(Vblocks) + Vprior
        self.base = base
        self.diag_p = np.einsum("nii->ni", U).copy()
        self.diag_c = self.Vmat.diagonal().copy()
        self._graph: gtsam.GaussianFactorGraph | None = None
        self._undamped: Factored | None = None
        self._reduced: tuple[np.ndarray, sp.csr_matrix] | None = None
        self._sinv_blocks: np.ndarray | None = None
        self._sinv: np.ndarray | None = None

    @property
    def graph(self) -> gtsam.GaussianFactorGraph:
        """The GaussianFactorGraph of the same problem (bulk_linear), made on first use."""
        if self._graph is None:
            # a PointSchur is made with graph_at where a graph is asked for (assembler.Assembled.schur)
            graph_at = cast(Callable[[gtsam.Values], gtsam.GaussianFactorGraph], self.schur.graph_at)
            self._graph = graph_at(self.values)
        return self._graph

    @property
    def V(self) -> np.ndarray:
        """V = A_c' A_c as a dense (n_c, n_c) matrix (made on request; the solve uses Vmat)."""
        return cast(np.ndarray, self.Vmat.toarray())

    @property
    def W(self) -> list[np.ndarray]:
        """W = A_p' A_c per observation, (n, 3, q) per group (made on request from the rows;
        the solve never forms it)."""
        out = []
        for g in self.schur.groups:
            slab = self._slab(g)
            out.append(np.einsum("nak,naq->nkq", slab[:, :, :3], slab[:, :, 3:]))
        return out

    def _slab(self, g: Group) -> np.ndarray:
        """The whitened rows [A_p | A_c] (n, 2, 3 + q) of group g (a view of R)."""
        n, q = g["rows"].size, g["cols"].size
        return self.R[g["offset"]:g["offset"] + n * 2 * (3 + q)].reshape(n, 2, 3 + q)

    def _W(self, dc: np.ndarray) -> np.ndarray:
        """W dx_c = sum over a point's observations of A_p'(A_c dx_c), (n_points, 3)
        (schur_kernels.times_nonpoint)."""
        from . import schur_kernels
        sc = self.schur
        out = np.zeros((len(sc.point_keys), 3))
        schur_kernels.times_nonpoint(self.R, sc.row0, sc.grp, sc.q, sc.obs_point, sc.gcol_ptr, sc.gcol,
                                     np.ascontiguousarray(dc, dtype=float), out)
        return out

    def _Wt(self, dp: np.ndarray) -> np.ndarray:
        """W' dx_p = sum over the observations of A_c'(A_p dx_p), (n_c,) (schur_kernels.times_point)."""
        from . import schur_kernels
        sc = self.schur
        out = np.zeros(sc.nc)
        schur_kernels.times_point(self.R, sc.row0, sc.grp, sc.q, sc.obs_point, sc.gcol_ptr, sc.gcol,
                                  np.ascontiguousarray(dp, dtype=float), out)
        return out

    def _damping(self, lam: float, params: LMParams | None) -> tuple[np.ndarray, np.ndarray]:
        """The LM damping terms lambda * clamp(diag(A'A)) of the points (n, 3) and of the
        non-point columns (n_c,) (zero when `lam` is 0)."""
        if not lam:
            return np.zeros_like(self.diag_p), np.zeros_like(self.diag_c)
        p = cast("LMParams", params)             # given with every lam > 0
        return (lam * np.clip(self.diag_p, p.min_diagonal, p.max_diagonal),
                lam * np.clip(self.diag_c, p.min_diagonal, p.max_diagonal))

    def reduced(self, lam: float = 0.0, params: LMParams | None = None) -> tuple[np.ndarray, sp.csr_matrix]:
        """(U^-1, S) of the system damped by `lam` (0: undamped, kept: the rank check and the
        covariances read the same one): S = V - W' U^-1 W by blocks (schur_kernels.schur_blocks),
        as a CSR matrix."""
        if not lam and self._reduced is not None:
            return self._reduced
        from . import schur_kernels
        sc = self.schur
        Ud = self.U.copy()
        damp_p, damp_c = self._damping(lam, params)
        idx = np.arange(3)
        Ud[:, idx, idx] += damp_p
        try:
            Linv = np.linalg.inv(np.linalg.cholesky(Ud))
        except np.linalg.LinAlgError:
            raise IndeterminateSystem("Indeterminate linear system: a ground point block is not positive "
                                      "definite") from None
        Uinv = Linv.transpose(0, 2, 1) @ Linv
        blocks = self.Vblocks.copy()
        schur_kernels.schur_blocks(self.R, sc.row0, sc.grp, sc.q, sc.ptr, sc.obs, *sc.segments, Linv, sc.nbr_ptr,
                                   sc.nbr, sc.blk, blocks)
        S = sc.blocks_matrix(blocks) + self.Vprior
        if lam:
            return Uinv, S + sp.diags(damp_c, format="csr")
        self._reduced = Uinv, S
        return self._reduced

    def _factor(self, lam: float, params: LMParams | None) -> Factored:
        """(U^-1, the factor of S, the damping terms) of the damped system."""
        Uinv, S = self.reduced(lam, params)
        return Uinv, factor_reduced(S, self.schur.border), self._damping(lam, params)

    def _eliminate(self, factors: Factored, gp: np.ndarray, gc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dx_p, dx_c) of the factorised system for the right-hand side (gp, gc)."""
        Uinv, factor, _ = factors
        v = (Uinv @ gp[:, :, None])[:, :, 0]
        rhs = gc - self._Wt(v)
        dc = factor.solve(rhs) if rhs.size else rhs
        dp = v - (Uinv @ self._W(dc)[:, :, None])[:, :, 0]
        return dp, dc

    def _product(self, dp: np.ndarray, dc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A'A) dx as its point (n, 3) and non-point (n_c,) parts."""
        hp = (self.U @ dp[:, :, None])[:, :, 0] + self._W(dc)
        hc = self.Vmat @ dc + self._Wt(dp)
        return hp, hc

    def _solve(self, factors: Factored) -> tuple[np.ndarray, np.ndarray]:
        """The step of the factorised system, with one round of iterative refinement: the
        residual g - (A'A + damping) dx of the full normal equations is eliminated again and
        its correction added. The reduced right-hand side g_c - W' U^-1 g_p cancels to a small
        difference of large terms when the points absorb most of a block's information (a
        calibration field's translation datum: 1e-4 relative error in the undamped step of
        the band-to-band job without it, 1e-11 with it; a second round gains nothing)."""
        dp, dc = self._eliminate(factors, self.gp, self.gc)
        damp_p, damp_c = factors[2]
        hp, hc = self._product(dp, dc)
        ep, ec = self._eliminate(factors, self.gp - hp - damp_p * dp, self.gc - hc - damp_c * dc)
        return dp + ep, dc + ec

    def step(self, lam: float, params: LMParams) -> tuple[np.ndarray, np.ndarray]:
        """The damped step (dx_p (n, 3), dx_c (n_c,)); IndeterminateSystem when it cannot be made.
        lam 0: the undamped system's factor, made once (undamped)."""
        return self._solve(self.undamped() if not lam else self._factor(lam, params))

    def error(self, step: tuple[np.ndarray, np.ndarray] | None) -> float:
        """0.5 |A dx - b|^2 at `step` (None: dx = 0)."""
        if step is None:
            return self.base
        dp, dc = step
        hp, hc = self._product(dp, dc)
        quad = float(dp.ravel() @ hp.ravel() + dc @ hc)
        return self.base - float(dp.ravel() @ self.gp.ravel() + dc @ self.gc) + 0.5 * quad

    def vector_values(self, step: tuple[np.ndarray, np.ndarray]) -> gtsam.VectorValues:
        """The step (points (n, 3), the other variables stacked) as gtsam.VectorValues by key."""
        dp, dc = step
        delta = gtsam.VectorValues()
        for k, x in zip(self.schur.point_keys, dp):
            delta.insert(k, x)
        for k in self.schur.nonpoint_keys:
            o = self.schur.offset[k]
            delta.insert(k, dc[o:o + self.schur.dims[k]])
        return delta

    def retract(self, values: gtsam.Values, step: tuple[np.ndarray, np.ndarray]) -> gtsam.Values:
        return values.retract(self.vector_values(step))

    def undamped_decrease(self) -> float | None:
        """0.5 g'(A'A)^-1 g, the Gauss-Newton step's predicted decrease, or None (singular)."""
        try:
            step = self._solve(self.undamped())
        except IndeterminateSystem:
            return None
        return self.base - self.error(step)

    def undamped(self) -> Factored:
        """(U^-1, the factor of S, zero damping) of the undamped system, made once."""
        if self._undamped is None:
            self._undamped = self._factor(0.0, None)
        return self._undamped

    def _inverse_blocks(self) -> np.ndarray:
        """S^-1 of the undamped system on the key blocks of S's pattern, in the flat layout of
        schur_kernels (ReducedFactor.inverse_blocks: a selected inverse, no full S^-1)."""
        if self._sinv_blocks is None:
            sc = self.schur
            factor = self.undamped()[1]
            if sc.nc:
                span = [np.arange(o, o + d) for o, d in zip(sc.koff.tolist(), sc.kdim.tolist())]
                blocks = factor.inverse_blocks([(span[a], span[b]) for a, b in sc.pairs])
                self._sinv_blocks = np.concatenate([b.ravel() for b in blocks])
            else:
                self._sinv_blocks = np.zeros(0)
        return self._sinv_blocks

    def covariance_blocks(self) -> dict[tuple[int, int], np.ndarray]:
        """The non-point covariance a report reads, without the full S^-1: {(key a, key b):
        S^-1[a, b]} for every pair of non-point keys that S couples (read by the observations
        of one point; (a, a) for every key), from the selected inverse
        (ReducedFactor.inverse_blocks), a before b in nonpoint_keys order."""
        sc = self.schur
        flat = self._inverse_blocks()
        keys, d = sc.nonpoint_keys, sc.kdim.tolist()
        return {(keys[a], keys[b]): flat[b0:b0 + d[a] * d[b]].reshape(d[a], d[b])
                for (a, b), b0 in zip(sc.pairs, sc.blk.tolist())}

    def _point_cofactors(self, with_h: bool) -> tuple[np.ndarray, np.ndarray]:
        """(C (n_points, 3, 3), H (n_obs, 2, 2) in the rows buffer's order, or (0, 2, 2))
        (schur_kernels.point_cofactors)."""
        from . import schur_kernels
        sc = self.schur
        Uinv = self.undamped()[0]
        C = np.empty_like(Uinv)
        H = np.empty((sc.obs_point.size if with_h else 0, 2, 2))
        schur_kernels.point_cofactors(self.R, sc.row0, sc.grp, sc.q, sc.ptr, sc.obs, *sc.segments, Uinv, sc.nbr_ptr,
                                      sc.nbr, sc.blk, self._inverse_blocks(), C, H, with_h)
        return C, H

    def covariance(self, keys: Sequence[int]) -> np.ndarray:
        """Joint covariance of the non-point `keys` (in that order): rows and columns of S^-1;
        of all of them (the solve step's joint covariance) from the full inverse, the one
        caller that asks for it, else a selection (ReducedFactor.inverse)."""
        if not keys:
            return np.zeros((0, 0))
        idx = np.concatenate([self.schur.offset[int(k)] + np.arange(self.schur.dims[int(k)]) for k in keys])
        return self._full_inverse()[np.ix_(idx, idx)] if idx.size == self.schur.nc else self.undamped()[1].inverse(idx)

    def _full_inverse(self) -> np.ndarray:
        """The whole S^-1 of the undamped system (ReducedFactor.full_inverse), kept once made
        (the solve step and its callers ask for the joint covariance more than once)."""
        if self._sinv is None:
            self._sinv = self.undamped()[1].full_inverse()
        return self._sinv

    def point_covariances(self, point_keys: Iterable[int], nonpoint_keys: Iterable[int] | None = None) -> np.ndarray:
        """(n, 3, 3) covariances of the ground points `point_keys`: U^-1 + U^-1 W S^-1 W' U^-1
        (S^-1 over all non-point blocks; `nonpoint_keys`, which optimizer.GraphSystem reads
        each point jointly with, changes nothing here)."""
        C = self._point_cofactors(False)[0]
        idx = np.array([self.schur.pindex[int(k)] for k in point_keys], dtype=np.int64)
        return C[idx]

    def point_gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(U^-1 (n, 3, 3), F (n, 3, n_c), S^-1 (n_c, n_c)) of every ground point (point_keys
        order), F_p = U_p^-1 W_p summed over the point's observations, so that the joint
        covariance of all points is C = blockdiag(U^-1) + F S^-1 F' (and that of a point with
        the non-point columns -F_p S^-1), held in these factors and never formed."""
        Uinv = self.undamped()[0]
        F = np.zeros((len(self.schur.point_keys), 3, self.schur.nc))
        for g, Wg in zip(self.schur.groups, self.W):
            np.add.at(F, (g["p"][:, None, None], np.arange(3)[None, :, None], g["cols"][None, None, :]),
                      Uinv[g["p"]] @ Wg)
        return Uinv, F, self._full_inverse() if self.schur.nc else np.zeros((0, 0))

    def observation_cofactors(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per batch, in batch row order: (H (n, 2, 2), e (n, 2)) of every observation, H_i =
        A_i Sigma_i A_i' the whitened observation's part of the hat matrix A Sigma A' (unscaled,
        undamped) and e_i = -b_i its whitened residual, so that the observation's block of the
        redundancy matrix is I - H_i (analysis.reliability). Sigma_i is the joint covariance of
        the observation's point p and its own non-point columns c (module docstring):

            Sigma_pp = C_pp,  Sigma_pc = -U_p^-1 sum_j W_j S^-1[cols_j, c],  Sigma_cc = S^-1[c, c]

        (j over the observations of p), in the one per-point pass of point_covariances."""
        schur = self.schur
        Hobs = self._point_cofactors(True)[1]
        H = [np.zeros((len(b.point_keys), 2, 2)) for b in schur.batches]
        for g in schur.groups:
            H[g["batch"]][g["rows"]] = Hobs[g["start"]:g["start"] + g["rows"].size]
        e = [b.residuals(self.values) * observation_weights(b, self.values, schur.robust)[:, None]
             for b in schur.batches]
        return H, e

    def prior_redundancy(self) -> float:
        """Sum over the prior factors of their redundancy numbers, rows - trace(A Sigma A')
        (Sigma the joint covariance of the factor's keys: C_pp of a GCP's survey prior, S^-1
        of non-point keys), the share of the priors in the adjustment's redundancy."""
        C = self.point_covariances(self.schur.point_keys)
        linear = self.schur.priors.linearize(self.values)
        r = 0.0
        for i in range(linear.size()):
            A, _ = linear.at(i).jacobian()
            keys = [int(k) for k in linear.at(i).keys()]
            S = C[self.schur.pindex[keys[0]]] if len(keys) == 1 and keys[0] in self.schur.pindex else self.covariance(keys)
            r += A.shape[0] - float(np.trace(A @ S @ A.T))
        return r
