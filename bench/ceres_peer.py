"""The pyceres peer of bench/strip.py: one cost function per ground point (its 2k residuals;
parameter blocks: the point and the image/camera blocks its observations touch), on the
flat problem of bench/strip.py (strip.FlatProblem), SPARSE_SCHUR, Levenberg-Marquardt trust
region, 1 thread.

The image-level half of ImageModel.residuals (exterior at every line, interior correction of
every column, and their derivatives in the variable columns) runs vectorised per image
whenever that image's parameters change (one per evaluation pass). Each cost function does
the point-level half, collinearity plus chain rule, on its rows:
- `compiled=True` (the fair peer, what a skilled user would write): one numba-compiled
  kernel per (point, image) (`point_rows`: u = R'(X - X_S), xy = -f u_xy / u_z, the 2x3
  projection derivative P, d xy/d X = P R', d xy/d p = P (dR/dp' (X - X_S) - R' dX_S/dp)
  - d xy_c/d p);
- `compiled=False`: the same with the numpy functions of factors.collinearity (project,
  through_rotation) per call.
numba and pyceres are benchmark-only dependencies (`pip install -e '.[bench]'`).
"""

import time

import numpy as np

from pbcal.factors.interior import CCD


def _kernel():
    import numba

    @numba.njit(cache=True)
    def point_rows(X, idx, XS, R, xyc, f, w, dXS, dR, Jint, res, JX, Jc):
        """Whitened residuals (2 per row), d/dX (2, 3) and d/dp (2, q) of rows `idx`."""
        q = dXS.shape[2]
        D = np.empty(3)
        u = np.empty(3)
        du = np.empty(3)
        for t in range(idx.size):
            i = idx[t]
            for a in range(3):
                D[a] = X[a] - XS[i, a]
            for a in range(3):
                u[a] = R[i, 0, a] * D[0] + R[i, 1, a] * D[1] + R[i, 2, a] * D[2]
            inv = 1.0 / u[2]
            wi = w[i]
            res[2 * t] = (-f * u[0] * inv - xyc[i, 0]) * wi
            res[2 * t + 1] = (-f * u[1] * inv - xyc[i, 1]) * wi
            p00, p02 = -f * inv, f * u[0] * inv * inv
            p11, p12 = -f * inv, f * u[1] * inv * inv
            for c in range(3):                      # J_X = P R'
                JX[2 * t, c] = (p00 * R[i, c, 0] + p02 * R[i, c, 2]) * wi
                JX[2 * t + 1, c] = (p11 * R[i, c, 1] + p12 * R[i, c, 2]) * wi
            for k in range(q):
                for a in range(3):
                    s = 0.0
                    for j in range(3):
                        s += dR[i, j, a, k] * D[j] - R[i, j, a] * dXS[i, j, k]
                    du[a] = s
                Jc[2 * t, k] = (p00 * du[0] + p02 * du[2] - Jint[i, 0, k]) * wi
                Jc[2 * t + 1, k] = (p11 * du[1] + p12 * du[2] - Jint[i, 1, k]) * wi

    z = np.zeros                                 # compile once, outside the timed solve
    point_rows(np.array([0.0, 0.0, 1.0]), np.zeros(1, dtype=np.int64), z((1, 3)), np.eye(3)[None] + z((1, 3, 3)), z((1, 2)), 1.0,
               np.ones(1), z((1, 3, 1)), z((1, 3, 3, 1)), z((1, 2, 1)), z(2), z((2, 3)), z((2, 1)))
    return point_rows


def run_pyceres(fp, tolerance, max_iter=200, compiled=True):
    """Solve the flat problem with pyceres (module docstring), stopped by Ceres's
    function_tolerance alone (|cost change| <= tolerance * cost after a successful step: the
    common rule; parameter and gradient tolerances 0) -> dict(seconds, cost, steps, setup_s,
    converged (termination CONVERGENCE), termination (Ceres's message), x)."""
    import pyceres
    kernel = _kernel() if compiled else None
    blocks = {k: fp.x0[fp.offset[k]:fp.offset[k] + fp.dims[k]].copy() for k in fp.keys}
    rows_of = {}
    for bi, (b, pcols) in enumerate(fp.batches):
        for i, k in enumerate(b.point_keys):
            rows_of.setdefault(k, []).append((bi, i))

    from pbcal.factors.collinearity import project, through_rotation

    class ImageCache:
        """Image-level half of ImageModel.residuals for all observations of a batch (exterior
        at every line, interior correction of every column), recomputed when the image-level
        parameters change; a point's cost function then does the point-level half on its rows."""

        def __init__(self, b):
            self.b, self.key, self.data = b, None, None

        def get(self, par):
            b = self.b
            s, kb = {}, []
            for role, (block, key) in b.blocks.items():
                if key is None:
                    s[role] = block.values
                else:
                    v = np.asarray(par[key])
                    s[role] = block.full(v)
                    kb.append(v.tobytes())
            kb = b"".join(kb)
            if kb != self.key:
                if CCD in b.family_blocks:
                    s[CCD] = np.stack([bl.values for bl, _ in b.family_blocks[CCD]])
                ext = b.model.exterior(s, b.L)
                x_c, y_c, J_int = b.model.interior.correct(s, b.ccd, b.C)
                self.key, self.data = kb, (ext, np.stack([x_c, y_c], -1), J_int)
                if compiled:
                    self.flat = self._flat(ext, J_int)
            return self.data

        def _flat(self, ext, J_int):
            """The image-level derivatives in the batch's variable columns, stacked for the
            kernel: dX_S/dp (N, 3, q), dR/dp (N, 3, 3, q), d xy_c/dp (N, 2, q)."""
            b, N = self.b, self.b.C.size
            dXS, dR, Ji = [], [], []
            for role in b.variable_roles:
                idx = b.blocks[role][0].variable_index
                q = idx.size
                jx, jr = ext.jac.get(role, (None, None))
                dXS.append(np.zeros((N, 3, q)) if jx is None else jx[:, :, idx])
                dR.append(np.zeros((N, 3, 3, q)) if jr is None else jr[..., idx])
                Ji.append(J_int[role][:, :, idx] if role in J_int else np.zeros((N, 2, q)))
            cat = [np.ascontiguousarray(np.concatenate(a, axis=-1)) for a in (dXS, dR, Ji)]
            return (np.ascontiguousarray(ext.XS), np.ascontiguousarray(ext.R)) + tuple(cat)

    caches = [ImageCache(b) for b, _ in fp.batches]
    inv_sigma = [1.0 / b.sigma for b, _ in fp.batches]

    class PointCost(pyceres.CostFunction):
        """Residuals of one point's observations: ImageModel.residuals' point-level half on its
        rows (collinearity + chain rule), the image-level half from the batch's ImageCache."""

        def __init__(self, pkey, obs):
            super().__init__()
            self.groups = {}
            for bi, i in obs:
                self.groups.setdefault(bi, []).append(i)
            self.groups = {bi: np.asarray(ix) for bi, ix in self.groups.items()}
            self.keys = [pkey]
            for bi in self.groups:
                b = fp.batches[bi][0]
                for role in b.variable_roles:
                    k = b.blocks[role][1]
                    if k not in self.keys:
                        self.keys.append(k)
            self.n_res = 2 * len(obs)
            self.slices = []                      # per group: (batch, rows, [(key index, columns)])
            row = 0
            for bi, idx in self.groups.items():
                b = fp.batches[bi][0]
                cols, c0 = [], 0
                for role in b.variable_roles:
                    q = b.blocks[role][0].n_variables
                    cols.append((self.keys.index(b.blocks[role][1]), slice(c0, c0 + q)))
                    c0 += q
                self.slices.append((bi, idx, slice(row, row + 2 * idx.size), cols, c0))
                row += 2 * idx.size
            self.set_num_residuals(self.n_res)
            self.set_parameter_block_sizes([fp.dims[k] for k in self.keys])

        def Evaluate(self, parameters, residuals, jacobians):
            if kernel is not None:
                return self.evaluate_compiled(parameters, residuals, jacobians)
            par = dict(zip(self.keys, parameters))
            X = np.asarray(par[self.keys[0]])
            row = 0
            jac = None
            if jacobians is not None:
                jac = {k: np.zeros((self.n_res, fp.dims[k])) for k in self.keys}
            for bi, idx in self.groups.items():
                b = fp.batches[bi][0]
                ext, xy_c, J_int = caches[bi].get(par)
                n = idx.size
                xy, J_X, P, D, u = project(np.broadcast_to(X, (n, 3)), ext.XS[idx], ext.R[idx],
                                           b.model.interior.focal_length)
                w = 1.0 / b.sigma[idx]
                residuals[row:row + 2 * n] = ((xy - xy_c[idx]) * w[:, None]).ravel()
                if jac is not None:
                    jac[self.keys[0]][row:row + 2 * n] = (J_X * w[:, None, None]).reshape(2 * n, 3)
                    for role in b.variable_roles:
                        block, key = b.blocks[role]
                        Jr = 0.0
                        if role in ext.jac:
                            dXS, dR = ext.jac[role]
                            if dXS is not None:
                                Jr = Jr - J_X @ dXS[idx]
                            if dR is not None:
                                Jr = Jr + through_rotation(P, D, dR[idx])
                        if role in J_int:
                            Jr = Jr - J_int[role][idx]
                        jac[key][row:row + 2 * n] += (Jr[:, :, block.variable_index] * w[:, None, None]).reshape(2 * n, -1)
                row += 2 * n
            if jacobians is not None:
                for j, k in enumerate(self.keys):
                    if jacobians[j] is not None:
                        jacobians[j][:] = jac[k].ravel()
            return True

        def evaluate_compiled(self, parameters, residuals, jacobians):
            par = dict(zip(self.keys, parameters))
            X = np.asarray(parameters[0])
            res = np.empty(self.n_res)
            jac = [np.zeros((self.n_res, fp.dims[k])) for k in self.keys] if jacobians is not None else None
            for bi, idx, rows, cols, q in self.slices:
                b = fp.batches[bi][0]
                _, xyc, _ = caches[bi].get(par)
                XS, R, dXS, dR, Jint = caches[bi].flat
                JX, Jc = np.empty((2 * idx.size, 3)), np.empty((2 * idx.size, q))
                kernel(X, idx, XS, R, xyc, b.model.interior.focal_length, inv_sigma[bi], dXS, dR, Jint,
                       res[rows], JX, Jc)
                if jac is not None:
                    jac[0][rows] = JX
                    for j, c in cols:
                        jac[j][rows] += Jc[:, c]
            residuals[:] = res
            if jacobians is not None:
                for j in range(len(self.keys)):
                    if jacobians[j] is not None:
                        jacobians[j][:] = jac[j].ravel()
            return True

    class PriorCost(pyceres.CostFunction):
        def __init__(self, W, p0, dim):
            super().__init__()
            self.W, self.p0 = W, p0
            self.set_num_residuals(W.shape[0])
            self.set_parameter_block_sizes([dim])

        def Evaluate(self, parameters, residuals, jacobians):
            residuals[:] = self.W @ (np.asarray(parameters[0]) - self.p0)
            if jacobians is not None and jacobians[0] is not None:
                jacobians[0][:] = self.W.ravel()
            return True

    t = time.perf_counter()
    problem = pyceres.Problem()
    costs = []
    for k, obs in rows_of.items():
        c = PointCost(k, obs)
        costs.append(c)
        problem.add_residual_block(c, None, [blocks[kk] for kk in c.keys])
    key_at = {fp.offset[k]: k for k in fp.keys}
    for c, X0, W in fp.gcp:
        pc = PriorCost(W, X0, 3)
        costs.append(pc)
        problem.add_residual_block(pc, None, [blocks[key_at[c]]])
    for cidx, p0, sig in fp.wprior:
        k = max(o for o in key_at if o <= cidx[0])
        kk = key_at[k]
        W = np.zeros((cidx.size, fp.dims[kk]))
        W[np.arange(cidx.size), cidx - k] = 1.0 / sig
        full0 = np.zeros(fp.dims[kk])
        full0[cidx - k] = p0
        pc = PriorCost(W, full0, fp.dims[kk])
        costs.append(pc)
        problem.add_residual_block(pc, None, [blocks[kk]])
    opts = pyceres.SolverOptions()
    opts.linear_solver_type = pyceres.LinearSolverType.SPARSE_SCHUR
    opts.trust_region_strategy_type = pyceres.TrustRegionStrategyType.LEVENBERG_MARQUARDT
    opts.max_num_iterations = max_iter
    opts.function_tolerance = tolerance
    opts.parameter_tolerance = 0.0
    opts.gradient_tolerance = 0.0
    opts.num_threads = 1
    opts.minimizer_progress_to_stdout = False
    summary = pyceres.SolverSummary()
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    pyceres.solve(opts, problem, summary)
    t_solve = time.perf_counter() - t
    x = np.empty(fp.n)
    for k in fp.keys:
        x[fp.offset[k]:fp.offset[k] + fp.dims[k]] = blocks[k]
    return dict(seconds=t_solve, cost=float(summary.final_cost), setup_s=t_build,
                steps=int(summary.num_successful_steps + summary.num_unsuccessful_steps),
                converged=summary.termination_type == pyceres.TerminationType.CONVERGENCE,
                termination=summary.message, x=x)
