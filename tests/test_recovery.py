"""Estimators recover a known truth within the covariance they report.

The truth of each platform model is a parameter set of that model (conftest.model_truth);
observations are generated from it by ground-to-image, then noise is added.
"""

import numpy as np
import pytest

from pbcal.factors.platform_models import PLATFORM_MODELS
from pbcal.graphs.builders.orientation import orient_image


def truth_vector(truth, result):
    """Truth values of the estimated parameters, in result.parameter_names order."""
    vals = {k: v for k, (v, _) in truth.estimates.items()}
    return np.array([vals[n] for n in result.parameter_names])


def estimate_vector(result):
    vals = {k: v for k, (v, _) in result.estimates().items()}
    return np.array([vals[n] for n in result.parameter_names])


@pytest.mark.parametrize("view", ["nadir", "backward"])
@pytest.mark.parametrize("name", list(PLATFORM_MODELS))
def test_noise_free_recovers_truth(model_truth, name, view):
    truth = model_truth(name, view)
    res = orient_image(truth.job)
    cp = res.checkpoints
    assert np.max(np.abs(cp.error_enu)) < 1e-3, f"checkpoint errors {np.abs(cp.error_enu).max():.2e} m"
    assert res.rmse_x < 1e-9 and res.rmse_y < 1e-9          # < 1e-4 px
    sig = np.sqrt(np.diag(res.covariance))
    assert np.all(np.abs(estimate_vector(res) - truth_vector(truth, res)) < 1e-3 * sig)


@pytest.mark.parametrize("name", list(PLATFORM_MODELS))
def test_noisy_within_4_sigma(model_truth, name):
    truth = model_truth(name, "nadir")
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(10):
        res = orient_image(truth.noisy_job(rng))
        z = (estimate_vector(res) - truth_vector(truth, res)) / np.sqrt(np.diag(res.covariance))
        worst = max(worst, np.max(np.abs(z)))
    assert worst < 4.0, f"{name}: largest normalised error {worst:.2f}"


@pytest.mark.slow
@pytest.mark.parametrize("name,view,distribution", [("K1", "nadir", 1), ("P2", "backward", 2)])
def test_chi_square_acceptance_rate(model_truth, name, view, distribution):
    """sigma0^2 passes the two-sided 95 % chi-square test in about 95 % of seeds."""
    truth = model_truth(name, view, distribution)
    rng = np.random.default_rng(11)
    rate = np.mean([orient_image(truth.noisy_job(rng)).chi2.passed for _ in range(150)])
    print(f"{name} {view} D{distribution}: chi-square pass rate {rate:.3f} over 150 seeds")
    assert 0.90 <= rate <= 0.99


def normalised_errors(truth, rng, n, sigma_px, sigma_ground):
    z = []
    for _ in range(n):
        res = orient_image(truth.noisy_job(rng, sigma_px, sigma_ground))
        z.append((estimate_vector(res) - truth_vector(truth, res)) / np.sqrt(np.diag(res.covariance)))
    return np.array(z)


@pytest.mark.slow
@pytest.mark.parametrize("name,sigma_px,sigma_ground", [("ON1", 1.0, 0.5), ("K1", 0.01, 0.005)])
def test_reported_sigmas_are_honest(model_truth, name, sigma_px, sigma_ground):
    """Every parameter's normalised error (estimate - truth) / sigma has unit variance.

    The position-rotation models in ECEF (K/J2) are nearly collinear (a rotation of the
    camera about the scene trades against a shift of the position, the PRISM paper section 4): at
    1 px noise the spread of Z0, omega, phi, kappa is about half the linearised variance
    (the valley is curved), so their honesty is checked in the linear regime (0.01 px);
    the well-conditioned ON1 is checked at the realistic 1 px / 0.5 m.
    """
    truth = model_truth(name, "nadir")
    z = normalised_errors(truth, np.random.default_rng(5), 150, sigma_px, sigma_ground)
    mean_z2 = np.mean(z * z, axis=0)
    print(f"{name} at {sigma_px} px: mean z^2 per parameter {np.round(mean_z2, 2).tolist()}")
    assert np.all((mean_z2 > 0.7) & (mean_z2 < 1.35))
