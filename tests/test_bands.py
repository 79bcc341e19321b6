"""Multi-band cameras and band alignment (factors.band_alignment, the assembler's band
blocks, calibration_design rules 7-9): analytic Jacobians against differences, the band
timing, the design refusals, and the recovery of injected band misalignments by a
band-to-band calibration run (scenarios.multispectral)."""

import numpy as np
import pytest

from pbcal.factors.band_alignment import BAND, BandInterior, time_of, time_separation
from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.parameters import FIXED, FREE
from pbcal.factors.sensor_model import ATTITUDE, POINT, TRAJECTORY, ImageModel
from pbcal.graphs.experiments.band_runs import BandConfig, band_job, registration, truth_of
from pbcal.graphs.builders.calibration import calibrate, calibration_adjustment
from pbcal.graphs.adjustment.estimability import SingularDesignError
from pbcal.scenarios.multispectral import MS_PIXEL, multispectral_camera, simulate_band_field

from test_jacobians import assert_jac, central


@pytest.fixture(scope="module")
def bf():
    return simulate_band_field(0)


def _model_state(bf):
    p = bf.field.passes[0]
    st = dict(p.truth)
    st[INTERIOR] = st[INTERIOR] + np.array([1e-6, -2e-6, 0, 0, 0, 0, 0, 0, 1e-5, -2e-5])
    return ImageModel(bf.camera, p.platform), st


def test_band_interior_jacobians(bf):
    model, st = _model_state(bf)
    for b in range(1, len(bf.camera.band_names)):
        interior = BandInterior(bf.camera, b)
        C = np.array([3.0, 900.0, 1800.0, 2700.0, 3620.0])
        ccd = interior.band_camera.layout.ccd_of_column(C)

        def xy(s, C=C):
            x, y, _ = interior.correct(s, ccd, C)
            return np.stack([x, y], -1)
        _, _, J = interior.correct(st, ccd, C)
        assert sorted(J) == sorted([INTERIOR, BAND])

        def by_band(v):
            q = np.array(st[BAND], dtype=float)
            q[b] = v
            return xy({**st, BAND: q})
        h = 1e-9 / np.maximum(np.max(np.abs(J[BAND]), axis=(0, 1)), 1e-300)
        assert_jac(J[BAND], central(by_band, st[BAND][b], h))
        hi = 1e-9 / np.maximum(np.max(np.abs(J[INTERIOR]), axis=(0, 1)), 1e-300)
        cols = [0, 1, 2, 3, 8, 9]
        Jn = central(lambda v: xy({**st, INTERIOR: v}), st[INTERIOR], hi)
        assert_jac(J[INTERIOR][:, :, cols], Jn[:, :, cols])
        dC = interior.column_derivative(st, ccd, C)
        assert_jac(dC, (xy(st, C + 1e-3) - xy(st, C - 1e-3)) / 2e-3)


def test_mixed_band_residual_jacobians(bf):
    """ImageModel.residuals over observations of several bands: every role's Jacobian
    (the band rows read their own band block, the PAN rows the CCD blocks) by differences."""
    model, st = _model_state(bf)
    X = bf.X_features[:5]
    band = np.array([0, 1, 2, 3, 4])
    obs = [model.band_model(b).ground_to_image(st, X[i:i + 1]) for i, b in enumerate(band)]
    ccd = np.concatenate([o[0] for o in obs])
    C, L = np.concatenate([o[1] for o in obs]), np.concatenate([o[2] for o in obs])
    Xm = X + np.array([15.0, -20.0, 9.0])
    r, J = model.residuals(st, ccd, C, L, Xm, band=band)
    for role in (TRAJECTORY, ATTITUDE, INTERIOR, BAND, CCD):
        assert role in J
    for role in (TRAJECTORY, ATTITUDE):
        h = 1e-7 / np.maximum(np.max(np.abs(J[role]), axis=(0, 1)), 1e-300)
        assert_jac(J[role], central(lambda q, role=role: model.residuals({**st, role: q}, ccd, C, L, Xm, band=band)[0],
                                    st[role], h))
    for i, b in enumerate(band):
        def by_band(v, i=i, b=b):
            q = np.array(st[BAND], dtype=float)
            q[b] = v
            return model.residuals({**st, BAND: q}, ccd, C, L, Xm, band=band)[0][i]
        if b == 0:
            assert np.all(J[BAND][i] == 0) and np.any(J[CCD][i] != 0)
            continue
        assert np.all(J[CCD][i] == 0)
        h = 1e-9 / np.maximum(np.max(np.abs(J[BAND][i]), axis=0), 1e-300)
        assert_jac(J[BAND][i], central(by_band, st[BAND][b], h))
        hp = 1e-7 / np.max(np.abs(J[POINT]))

        def by_point(x, i=i):
            Xi = Xm.copy()
            Xi[i] = x
            return model.residuals(st, ccd, C, L, Xi, band=band)[0][i]
        assert_jac(J[POINT][i], central(by_point, Xm[i], [hp] * 3))


def test_bands_see_a_point_later_by_their_line_delay(bf):
    """The MS bands trail the PAN (negative dx): a ground point is seen later, by about the
    band's line delay, and the time separation of the pair is explicit."""
    model, st = _model_state(bf)
    X = bf.X_features[:4]
    _, _, L0 = model.ground_to_image(st, X)
    for b, band in enumerate(bf.camera.bands, start=1):
        _, _, Lb = model.band_model(b).ground_to_image(st, X)
        dt = time_separation(bf.camera, np.zeros(4), L0, np.full(4, b), Lb)
        assert np.all(dt > 0)
        np.testing.assert_allclose(dt, band.line_delay, rtol=0.02)
        np.testing.assert_allclose(time_of(bf.camera, np.full(4, b), Lb), band.line_delay + Lb * band.line_period)
        assert band.line_period == pytest.approx(4 * bf.camera.line_period)


def test_band_alignment_recovered_within_its_covariance(bf):
    job = band_job(bf)
    res = calibrate(job)
    est, sig = res.estimates(), res.sigmas()
    truth = truth_of(bf)
    assert len(truth) == 16
    z = np.array([(est[k][0] - v) / sig[k] for k, v in truth.items()])
    assert np.all(np.abs(z) < 3.5), z
    assert 0.8 < res.sigma0_sq < 1.2
    # band shifts of about 1 MS pixel; their sigmas a few thousandths of a pixel
    assert max(sig[f"band_{n}.shift_x"] for n in ("B", "G", "R", "NIR")) < 0.01 * MS_PIXEL
    model, after = res.models[job.images[0].name], res.states[job.images[0].name]
    before = {**after, BAND: np.zeros_like(after[BAND])}
    for b in range(1, 5):
        m0, _ = registration(bf, model, before, b)
        m1, expected = registration(bf, model, after, b, np.zeros((4, 4)))
        assert m0 > 0.5 and m1 < 1.3 * expected and m1 < 0.12


def test_joint_calibration_recovers_bands_and_camera():
    """ABE jointly with the PAN interior, CCD and mounting blocks (dense target field)."""
    from pbcal.graphs.experiments.band_runs import FIELDS, calibrate_bands
    from pbcal.graphs.experiments.calibration_runs import truth_of as camera_truth
    bf = simulate_band_field(21, **FIELDS["joint"])       # a seed that needs the preliminary start
    config = BandConfig(camera="joint")
    res = calibrate_bands(band_job(bf, config), config)
    assert 0.8 < res.sigma0_sq < 1.2
    est, sig = res.estimates(), res.sigmas()
    truth = {**truth_of(bf), **{k: v for k, v in camera_truth(bf.field).items() if k in sig}}
    assert len(truth) > 16 + 20
    z = {k: (est[k][0] - v) / sig[k] for k, v in truth.items()}
    assert max(map(abs, z.values())) < 4.0, sorted(z.items(), key=lambda kv: -abs(kv[1]))[:3]


def test_reference_band_alignment_is_the_datum(bf):
    job = band_job(bf)
    job.bands[0] = job.bands[0].with_mode("shift_y", FREE)
    with pytest.raises(SingularDesignError, match="datum of the band alignment"):
        calibration_adjustment(job)


def test_along_track_shift_needs_heights(bf):
    """Band-to-band tie points of a single pass and no GCP in the band: shift_x is not
    separable from their heights (refused); shift_y, rotation and scale alone are fine."""
    job = band_job(bf)
    job.images = job.images[:1]
    with pytest.raises(SingularDesignError, match="along-track shift"):
        calibration_adjustment(job)
    job = band_job(bf, BandConfig(bands={"shift_x": FIXED, "shift_y": FREE, "rotation": FREE, "scale": FREE}))
    job.images = job.images[:1]
    calibration_adjustment(job)


def test_camera_refuses_unknown_bands():
    cam = multispectral_camera()
    assert cam.band_names == ("PAN", "B", "G", "R", "NIR")
    np.testing.assert_array_equal(cam.band_index(["NIR", "PAN"]), [4, 0])
    with pytest.raises(ValueError, match="unknown band"):
        cam.band_index(["SWIR"])
    with pytest.raises(ValueError, match="band indices"):
        cam.check_band([0, 7], 2)
