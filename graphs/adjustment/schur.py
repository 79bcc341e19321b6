"""Structured elimination: the ground points first, as batched 3x3 blocks (Schur complement),
then a dense Cholesky factorisation of the reduced system of the non-point blocks.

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

    S dx_c = g_c - W' U^-1 g_p,   S = V - W' U^-1 W,   then   dx_p = U^-1 (g_p - W dx_c),

with U^-1 in one batch and S factorised by Cholesky after scaling it to unit diagonal
(a dense factorisation: S is dense with the shared orbit arc, and small: the strips have
78-978 non-point unknowns; only the dense Cholesky was timed, 0.12 s for 2292 unknowns, a
sparse one was not measured). W is kept per observation (3 x q, q the non-point columns of
its image, CCD, band and jitter knot blocks); W' U^-1 W is summed as one matrix product per
pair of observation groups (image, CCD, band, knot interval) that see common points. The
jitter knots are non-point blocks: they are in the reduced system.

Covariance (unscaled, a-priori sigma0 = 1) from the undamped system at the solution: of the
non-point blocks S^-1; of ground point p

    C_pp = U_p^-1 + U_p^-1 W_p S^-1 W_p' U_p^-1      (batched over the points),

never by inverting the whole system. The linear error at a step is
0.5 |b|^2 - dx'g + 0.5 dx'(A'A)dx (the same quadratic as GTSAM's linear graph).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, NotRequired, TypedDict, cast

import gtsam
import numpy as np
import numpy.typing as npt
import scipy.linalg as sla

from .bulk_linear import _sources, observation_weights

if TYPE_CHECKING:
    from pbcal.factors.collinearity_factor import ImageObservations

    from .optimizer import LMParams


class IndeterminateSystem(RuntimeError):
    """A point block or the reduced system is not positive definite (the message starts like
    GTSAM's, which optimizer.levenberg_marquardt explains)."""


def _mat(A: np.ndarray) -> np.ndarray:
    """A (..., q) as the matrix (rows, q), also when q = 0 (an image with no variable block)."""
    return A.reshape(int(np.prod(A.shape[:-1])), A.shape[-1])


def _cumsum0(a: npt.ArrayLike) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(a)[:-1]]).astype(np.int64)


def _add_rows(out: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """out[index[n]] += values[n] for (n, ...) values: summed per distinct index by np.bincount
    (faster than np.add.at), work proportional to len(index), not to len(out)."""
    rows, inv = np.unique(index, return_inverse=True)
    flat = values.reshape(values.shape[0], -1)
    w = flat.shape[1]
    idx = (inv[:, None] * w + np.arange(w)).ravel()
    out[rows] += np.bincount(idx, weights=flat.ravel(), minlength=rows.size * w).reshape((rows.size,) + out.shape[1:])


MIN_SURVEYED_POINTS = 2000      # a graph of surveyed points only is "large" from here (PointSchur.applies)


class Group(TypedDict):
    """Observations of one batch with the same own blocks (PointSchur._build)."""

    batch: int                      # index of the batch
    family: list[tuple[str, int]]   # (family, index) of the family blocks they read
    rows: np.ndarray                # their rows in the batch
    p: np.ndarray                   # point index of each row
    cols: np.ndarray                # global non-point columns
    block: NotRequired[np.ndarray]  # flat indices of the (cols x cols) block of V


# (U^-1, Y = U^-1 W per group, scaled Cholesky of S, its scale, the damping terms) (SchurSystem._factor)
Factored = tuple[np.ndarray, list[np.ndarray], tuple[np.ndarray, bool], np.ndarray, tuple[np.ndarray, np.ndarray]]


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
        first knot's index), so a group is (image, CCD, band, knot interval). `pairs` (g, h,
        rows of g, rows of h) of observations of a common point: each row with itself (rows
        None), then the pairs of different rows, one of (g, h) and (h, g) for g != h."""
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
            combos, inverse = np.unique(own, axis=0, return_inverse=True)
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
        gid = np.concatenate([np.full(g["rows"].size, n) for n, g in enumerate(groups)])
        lid = np.concatenate([np.arange(g["rows"].size) for g in groups])
        pt = np.concatenate([g["p"] for g in groups])
        order = np.argsort(pt, kind="stable")
        m = np.bincount(pt, minlength=len(self.point_keys))
        start = _cumsum0(m)
        cnt = m[pt[order]]
        I = np.repeat(order, cnt)
        J = order[start[pt[I]] + np.arange(cnt.sum()) - np.repeat(_cumsum0(cnt), cnt)]
        keep = (gid[I] < gid[J]) | ((gid[I] == gid[J]) & (I != J))   # g < h once (and its transpose)
        I, J = I[keep], J[keep]
        code = gid[I] * len(groups) + gid[J]
        srt = np.argsort(code, kind="stable")
        I, J, code = I[srt], J[srt], code[srt]
        cut = np.flatnonzero(np.diff(code)) + 1
        self.pairs = [(g, g, None, None) for g in range(len(groups))]      # each row with itself
        self.pairs += [(int(gid[i[0]]), int(gid[j[0]]), lid[i], lid[j])
                       for i, j in zip(np.split(I, cut), np.split(J, cut)) if i.size]
        for g in groups:                             # flat indices of the (cols x cols) block of V
            g["block"] = (g["cols"][:, None] * self.nc + g["cols"][None, :]).ravel()
        self.pair_blocks = [((groups[g]["cols"][:, None] * self.nc + groups[h]["cols"][None, :]).ravel(),
                             (groups[h]["cols"][:, None] * self.nc + groups[g]["cols"][None, :]).ravel())
                            for g, h, _, _ in self.pairs]          # flat indices of S's (g, h) and (h, g) blocks
        self._groups = groups

    @property
    def groups(self) -> list[Group]:
        """The observation groups (_build), made by the first linearize."""
        return cast(list[Group], self._groups)

    def group_rows(self, values: gtsam.Values) -> Iterator[tuple[Group, np.ndarray, np.ndarray, np.ndarray]]:
        """Per observation group, in `groups` order: (group, A_p (n, 2, 3), A_c (n, 2, q), b (n, 2)),
        the whitened (and, under a robust kernel, reweighted) rows of its observations at
        `values`: A = J / sigma, b = -r / sigma (module docstring)."""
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

    def linearize(self, values: gtsam.Values) -> SchurSystem:
        """The SchurSystem at `values`."""
        if self._groups is None:
            self._build()
        n = len(self.point_keys)
        U, gp = np.zeros((n, 3, 3)), np.zeros((n, 3))
        V, gc = np.zeros((self.nc, self.nc)), np.zeros(self.nc)
        base = 0.0
        W: list[np.ndarray] = []
        for g, Ap, Ac, bb in self.group_rows(values):
            base += 0.5 * float(np.sum(bb * bb))
            cols = g["cols"]
            A2 = _mat(Ac)
            V.reshape(-1)[g["block"]] += (A2.T @ A2).ravel()
            gc[cols] += A2.T @ bb.ravel()
            ApT = Ap.transpose(0, 2, 1)
            _add_rows(U, g["p"], ApT @ Ap)
            _add_rows(gp, g["p"], (ApT @ bb[:, :, None])[:, :, 0])
            W.append(ApT @ Ac)
        linear = self.priors.linearize(values)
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
                V[np.ix_(cols, cols)] += A.T @ A
                gc[cols] += A.T @ bb
        return SchurSystem(self, values, U, gp, V, gc, W, base)


class SchurSystem:
    """The normal equations at `values` with their structured solve (module docstring); the
    linear-system interface of optimizer.levenberg_marquardt (like optimizer.GraphSystem)."""

    def __init__(self, schur: PointSchur, values: gtsam.Values, U: np.ndarray, gp: np.ndarray, V: np.ndarray,
                 gc: np.ndarray, W: list[np.ndarray], base: float) -> None:
        self.schur, self.values = schur, values
        self.U, self.gp, self.V, self.gc, self.W = U, gp, V, gc, W
        self.base = base
        self.diag_p = np.einsum("nii->ni", U).copy()
        self.diag_c = np.diag(V).copy()
        self._graph: gtsam.GaussianFactorGraph | None = None
        self._undamped: Factored | None = None

    @property
    def graph(self) -> gtsam.GaussianFactorGraph:
        """The GaussianFactorGraph of the same problem (bulk_linear), made on first use."""
        if self._graph is None:
            # a PointSchur is made with graph_at where a graph is asked for (assembler.Assembled.schur)
            graph_at = cast(Callable[[gtsam.Values], gtsam.GaussianFactorGraph], self.schur.graph_at)
            self._graph = graph_at(self.values)
        return self._graph

    def _damping(self, lam: float, params: LMParams | None) -> tuple[np.ndarray, np.ndarray]:
        """The LM damping terms lambda * clamp(diag(A'A)) of the points (n, 3) and of the
        non-point columns (n_c,) (zero when `lam` is 0)."""
        if not lam:
            return np.zeros_like(self.diag_p), np.zeros_like(self.diag_c)
        p = cast("LMParams", params)             # given with every lam > 0
        return (lam * np.clip(self.diag_p, p.min_diagonal, p.max_diagonal),
                lam * np.clip(self.diag_c, p.min_diagonal, p.max_diagonal))

    def reduced(self, lam: float = 0.0,
                params: LMParams | None = None) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        """(U^-1, Y = U^-1 W per group, S) of the system damped by `lam` (0: undamped)."""
        Ud, S = self.U.copy(), self.V.copy()
        damp_p, damp_c = self._damping(lam, params)
        idx = np.arange(3)
        Ud[:, idx, idx] += damp_p
        S[np.diag_indices_from(S)] += damp_c
        try:
            np.linalg.cholesky(Ud)
        except np.linalg.LinAlgError:
            raise IndeterminateSystem("Indeterminate linear system: a ground point block is not positive "
                                      "definite") from None
        Uinv = np.linalg.inv(Ud)
        groups = self.schur.groups
        Y = [Uinv[g["p"]] @ Wg for g, Wg in zip(groups, self.W)]
        flat = S.reshape(-1)                                  # a view (S is contiguous)
        for (g, h, i, j), (block, block_t) in zip(self.schur.pairs, self.schur.pair_blocks):
            Wi, Yj = (self.W[g], Y[h]) if i is None else (self.W[g][i], Y[h][j])
            B = _mat(Wi).T @ _mat(Yj)
            flat[block] -= B.ravel()
            if g != h:
                flat[block_t] -= B.T.ravel()
        return Uinv, Y, S

    def _factor(self, lam: float, params: LMParams | None) -> Factored:
        """(U^-1, Y = U^-1 W per group, scaled Cholesky of S, its scale, the damping terms) of
        the damped system."""
        Uinv, Y, S = self.reduced(lam, params)
        d = np.diag(S)
        if np.any(~(d > 0)):
            raise IndeterminateSystem("Indeterminate linear system: the reduced system of the non-point blocks "
                                      "is singular")
        s = 1.0 / np.sqrt(d)
        try:
            chol = sla.cho_factor(S * s[:, None] * s[None, :], lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            raise IndeterminateSystem("Indeterminate linear system: the reduced system of the non-point blocks "
                                      "is not positive definite") from None
        return Uinv, Y, chol, s, self._damping(lam, params)

    def _eliminate(self, factors: Factored, gp: np.ndarray, gc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dx_p, dx_c) of the factorised system for the right-hand side (gp, gc)."""
        Uinv, Y, chol, s, _ = factors
        groups = self.schur.groups
        v = (Uinv @ gp[:, :, None])[:, :, 0]
        rhs = gc.copy()
        for g, Wg in zip(groups, self.W):
            rhs[g["cols"]] -= _mat(Wg).T @ v[g["p"]].ravel()
        dc = s * sla.cho_solve(chol, s * rhs, check_finite=False) if rhs.size else rhs
        dp = v.copy()
        for g, Yg in zip(groups, Y):
            _add_rows(dp, g["p"], -(_mat(Yg) @ dc[g["cols"]]).reshape(-1, 3))
        return dp, dc

    def _product(self, dp: np.ndarray, dc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A'A) dx as its point (n, 3) and non-point (n_c,) parts."""
        hp, hc = (self.U @ dp[:, :, None])[:, :, 0], self.V @ dc
        for g, Wg in zip(self.schur.groups, self.W):
            W2 = _mat(Wg)
            _add_rows(hp, g["p"], (W2 @ dc[g["cols"]]).reshape(-1, 3))
            hc[g["cols"]] += W2.T @ dp[g["p"]].ravel()
        return hp, hc

    def _solve(self, factors: Factored) -> tuple[np.ndarray, np.ndarray]:
        """The step of the factorised system, with one round of iterative refinement: the
        residual g - (A'A + damping) dx of the full normal equations is eliminated again and
        its correction added. The reduced right-hand side g_c - W' U^-1 g_p cancels to a small
        difference of large terms when the points absorb most of a block's information (a
        calibration field's translation datum: 1e-4 relative error in the undamped step of
        the band-to-band job without it, 1e-11 with it; a second round gains nothing)."""
        dp, dc = self._eliminate(factors, self.gp, self.gc)
        damp_p, damp_c = factors[4]
        hp, hc = self._product(dp, dc)
        ep, ec = self._eliminate(factors, self.gp - hp - damp_p * dp, self.gc - hc - damp_c * dc)
        return dp + ep, dc + ec

    def step(self, lam: float, params: LMParams) -> tuple[np.ndarray, np.ndarray]:
        """The damped step (dx_p (n, 3), dx_c (n_c,)); IndeterminateSystem when it cannot be made."""
        return self._solve(self._factor(lam, params))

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
        if self._undamped is None:
            self._undamped = self._factor(0.0, None)
        return self._undamped

    def _inverse(self) -> np.ndarray:
        """S^-1 of the undamped system from its scaled Cholesky factor L (LAPACK dpotri: the
        inverse of L L' in the lower triangle, about a third of the flops of solving against
        the identity), mirrored and unscaled in place, in row blocks (no full temporary)."""
        _, _, chol, s, _ = self.undamped()
        if not hasattr(self, "_Sinv"):
            n = s.size
            inv = sla.lapack.dpotri(chol[0], lower=True)[0] if n else np.zeros((0, 0))
            inv *= s[:, None]
            inv *= s[None, :]
            for a in range(0, n, 256):
                b = min(a + 256, n)
                d = inv[a:b, a:b]
                d[...] = np.tril(d) + np.tril(d, -1).T
                inv[a:b, b:] = inv[b:, a:b].T
            self._Sinv = inv
        return self._Sinv

    def covariance(self, keys: Sequence[int]) -> np.ndarray:
        """Joint covariance of the non-point `keys` (in that order): rows and columns of S^-1."""
        if not keys:
            return np.zeros((0, 0))
        idx = np.concatenate([self.schur.offset[int(k)] + np.arange(self.schur.dims[int(k)]) for k in keys])
        return self._inverse()[np.ix_(idx, idx)]

    def point_covariances(self, point_keys: Iterable[int], nonpoint_keys: Iterable[int] | None = None) -> np.ndarray:
        """(n, 3, 3) covariances of the ground points `point_keys`: U^-1 + U^-1 W S^-1 W' U^-1
        (S^-1 over all non-point blocks; `nonpoint_keys`, which optimizer.GraphSystem reads
        each point jointly with, changes nothing here)."""
        Uinv, Y, _, _, _ = self.undamped()
        C = Uinv.copy()
        if self.schur.nc:
            Sinv, groups = self._inverse(), self.schur.groups
            for g, h, i, j in self.schur.pairs:
                cg, ch = groups[g]["cols"], groups[h]["cols"]
                Yi, Yj, p = (Y[g], Y[h], groups[g]["p"]) if i is None else (Y[g][i], Y[h][j], groups[g]["p"][i])
                T = (_mat(Yi) @ Sinv[np.ix_(cg, ch)]).reshape(Yi.shape[0], 3, ch.size) @ Yj.transpose(0, 2, 1)
                if g != h:
                    T = T + T.transpose(0, 2, 1)
                _add_rows(C, p, T)
        idx = np.array([self.schur.pindex[int(k)] for k in point_keys], dtype=np.int64)
        return C[idx]

    def point_gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(U^-1 (n, 3, 3), F (n, 3, n_c), S^-1 (n_c, n_c)) of every ground point (point_keys
        order), F_p = U_p^-1 W_p summed over the point's observations, so that the joint
        covariance of all points is C = blockdiag(U^-1) + F S^-1 F' (and that of a point with
        the non-point columns -F_p S^-1), held in these factors and never formed."""
        Uinv, Y, _, _, _ = self.undamped()
        F = np.zeros((len(self.schur.point_keys), 3, self.schur.nc))
        for g, Yg in zip(self.schur.groups, Y):
            np.add.at(F, (g["p"][:, None, None], np.arange(3)[None, :, None], g["cols"][None, None, :]), Yg)
        return Uinv, F, self._inverse() if self.schur.nc else np.zeros((0, 0))

    def observation_cofactors(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per batch, in batch row order: (H (n, 2, 2), e (n, 2)) of every observation, H_i =
        A_i Sigma_i A_i' the whitened observation's part of the hat matrix A Sigma A' (unscaled,
        undamped) and e_i = -b_i its whitened residual, so that the observation's block of the
        redundancy matrix is I - H_i (analysis.reliability). Sigma_i is the joint covariance of
        the observation's point p and its own non-point columns c (module docstring):

            Sigma_pp = C_pp,  Sigma_pc = -U_p^-1 sum_j W_j S^-1[cols_j, c],  Sigma_cc = S^-1[c, c]

        (j over the observations of p), batched like point_covariances over the pairs of
        observations of a common point, never one query per point."""
        Uinv, Y, _, _, _ = self.undamped()
        groups, schur = self.schur.groups, self.schur
        C = self.point_covariances(schur.point_keys)
        Sinv = self._inverse() if schur.nc else np.zeros((0, 0))
        X = [np.zeros((g["rows"].size, 3, g["cols"].size)) for g in groups]     # Sigma_pc[:, c] per row
        if schur.nc:
            for g, h, i, j in schur.pairs:
                cg, ch = groups[g]["cols"], groups[h]["cols"]
                if i is None:
                    X[g] -= Y[g] @ Sinv[np.ix_(cg, cg)]
                    continue
                _add_rows(X[h], j, -(Y[g][i] @ Sinv[np.ix_(cg, ch)]))
                if g != h:
                    _add_rows(X[g], i, -(Y[h][j] @ Sinv[np.ix_(ch, cg)]))
        H = [np.zeros((len(b.point_keys), 2, 2)) for b in schur.batches]
        e = [np.zeros((len(b.point_keys), 2)) for b in schur.batches]
        for n, (group, Ap, Ac, bb) in enumerate(schur.group_rows(self.values)):
            cg = group["cols"]
            T = Ap @ X[n] @ Ac.transpose(0, 2, 1)
            Hg = Ap @ C[group["p"]] @ Ap.transpose(0, 2, 1) + T + T.transpose(0, 2, 1)
            if cg.size:
                Hg += Ac @ Sinv[np.ix_(cg, cg)] @ Ac.transpose(0, 2, 1)
            H[group["batch"]][group["rows"]] = Hg
            e[group["batch"]][group["rows"]] = -bb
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
