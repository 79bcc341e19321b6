"""The bulk linearisation (graphs.adjustment.bulk_linear, Assembled.linearize) against the definition of
the model, GTSAM's linearisation of one CustomFactor per observation (graph.linearize):
the same error, dense Jacobian and rhs (rows permuted by row_order), diag(J'J), covariance
of the non-point blocks, and the same solution through the whole solve step."""

import gtsam
import numpy as np
import pytest

from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.experiments.band_runs import BandConfig, band_job
from pbcal.graphs.builders.calibration import calibration_adjustment
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.adjustment.covariance import joint_covariance
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.adjustment.optimizer import hessian_diagonal, key_dimensions
from pbcal.graphs.builders.orientation import orientation_adjustment
from pbcal.graphs.adjustment.solve import solve
from pbcal.graphs.builders.strip import build_strip, triplet_job
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.multispectral import simulate_band_field
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.triplet import simulate_triplet_strip

REL = 1e-9


def _single():
    return assemble(orientation_adjustment(scene_job(simulate_prism_scene(0), "nadir", "K1", 1)))


def _calibration(robust=None):
    return assemble(calibration_adjustment(field_job(simulate_calibration_field(0)), robust))


def _strip():
    return build_strip(triplet_job(simulate_triplet_strip(0, n_points=300), "rich", "shared"))


def _bands():
    """Band alignment with the PAN's interior, CCD and mounting blocks (both families)."""
    return assemble(calibration_adjustment(band_job(simulate_band_field(0), BandConfig(camera="joint"))))


def _jitter():
    from pbcal.graphs.experiments.jitter_runs import PRIOR_SIGMA_PX, jitter_adjustment, jitter_series
    from pbcal.scenarios.jitter import IFOV, simulate_jitter_scene, sinusoid
    scene = simulate_jitter_scene(sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0)), 0, n_lines=1200, tie_every=10)
    return assemble(jitter_adjustment(scene, jitter_series(scene, 8.0, PRIOR_SIGMA_PX * IFOV)))


CASES = {"single image K1": _single, "calibration run": _calibration, "strip": _strip, "multispectral bands": _bands,
         "jitter knots": _jitter}


@pytest.fixture(scope="module", params=list(CASES))
def asm(request):
    return CASES[request.param]()


def _moved(asm, scale=1e-3, seed=1):
    """Values away from the initial ones (non-zero residual slopes everywhere)."""
    rng = np.random.default_rng(seed)
    zero, delta = asm.values.zeroVectors(), gtsam.VectorValues()
    for k in asm.values.keys():
        delta.insert(k, scale * rng.standard_normal(zero.at(k).size))
    return asm.values.retract(delta)


def _close(a, b, rel=REL):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = max(np.abs(b).max(), 1e-300)
    assert np.abs(a - b).max() <= rel * scale, np.abs(a - b).max() / scale


@pytest.mark.parametrize("moved", [False, True])
def test_same_linear_system(asm, moved):
    values = _moved(asm) if moved else asm.values
    bulk, ref = asm.linearize(values), asm.graph.linearize(values)
    assert sorted(bulk.keyVector()) == sorted(ref.keyVector())
    zero = values.zeroVectors()
    assert bulk.error(zero) == pytest.approx(ref.error(zero), rel=REL)
    assert bulk.error(zero) == pytest.approx(asm.error(values), rel=REL)
    A, b = bulk.jacobian()
    A0, b0 = ref.jacobian()
    n = asm.n_rows
    order = asm.bulk.row_order
    assert sorted(order) == list(range(n))
    _close(A, np.vstack([A0[:n][order], A0[n:]]))
    _close(b, np.concatenate([b0[:n][order], b0[n:]]))
    _close(A.T @ A, A0.T @ A0)                       # the normal equations, rows in any order
    _close(A.T @ b, A0.T @ b0)
    diag, diag0 = asm.hessian_diagonal(bulk), hessian_diagonal(ref, key_dimensions(values))
    assert sorted(diag) == sorted(diag0)
    for k in diag0:
        _close(diag[k], diag0[k])
    assert asm.hessian_diagonal(ref) is None         # only for the graph it built


def test_same_covariance(asm):
    values = _moved(asm)
    C = joint_covariance(asm.linearize(values), asm.ordering, asm.nonpoint_keys)
    C0 = joint_covariance(asm.graph.linearize(values), asm.ordering, asm.nonpoint_keys)
    s = np.sqrt(np.diag(C0))
    _close(C / np.outer(s, s), C0 / np.outer(s, s))   # relative to the sigmas of each pair


def _solve(asm, fast):
    adj = asm.adjustment
    return solve(asm.graph, asm.values, asm.variables, list(asm.point_keys.values()), adj.what,
                 asm.nonpoint_keys, error=asm.error if fast else None, linearize=asm.linearize if fast else None,
                 diagonal=asm.hessian_diagonal if fast else None)


def _polished(asm, values, linearize, steps=3):
    """Undamped Gauss-Newton steps from LM's result on the path's own linearisation. LM stops
    on the decrease of the error (relative_tol), which fixes the minimum only to about
    sqrt(2 x the error tolerance) in sigma units (~1e-5 here, for either path); the
    Gauss-Newton fixed point A'b = 0 is determined to rounding (~1e-10 sigma)."""
    for _ in range(steps):
        values = values.retract(linearize(values).eliminateMultifrontal(asm.ordering, gtsam.EliminateQR).optimize())
    return values


def test_same_solution(asm):
    fast, ref = _solve(asm, True), _solve(asm, False)
    assert fast.result.converged and ref.result.converged
    assert fast.result.error == pytest.approx(ref.result.error, rel=REL)
    assert fast.condition == pytest.approx(ref.condition, rel=1e-6)
    assert fast.parameter_names == ref.parameter_names
    v = _polished(asm, fast.result.values, asm.linearize)
    v0 = _polished(asm, ref.result.values, asm.graph.linearize)
    # the covariance at the solution (at the same values: for the near-singular K1 design, with
    # correlations 1 - 8e-8, it moves by ~1e-7 between points 1e-10 sigma apart)
    C = joint_covariance(asm.linearize(v), asm.ordering, asm.nonpoint_keys)
    C0 = joint_covariance(asm.graph.linearize(v), asm.ordering, asm.nonpoint_keys)
    sig = np.sqrt(np.diag(C0))
    _close(C / np.outer(sig, sig), C0 / np.outer(sig, sig))
    x = np.concatenate([v.atVector(k) for k in asm.nonpoint_keys])
    x0 = np.concatenate([v0.atVector(k) for k in asm.nonpoint_keys])
    assert np.all(np.abs(x - x0) <= REL * sig), np.max(np.abs(x - x0) / sig)      # stricter than relative to |x|
    P = np.array([v.atPoint3(k) for k in asm.point_keys.values()])
    P0 = np.array([v0.atPoint3(k) for k in asm.point_keys.values()])
    _close(P, P0)
    assert np.abs(P - P0).max() < 1e-6                # metres (object frame)


@pytest.fixture(scope="module")
def calibration_solution():
    """Values of the solved least-squares calibration run (residuals of about one sigma)."""
    asm = _calibration()
    return _solve(asm, True).result.values


KERNELS = {"Huber": 1.0, "Cauchy": 0.5, "Tukey": 2.0}


@pytest.mark.parametrize("kernel", list(KERNELS))
def test_robust_kernel_reweighting_equals_gtsam(kernel, calibration_solution):
    """Under a robust kernel the bulk rows are GTSAM's reweighted ones and the vectorised
    error GTSAM's robust loss, on both sides of the kernel's threshold."""
    c = KERNELS[kernel]
    asm = _calibration(robust=getattr(gtsam.noiseModel.mEstimator, kernel).Create(c))
    values = calibration_solution
    u = np.concatenate([np.linalg.norm(b.evaluate(values)[0] / b.sigma[:, None], axis=1) for _, b, _ in asm.batches])
    assert np.any(u > c) and np.any(u < c)
    assert asm.error(values) == pytest.approx(asm.graph.error(values), rel=REL)
    bulk, ref = asm.linearize(values), asm.graph.linearize(values)
    zero = values.zeroVectors()
    assert bulk.error(zero) == pytest.approx(ref.error(zero), rel=REL)
    A, b = bulk.jacobian()
    A0, b0 = ref.jacobian()
    n, order = asm.n_rows, asm.bulk.row_order
    _close(A, np.vstack([A0[:n][order], A0[n:]]))
    _close(b, np.concatenate([b0[:n][order], b0[n:]]))
    diag, diag0 = asm.hessian_diagonal(bulk), hessian_diagonal(ref, key_dimensions(values))
    for key in diag0:
        _close(diag[key], diag0[key])


def test_robust_solve_equals_per_factor_path(calibration_solution):
    """A robust solve (from the least-squares solution, as reliability.robust_resolve does)
    through the bulk path reaches the per-factor path's solution."""
    asm = _calibration(robust=gtsam.noiseModel.mEstimator.Huber.Create(1.0))
    adj = asm.adjustment

    def run(fast):
        return solve(asm.graph, calibration_solution, asm.variables, list(asm.point_keys.values()), adj.what,
                     asm.nonpoint_keys, error=asm.error if fast else None,
                     linearize=asm.linearize if fast else None, diagonal=asm.hessian_diagonal if fast else None)

    fast, ref = run(True), run(False)
    assert fast.result.converged and ref.result.converged
    assert len(fast.result.iterations) == len(ref.result.iterations)
    assert fast.result.error == pytest.approx(ref.result.error, rel=REL)
    # no Gauss-Newton polish here (the reweighted Gauss-Newton step is not a Newton step of
    # the robust cost and leaves the CCD model's domain from either path); the two LM runs
    # take the same steps to rounding (~4e-11 sigma apart)
    sig = np.sqrt(np.diag(ref.covariance))
    x = np.concatenate([fast.result.values.atVector(k) for k in asm.nonpoint_keys])
    x0 = np.concatenate([ref.result.values.atVector(k) for k in asm.nonpoint_keys])
    assert np.all(np.abs(x - x0) <= REL * sig), np.max(np.abs(x - x0) / sig)
    C = joint_covariance(asm.linearize(fast.result.values), asm.ordering, asm.nonpoint_keys)
    C0 = joint_covariance(asm.graph.linearize(fast.result.values), asm.ordering, asm.nonpoint_keys)
    _close(C / np.outer(sig, sig), C0 / np.outer(sig, sig))


def test_restricted_jacobians_equal_full(asm):
    """ImageObservations differentiates only the variable columns (ImageModel.residuals
    `need`, the orbit-attitude attitude factored through the angles): the same numbers as
    the full Jacobians' variable columns; a block without variables is not differentiated."""
    values = _moved(asm)
    for _, batch, _ in asm.batches:
        args = (batch.state(values), batch.ccd, batch.C, batch.L, batch.points(values))
        r0, J0 = batch.model.residuals(*args)
        r, J = batch.model.residuals(*args, need=batch.need)
        _close(r, r0, 1e-12)
        for role, idx in batch.need.items():
            if len(idx) == 0:
                assert role not in J
            else:
                _close(J[role], J0[role][:, :, idx], 1e-12)
        for role in set(J0) - set(batch.need):       # the CCD blocks and the point: whole
            _close(J[role], J0[role], 1e-12)


def test_orbit_attitude_rates_with_lever_arm_and_mounting():
    """The rates form of the orbit-attitude exterior (every column of every block, a non-zero
    boresight and lever arm) equals its full Jacobians."""
    asm = _strip()
    batch = asm.batches[0][1]
    values = _moved(asm)
    state = batch.state(values)
    state["mounting"] = np.array([2e-3, -1e-3, 3e-3, 0.8, -0.5, 1.2])
    args = (state, batch.ccd, batch.C, batch.L, batch.points(values))
    r0, J0 = batch.model.residuals(*args)
    need = {role: np.arange(np.size(state[role])) for role in batch.blocks}
    r, J = batch.model.residuals(*args, need=need)
    _close(r, r0, 1e-12)
    assert set(J) == set(J0)
    for role in J0:
        _close(J[role], J0[role], 1e-12)
