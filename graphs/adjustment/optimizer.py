"""Levenberg-Marquardt driven from Python on Python-owned gtsam.Values.

GTSAM's own optimizers hand each Python CustomFactor a copy of the whole Values, which
makes their cost grow with the square of the problem size (docs/architecture.md, "TRAP"). This loop
calls only graph.linearize / graph.error, or the caller's bulk equivalents (linear in the
size), and eliminates the damped linear system with a fixed ordering computed once by the
caller.

Lambda rules and stopping criteria follow GTSAM's LevenbergMarquardtOptimizer with
diagonal (Marquardt) damping: the damping rows are sqrt(lambda * clamp(diag(J'J))). A step
is accepted when the model fidelity rho = (actual decrease) / (decrease predicted by the
undamped linear model) exceeds min_model_fidelity. GTSAM's two lambda rules are offered:
the fixed factor (lambda /= 10 on success, *= 10 on failure) and, the default here,
GTSAM's `useFixedLambdaFactor = false` rule (Nielsen): on success lambda *= max(1/3,
1 - (2 rho - 1)^3) and the failure factor resets to 2; on failure lambda *= factor and the
factor doubles. The adaptive rule matters for the nearly collinear ECEF position-rotation
designs, whose weak direction needs a very small lambda.

Gauss-Newton first (`gauss_newton_first`, the default): each iteration first tries the
undamped step (lambda = 0) and accepts it by the same fidelity test; only when it fails (or
the undamped system cannot be eliminated) do the damped steps follow, from the current
lambda, which the undamped steps leave unchanged. A rejected undamped step whose predicted
decrease is within max(absolute_tol, relative_tol * error) ends the loop, converged, at the
last accepted values (the stationarity criterion below, without first raising lambda to its
bound: rounding alone rejected it), with that linearisation as the final one. Near the solution of a well-determined
adjustment the undamped step is the Gauss-Newton step of the photogrammetric bundle
adjustment and converges quadratically, where a damped step converges linearly at the rate
lambda / (lambda + e) in a weak direction of normalised eigenvalue e: on the bench strip
(condition 1.4e3, e ~ 4e-6 against lambda 1e-5 .. 4e-8) LM took 5 and 6 iterations to the
relative tolerance 1e-10, Gauss-Newton 3 (bench/strip.py's floors).

Failure modes (what each outcome guarantees):

- A trial step whose error a model refuses with factors.domain.ModelDomainError (the
  values left the model's domain: a bending angle above its limit, a point behind the
  camera, ...) counts as rejected, like a step that increases the error. It is the ONLY
  exception that rejects a step: any other exception raised by the error evaluation (a
  KeyError, a shape ValueError, a TypeError: a bug in a model) propagates unchanged. A
  ModelDomainError at the initial values, or in a linearization, propagates too.
- Stops, converged, when the relative or absolute decrease of the error falls below the
  tolerances or the error is below `error_tol`; not converged after max_iterations.
- When lambda exceeds `lambda_upper` without an accepted step, the loop stops at the last
  accepted values and decides by the stationarity criterion: the decrease predicted by
  the UNDAMPED (Gauss-Newton) step of the current linearization,
      predicted = 0.5 |b|^2 - 0.5 |A dx_GN - b|^2  (= 0.5 g' (A'A)^-1 g, g = A'b the whitened
      gradient; invariant to the units of the parameters),
  is compared with tolerance = max(absolute_tol, relative_tol * error), the same
  scale the decrease test uses. predicted <= tolerance: the gradient is negligible, the
  point is stationary to the tolerances (the trial steps failed on rounding, or left a
  model's domain at no loss) and the result is converged, its reason saying so. Otherwise (or when the undamped system cannot be
  eliminated) the result is NOT converged and its reason names the lambda bound, the
  predicted decrease and how many trial steps a model refused.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence, ValuesView
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import gtsam
import numpy as np

from pbcal.factors.domain import ModelDomainError

from .covariance import joint_covariance, point_covariances



class OptimizationError(RuntimeError):
    """The optimization itself failed: a non-finite initial error or a failed elimination
    (graphs.adjustment.solve also raises it for non-convergence and a failed covariance)."""


@dataclass
class LMParams:
    lambda_initial: float = 1e-5
    lambda_factor: float = 10.0
    lambda_upper: float = 1e10
    lambda_lower: float = 0.0
    min_diagonal: float = 1e-6
    max_diagonal: float = 1e32
    max_iterations: int = 200
    relative_tol: float = 1e-10
    absolute_tol: float = 1e-14
    error_tol: float = 0.0
    min_model_fidelity: float = 1e-3
    fixed_lambda_factor: bool = False
    # each iteration first tries the undamped (Gauss-Newton) step, accepted by the same test as
    # a damped one; the damped steps only when it fails (module docstring)
    gauss_newton_first: bool = True
    # GraphSystem: QR elimination (robust); False: GTSAM's Cholesky (schur.SchurSystem always
    # factorises its reduced normal equations by Cholesky)
    qr: bool = True


@dataclass
class Iteration:
    iteration: int
    error: float                    # 0.5 * sum of squared whitened residuals after the step
    lambda_: float
    inner: int                      # damped solves tried
    seconds: float
    linearize_s: float = 0.0        # time of this iteration's linearization (+ Hessian diagonal)
    solve_s: float = 0.0            # damping + elimination + back-substitution (all inner tries)
    error_s: float = 0.0            # error evaluations of the tried steps
    refused: int = 0                # tried steps whose error a model refused (ModelDomainError)


class LinearSystem(Protocol):
    """A linearization as levenberg_marquardt uses it: GraphSystem (GTSAM's elimination) or
    schur.SchurSystem (points first). A step is whatever the system's own `step` returns."""

    base: float                  # 0.5 |b|^2, the linear error at a zero step

    @property
    def graph(self) -> gtsam.GaussianFactorGraph: ...

    def step(self, lam: float, params: LMParams) -> Any: ...

    def error(self, step: Any) -> float: ...

    def retract(self, values: gtsam.Values, step: Any) -> gtsam.Values: ...

    def undamped_decrease(self) -> float | None: ...

    def covariance(self, keys: Sequence[int]) -> np.ndarray: ...

    def point_covariances(self, point_keys: Iterable[int], nonpoint_keys: Iterable[int]) -> np.ndarray: ...


@dataclass
class LMResult:
    values: gtsam.Values
    system: LinearSystem   # linear system at the solution, undamped
    error: float
    initial_error: float
    iterations: list[Iteration] = field(default_factory=list)
    converged: bool = False
    reason: str = ""
    refused: int = 0                    # trial steps refused by a model (ModelDomainError), all iterations
    predicted_decrease: float | None = None   # undamped predicted decrease when lambda hit its bound (else None)

    @property
    def linear(self) -> gtsam.GaussianFactorGraph:
        """The GaussianFactorGraph of the linearization at the solution (undamped)."""
        return self.system.graph


def hessian_diagonal(linear: gtsam.GaussianFactorGraph, dims: Mapping[int, int]) -> dict[int, np.ndarray]:
    """diag(J'J) per key of a linear graph, from its sparse Jacobian (columns in key order).

    dims: {key: dimension}. Columns of sparseJacobian_ follow the sorted keys of the graph.
    """
    ijs = linear.sparseJacobian_()
    cols = ijs[1].astype(int) - 1
    keys = sorted(linear.keyVector())
    n = sum(dims[k] for k in keys)
    keep = cols < n                          # the last column is the right-hand side
    d = np.bincount(cols[keep], weights=ijs[2][keep] ** 2, minlength=n)
    out: dict[int, np.ndarray] = {}
    start = 0
    for k in keys:
        out[k] = d[start:start + dims[k]]
        start += dims[k]
    return out


class KeyDimensions(Mapping[int, int]):
    """{key: dimension} of the variables of a Values, in key order (a Values' own order: it
    is sorted by key), held as two arrays, the sorted keys and their dimensions (a look-up
    is a binary search), instead of a dict: a dict costs ~65 B per ground point, ~12 B per
    observation of a block, and the solve step, LM and the structured system each hold one
    through the solve."""

    def __init__(self, values: gtsam.Values) -> None:
        z = values.zeroVectors()
        keys = sorted(int(k) for k in values.keys())
        self._keys = np.array(keys, dtype=np.uint64)            # gtsam.Key: 64-bit unsigned
        self._dims = np.array([z.at(k).size for k in keys], dtype=np.int64)

    def __getitem__(self, key: int) -> int:
        k = int(key)
        i = int(np.searchsorted(self._keys, np.uint64(k))) if 0 <= k < 2 ** 64 else self._keys.size
        if i == self._keys.size or int(self._keys[i]) != k:
            raise KeyError(key)
        return int(self._dims[i])

    def __iter__(self) -> Iterator[int]:
        return iter(self._keys.tolist())

    def __len__(self) -> int:
        return int(self._keys.size)

    def values(self) -> ValuesView[int]:
        """The dimensions in key order (read from the array, not by a look-up per key)."""
        return _ArrayValues(self, self._dims)


class _ArrayValues(ValuesView[int]):
    """The values of a Mapping held as an array in the mapping's iteration order."""

    def __init__(self, mapping: Mapping[int, int], values: np.ndarray) -> None:
        super().__init__(mapping)
        self._values = values

    def __iter__(self) -> Iterator[int]:
        return iter(self._values.tolist())


def key_dimensions(values: gtsam.Values) -> KeyDimensions:
    """{key: dimension} of every variable of `values` (KeyDimensions)."""
    return KeyDimensions(values)


def _solve(linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering, qr: bool) -> gtsam.VectorValues:
    bt = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR) if qr else linear.eliminateMultifrontal(ordering)
    return bt.optimize()


def _damping_factors(diag: Mapping[int, np.ndarray], lam: float, params: LMParams) -> list[gtsam.JacobianFactor]:
    """One JacobianFactor sqrt(lambda * clamp(diag)) per key (keys stay separate so the
    damping adds no fill-in)."""
    out: list[gtsam.JacobianFactor] = []
    for k, d in diag.items():
        s = np.sqrt(lam * np.clip(d, params.min_diagonal, params.max_diagonal))
        out.append(gtsam.JacobianFactor(k, np.diag(s), np.zeros(d.size), gtsam.noiseModel.Unit.Create(d.size)))
    return out


class GraphSystem:
    """A linearization as a GaussianFactorGraph, eliminated by GTSAM with the fixed ordering
    (QR or Cholesky): the linear-system interface of levenberg_marquardt (the other is
    schur.SchurSystem): base error, damped step, linear error at a step, retraction, the
    undamped predicted decrease and the covariances. `diag`: diag(J'J) per key."""

    def __init__(self, graph: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering, qr: bool,
                 diag: Mapping[int, np.ndarray], zero: gtsam.VectorValues) -> None:
        self.graph, self.ordering, self.qr, self.diag = graph, ordering, qr, diag
        self.base = graph.error(zero)           # 0.5 |b|^2

    def step(self, lam: float, params: LMParams) -> gtsam.VectorValues:
        damped = self.graph.clone()
        for f in _damping_factors(self.diag, lam, params):
            damped.add(f)
        return _solve(damped, self.ordering, self.qr)

    def error(self, step: gtsam.VectorValues | None) -> float:
        return self.base if step is None else self.graph.error(step)

    def retract(self, values: gtsam.Values, step: gtsam.VectorValues) -> gtsam.Values:
        return values.retract(step)

    def undamped_decrease(self) -> float | None:
        """The decrease of 0.5 |A dx - b|^2 predicted by the undamped (Gauss-Newton) step
        (0.5 g' (A'A)^-1 g, g = A'b), or None when the undamped system cannot be eliminated
        (rank deficient). Never negative beyond rounding."""
        try:
            delta = _solve(self.graph, self.ordering, self.qr)
        except RuntimeError:
            return None
        return float(self.graph.error(gtsam.VectorValues.Zero(delta)) - self.graph.error(delta))

    def covariance(self, keys: Sequence[int]) -> np.ndarray:
        """Joint covariance of `keys` from the QR Bayes tree (covariance.joint_covariance)."""
        return joint_covariance(self.graph, self.ordering, keys)

    def point_covariances(self, point_keys: Iterable[int], nonpoint_keys: Iterable[int]) -> np.ndarray:
        """(n, 3, 3) covariances of `point_keys`, each read jointly with `nonpoint_keys`
        (covariance.point_covariances)."""
        return point_covariances(self.graph, self.ordering, nonpoint_keys, point_keys)


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering,
                        params: LMParams | None = None, progress: Callable[[Iteration], object] | None = None,
                        error: Callable[[gtsam.Values], float] | None = None,
                        linearize: Callable[[gtsam.Values], gtsam.GaussianFactorGraph] | None = None,
                        diagonal: Callable[[gtsam.GaussianFactorGraph], dict[int, np.ndarray] | None] | None = None,
                        system: Callable[[gtsam.Values], LinearSystem] | None = None) -> LMResult:
    """Minimise graph.error from `values`. `progress(Iteration)` is called with iteration 0
    (the initial error, before any step: inner 0, seconds 0) and after each step.
    `error(values)`: an optional cheaper evaluation of graph.error (e.g. vectorised over the
    observation batches without a callback per factor); it must equal graph.error.
    `linearize(values)`: an optional cheaper graph.linearize (e.g. adjustment.Assembled's bulk
    linearisation); it must give the same linear least-squares problem (rows may be grouped
    differently). `diagonal(linear)`: optionally diag(J'J) per key of a graph that `linearize`
    returned (e.g. kept from its vectorised Jacobians), or None for hessian_diagonal's.
    `system(values)`: optionally the linear system at `values` with its own structured solve
    (schur.SchurSystem: points eliminated first); default GraphSystem(linearize(values), ...).
    Every linearization, including the final one (LMResult.system), is made the same way.

    Returns an LMResult whose `converged` and `reason` follow the module docstring. Raises
    OptimizationError when the initial error is not finite or an elimination fails;
    re-raises any exception of a model other than a ModelDomainError in a trial step."""
    params = params or LMParams()
    error = error or graph.error
    linearize = linearize or graph.linearize
    dims = key_dimensions(values)
    if system is None:
        def system(v: gtsam.Values) -> LinearSystem:
            linear = linearize(v)
            diag = (diagonal and diagonal(linear)) or hessian_diagonal(linear, dims)
            return GraphSystem(linear, ordering, params.qr, diag, v.zeroVectors())
    err = error(values)
    if not np.isfinite(err):
        raise OptimizationError("the initial error is not finite (check the initial values)")
    result = LMResult(values, cast(LinearSystem, None), err, err)   # the system: set before return
    lam = params.lambda_initial
    if progress:
        progress(Iteration(0, err, lam, 0, 0.0))          # the initial state; not in result.iterations
    factor = 2.0 if not params.fixed_lambda_factor else params.lambda_factor
    t0 = time.perf_counter()
    for it in range(1, params.max_iterations + 1):
        t_lin = time.perf_counter()
        linear = system(values)
        base = linear.base
        t_lin = time.perf_counter() - t_lin
        t_solve = t_err = 0.0
        inner = refused = 0
        refusal = None
        gauss_newton = params.gauss_newton_first
        while True:
            inner += 1
            t1 = time.perf_counter()
            try:
                delta: Any = linear.step(0.0 if gauss_newton else lam, params)   # read only by `linear`
            except RuntimeError as exc:
                if gauss_newton:              # the undamped system cannot be eliminated: the damped step
                    gauss_newton = False
                    t_solve += time.perf_counter() - t1
                    continue
                text = " ".join(str(exc).split())
                if "Indeterminate linear system" in text:
                    text = ("the damped linear system is indeterminate (a parameter or point is not determined by "
                            "the observations, or the numbers are far outside their physical range)")
                raise OptimizationError(f"elimination failed: {text}") from None
            new_values = linear.retract(values, delta)
            t2 = time.perf_counter()
            try:
                new_err = error(new_values)
            except ModelDomainError as exc:   # the step left a model's domain: reject it (only this)
                new_err = np.inf
                refused += 1
                refusal = str(exc)
            t_solve += t2 - t1
            t_err += time.perf_counter() - t2
            predicted = base - linear.error(delta)
            rho = (err - new_err) / predicted if predicted > 0 else -1.0
            accepted = np.isfinite(new_err) and new_err <= err and (
                rho > params.min_model_fidelity or err - new_err <= params.absolute_tol)
            if gauss_newton:                  # tried first; lambda is the damped steps' alone
                gauss_newton = False
                if accepted:
                    break
                tol = max(params.absolute_tol, params.relative_tol * err)
                if predicted <= tol:          # rejected on rounding at a stationary point: converged here
                    result.refused += refused
                    result.values, result.error, result.system = values, err, linear
                    result.predicted_decrease, result.converged = predicted, True
                    result.reason = (f"stationary: the Gauss-Newton step predicts a decrease of {predicted:.3g}, "
                                     f"within the tolerance {tol:.3g}")
                    return result
                continue
            if accepted:
                if params.fixed_lambda_factor:
                    lam /= params.lambda_factor
                else:
                    lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                    factor = 2.0
                lam = max(params.lambda_lower, lam)
                break
            lam *= factor
            if not params.fixed_lambda_factor:
                factor *= 2.0
            if lam > params.lambda_upper:
                result.refused += refused
                _lambda_bound(result, values, err, linear, params, inner, refused, refusal)
                return result
        del linear                          # not alive while the next linearization is built (memory)
        decrease = err - new_err
        values, err_old, err = new_values, err, new_err
        result.refused += refused
        result.iterations.append(Iteration(it, err, lam, inner, time.perf_counter() - t0, t_lin, t_solve, t_err,
                                           refused))
        if progress:
            progress(result.iterations[-1])
        if err <= params.error_tol or decrease <= params.absolute_tol or decrease <= params.relative_tol * err_old:
            result.converged = True
            result.reason = "error below tolerance" if err <= params.error_tol else "error decrease below tolerance"
            break
    else:
        result.reason = f"stopped after {params.max_iterations} iterations"
    result.values, result.error = values, err
    result.system = system(values)
    return result


def _lambda_bound(result: LMResult, values: gtsam.Values, err: float, system: LinearSystem,
                  params: LMParams, inner: int, refused: int, refusal: str | None) -> None:
    """Fill `result` at the last accepted `values` when lambda exceeded its upper bound:
    converged iff the undamped predicted decrease is within max(absolute_tol, relative_tol *
    err) (module docstring)."""
    result.values, result.error, result.system = values, err, system
    tol = max(params.absolute_tol, params.relative_tol * err)
    predicted = system.undamped_decrease()
    result.predicted_decrease = predicted
    bound = f"lambda exceeded its upper bound {params.lambda_upper:g}"
    if predicted is not None and predicted <= tol:
        result.converged = True
        result.reason = (f"{bound} at a stationary point: the undamped step predicts a decrease of "
                         f"{predicted:.3g}, within the tolerance {tol:.3g} (no further decrease possible)")
        return
    result.converged = False
    why = ("the undamped system cannot be eliminated" if predicted is None else
           f"the undamped step still predicts a decrease of {predicted:.3g} (tolerance {tol:.3g})")
    result.reason = f"{bound} after {inner} rejected trial steps while {why}"
    if refused:
        result.reason += f"; {refused} of them left a model's domain (last: {refusal})"
