"""Reliability of an adjustment: redundancy numbers, blunder tests, data snooping,
internal and external reliability (Baarda 1968; Pope 1976; Foerstner 1987).

Whitened Gauss-Markov model at the solution: e = A dx - b, P = I (every factor of the
graph whitens its rows by its noise model). With Sigma = (A'A)^-1 the (unscaled)
covariance of all unknowns, the residual cofactor matrix is Q_vv = I - A Sigma A' and the
redundancy matrix R = Q_vv P = Q_vv. For a factor i with m_i rows, whitened Jacobian A_i
(m_i x n_i, on the factor's own variables only) and the joint marginal covariance Sigma_i of
those variables,

    M_i = I - A_i Sigma_i A_i'        (the factor's m_i x m_i block of Q_vv P)
    r_i = trace(M_i) = m_i - trace(A_i Sigma_i A_i')      (0 <= r_i <= m_i)

and sum_i r_i = rows - unknowns = the redundancy of the adjustment. Only the joint
marginals of each factor's variables are needed: they are read from the QR Bayes tree of
the solution's linearization (one query per ground point, with all non-point blocks, which
also serves the external reliability), never from a dense inverse. With the structured solver (adjustment.schur: every strip job)
the same blocks come from its batched joint covariances of each observation's point and own
non-point blocks (SchurSystem.observation_cofactors), with no query per point.

Tests per image observation (2 rows; whitened residual e_i, so v_i = -e_i):
- Baarda's w-test, sigma0 known (= 1): T_i = e_i' M_i^-1 e_i ~ chi2(2) under H0; per
  coordinate w_ij = e_ij / sqrt(M_i,jj) ~ N(0, 1).
- Pope's tau-test, sigma0 unknown: the internally studentised T_i / v'Pv ~ Beta(m/2, (r-m)/2)
  (exact); per coordinate tau_ij = e_ij / (s0 sqrt(M_i,jj)) with critical value
  c = sqrt(r) t / sqrt(r - 1 + t^2), t = t(r - 1; 1 - alpha/2).
- Data snooping: solve, test every observation, remove the one with the largest statistic
  (the larger |w|, or |tau|, of its two coordinates) if it exceeds the critical value of the
  one-dimensional test (|w| > 3.29 at alpha = 0.001), re-solve (the Adjustment without that
  measurement, re-assembled by the one assembler), repeat; a tie point left in one image is
  dropped with a note.

Internal reliability: the minimal detectable blunder (MDB) of coordinate j of observation
i at level alpha0 (one-dimensional test) and power beta0 is
    nabla_ij = delta0 sigma_ij / sqrt(M_i,jj),  delta0 = z(1 - alpha0/2) + z(beta0)
(4.13 for alpha0 = 0.001, beta0 = 0.8). External reliability: an undetected blunder nabla
(whitened: nabla / sigma) in observation i moves the unknowns by
    dx = Sigma[:, vars_i] A_i' (nabla / sigma) e_j
reported for the non-point parameters in units of their sigmas, the largest of them, the
ground point moved (metres of the object frame), and Baarda's scalar measure
delta0_bar = delta0 sqrt((1 - r_ij) / r_ij).
Robust kernels: a factor with a gtsam.noiseModel.Robust model linearizes to its reweighted
rows (sqrt(w) A, sqrt(w) e), so the numbers are those of the converged reweighted system.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import gtsam
import numpy as np
from scipy import stats

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment
from ..adjustment.schur import SchurSystem
from ..adjustment.variables import Solution
from ..adjustment.checkpoints import Checkpoints
from ..adjustment.covariance import joint_covariance
from ..adjustment.optimizer import key_dimensions
from ..adjustment.robust import kernel
from ..adjustment.assembler import robust_graph
from ..adjustment.checkpoints import evaluate_checkpoints
from ..adjustment.ground import ImageMeasurements, check_ground, rows_by_point
from ..adjustment.optimizer import LMParams, OptimizationError, levenberg_marquardt

from ..builders.calibration import CalibrationJob

if TYPE_CHECKING:
    from ..builders.orientation import OrientationJob


@dataclass
class FactorRedundancy:
    """Per factor of the graph: index, keys, rows, redundancy number r = trace(M), the
    factor's block M of Q_vv P, the whitened residual e (= - the linear factor's b), the
    whitened Jacobian A (columns in `keys` order) and the covariance column block
    Sigma[:, keys] restricted to the non-point variables (for the external reliability)."""

    index: int
    keys: list[int]
    dim: int
    r: float
    M: np.ndarray
    e: np.ndarray
    A: np.ndarray
    cross: np.ndarray | None = None        # Sigma[non-point vars, factor vars] (unscaled)
    point_rows: np.ndarray | None = None   # Sigma[observed point, factor vars] (unscaled)


def _point_of(keys: list[int], point_set: set[int]) -> int | None:
    pts = [k for k in keys if k in point_set]
    return pts[0] if pts else None


def factor_redundancies(solution: Solution) -> list[FactorRedundancy]:
    """FactorRedundancy for every factor of solution.graph (see module docstring)."""
    graph, values = solution.graph, solution.values
    bt = solution.linear.eliminateMultifrontal(solution.ordering, gtsam.EliminateQR)
    dims = key_dimensions(values)
    point_set = set(int(k) for k in solution.point_keys.values())
    nonpoint = [int(k) for k in solution.variables.keys]
    n_np = sum(dims[k] for k in nonpoint)
    groups: dict[int | None, list[int]] = {}
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        groups.setdefault(_point_of([int(k) for k in f.keys()], point_set), []).append(i)
    out = []
    for pkey, idx in groups.items():
        keys = nonpoint + ([pkey] if pkey is not None else [])
        extra = sorted({int(k) for i in idx for k in graph.at(i).keys()} - set(keys))
        keys = keys + extra                       # e.g. a point-to-point factor
        S = bt.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix() if keys else np.zeros((0, 0))
        offs, o = {}, 0
        for k in keys:
            offs[k] = np.arange(o, o + dims[k])
            o += dims[k]
        for i in idx:
            f = graph.at(i)
            jf = f.linearize(values)
            A, b = jf.jacobian()
            fk = [int(k) for k in jf.keys()]
            cols = np.concatenate([offs[k] for k in fk]) if fk else np.zeros(0, int)
            Si = S[np.ix_(cols, cols)]
            M = np.eye(A.shape[0]) - A @ Si @ A.T
            prow = S[offs[pkey]][:, cols] if pkey is not None else None
            out.append(FactorRedundancy(i, fk, A.shape[0], float(np.trace(M)), M, -b, A,
                                        S[:n_np][:, cols], prow))
    out.sort(key=lambda fr: fr.index)
    return out


def total_redundancy(solution: Solution) -> int:
    """Rows of all factors minus the unknowns (the adjustment's redundancy)."""
    rows = sum(solution.graph.at(i).dim() for i in range(solution.graph.size()) if solution.graph.at(i) is not None)
    return rows - sum(key_dimensions(solution.values).values())


def observation_factors(solution: Solution) -> list[tuple[str, int, int]]:
    """[(image name, measurement row, factor index)] of the image observations. The graph
    builders add each batch's factors consecutively, batches in order, before any prior;
    this is checked against the batches' point keys."""
    out, i = [], 0
    for name, batch, rows in solution.batches:
        for n, row in enumerate(rows):
            f = solution.graph.at(i)
            if f is None or f.dim() != 2 or batch.point_keys[n] not in [int(k) for k in f.keys()]:
                raise ValueError(f"factor {i} is not observation {n} of batch {name}: the graph does not "
                                 f"start with the batches' factors in order")
            out.append((name, int(row), i))
            i += 1
    return out


@dataclass
class ObservationTests:
    """Per image observation (arrays in observation_factors order): image name, measurement
    row, redundancy number r (of 2), per-coordinate redundancy (n, 2), whitened residual
    e (n, 2), w (n, 2) and tau (n, 2), the 2-D statistics T_w ~ chi2(2) and T_tau / v'Pv ~
    Beta(1, (r-2)/2) with their p-values, the critical values used, the priors' share of the
    redundancy (sum of the prior factors' redundancy numbers) and the minimal detectable
    blunder per coordinate at (alpha, power 0.8) [px]. Coordinates: column 0 is x (along
    track, the image line), column 1 is y (across track, the image column)."""

    images: list[str]
    rows: np.ndarray
    r: np.ndarray
    r_xy: np.ndarray
    e: np.ndarray
    w: np.ndarray
    tau: np.ndarray
    T: np.ndarray
    p_w: np.ndarray
    p_tau: np.ndarray
    redundancy: int
    vtpv: float
    alpha: float
    critical_T: float
    critical_w: float
    critical_tau: float
    prior_redundancy: float
    mdb_px: np.ndarray
    factors: list[FactorRedundancy] | None = None   # the FactorRedundancy of each observation (Bayes-tree path)

    def flagged(self, test: str = "w") -> np.ndarray:
        """Indices whose 2-D statistic exceeds its critical value (test "w": sigma0 known,
        "tau": sigma0 unknown)."""
        p = self.p_w if test == "w" else self.p_tau
        return np.flatnonzero(p < self.alpha)

    def largest(self, test: str = "w") -> tuple[np.ndarray, float]:
        """(max over the two coordinates of |w| (test "w") or |tau| ("tau") per observation,
        the critical value of that one-dimensional test at level alpha)."""
        if test not in ("w", "tau"):
            raise ValueError(f"test must be 'w' or 'tau', got {test!r}")
        z = self.w if test == "w" else self.tau
        return np.max(np.abs(z), axis=1), self.critical_w if test == "w" else self.critical_tau


FAMILYWISE = 0.05      # family-wise level of the largest normalised residual in `pbcal run`


def per_test_level(familywise: float, n_tests: int) -> float:
    """The level of each of n_tests tests whose largest statistic is tested at the family-wise
    level `familywise` (Sidak: 1 - (1 - familywise)^(1/n), exact for independent tests and
    conservative for correlated ones). With 13,000 residual coordinates and alpha0 = 0.001 per
    test about 13 good coordinates exceed 3.29; the critical value of the largest normalised
    residual of a Gauss-Markov model grows with the number of observations (Lehmann, "Improved
    critical values for extreme normalized and studentized residuals in Gauss-Markov models",
    J Geod 86, 2012), 4.62 for 13,000 at 0.05."""
    return float(-np.expm1(np.log1p(-familywise) / max(n_tests, 1)))


def largest_critical(tests: ObservationTests, test: str, familywise: float) -> float:
    """The critical value of the largest |w| (test "w") or |tau| ("tau") of all coordinates of
    `tests` at the family-wise level `familywise` (per_test_level)."""
    a = per_test_level(familywise, 2 * len(tests.rows))
    return float(stats.norm.isf(a / 2)) if test == "w" else tau_critical(tests.redundancy, a)


def tau_critical(redundancy: int, alpha: float) -> float:
    """Pope's critical value of the scalar tau statistic."""
    t = stats.t.ppf(1 - alpha / 2, redundancy - 1)
    return float(np.sqrt(redundancy) * t / np.sqrt(redundancy - 1 + t * t))


def observation_blocks(solution: Solution, factors: list[FactorRedundancy] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, float, float, list[FactorRedundancy] | None]:
    """(M (n, 2, 2), e (n, 2), v'Pv, the priors' redundancy share, the observations'
    FactorRedundancy or None) of the image observations in batch order (module docstring).
    With the structured system (schur.SchurSystem, every strip) M = I - H from its batched
    joint covariances of each observation's point and own blocks
    (SchurSystem.observation_cofactors); otherwise (or with `factors` given) from the Bayes tree
    (factor_redundancies)."""
    system = solution.system
    if factors is None and isinstance(system, SchurSystem):
        H, e = system.observation_cofactors()
        M = np.eye(2) - (np.concatenate(H) if H else np.zeros((0, 2, 2)))
        return M, (np.concatenate(e) if e else np.zeros((0, 2))), 2.0 * system.base, system.prior_redundancy(), None
    factors = factors if factors is not None else factor_redundancies(solution)
    by_index = {f.index: f for f in factors}
    obs = {i for _, _, i in observation_factors(solution)}
    frs = [by_index[i] for i in sorted(obs)]
    prior = float(sum(f.r for f in factors if f.index not in obs))
    return (np.array([f.M for f in frs]).reshape(-1, 2, 2), np.array([f.e for f in frs]).reshape(-1, 2),
            float(sum(f.e @ f.e for f in factors)), prior, frs)


def mdb_px(r_xy: np.ndarray, sigma_px: np.ndarray, alpha0: float = 0.001, power: float = 0.8) -> np.ndarray:
    """Baarda's minimal detectable blunder [px] per coordinate, delta0 sigma / sqrt(r) (module
    docstring), of redundancy numbers r_xy (n, 2) and a-priori sigmas sigma_px (n,)."""
    return delta0(alpha0, power) / np.sqrt(np.maximum(r_xy, 1e-12)) * sigma_px[:, None]


def observation_tests(solution: Solution, alpha: float = 0.001,
                      factors: list[FactorRedundancy] | None = None) -> ObservationTests:
    """Baarda's w-test and Pope's tau-test of every image observation at level alpha
    (per observation; see module docstring), and its MDB at level alpha, power 0.8."""
    M, e, vtpv, prior, frs = observation_blocks(solution, factors)
    red = int(round(float(np.trace(M, axis1=1, axis2=2).sum()) + prior))
    if red <= 2:
        raise ValueError(f"redundancy {red}: too small for observation tests")
    det = np.linalg.det(M)
    ok = det > 1e-12
    T = np.zeros(len(e))
    T[ok] = np.einsum("ni,ni->n", e[ok], np.linalg.solve(M[ok], e[ok][:, :, None])[:, :, 0])
    dM = np.maximum(np.diagonal(M, axis1=1, axis2=2), 1e-300)
    s0 = np.sqrt(vtpv / red)
    w = e / np.sqrt(dM)
    sig_obs = np.concatenate([batch.sigma / batch.pixel_size for _, batch, _ in solution.batches])
    return ObservationTests(
        [n for n, b, _ in solution.batches for _ in range(len(b.point_keys))],
        np.concatenate([rows for _, _, rows in solution.batches]).astype(int),
        np.trace(M, axis1=1, axis2=2), dM, e, w, w / s0, T, stats.chi2.sf(T, 2),
        stats.beta.sf(np.minimum(T / vtpv, 1.0), 1.0, (red - 2) / 2.0), red, vtpv, alpha,
        float(stats.chi2.isf(alpha, 2)), float(stats.norm.isf(alpha / 2)), tau_critical(red, alpha), prior,
        mdb_px(dM, sig_obs, alpha), frs)


def delta0(alpha0: float = 0.001, power: float = 0.8) -> float:
    """Baarda's non-centrality bound of the one-dimensional test: z(1 - alpha0/2) + z(power)."""
    return float(stats.norm.isf(alpha0 / 2) + stats.norm.ppf(power))


@dataclass
class Reliability:
    """Internal and external reliability per image observation and coordinate (x, y of
    the focal plane). mdb_px (n, 2): minimal detectable blunder [px]; delta_bar (n, 2):
    Baarda's external measure; max_effect_sigma (n, 2): largest |dx_k| / sigma_k of a
    non-point parameter under that blunder, worst_parameter its name; point_shift_m (n, 2):
    shift of the observed ground point [m, object frame]."""

    images: list[str]
    rows: np.ndarray
    r_xy: np.ndarray
    mdb_px: np.ndarray
    delta_bar: np.ndarray
    max_effect_sigma: np.ndarray
    worst_parameter: list[tuple[str, ...]]   # per observation, of each coordinate
    point_shift_m: np.ndarray
    delta0: float


def reliability(solution: Solution, alpha0: float = 0.001, power: float = 0.8,
                tests: ObservationTests | None = None) -> Reliability:
    """Internal and external reliability of every image observation (module docstring); the
    external part reads each observation's FactorRedundancy (the Bayes tree: factor_redundancies
    when `tests` came from the structured system)."""
    tests = tests or observation_tests(solution, alpha0)
    d0 = delta0(alpha0, power)
    nonpoint = [int(k) for k in solution.variables.keys]
    names = [n for k in nonpoint for n in solution.variables.names(k)]
    sig = np.sqrt(np.diag(joint_covariance(solution.linear, solution.ordering, nonpoint)))
    sig_obs = np.concatenate([batch.sigma / batch.pixel_size for _, batch, _ in solution.batches])
    n = len(tests.rows)
    r_xy = np.maximum(tests.r_xy, 1e-12)
    mdb = mdb_px(tests.r_xy, sig_obs, alpha0, power)
    dbar = d0 * np.sqrt(np.maximum(1 - r_xy, 0) / r_xy)
    eff, shift = np.zeros((n, 2)), np.zeros((n, 2))
    worst: list[tuple[str, ...]] = []
    frs = tests.factors if tests.factors is not None else observation_blocks(solution, factor_redundancies(solution))[4]
    for i, f in enumerate(cast(list[FactorRedundancy], frs)):     # the Bayes-tree path gives them
        pair = []
        for j in range(2):
            nab = np.zeros(2)
            nab[j] = d0 / np.sqrt(r_xy[i, j])          # whitened MDB of coordinate j
            g = f.A.T @ nab                             # A_i' nabla
            if sig.size:
                z = np.abs(f.cross @ g) / sig
                k = int(np.argmax(z))
                eff[i, j] = z[k]
                pair.append(names[k])
            if f.point_rows is not None:
                shift[i, j] = float(np.linalg.norm(f.point_rows @ g))
        worst.append(tuple(pair))
    return Reliability(tests.images, tests.rows, tests.r_xy, mdb, dbar, eff, worst, shift, d0)


# --- data snooping --------------------------------------------------------------------

def without_measurements(adj: Adjustment, removals: Mapping[str, Collection[int]]
                         ) -> tuple[Adjustment, list[str], dict[str, list[int]]]:
    """(a copy of `adj` without the measurement rows in removals = {image name: rows}, notes,
    {image name: the original rows it keeps, in order}).
    A tie point left in fewer than two images cannot be intersected: its remaining rows are
    dropped too, with a note; a GCP left without a measurement drops out of the adjustment
    (assembler: only measured GCPs enter), with a note."""
    keep = {img.name: [r for r in range(len(img.measurements.point_ids)) if r not in removals.get(img.name, ())]
            for img in adj.images}
    known = set(adj.gcp_ids) | set(adj.check_ids)
    images_of: dict[str, set[str]] = {}
    for img in adj.images:
        for r in keep[img.name]:
            images_of.setdefault(img.measurements.point_ids[r], set()).add(img.name)
    removed = {img.measurements.point_ids[r] for img in adj.images for r in removals.get(img.name, ())}
    lonely = sorted(p for p in removed if p not in known and len(images_of.get(p, ())) == 1)
    notes = [f"tie point {p} is left in one image ({next(iter(images_of[p]))}): its remaining observations are "
             f"dropped, a tie point needs two or more images" for p in lonely]
    notes += [f"GCP {p} has no observation left: it is no longer in the adjustment"
              for p in sorted(removed) if p in adj.gcp_ids and p not in images_of]
    gone = set(lonely)
    kept = {img.name: [r for r in keep[img.name] if img.measurements.point_ids[r] not in gone] for img in adj.images}
    images = [dataclasses.replace(img, measurements=img.measurements.rows(kept[img.name])) for img in adj.images]
    return dataclasses.replace(adj, images=images), notes, kept


@dataclass
class Rejection:
    """An observation removed by data snooping: image, point, measurement row of the job's
    image (the ORIGINAL row), CCD, column, line [px], its largest |w| (or |tau|) and the
    critical value it exceeded, at solve number `solve` (1: the first solve)."""

    image_id: str
    point_id: str
    row: int
    ccd: int
    column: float
    line: float
    statistic: float
    critical: float
    solve: int


@dataclass
class Snooping:
    """Outcome of iterative data snooping: the final result and tests, the rejected
    observations in order, the notes on points dropped with them, the number of solves and
    the chi-square verdict of each solve (chi2.passed, sigma0^2)."""

    result: AdjustmentResult
    rejected: list[Rejection]
    tests: ObservationTests
    solves: int
    notes: list[str]
    chi2: list[tuple[bool, float]]
    test: str
    critical: float                     # the critical value the removals were tested against
    familywise: float | None = None     # its family-wise level, when it is that of the largest statistic


def _solve(adj: Adjustment) -> AdjustmentResult:
    return solve_adjustment(assemble(adj))


def data_snooping(adj: Adjustment, solve: Callable[[Adjustment], AdjustmentResult] = _solve, alpha: float = 0.001,
                  test: str = "w", max_rejections: int | None = None, familywise: float | None = None) -> Snooping:
    """Iterative data snooping (Baarda 1968) of an Adjustment: solve (`solve`: Adjustment ->
    AdjustmentResult, default assemble + solve_adjustment), test every image observation,
    remove the one with the largest statistic if it exceeds the critical value, re-solve
    (the adjustment re-assembled from the original without every removed row,
    without_measurements), repeat. test "w": Baarda's w, sigma0 known; "tau": Pope's tau,
    sigma0 unknown; the statistic of an observation is the larger of its two coordinates',
    the critical value that of the one-dimensional test at level alpha (|w| > 3.29 at 0.001),
    or, with `familywise`, that of the largest statistic of all coordinates at that level
    (largest_critical: 4.62 for 13,000 coordinates at 0.05), which does not remove good
    observations for having the largest of many normal residuals."""
    removed: dict[str, set[int]] = {}
    meas = {img.name: img.measurements for img in adj.images}
    notes: list[str] = []
    current, kept = adj, {name: list(range(len(m.point_ids))) for name, m in meas.items()}
    rejected: list[Rejection] = []
    chi2: list[tuple[bool, float]] = []
    while True:
        result = solve(current)
        chi2.append((bool(result.chi2.passed), float(result.chi2.sigma0_sq)))
        t = observation_tests(cast(Solution, result.solution), alpha)    # a solver's result carries its solution
        z, crit = t.largest(test)
        if familywise is not None:
            crit = largest_critical(t, test, familywise)
        k = int(np.argmax(z))
        if z[k] <= crit or (max_rejections is not None and len(rejected) >= max_rejections):
            return Snooping(result, rejected, t, len(chi2), notes, chi2, test, crit, familywise)
        name = t.images[k]
        orig = kept[name][int(t.rows[k])]
        m = meas[name]
        rejected.append(Rejection(name, m.point_ids[orig], orig, int(m.ccd[orig]), float(m.C[orig]), float(m.L[orig]),
                                  float(z[k]), crit, len(chi2)))
        removed.setdefault(name, set()).add(orig)
        current, notes, kept = without_measurements(adj, removed)


# --- robust estimation ----------------------------------------------------------------

@dataclass
class RobustResult:
    """A robust (M-estimation) solve of a job's graph. covariance: unscaled, of the
    non-point parameters (parameter_names order), FROM THE CONVERGED REWEIGHTED SYSTEM
    (each observation's rows scaled by sqrt of its final weight); weights (n_obs,) in
    observation_factors order; sigma0_sq = reweighted v'Pv / (rows - unknowns) (the
    reweighted rows; not chi-square distributed); values: the solution; checkpoints: as the
    least-squares result's (image name -> orientation.Checkpoints) when the caller gives
    an evaluator."""

    kernel: str
    parameter_names: list[str]
    covariance: np.ndarray
    weights: np.ndarray
    sigma0_sq: float
    values: gtsam.Values
    solution: Solution
    converged: bool
    iterations: int
    checkpoints: dict[str, Checkpoints] | None = None
    note: str = "covariance from the converged reweighted system (robust kernel weights held fixed)"

    def sigmas(self) -> dict[str, float]:
        return dict(zip(self.parameter_names, np.sqrt(np.diag(self.covariance))))


def robust_resolve(solution: Solution, name: str = "huber", c: float | None = None, lm: LMParams | None = None,
                   start: gtsam.Values | None = None) -> RobustResult:
    """Re-solve a solved job's graph with a robust kernel around every image observation.

    The graph keeps its priors (GCP surveys, weighted parameters) and replaces each batch's
    least-squares factors by batch.factors(robust=kernel) (factors.collinearity_factor); the
    project's LM loop (optimizer.levenberg_marquardt, same ordering) iterates from `start`
    (default: the least-squares solution, the usual start of iteratively reweighted least
    squares), so that a least-squares solve and its robust re-solve can be compared; a job
    can also be solved robustly from the start (Adjustment.robust, [solver] robust)."""

    k = kernel(name, c)
    obs = observation_factors(solution)
    n_obs = len(obs)
    graph = robust_graph(solution, k, n_obs)
    res = levenberg_marquardt(graph, start or solution.values, solution.ordering, lm or LMParams())
    if not res.converged:
        raise OptimizationError(f"robust ({name}) solve did not converge: {res.reason}")
    keys = [int(k_) for k_ in solution.variables.keys]
    cov = joint_covariance(res.linear, solution.ordering, keys)
    norms = []
    for _, batch, _ in solution.batches:
        r = batch.residuals(res.values)
        norms.append(np.linalg.norm(r / batch.sigma[:, None], axis=1))
    u = np.concatenate(norms)
    w = np.array([k.weight(float(x)) for x in u])   # type: ignore[attr-defined]  # gtsam's stub of Base lacks it
    rsol = Solution(graph, res.values, res.system, solution.ordering, solution.variables, solution.point_keys,
                    solution.batches)
    red = total_redundancy(rsol)
    names = [n for key in keys for n in solution.variables.names(key)]
    vtpv = float(sum(np.sum(jf.jacobian()[1] ** 2) for jf in (graph.at(i).linearize(res.values)
                                                                 for i in range(graph.size()))))
    return RobustResult(name, names, cov, w, vtpv / red, res.values, rsol, res.converged, len(res.iterations))


def checkpoints_at(job: OrientationJob | CalibrationJob, solution: Solution,
                   values: gtsam.Values) -> dict[str, Checkpoints]:
    """{image name: orientation.Checkpoints} of the job's checkpoints intersected with the
    image states held in `values` (e.g. a robust solve), the same evaluation as the
    solvers' (checkpoints.evaluate_checkpoints: each point at its own height, errors in E, N,
    U at the point)."""

    _, chk_idx = check_ground(job.ground, job.gcp_ids, job.check_ids)
    meas = ({img.name: img.measurements for img in job.images} if isinstance(job, CalibrationJob)
            else {name: job.measurements for name, _, _ in solution.batches})
    out = {}
    for name, batch, _ in solution.batches:
        m = meas[name]
        obs_of = rows_by_point(m)
        if not any(p in obs_of for p in job.check_ids):
            continue
        out[name] = evaluate_checkpoints(batch.model, batch.state(values), m, job.ground, job.check_ids,
                                         chk_idx, obs_of)
    return out


def planimetric_rmse(checkpoints: Mapping[str, Checkpoints]) -> float:
    """sqrt(mean(E^2 + N^2)) over all checkpoints of {image: Checkpoints} [m]."""
    e = np.concatenate([c.error_enu[:, :2] for c in checkpoints.values()])
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
