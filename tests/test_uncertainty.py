"""Covariance products, error ellipses, pixel <-> ground propagation, pre-analysis."""

import numpy as np
import pytest

from pbcal.graphs.experiments import montecarlo as M
from pbcal.graphs.analysis import preanalysis as P
from pbcal.graphs.experiments import preanalysis_studies as PS
from pbcal.graphs.analysis import uncertainty as U
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.builders.orientation import orient_image


@pytest.fixture(scope="module", params=["K1", "P2"])
def solved(request, scene):
    return orient_image(scene_job(scene, "nadir", request.param, 1))


def test_covariance_products_are_labelled(solved):
    cp = U.covariance_products(solved)
    assert cp.blocks == ["trajectory", "attitude"]
    j, js = cp.joint(), cp.joint(scaled=True)
    assert "unscaled" in j.label and "scaled by" in js.label
    np.testing.assert_allclose(js.matrix, j.matrix * solved.sigma0_sq)
    b = cp.block("attitude")
    assert all(n.startswith("attitude.") for n in b.names)
    np.testing.assert_allclose(np.diag(b.correlation), 1.0)
    assert b.sigmas == {n: solved.sigmas()[n] for n in b.names}
    with pytest.raises(ValueError, match="no block"):
        cp.block("mounting")


def test_error_ellipse_orientation():
    e = U.error_ellipse(np.diag([1.0, 4.0]))          # E, N: major axis along North
    np.testing.assert_allclose(e.semi_axes, [2.0, 1.0])
    assert min(e.azimuth_deg, 180 - e.azimuth_deg) < 1e-9
    e = U.error_ellipse(np.diag([9.0, 1.0]), confidence=0.95)
    assert abs(e.azimuth_deg - 90.0) < 1e-9 and abs(e.k - np.sqrt(5.991464547)) < 1e-6
    assert U.error_ellipse(np.eye(3)).semi_axes.shape == (3,)


def test_pixel_to_ground_analytic_equals_central_differences(solved):
    pr = U.Propagator(solved.solution)
    C, L = np.array([300.0, 7000.0, 13000.0]), np.array([500.0, 8000.0, 15000.0])
    a = pr.ground_of_pixel(C, L, height=420.0)
    n = pr.ground_of_pixel(C, L, height=420.0, method="numeric")
    sa = np.sqrt(np.diagonal(a.cov_enu, axis1=1, axis2=2)[:, :2])
    sn = np.sqrt(np.diagonal(n.cov_enu, axis1=1, axis2=2)[:, :2])
    print(f"{solved.model}: sigma E, N of 3 pixels at 420 m (analytic) {np.round(sa, 3).tolist()} m; "
          f"{a.label}; method {a.method}")
    np.testing.assert_allclose(sa, sn, rtol=1e-4)
    assert np.all(np.abs(a.cov_enu[:, 2, 2]) < 1e-6 * a.cov_enu[:, 0, 0])   # stays on the surface


def test_ground_to_image_inverts_pixel_to_ground(solved):
    """The parameter part of the image-space covariance of a ground point maps back to the
    ground covariance of its pixel: Sigma_G = K_px Sigma_CL K_px' (first order)."""
    pr = U.Propagator(solved.solution, sigma0_sq=solved.sigma0_sq)
    g = pr.ground_of_pixel([2000.0, 9000.0], [3000.0, 12000.0], height=400.0)
    im = pr.image_of_ground(g.points)
    np.testing.assert_allclose(im.C, [2000.0, 9000.0], atol=1e-5)
    m = pr.model
    G = m.frame.from_ecef(g.points)
    _, J = m.residuals(pr.state, im.ccd, im.C, im.L, G)
    from pbcal.factors.frames import ecef_to_geodetic, ellipsoid_normal
    lon, lat, _ = ecef_to_geodetic(g.points)
    dh = ellipsoid_normal(lon, lat) @ m.frame.rotation
    Ainv = np.linalg.inv(np.concatenate([J["point"], dh[:, None, :]], axis=1))
    Kp = -Ainv[:, :, :2] @ pr._pixel_jacobian(im.ccd, im.C, im.L, G)
    back = Kp @ im.cov_px @ np.swapaxes(Kp, 1, 2)
    R = U.enu_rotations(m.frame, g.points)
    np.testing.assert_allclose((R @ back @ np.swapaxes(R, 1, 2))[:, :2, :2], g.cov_enu[:, :2, :2], rtol=1e-5, atol=1e-6)
    with_pts = pr.image_of_ground(g.points, cov_enu=np.diag([0.25, 0.25, 0.25]))
    assert np.all(with_pts.cov_px[:, 0, 0] > im.cov_px[:, 0, 0])


def test_gcp_point_covariance_below_prior(solved):
    pid = next(iter(solved.solution.point_keys))
    X, S, label = U.point_covariance(solved, pid)
    s = np.sqrt(np.diag(S))
    print(f"GCP {pid}: posterior sigma E, N, U {np.round(s, 3).tolist()} m (prior 0.5 m), {label}")
    assert np.all(s <= 0.5 + 1e-9)
    with pytest.raises(ValueError, match="not a variable"):
        U.point_covariance(solved, "nope")


def test_preanalysis_matches_monte_carlo_spread():
    """Pre-analysis sigmas (plan without noise, linearised at the nominal state) against the
    spread of the estimates over noise seeds, per parameter (ON1, 1 px, 0.5 m; the report
    gives 200 seeds of the calibration field)."""
    job, _, _ = PS.planned_prism("ON1")
    pa = P.preanalysis(job, orient_image)
    trials = M.consistency(range(60), "prism:ON1", workers=2)
    rows = M.spread_table(trials, reference=pa.sigmas)
    ratios = np.array([r["reference_over_spread"] for r in rows])
    print("ON1 pre-analysis sigma / Monte-Carlo spread (60 seeds): "
          + ", ".join(f"{r['name']} {r['reference_over_spread']:.2f}" for r in rows))
    assert np.all((ratios > 0.7) & (ratios < 1.4))
    s = next(iter(pa.ground_sigma_enu.values()))
    print(f"expected checkpoint sigma E, N: mean {s[:, 0].mean():.2f}, {s[:, 1].mean():.2f} m")
    assert np.all(s[:, :2] > 0)


def test_preanalysis_refuses_noisy_job(scene):
    with pytest.raises(ValueError, match="not noise-free"):
        P.preanalysis(scene_job(scene, "nadir", "ON1", 1), orient_image)


def test_gcp_layouts():
    _, ids, X = PS.planned_prism("ON1")
    assert len(set(PS.gcp_layout(ids, X, 6, "spread"))) == 6
    with pytest.raises(ValueError, match="layout"):
        PS.gcp_layout(ids, X, 6, "random")


def test_propagation_through_jitter_knots():
    """A jittered image: the analytic pixel -> ground covariance includes the knots of each
    pixel's support and equals the central differences over every parameter (knots
    included). The knots' bias and drift trade against the product's attitude corrections
    (strong negative correlation), so leaving the knots out overstates a pixel's ground
    sigma several-fold."""
    from pbcal.graphs.adjustment.result import solve_adjustment
    from pbcal.graphs.adjustment.assembler import assemble
    from pbcal.graphs.experiments.jitter_runs import CASES, PRIOR_SIGMA_PX, case_scene, jitter_adjustment, jitter_series
    from pbcal.scenarios.jitter import IFOV
    scene = case_scene(CASES["prism-6.5hz"], 0, 1200)
    res = solve_adjustment(assemble(jitter_adjustment(scene, jitter_series(scene, 8.0, PRIOR_SIGMA_PX * IFOV))))
    pr = U.Propagator(res.solution, "nadir")
    C, L = np.array([3000.0, 7300.0, 12000.0]), np.array([300.0, 600.0, 900.0])
    a = pr.ground_of_pixel(C, L, height=420.0)
    n = pr.ground_of_pixel(C, L, height=420.0, method="numeric")
    np.testing.assert_allclose(a.cov_enu[:, :2, :2], n.cov_enu[:, :2, :2], rtol=1e-4, atol=1e-5 * a.cov_enu[0, 0, 0])
    knots = [i for i, nm in enumerate(pr.names) if nm.startswith("jitter")]
    pr.cov[knots, :] = pr.cov[:, knots] = 0.0                         # the knots left out
    b = pr.ground_of_pixel(C, L, height=420.0)
    assert np.all(np.trace(b.cov_enu, axis1=1, axis2=2) > 5 * np.trace(a.cov_enu, axis1=1, axis2=2))
    im = pr.image_of_ground(a.points)
    np.testing.assert_allclose(im.C, C, atol=1e-5)
