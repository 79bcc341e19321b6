"""Strip triangulation benchmark: pbcal's LM loop vs a numpy and a compiled Schur "floor",
scipy and pyceres, all to the same stopping rule.

Problem: the simulated PRISM triplet (scenarios.triplet) with 3 views and 10 images along one
pass (nadir scenes 0-3, forward 0-2, backward 1-3, scenes 50 % apart), 10,000 tie points,
~45,000 observations, the rich GCP set, one shared orbit arc, attitude weighted, interior
x0, y0, df, K1 free per camera. Every solver uses the same vectorised model code
(ImageModel over the observations of an image, the batches that pbcal's factors read,
differentiated only in the variable columns, `need`) and starts from the same initial values.
Every solver stops by the same rule, `--tolerance` (the JSON's `tolerance`, default the solve
step's relative_tol): after an accepted step that decreased the cost 0.5 |r|^2 by at most
tolerance times the cost before it (pbcal's relative_tol with absolute_tol 1e-14, scipy's ftol
with xtol and gtol disabled, Ceres's function_tolerance with the parameter and gradient
tolerances 0). Each reports whether it converged, and its solution is compared with pbcal's.
- pbcal: build_strip + the project's LM loop (graphs.adjustment.optimizer, vectorised error, the
  structured system of graphs.adjustment.schur: normal equations from the vectorised Jacobians, points
  eliminated first as 3x3 blocks, Cholesky of the reduced system), then the covariance of all
  non-point blocks (the inverse of the reduced system); `--per-factor` also runs it with
  GTSAM's linearisation of one CustomFactor per observation (the phase table of both);
- floor (`floor_s`) and compiled floor (`compiled_floor_s`), bench/floors.py: Schur-complement
  Gauss-Newton with dense 3x3 point blocks and dense per-observation W blocks, no sparse
  matrix; the numpy floor evaluates ImageModel.residuals per image (its numpy path), the compiled floor the
  image-level half in numpy and the point-level half with the normal equations in one
  numba-compiled loop; evaluation and the covariance of the non-point parameters included;
- scipy: optimize.least_squares, method 'trf', sparse Jacobian (tr_solver 'lsmr' to 1e-12),
  x_scale 'jac' (`scipy_converged`: stopped by ftol, not by max_nfev);
- pyceres (bench/ceres_peer.py): one cost function per ground point, SPARSE_SCHUR, LM, 1
  thread: it measures Ceres driving Python cost callbacks, one per point and evaluation; the
  point-level half of the model (collinearity + chain rule) compiled with numba
  (`pyceres_s`) and, as a second row, in numpy per call (`pyceres_python_s`).
Prints time per phase, ratios, the agreement of the solutions and peak RSS; `--json FILE`
writes the figures; `--table` prints the shared-orbit vs per-image checkpoint table (6
images, 3000 tie points).

    python bench/strip.py [--json FILE] [--tolerance T] [--table] [--skip-pyceres] [--per-factor]
"""

import pbcal  # noqa: F401  (before numpy: one BLAS thread, pbcal/__init__.py)

import argparse
import json
import resource
import sys
import time

import numpy as np
import scipy.sparse as sp

from pbcal.factors import compiled_model
from pbcal.factors.interior import CCD
from pbcal.factors.sensor_model import POINT
from pbcal.graphs.adjustment.optimizer import LMParams, levenberg_marquardt
from pbcal.graphs.builders.strip import build_strip, solve_strip, triplet_job
from pbcal.scenarios.triplet import simulate_triplet_strip

from ceres_peer import run_pyceres
from floors import compiled_linearisation, gauss_newton, linearisation_difference, numpy_linearisation

BENCH_SCENES = {"nadir": 4, "forward": [0, 1, 2], "backward": [1, 2, 3]}


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --------------------------------------------------------------------------- flat problem
class FlatProblem:
    """The strip's least-squares problem on one parameter vector x (all variables of the graph,
    points first), whitened residuals and a sparse Jacobian from the batches' vectorised code,
    plus the prior rows (GCP survey priors with their full covariance, weighted parameters)."""

    def __init__(self, pb):
        self.pb = pb
        self.keys = list(pb.point_keys.values()) + list(pb.nonpoint_keys)
        v = pb.values
        self.dims = {k: (3 if k in set(pb.point_keys.values()) else v.atVector(k).size) for k in self.keys}
        self.offset, o = {}, 0
        for k in self.keys:
            self.offset[k] = o
            o += self.dims[k]
        self.n = o
        self.n_point = 3 * len(pb.point_keys)
        self.x0 = self.vector(v)
        self.batches = []
        for _, b, _ in pb.batches:
            if any(k is not None for _, k in b.family_blocks.get(CCD, [])):
                raise NotImplementedError("free CCD blocks in the flat benchmark problem")
            if np.any(b.band > 0) or b.knot_blocks:
                raise NotImplementedError("further bands or jitter knots in the flat benchmark problem")
            pcols = np.array([self.offset[int(k)] for k in b.point_keys])
            if np.unique(pcols).size != pcols.size:
                raise NotImplementedError("a point observed twice in one image in the flat benchmark problem")
            self.batches.append((b, pcols))
        self._structure()
        self._priors()
        self.m = sum(2 * b.C.size for b, _ in self.batches) + self.prior_rows

    def vector(self, values):
        """The parameter vector x (n,) of gtsam.Values `values` (the graph's variables)."""
        point = set(self.pb.point_keys.values())
        x = np.empty(self.n)
        for k in self.keys:
            x[self.offset[k]:self.offset[k] + self.dims[k]] = values.atPoint3(k) if k in point else values.atVector(k)
        return x

    def _structure(self):
        """For the floors (bench/floors.py): per image, the point index of each observation and the
        non-point columns (counted from the first non-point column) of its variable blocks, in
        the order of b.variable_roles; every pair of images (a <= b) that sees common points,
        with the rows of those points in each."""
        self.image_columns = []
        for b, pcols in self.batches:
            cols = [self.offset[b.blocks[role][1]] - self.n_point + np.arange(self.dims[b.blocks[role][1]])
                    for role in b.variable_roles]
            self.image_columns.append((pcols // 3, np.concatenate(cols).astype(np.int64)))
        self.image_pairs = []
        for a, (pa, _) in enumerate(self.image_columns):
            for b in range(a, len(self.image_columns)):
                _, ia, ib = np.intersect1d(pa, self.image_columns[b][0], assume_unique=True, return_indices=True)
                if ia.size:
                    self.image_pairs.append((a, b, ia, ib))

    def _priors(self):
        """Prior rows: W (x_k - prior) for GCPs (W'W = cov^-1) and (x_w - prior_w) / sigma."""
        pb = self.pb
        job = pb.adjustment
        gidx = {p: i for i, p in enumerate(job.ground.ids)}
        self.gcp = []
        R = pb.local.rotation
        for p in job.gcp_ids:
            if p not in pb.point_keys:
                continue
            i = gidx[p]
            cov = R @ np.diag(job.ground.sigma[i] ** 2) @ R.T
            W = np.linalg.cholesky(np.linalg.inv(cov)).T
            self.gcp.append((self.offset[pb.point_keys[p]], job.ground.X[i], W))
        self.wprior = []
        for k, block in pb.variables.blocks.items():
            w = block.weighted_index
            if w.size:
                self.wprior.append((self.offset[k] + w, block.variable_vector()[w], block.sigmas[block.variable_index][w]))
        self.prior_rows = 3 * len(self.gcp) + sum(c.size for c, _, _ in self.wprior)

    def states(self, x):
        out = []
        for b, pcols in self.batches:
            s = {}
            for role, (block, key) in b.blocks.items():
                s[role] = block.values if key is None else block.full(x[self.offset[key]:self.offset[key] + self.dims[key]])
            if CCD in b.family_blocks:
                s[CCD] = np.stack([bl.values for bl, _ in b.family_blocks[CCD]])
            X = x[pcols[:, None] + np.arange(3)]
            out.append((s, X))
        return out

    def evaluate(self, x, jacobian=True):
        """Whitened residuals (m,) and (optionally) the sparse Jacobian (m, n) at x."""
        res, rows, cols, vals = [], [], [], []
        r0 = 0
        for (b, pcols), (s, X) in zip(self.batches, self.states(x)):
            r, J = b.model.residuals(s, b.ccd, b.C, b.L, X, need=b.need)   # the variable columns only
            w = 1.0 / b.sigma
            res.append((r * w[:, None]).ravel())
            N = b.C.size
            if jacobian:
                rr = r0 + np.arange(2 * N).reshape(N, 2)
                blocks = [(J[POINT], pcols)]
                for role in b.variable_roles:
                    block, key = b.blocks[role]
                    blocks.append((J[role], np.full(N, self.offset[key])))
                for Jb, c0 in blocks:
                    nb = Jb.shape[2]
                    rows.append(np.broadcast_to(rr[:, :, None], (N, 2, nb)).ravel())
                    cols.append(np.broadcast_to((c0[:, None] + np.arange(nb))[:, None, :], (N, 2, nb)).ravel())
                    vals.append((Jb * w[:, None, None]).ravel())
            r0 += 2 * N
        for c, X0, W in self.gcp:
            res.append(W @ (x[c:c + 3] - X0))
            if jacobian:
                rows.append(np.repeat(r0 + np.arange(3), 3))
                cols.append(np.tile(c + np.arange(3), 3))
                vals.append(W.ravel())
            r0 += 3
        for c, p0, sig in self.wprior:
            res.append((x[c] - p0) / sig)
            if jacobian:
                rows.append(r0 + np.arange(c.size))
                cols.append(c)
                vals.append(1.0 / sig)
            r0 += c.size
        r = np.concatenate(res)
        if not jacobian:
            return r, None
        J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, self.n))
        return r, J

    def cost(self, x):
        r, _ = self.evaluate(x, jacobian=False)
        return 0.5 * float(r @ r)


# --------------------------------------------------------------------------- peers
def run_scipy(fp, tolerance, max_nfev=1000):
    """scipy's least_squares (trf, lsmr, sparse Jacobian, x_scale 'jac') stopped by its ftol
    alone (dF < ftol F: the common rule; xtol and gtol disabled), lsmr to atol = btol = 1e-12
    (with lsmr's default 1e-6 the inexact steps decrease the cost so little that the rule
    stops it early: 49 evaluations, 1.5 mm from the solution at 300 points) -> dict(seconds,
    cost, evaluations, converged (status 2: ftol; 0 is max_nfev), status, x)."""
    from scipy.optimize import least_squares
    cache = {}

    def fun(x):
        r, J = fp.evaluate(x)
        cache["x"], cache["J"] = x.copy(), J
        return r

    def jac(x):
        if "x" in cache and np.array_equal(cache["x"], x):
            return cache["J"]
        return fp.evaluate(x)[1]

    t = time.perf_counter()
    sol = least_squares(fun, fp.x0.copy(), jac=jac, method="trf", tr_solver="lsmr", x_scale="jac",
                        ftol=tolerance, xtol=None, gtol=None, max_nfev=max_nfev,
                        tr_options=dict(atol=1e-12, btol=1e-12))
    return dict(seconds=time.perf_counter() - t, cost=float(sol.cost), evaluations=int(sol.nfev),
                converged=bool(sol.status == 2), status=int(sol.status), x=sol.x)


# --------------------------------------------------------------------------- pbcal
def run_pbcal(pb, lm, per_factor=False):
    """pbcal's LM loop as the solve step runs it (the structured system, schur.PointSchur:
    points eliminated first), or with GTSAM's linearisation of the CustomFactor per
    observation and GTSAM's elimination (`per_factor`), then the covariance of the non-point
    blocks. The compiled model's kernels are loaded before the timing (compiled_model.prepare:
    the numba import and cache load, once per process), as the compiled floor's are."""
    fast = {} if per_factor else dict(linearize=pb.linearize, diagonal=pb.hessian_diagonal,
                                      system=pb.schur.linearize if pb.schur else None)
    compiled_model.prepare()
    t = time.perf_counter()
    res = levenberg_marquardt(pb.graph if per_factor else None, pb.values, pb.ordering, lm, error=pb.error, **fast)
    t_solve = time.perf_counter() - t
    t = time.perf_counter()
    cov = res.system.covariance(pb.nonpoint_keys)
    t_cov = time.perf_counter() - t
    return res, cov, t_solve, t_cov


def agreement(fp, solutions, cov, covariances):
    """Per solver, its solution against pbcal's: the largest point difference [m] and the
    largest non-point difference in pbcal's standard deviations (cov: pbcal's non-point
    covariance, in the order of fp.x0's non-point part) and, for the solvers in
    `covariances`, the largest difference of their non-point covariance from pbcal's,
    |dC_ij| / (sd_i sd_j) (unit-free: a correlation-scale difference)."""
    x_ref = solutions["pbcal"][0]
    sd = np.sqrt(np.diag(cov))
    out = {}
    for field, (x, converged) in solutions.items():
        if field == "pbcal":
            continue
        d = x - x_ref
        out[field] = dict(points_m=float(np.max(np.abs(d[:fp.n_point]))),
                          nonpoint_sd=float(np.max(np.abs(d[fp.n_point:]) / sd)), converged=bool(converged))
        if field in covariances:
            out[field]["covariance"] = float(np.max(np.abs(covariances[field] - cov) / np.outer(sd, sd)))
    return out


def iteration_phases(iterations):
    """Per LM iteration: linearise (the linear system at the accepted values), eliminate (the
    damped solves and retractions), evaluate (the error of the tried steps: the model with its
    Jacobians, cached for the next linearisation) and the rest of the iteration's wall time."""
    out, last = [], 0.0
    for i in iterations:
        total = i.seconds - last
        last = i.seconds
        out.append(dict(linearize_s=i.linearize_s, solve_s=i.solve_s, error_s=i.error_s,
                        rest_s=total - i.linearize_s - i.solve_s - i.error_s))
    return out


def table(n_points=3000, seed=0):
    strip = simulate_triplet_strip(seed=seed, n_points=n_points)
    print(f"\nShared orbit vs per-image trajectories: {len(strip.images)} images, {n_points} tie points, "
          f"{len(strip.check_ids)} checkpoints (multi-image intersection, local ENU, m; single-image at own height)")
    print(f"{'GCP set':8s} {'trajectories':22s} {'RMSE E':>7s} {'N':>6s} {'U':>6s} {'3D':>6s}  {'mean E':>7s} {'N':>6s} "
          f"{'U':>6s}  {'1-img E':>7s} {'N':>6s}  {'s0^2':>5s}")
    rows = []
    for g in ("rich", "poor", "none"):
        for label, kw in (("shared arc", dict(trajectories="shared")),
                          ("per-image OA-J2", dict(trajectories="per-image")),
                          ("per-image OA-J2 loose", dict(trajectories="per-image", orbit_sigma_scale=25.0))):
            res = solve_strip(build_strip(triplet_job(strip, g, **kw)))
            c = res.checkpoints
            e1 = np.concatenate([ci.error_enu for ci in c.per_image.values()])
            r1 = np.sqrt(np.mean(e1 ** 2, axis=0))
            m = c.error_enu.mean(axis=0)
            print(f"{g:8s} {label:22s} {c.rmse_enu[0]:7.2f} {c.rmse_enu[1]:6.2f} {c.rmse_enu[2]:6.2f} {c.rmse_3d:6.2f}  "
                  f"{m[0]:7.2f} {m[1]:6.2f} {m[2]:6.2f}  {r1[0]:7.2f} {r1[1]:6.2f}  {res.sigma0_sq:5.3f}")
            rows.append(dict(gcp=g, trajectories=label, rmse_enu=c.rmse_enu.tolist(), rmse_3d=c.rmse_3d,
                             single_image_rmse_en=r1[:2].tolist()))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--table", action="store_true", help="also print the shared-orbit vs per-image table")
    ap.add_argument("--skip-pyceres", action="store_true")
    ap.add_argument("--n-points", type=int, default=10000)
    ap.add_argument("--tolerance", type=float, default=LMParams.relative_tol,
                    help="the common stopping rule: stop after a step that decreases the cost by at most this "
                         "fraction of it (default: the solve step's relative_tol)")
    ap.add_argument("--per-factor", action="store_true",
                    help="also run pbcal's LM with the per-observation CustomFactor linearisation")
    a = ap.parse_args(argv)
    out = {}
    t = time.perf_counter()
    strip = simulate_triplet_strip(seed=0, n_points=a.n_points, spacing=0.5, scenes_of_view=BENCH_SCENES)
    print(f"simulation: {time.perf_counter() - t:.2f} s ({len(strip.images)} images)")
    t = time.perf_counter()
    pb = build_strip(triplet_job(strip, "rich", "shared", interior="free"))
    t_build = time.perf_counter() - t
    dims = sum(pb.values.atVector(k).size for k in pb.nonpoint_keys) + 3 * len(pb.point_keys)
    out.update(n_obs=pb.n_rows // 2, n_unknowns=int(dims), n_points=len(pb.point_keys), n_images=len(strip.images),
               n_nonpoint_unknowns=int(dims - 3 * len(pb.point_keys)))
    print(f"problem: {out['n_obs']} observations, {dims} unknowns ({out['n_points']} points, "
          f"{out['n_nonpoint_unknowns']} non-point)")
    print(f"pbcal build: {t_build:.3f} s")
    lm = LMParams(relative_tol=a.tolerance, qr=False)
    out["tolerance"] = a.tolerance
    res, cov, t_solve, t_cov = run_pbcal(pb, lm)
    phases = iteration_phases(res.iterations)
    print("  iteration  linearise  eliminate  evaluate    rest   (s; eliminate includes the retraction)")
    for it, p in zip(res.iterations, phases):
        print(f"  {it.iteration:9d}  {p['linearize_s']:9.3f}  {p['solve_s']:9.3f}  {p['error_s']:8.3f}  {p['rest_s']:6.3f}"
              f"   inner {it.inner}, error {it.error:.6f}")
    print(f"pbcal LM: {t_solve:.3f} s ({len(res.iterations)} iterations, final cost {res.error:.6f}); "
          f"covariance of {cov.shape[0]} non-point parameters: {t_cov:.3f} s")
    out.update(pbcal_build_s=t_build, pbcal_solve_s=t_solve, pbcal_marginals_s=t_cov,
               pbcal_total_s=t_solve + t_cov, pbcal_cost=res.error, pbcal_iterations=len(res.iterations),
               pbcal_converged=res.converged,
               pbcal_phases=phases)
    if a.per_factor:
        res0, cov0, t0_solve, t0_cov = run_pbcal(pb, lm, per_factor=True)
        for it in res0.iterations:
            print(f"  per-factor iteration {it.iteration}: linearize {it.linearize_s:.3f} s, solve {it.solve_s:.3f} s, "
                  f"error {it.error_s:.3f} s, inner {it.inner}, error {it.error:.6f}")
        print(f"pbcal LM, per-factor linearisation: {t0_solve:.3f} s ({len(res0.iterations)} iterations, final cost "
              f"{res0.error:.6f}); covariance: {t0_cov:.3f} s")
        out.update(per_factor_solve_s=t0_solve, per_factor_total_s=t0_solve + t0_cov,
                   per_factor_phases=[dict(linearize_s=i.linearize_s, solve_s=i.solve_s, error_s=i.error_s)
                                      for i in res0.iterations])
    fp = FlatProblem(pb)
    c0 = fp.cost(fp.x0)
    print(f"flat problem: cost at start {c0:.6f} (pbcal graph {pb.error(pb.values):.6f})")
    solutions = {"pbcal": (fp.vector(res.values), res.converged)}
    covariances = {}
    floors = dict(floor=numpy_linearisation(fp), compiled_floor=compiled_linearisation(fp))
    out["floor_linearisation_difference"] = linearisation_difference(fp, floors["floor"], floors["compiled_floor"],
                                                                     fp.x0)
    print(f"compiled vs numpy floor linearisation at the start: largest relative difference "
          f"{out['floor_linearisation_difference']:.1e}")
    for field, label in (("floor", "numpy floor (Schur Gauss-Newton)"),
                         ("compiled_floor", "compiled floor (numba point rows, Schur Gauss-Newton)")):
        f = gauss_newton(fp, floors[field], a.tolerance)
        print(f"{label}: {f['seconds']:.3f} s, {f['iterations']} iterations, final cost {f['cost']:.6f}, "
              f"converged {f['converged']}")
        out.update({f"{field}_s": f["seconds"], f"{field}_cost": f["cost"], f"{field}_iterations": f["iterations"],
                    f"{field}_converged": f["converged"]})
        solutions[field] = (f["x"], f["converged"])
        covariances[field] = f["covariance"]
    sc = run_scipy(fp, a.tolerance)
    print(f"scipy least_squares (trf, lsmr, sparse): {sc['seconds']:.3f} s, {sc['evaluations']} evaluations, "
          f"final cost {sc['cost']:.6f}, status {sc['status']}, converged {sc['converged']}")
    out.update(scipy_s=sc["seconds"], scipy_cost=sc["cost"], scipy_evaluations=sc["evaluations"],
               scipy_status=sc["status"], scipy_converged=sc["converged"])
    solutions["scipy"] = (sc["x"], sc["converged"])
    if not a.skip_pyceres:
        for label, compiled, field in (("numba-compiled point costs", True, "pyceres"),
                                       ("Python point costs", False, "pyceres_python")):
            pc = run_pyceres(fp, a.tolerance, compiled=compiled)
            print(f"pyceres (SPARSE_SCHUR, LM, {label}): {pc['seconds']:.3f} s (+ {pc['setup_s']:.3f} s problem setup), "
                  f"{pc['steps']} steps, final cost {pc['cost']:.6f}, converged {pc['converged']} ({pc['termination']})")
            out.update({f"{field}_s": pc["seconds"], f"{field}_cost": pc["cost"], f"{field}_setup_s": pc["setup_s"],
                        f"{field}_converged": pc["converged"]})
            solutions[field] = (pc["x"], pc["converged"])
    out["agreement"] = agreement(fp, solutions, cov, covariances)
    print("agreement with pbcal's solution (max over points [m]; max over non-point parameters in pbcal's "
          "standard deviations; non-point covariance, largest |dC_ij| / (sd_i sd_j)):")
    for field, d in out["agreement"].items():
        print(f"  {field:15s} points {d['points_m']:.2e} m, non-point {d['nonpoint_sd']:.2e} sd, "
              + (f"covariance {d['covariance']:.1e}, " if "covariance" in d else "") + f"converged {d['converged']}")
    total = out["pbcal_total_s"]
    print(f"ratios at tolerance {a.tolerance:g}: pbcal total / compiled floor = {total / out['compiled_floor_s']:.2f}, "
          f"numpy floor / pbcal total = {out['floor_s'] / total:.2f}, scipy / pbcal total = {sc['seconds'] / total:.2f}, "
          + (f"pyceres (numba) / pbcal total = {out['pyceres_s'] / total:.2f}, " if "pyceres_s" in out else "")
          + f"pbcal total (solve + covariance) = {total:.3f} s")
    out["peak_rss_mb"] = peak_rss_mb()
    print(f"peak RSS: {out['peak_rss_mb']:.0f} MB")
    if a.table:
        out["table"] = table()
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
