"""The two reference solvers ("floors") of bench/strip.py: a Schur-complement Gauss-Newton on
the flat problem (strip.FlatProblem) with nothing but the arithmetic that problem needs.

Both floors share the normal equations in Schur form and their solve (FloorSystem), ordered
points first as in graphs/adjustment/schur.py (Triggs, McLauchlan, Hartley, Fitzgibbon,
"Bundle adjustment - a modern synthesis", 2000, section 6.1):

    [ V   W ] [dx_p]     [g_p]     V = A_p' A_p: one dense 3x3 block per point,
    [ W'  U ] [dx_c] = - [g_c],    W = A_p' A_c: one dense 3 x q block per observation,
                                   U = A_c' A_c (dense), g = A' r (A, r whitened),

    S = U - W' V^-1 W  (summed as one matrix product per pair of images that see common
    points), S dx_c = -(g_c - W' V^-1 g_p) by Cholesky, dx_p = -V^-1 (g_p + W dx_c).

No sparse matrix is built. Both time the solve and the covariance of the non-point
parameters, S^-1 at the solution (what pbcal_total_s times). They differ only in how the whitened residuals and the blocks
are formed from the same model at the same values:
- numpy floor (`numpy_linearisation`): ImageModel.residuals per image in its numpy path (the
  vectorised code pbcal's factors call when factors.compiled_model is off, Jacobians in the
  variable columns only), blocks by numpy products;
- compiled floor (`compiled_linearisation`): the image-level half of the model in numpy, per
  image (the platform's exterior at every line with its rates in the variable columns, the
  interior correction), and the point-level half (collinearity, chain rule) together with
  the accumulation of V, g_p, W, U and g_c in one numba-compiled loop over the observations
  (`_point_rows`, cache=True on disk, compiled before the timed solve).

`gauss_newton` stops at the stopping rule of graphs.adjustment.optimizer: after a step whose
decrease of the cost 0.5 |r|^2 is at most `tolerance` times the cost before it.
numba is a run-time dependency of pbcal (the compiled model evaluation, factors/compiled_model.py).
"""

import time

import numpy as np
import scipy.linalg as sla

from pbcal.factors import compiled_model
from pbcal.factors.exterior import Rates
from pbcal.factors.sensor_model import POINT


class FloorSystem:
    """Normal equations in Schur form (module docstring) at one x: cost, V (n_points, 3, 3),
    g_p (n_points, 3), W per image (N_b, 3, q_b), U (n_c, n_c), g_c (n_c,)."""

    def __init__(self, fp, cost, V, gp, W, U, gc):
        self.fp, self.cost, self.V, self.gp, self.W, self.U, self.gc = fp, cost, V, gp, W, U, gc

    def reduced(self):
        """The reduced system: S (n_c, n_c), its right-hand side g_c - W' V^-1 g_p, and V^-1."""
        fp = self.fp
        Vinv = np.linalg.inv(self.V)
        Vg = np.einsum("nij,nj->ni", Vinv, self.gp)
        S = self.U.copy()
        rhs = self.gc.copy()
        T = []
        for (pidx, cols), Wb in zip(fp.image_columns, self.W):
            T.append(Vinv[pidx] @ Wb)                                   # V^-1 W per observation
            rhs[cols] -= np.einsum("niq,ni->q", Wb, Vg[pidx])
        for a, b, ia, ib in fp.image_pairs:
            ca, cb = fp.image_columns[a][1], fp.image_columns[b][1]
            M = _mat(self.W[a][ia]).T @ _mat(T[b][ib])
            S[np.ix_(ca, cb)] -= M
            if a != b:
                S[np.ix_(cb, ca)] -= M.T
        return S, rhs, Vinv

    def covariance(self):
        """The unscaled covariance (a-priori sigma0 = 1) of the non-point parameters, S^-1."""
        S = self.reduced()[0]
        return sla.cho_solve(sla.cho_factor(S), np.eye(S.shape[0]))

    def step(self):
        """The Gauss-Newton step dx (n,) in the order of fp.x0 (points first)."""
        S, rhs, Vinv = self.reduced()
        dc = -sla.cho_solve(sla.cho_factor(S), rhs)
        acc = self.gp.copy()
        for (pidx, cols), Wb in zip(self.fp.image_columns, self.W):
            acc[pidx] += Wb @ dc[cols]                                  # a point at most once per image
        dp = -np.einsum("nij,nj->ni", Vinv, acc)
        return np.concatenate([dp.ravel(), dc])


def _mat(A):
    """(N, 3, q) -> (3N, q)."""
    return A.reshape(-1, A.shape[-1])


def _priors(fp, x, V, gp, U, gc):
    """Add the prior rows of fp (GCP survey priors on points, weighted non-point parameters)
    to the normal equations; return their part of the cost."""
    cost = 0.0
    for c, X0, Wc in fp.gcp:
        r = Wc @ (x[c:c + 3] - X0)
        p = c // 3
        V[p] += Wc.T @ Wc
        gp[p] += Wc.T @ r
        cost += 0.5 * float(r @ r)
    for c, p0, sig in fp.wprior:
        r = (x[c] - p0) / sig
        cc = c - fp.n_point
        U[cc, cc] += 1.0 / sig ** 2
        gc[cc] += r / sig
        cost += 0.5 * float(r @ r)
    return cost


def numpy_linearisation(fp):
    """x -> FloorSystem, the blocks formed by numpy from ImageModel.residuals per image, in its
    numpy path (factors.compiled_model.ENABLED off while it runs)."""
    n3, nc = fp.n_point // 3, fp.n - fp.n_point

    def linearise(x):
        enabled, compiled_model.ENABLED = compiled_model.ENABLED, False
        try:
            return _numpy_system(x)
        finally:
            compiled_model.ENABLED = enabled

    def _numpy_system(x):
        V, gp, U, gc = np.zeros((n3, 3, 3)), np.zeros((n3, 3)), np.zeros((nc, nc)), np.zeros(nc)
        W = []
        cost = _priors(fp, x, V, gp, U, gc)
        for (b, _), (s, X), (pidx, cols) in zip(fp.batches, fp.states(x), fp.image_columns):
            r, J = b.model.residuals(s, b.ccd, b.C, b.L, X, need=b.need)
            w = 1.0 / b.sigma
            r = r * w[:, None]
            Jp = J[POINT] * w[:, None, None]
            Jc = np.concatenate([J[role] for role in b.variable_roles], axis=2) * w[:, None, None]
            V[pidx] += np.einsum("nai,naj->nij", Jp, Jp)
            gp[pidx] += np.einsum("nai,na->ni", Jp, r)
            W.append(np.einsum("nai,naj->nij", Jp, Jc))
            A = Jc.reshape(-1, Jc.shape[2])
            U[np.ix_(cols, cols)] += A.T @ A
            gc[cols] += A.T @ r.ravel()
            cost += 0.5 * float(np.sum(r * r))
        return FloorSystem(fp, cost, V, gp, W, U, gc)

    return linearise


def _kernel():
    import numba

    @numba.njit(cache=True)
    def point_rows(Xp, pidx, XS, R, xyc, f, w, Om, G, Ji, V, gp, W, U, gc):
        """For each observation i of one image (point pidx[i], whitening w[i]): u = R'(X - X_S),
        xy = -f u_xy / u_z, P = d xy / d u; the whitened residual r = (xy - xy_c) w,
        J_X = P R' w, J_c = (P (u x Om - G) - Ji) w (Om, G: camera-frame rates and position
        derivatives in the image's variable columns); V[p] += J_X'J_X, gp[p] += J_X'r,
        W[i] = J_X'J_c, U += J_c'J_c, gc += J_c'r. Returns the cost 0.5 |r|^2 of the image."""
        q = Om.shape[2]
        D = np.empty(3)
        u = np.empty(3)
        JX = np.empty((2, 3))
        Jc = np.empty((2, q))
        r = np.empty(2)
        cost = 0.0
        for i in range(pidx.size):
            p = pidx[i]
            for a in range(3):
                D[a] = Xp[p, a] - XS[i, a]
            for a in range(3):
                u[a] = R[i, 0, a] * D[0] + R[i, 1, a] * D[1] + R[i, 2, a] * D[2]
            inv = 1.0 / u[2]
            wi = w[i]
            r[0] = (-f * u[0] * inv - xyc[i, 0]) * wi
            r[1] = (-f * u[1] * inv - xyc[i, 1]) * wi
            cost += 0.5 * (r[0] * r[0] + r[1] * r[1])
            p00, p02 = -f * inv * wi, f * u[0] * inv * inv * wi
            p11, p12 = -f * inv * wi, f * u[1] * inv * inv * wi
            for c in range(3):
                JX[0, c] = p00 * R[i, c, 0] + p02 * R[i, c, 2]
                JX[1, c] = p11 * R[i, c, 1] + p12 * R[i, c, 2]
            for k in range(q):
                d0 = u[1] * Om[i, 2, k] - u[2] * Om[i, 1, k] - G[i, 0, k]
                d1 = u[2] * Om[i, 0, k] - u[0] * Om[i, 2, k] - G[i, 1, k]
                d2 = u[0] * Om[i, 1, k] - u[1] * Om[i, 0, k] - G[i, 2, k]
                Jc[0, k] = p00 * d0 + p02 * d2 - Ji[i, 0, k] * wi
                Jc[1, k] = p11 * d1 + p12 * d2 - Ji[i, 1, k] * wi
            for a in range(3):
                gp[p, a] += JX[0, a] * r[0] + JX[1, a] * r[1]
                for c in range(3):
                    V[p, a, c] += JX[0, a] * JX[0, c] + JX[1, a] * JX[1, c]
                for k in range(q):
                    W[i, a, k] = JX[0, a] * Jc[0, k] + JX[1, a] * Jc[1, k]
            for k in range(q):
                gc[k] += Jc[0, k] * r[0] + Jc[1, k] * r[1]
                for m in range(q):
                    U[k, m] += Jc[0, k] * Jc[0, m] + Jc[1, k] * Jc[1, m]
        return cost

    return point_rows


def _image_level(b, s):
    """The image-level half of ImageModel.residuals for the observations of batch b at state s:
    X_S (N, 3), R (N, 3, 3), (x_c, y_c) (N, 2), and in the variable columns of b (the order of
    b.variable_roles) the camera-frame rates Om = omega ds/dp, G = R' dX_S/ds ds/dp (N, 3, q)
    (du/dp = u x Om - G, factors.sensor_model) and the interior Jacobian (N, 2, q)."""
    ext = b.model.platform.exterior(s, b.model.tau(b.L), need=b.need)
    x_c, y_c, J_int = b.model.interior.correct(s, b.ccd, b.C)
    N = b.C.size
    Rt = np.swapaxes(ext.R, 1, 2)
    Om, G, Ji = [], [], []
    for role in b.variable_roles:
        idx = b.need[role]
        entry = ext.jac.get(role)
        if entry is None:
            Om.append(np.zeros((N, 3, idx.size)))
            G.append(np.zeros((N, 3, idx.size)))
        elif not isinstance(entry, Rates):
            raise NotImplementedError("a platform without camera-frame rates in the compiled floor")
        else:
            ds = entry.ds_dp
            Om.append(entry.omega if ds is None else entry.omega @ ds)
            dX = np.zeros((N, 3, Om[-1].shape[2])) if entry.dXS is None else Rt @ entry.dXS
            G.append(dX if ds is None or entry.dXS is None else dX @ ds)
        Ji.append(J_int[role][:, :, idx] if role in J_int else np.zeros((N, 2, idx.size)))
    cat = [np.ascontiguousarray(np.concatenate(a, axis=2)) for a in (Om, G, Ji)]
    return (np.ascontiguousarray(ext.XS), np.ascontiguousarray(ext.R), np.stack([x_c, y_c], -1)) + tuple(cat)


def compiled_linearisation(fp):
    """x -> FloorSystem, the point-level half and the blocks from the numba kernel (compiled
    here, before any timing: a first call on the start values)."""
    kernel = _kernel()
    n3, nc = fp.n_point // 3, fp.n - fp.n_point
    f_w = [(b.model.interior.focal_length, 1.0 / b.sigma) for b, _ in fp.batches]

    def linearise(x):
        V, gp, U, gc = np.zeros((n3, 3, 3)), np.zeros((n3, 3)), np.zeros((nc, nc)), np.zeros(nc)
        W = []
        cost = _priors(fp, x, V, gp, U, gc)
        Xp = x[:fp.n_point].reshape(n3, 3)
        for (b, _), (s, _), (pidx, cols), (f, w) in zip(fp.batches, fp.states(x), fp.image_columns, f_w):
            XS, R, xyc, Om, G, Ji = _image_level(b, s)
            Wb = np.empty((pidx.size, 3, cols.size))
            Ub, gb = np.zeros((cols.size, cols.size)), np.zeros(cols.size)
            cost += kernel(Xp, pidx, XS, R, xyc, f, w, Om, G, Ji, V, gp, Wb, Ub, gb)
            U[np.ix_(cols, cols)] += Ub
            gc[cols] += gb
            W.append(Wb)
        return FloorSystem(fp, cost, V, gp, W, U, gc)

    linearise(fp.x0)
    return linearise


def linearisation_difference(fp, first, second, x):
    """The largest difference between two linearisations at x, relative to the largest entry of
    each block (cost, V, g_p, W, U, g_c): the compiled floor against the numpy floor."""
    a, b = first(x), second(x)
    pairs = [(a.cost, b.cost), (a.V, b.V), (a.gp, b.gp), (a.U, b.U), (a.gc, b.gc)] + list(zip(a.W, b.W))
    return max(float(np.max(np.abs(np.subtract(p, q))) / max(np.max(np.abs(p)), 1e-300)) for p, q in pairs)


def gauss_newton(fp, linearise, tolerance, max_iter=50):
    """Schur Gauss-Newton from fp.x0 with the stopping rule of the module docstring, then the
    covariance of the non-point parameters from the linearisation at the solution (as pbcal's
    total: solve + that covariance) -> dict(seconds, cost, iterations, converged, x,
    covariance). A step that increases the cost by more than `tolerance` times it stops it,
    not converged; a smaller increase (rounding at the minimum) meets the rule at the
    values before the step."""
    t = time.perf_counter()
    x = fp.x0.copy()
    system = linearise(x)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        x_new = x + system.step()
        new = linearise(x_new)
        decrease = system.cost - new.cost
        tol = tolerance * system.cost
        if decrease < -tol:                  # the step increased the cost beyond the rule: not converged
            break
        if decrease >= 0:                    # an increase within the rule (rounding at the minimum) keeps x
            x, system = x_new, new
        if decrease <= tol:
            converged = True
            break
    cov = system.covariance()
    return dict(seconds=time.perf_counter() - t, cost=system.cost, iterations=it, converged=converged, x=x,
                covariance=cov)
