"""The structured elimination (graphs.adjustment.schur: points first as 3x3 blocks, Cholesky of the
reduced system) against GTSAM's linearisation of one CustomFactor per observation and its
QR elimination: the same normal equations, error, damped step, linear error, undamped
decrease, covariance of the non-point blocks and of the ground points, to 1e-9 relative;
the rule that decides when the structure applies; the solve step through it."""

import dataclasses

import gtsam
import numpy as np
import pytest

from pbcal.factors.band_alignment import BAND
from pbcal.factors.interior import CCD
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.experiments.band_runs import BandConfig, band_job
from pbcal.graphs.builders.calibration import calibration_adjustment
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.adjustment.covariance import joint_covariance, point_covariances
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.adjustment.ground import GroundPoints
from pbcal.graphs.experiments.jitter_runs import PRIOR_SIGMA_PX, jitter_adjustment, jitter_series
from pbcal.graphs.adjustment.estimability import SingularDesignError, check_rank, check_rank_structured
from pbcal.graphs.adjustment.optimizer import GraphSystem, LMParams, hessian_diagonal, key_dimensions
from pbcal.graphs.builders.orientation import orientation_adjustment
from pbcal.graphs.adjustment.schur import MIN_SURVEYED_POINTS, PointSchur
from pbcal.graphs.adjustment.solve import solve
from pbcal.graphs.builders.strip import build_strip, strip_adjustment, triplet_job
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.jitter import IFOV, simulate_jitter_scene, sinusoid
from pbcal.scenarios.multispectral import simulate_band_field
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.triplet import simulate_triplet_strip

REL = 1e-9


def _single():
    return assemble(orientation_adjustment(scene_job(simulate_prism_scene(0), "nadir", "K1", 1)))


def _strip():
    return build_strip(triplet_job(simulate_triplet_strip(0, n_points=300), "rich", "shared", interior="free"))


def _robust_strip():
    """Per-image trajectories, a Huber kernel, and values where some residuals exceed it."""
    adj = strip_adjustment(triplet_job(simulate_triplet_strip(0, n_points=200), "poor", "per-image"))
    return assemble(dataclasses.replace(adj, robust=gtsam.noiseModel.mEstimator.Huber.Create(0.5)))


def _bands():
    """A multispectral band-to-band job (PAN targets, band-to-band tie points) with the PAN's
    interior and CCD blocks free beside the band alignment: observations read a CCD block
    (reference band) or a band block (further bands), grouped by (image, CCD, band)."""
    asm = assemble(calibration_adjustment(band_job(simulate_band_field(0), BandConfig(camera="joint"))))
    fams = {f for _, b, _ in asm.batches for f, fam in b.family_blocks.items() if any(k is not None for _, k in fam)}
    assert fams == {CCD, BAND} and asm.tie_ids
    return asm


def _jitter():
    """A staggered scene with jitter knots (graphs.experiments.jitter_runs) whose loose-survey parallax
    points (sigma 20 m) are made tie points, so that the structure applies: observations read
    the 4 knots of their support, grouped by (image, CCD, knot interval)."""
    jit = sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0))
    scene = simulate_jitter_scene(jit, 1, n_lines=1200, tie_every=10)
    adj = jitter_adjustment(scene, jitter_series(scene, 8.0, PRIOR_SIGMA_PX * IFOV))
    g = adj.ground
    keep = [i for i, p in enumerate(g.ids) if np.max(g.sigma[i]) < 1.0 or p in adj.check_ids]
    ground = GroundPoints([g.ids[i] for i in keep], np.asarray(g.X)[keep], np.asarray(g.sigma)[keep])
    asm = assemble(dataclasses.replace(adj, ground=ground, gcp_ids=[p for p in adj.gcp_ids if p in ground.ids]))
    assert asm.tie_ids and asm.batches[0][1].knot_keys is not None
    return asm


CASES = {"strip": _strip, "robust strip, per-image trajectories": _robust_strip}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    return _perturbed(CASES[request.param]())


@pytest.fixture(scope="module")
def band_case():
    return _perturbed(_bands())


def _perturbed(asm):
    """(asm, values near its start, the Schur system there, GTSAM's linear graph there)."""
    rng = np.random.default_rng(1)
    zero, delta = asm.values.zeroVectors(), gtsam.VectorValues()
    for k in asm.values.keys():
        delta.insert(k, 1e-4 * rng.standard_normal(zero.at(k).size))
    values = asm.values.retract(delta)
    assert asm.schur
    ref = asm.graph.linearize(values)
    dims = key_dimensions(values)
    return asm, values, asm.schur.linearize(values), GraphSystem(ref, asm.ordering, True, hessian_diagonal(ref, dims),
                                                                 values.zeroVectors())


def _close(a, b, rel=REL):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = max(np.abs(b).max(), 1e-300)
    assert np.abs(a - b).max() <= rel * scale, np.abs(a - b).max() / scale


def _columns(asm, dims):
    """Column offsets of every key in GaussianFactorGraph.jacobian()'s (sorted key) order."""
    keys = sorted(dims)
    return dict(zip(keys, np.cumsum([0] + [dims[k] for k in keys])[:-1].tolist()))


def _dense(system, asm, dims):
    """The Schur system's H = A'A and g = A'b as dense matrices in sorted key order."""
    col = _columns(asm, dims)
    n = sum(dims.values())
    H, g = np.zeros((n, n)), np.zeros(n)
    sc = system.schur
    cidx = np.concatenate([col[k] + np.arange(dims[k]) for k in sc.nonpoint_keys])
    pidx = np.array([col[k] + np.arange(3) for k in sc.point_keys])
    for p, ix in enumerate(pidx):
        H[np.ix_(ix, ix)] = system.U[p]
        g[ix] = system.gp[p]
    H[np.ix_(cidx, cidx)] = system.V
    g[cidx] = system.gc
    for grp, Wg in zip(sc._groups, system.W):
        for p, Wi in zip(grp["p"], Wg):
            H[np.ix_(pidx[p], cidx[grp["cols"]])] += Wi
            H[np.ix_(cidx[grp["cols"]], pidx[p])] += Wi.T
    return H, g


def test_same_normal_equations(case):
    asm, values, fast, ref = case
    A0, b0 = ref.graph.jacobian()
    H, g = _dense(fast, asm, key_dimensions(values))
    _close(H, A0.T @ A0)
    _close(g, A0.T @ b0)
    assert fast.base == pytest.approx(ref.base, rel=REL)


def test_band_to_band_job_equals_gtsam(band_case):
    """The multispectral band-to-band job (CCD groups of the PAN, band groups of B, G, R, NIR):
    normal equations, base error, LM steps with their linear error to 1e-9. Covariances to
    2e-9: this design's column-normalised condition is 1.9e3 (interior, CCD shifts and
    mounting against the attitude), so the normal equations carry eps cond^2 ~ 8e-10
    (measured 1.06e-9 against GTSAM's QR). The undamped step is not compared: in its
    weakest block (mounting) the normal equations leave 7e-6 relative to QR."""
    asm, values, fast, ref = band_case
    test_same_normal_equations(band_case)
    test_same_step_and_linear_error(band_case, 1e-3)
    test_same_covariances(band_case, rel=2e-9)


def test_jitter_knots_in_the_reduced_system():
    """The jitter knots are non-point blocks of the reduced system: normal equations, base
    error, the LM step and its linear error equal GTSAM's to 1e-9. Covariances are not
    compared on this scene: its tie points are seen by one image only (heights from the
    stagger parallax), where GTSAM's own point marginals fail as indeterminate."""
    case = _perturbed(_jitter())
    test_same_normal_equations(case)
    test_same_step_and_linear_error(case, 1e-3)


@pytest.mark.parametrize("lam", [1e-3, 1e-6, 0.0])
def test_same_step_and_linear_error(case, lam):
    """The damped step to 1e-9; with lambda -> 0 to 1e-8: there the normal equations' squared
    condition shows (the bench strip: 5e-9 from GTSAM's QR at lambda 1e-6 and 0)."""
    asm, values, fast, ref = case
    params = LMParams()
    step = fast.step(lam, params)
    delta = ref.step(lam, params)
    got = fast.vector_values(step)
    for k in values.keys():
        _close(got.at(k), delta.at(k), REL if lam >= 1e-3 else 1e-8)
    assert fast.error(step) == pytest.approx(ref.error(delta), rel=REL)
    v, v0 = fast.retract(values, step), ref.retract(values, delta)
    for k in asm.point_keys.values():
        _close(v.atPoint3(k), v0.atPoint3(k), 1e-12)


def test_same_undamped_decrease(case):
    _, _, fast, ref = case
    assert fast.undamped_decrease() == pytest.approx(ref.undamped_decrease(), rel=1e-8)


def test_same_covariances(case, rel=REL):
    asm, values, fast, ref = case
    keys = asm.nonpoint_keys
    C, C0 = fast.covariance(keys), joint_covariance(ref.graph, asm.ordering, keys)
    s = np.sqrt(np.diag(C0))
    _close(C / np.outer(s, s), C0 / np.outer(s, s), rel)
    points = list(asm.point_keys.values())[:25] + list(asm.point_keys.values())[-5:]
    P = fast.point_covariances(points, keys)
    P0 = point_covariances(ref.graph, asm.ordering, keys, points)
    for a, b in zip(P, P0):
        s = np.sqrt(np.diag(b))
        _close(a / np.outer(s, s), b / np.outer(s, s), rel)


def test_structure_rule():
    """The structure applies to ground points with priors on one point or non-point keys only."""
    pk, other = gtsam.symbol("P", 0), gtsam.symbol("T", 0)
    priors = gtsam.NonlinearFactorGraph()
    priors.add(gtsam.PriorFactorPoint3(pk, gtsam.Point3(1, 2, 3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    priors.add(gtsam.PriorFactorVector(other, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0)))
    tie = gtsam.symbol("P", 1)
    assert PointSchur.applies(priors, [pk, tie], [tie])
    assert not PointSchur.applies(priors, [], [])                   # no ground points
    assert not PointSchur.applies(priors, [pk], [])                 # GCPs only: GTSAM's QR
    many = [gtsam.symbol("P", i) for i in range(MIN_SURVEYED_POINTS)]
    assert PointSchur.applies(priors, many, [])                     # many surveyed points (DEM-tied ties)
    assert not PointSchur.applies(priors, many[:-1], [])
    coupled = gtsam.NonlinearFactorGraph()
    coupled.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, 1.0), [pk, other], lambda *a: np.zeros(1)))
    assert not PointSchur.applies(coupled, [pk, tie], [tie])        # a prior couples a point and a block
    assert not _single().schur                                      # single image (GCPs only): GTSAM
    assert not assemble(calibration_adjustment(field_job(simulate_calibration_field(0)))).schur   # no tie points


@pytest.mark.parametrize("make", [_strip, _bands], ids=["strip", "band-to-band"])
def test_solve_through_the_structure_equals_gtsam_elimination(make):
    """The solve step with the structured system reaches GTSAM's solution and covariance.

    Both stop when the error decreases by less than relative_tol * error, so each end point
    lies within about that of the minimum; a parameter's difference in sigmas is bounded by
    the whitened distance, |dx_i| / sigma_i <= sqrt(dx' Lambda dx), i.e. by
    2 sqrt(2 relative_tol * error) between the two end points."""
    asm = make()
    adj = asm.adjustment

    def run(structured):
        return solve(asm.graph, asm.values, asm.variables, list(asm.point_keys.values()), adj.what,
                     asm.nonpoint_keys, error=asm.error, linearize=asm.linearize, diagonal=asm.hessian_diagonal,
                     system=asm.schur.linearize if structured else None)

    fast, ref = run(True), run(False)
    assert fast.result.converged and ref.result.converged
    assert fast.result.error == pytest.approx(ref.result.error, rel=1e-8)
    sig = np.sqrt(np.diag(ref.covariance))
    x = np.concatenate([fast.result.values.atVector(k) for k in asm.nonpoint_keys])
    x0 = np.concatenate([ref.result.values.atVector(k) for k in asm.nonpoint_keys])
    bound = 2 * np.sqrt(2 * LMParams().relative_tol * ref.result.error)
    assert np.all(np.abs(x - x0) <= bound * sig), (np.max(np.abs(x - x0) / sig), bound)
    _close(fast.covariance / np.outer(sig, sig), ref.covariance / np.outer(sig, sig), 1e-6)
    assert fast.result.linear.size() == ref.result.linear.size()    # the graph is still there on demand


def test_structured_rank_check_equals_check_rank(case):
    """estimability.check_rank_structured (from the normal equations) finds the condition
    number of check_rank (QR of the reduced Jacobian in GTSAM)."""
    asm, values, fast, ref = case
    dims = key_dimensions(values)
    names = {k: asm.variables.names(k) for k in asm.nonpoint_keys}
    names.update({k: [f"{p}.{a}" for a in "XYZ"] for p, k in asm.point_keys.items()})
    c0 = check_rank(ref.graph, names, dims, point_keys=list(asm.point_keys.values()))
    assert check_rank_structured(fast, names) == pytest.approx(c0, rel=1e-6)


def test_structured_rank_check_finds_the_defect():
    """Per-image trajectories with priors 1e9 times looser and no GCP (the datum of the block
    is left free): both checks refuse the design with the same number of undetermined
    directions (each names a basis of the null space; the bases may differ)."""
    asm = build_strip(triplet_job(simulate_triplet_strip(0, n_points=200), "none", "per-image", interior="free",
                                  orbit_sigma_scale=1e9))
    values = asm.values
    dims = key_dimensions(values)
    names = {k: asm.variables.names(k) for k in asm.nonpoint_keys}
    names.update({k: [f"{p}.{a}" for a in "XYZ"] for p, k in asm.point_keys.items()})
    with pytest.raises(SingularDesignError) as ref:
        check_rank(asm.linearize(values), names, dims, point_keys=list(asm.point_keys.values()))
    with pytest.raises(SingularDesignError) as fast:
        check_rank_structured(asm.schur.linearize(values), names)
    assert str(fast.value).split(";")[0].split(":")[0] == str(ref.value).split(";")[0].split(":")[0]
    assert "the design is singular (4 undetermined" in str(fast.value)


def test_covariance_blocks_are_the_joint_covariance_on_the_coupled_pairs():
    """SchurSystem.covariance_blocks (the selected inverse a report reads) holds, for every pair
    of non-point keys that S couples and for every key with itself, the block of the joint
    covariance of all non-point keys."""
    asm = _strip()
    system = asm.schur.linearize(asm.values)
    blocks = system.covariance_blocks()
    full = system.covariance(asm.nonpoint_keys)
    sc = asm.schur
    assert {(k, k) for k in sc.nonpoint_keys} <= set(blocks)
    for (a, b), B in blocks.items():
        ia, ib = (sc.offset[k] + np.arange(sc.dims[k]) for k in (a, b))
        sd = np.sqrt(np.outer(np.diag(full)[ia], np.diag(full)[ib]))
        assert np.max(np.abs(B - full[np.ix_(ia, ib)]) / sd) < REL


def test_structured_linearisation_keeps_no_second_copy_of_the_jacobians():
    """After PointSchur.linearize each batch holds its residuals only (the rows of the system are
    the one copy of the Jacobians); residuals() (no Jacobian computed) equals evaluate's, and an
    evaluate after the release computes the same Jacobians again."""
    asm = _strip()
    first = [b.evaluate(asm.values) for _, b, _ in asm.batches]
    first = [(r.copy(), [J.copy() for J in Js[0]], Js[2].copy()) for r, Js in first]
    asm.schur.linearize(asm.values)
    assert all(b._J is None for _, b, _ in asm.batches)
    for (_, b, _), (r, Ji, Jp) in zip(asm.batches, first):
        assert np.array_equal(b.residuals(asm.values), r)
        r2, (Ji2, _, Jp2, _) = b.evaluate(asm.values)
        assert np.array_equal(r2, r) and np.array_equal(Jp2, Jp)
        assert all(np.array_equal(a, c) for a, c in zip(Ji, Ji2))
    fresh = asm.values.retract(asm.values.zeroVectors())        # a new Values object: residuals alone
    for _, b, _ in asm.batches:
        assert np.allclose(b.residuals(fresh), b.evaluate(fresh)[0], rtol=0, atol=1e-15)
