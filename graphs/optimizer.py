"""Levenberg-Marquardt driven from Python on Python-owned gtsam.Values.

GTSAM's own optimizers hand each Python CustomFactor a copy of the whole Values, which
makes their cost grow with the square of the problem size (DESIGN.md, "TRAP"). This loop
calls only graph.linearize / graph.error (linear in the size) and eliminates the damped
linear system with a fixed ordering computed once by the caller.

Lambda rules and stopping criteria follow GTSAM's LevenbergMarquardtOptimizer with
diagonal (Marquardt) damping: the damping rows are sqrt(lambda * clamp(diag(J'J))). A step
is accepted when the model fidelity rho = (actual decrease) / (decrease predicted by the
undamped linear model) exceeds min_model_fidelity. GTSAM's two lambda rules are offered:
the fixed factor (lambda /= 10 on success, *= 10 on failure) and, the default here,
GTSAM's `useFixedLambdaFactor = false` rule (Nielsen): on success lambda *= max(1/3,
1 - (2 rho - 1)^3) and the failure factor resets to 2; on failure lambda *= factor and the
factor doubles. The adaptive rule matters for the nearly collinear ECEF position-rotation
designs, whose weak direction needs a very small lambda. A trial step whose error
cannot be evaluated (a model refuses the values with ValueError) counts as rejected. Stops
when the relative or absolute decrease of the error falls below the tolerances, the error is below
`error_tol`, or after max_iterations.
"""

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np


class OptimizationError(RuntimeError):
    pass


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
    qr: bool = True                 # QR elimination (robust); False: GTSAM's Cholesky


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


@dataclass
class LMResult:
    values: gtsam.Values
    linear: gtsam.GaussianFactorGraph   # linearization at the solution (undamped)
    error: float
    initial_error: float
    iterations: list = field(default_factory=list)
    converged: bool = False
    reason: str = ""


def hessian_diagonal(linear, dims):
    """diag(J'J) per key of a linear graph, from its sparse Jacobian (columns in key order).

    dims: {key: dimension}. Columns of sparseJacobian_ follow the sorted keys of the graph.
    """
    ijs = linear.sparseJacobian_()
    cols = ijs[1].astype(int) - 1
    keys = sorted(linear.keyVector())
    n = sum(dims[k] for k in keys)
    keep = cols < n                          # the last column is the right-hand side
    d = np.bincount(cols[keep], weights=ijs[2][keep] ** 2, minlength=n)
    out, start = {}, 0
    for k in keys:
        out[k] = d[start:start + dims[k]]
        start += dims[k]
    return out


def key_dimensions(values):
    z = values.zeroVectors()
    return {k: z.at(k).size for k in values.keys()}


def _solve(linear, ordering, qr):
    bt = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR) if qr else linear.eliminateMultifrontal(ordering)
    return bt.optimize()


def _damping_factors(diag, lam, params):
    """One JacobianFactor sqrt(lambda * clamp(diag)) per key (keys stay separate so the
    damping adds no fill-in)."""
    out = []
    for k, d in diag.items():
        s = np.sqrt(lam * np.clip(d, params.min_diagonal, params.max_diagonal))
        out.append(gtsam.JacobianFactor(k, np.diag(s), np.zeros(d.size), gtsam.noiseModel.Unit.Create(d.size)))
    return out


def levenberg_marquardt(graph, values, ordering, params=None, progress=None, error=None):
    """Minimise graph.error from `values`. `progress(Iteration)` is called after each step.
    `error(values)`: an optional cheaper evaluation of graph.error (e.g. vectorised over the
    observation batches without a callback per factor); it must equal graph.error."""
    params = params or LMParams()
    error = error or graph.error
    err = error(values)
    if not np.isfinite(err):
        raise OptimizationError("the initial error is not finite (check the initial values)")
    result = LMResult(values, None, err, err)
    lam = params.lambda_initial
    factor = 2.0 if not params.fixed_lambda_factor else params.lambda_factor
    dims = key_dimensions(values)
    t0 = time.perf_counter()
    for it in range(1, params.max_iterations + 1):
        t_lin = time.perf_counter()
        linear = graph.linearize(values)
        diag = hessian_diagonal(linear, dims)
        base = linear.error(values.zeroVectors())
        t_lin = time.perf_counter() - t_lin
        t_solve = t_err = 0.0
        inner = 0
        while True:
            inner += 1
            t1 = time.perf_counter()
            damped = linear.clone()
            for f in _damping_factors(diag, lam, params):
                damped.add(f)
            try:
                delta = _solve(damped, ordering, params.qr)
            except RuntimeError as exc:
                text = " ".join(str(exc).split())
                if "Indeterminate linear system" in text:
                    text = ("the damped linear system is indeterminate (a parameter or point is not determined by "
                            "the observations, or the numbers are far outside their physical range)")
                raise OptimizationError(f"elimination failed: {text}") from None
            new_values = values.retract(delta)
            t2 = time.perf_counter()
            try:
                new_err = error(new_values)
            except ValueError:        # the step left a model's range (e.g. a bending angle): reject it
                new_err = np.inf
            t_solve += t2 - t1
            t_err += time.perf_counter() - t2
            predicted = base - linear.error(delta)
            rho = (err - new_err) / predicted if predicted > 0 else -1.0
            if np.isfinite(new_err) and new_err <= err and (rho > params.min_model_fidelity or err - new_err <= params.absolute_tol):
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
                result.values, result.error, result.linear = values, err, linear
                result.reason = "lambda exceeded its upper bound (no further decrease possible)"
                result.converged = True
                return result
        decrease = err - new_err
        values, err_old, err = new_values, err, new_err
        result.iterations.append(Iteration(it, err, lam, inner, time.perf_counter() - t0, t_lin, t_solve, t_err))
        if progress:
            progress(result.iterations[-1])
        if err <= params.error_tol or decrease <= params.absolute_tol or decrease <= params.relative_tol * err_old:
            result.converged = True
            result.reason = "error below tolerance" if err <= params.error_tol else "error decrease below tolerance"
            break
    else:
        result.reason = f"stopped after {params.max_iterations} iterations"
    result.values, result.error = values, err
    result.linear = graph.linearize(values)
    return result
