"""Shared fixtures: the simulated PRISM scene, and scenes whose truth is a platform model.

`model_truth` gives, for a platform model and view, a truth parameter set of that model (the
model fitted to the noise-free physical scene), exact observations of all 23 points
generated from it by ground-to-image, and a function that makes a noisy job from them.
"""

import pbcal  # noqa: F401  (first: sets the BLAS thread default before numpy loads)

import dataclasses

import numpy as np
import pytest

from pbcal.factors.platforms import platform
from pbcal.factors.sensor_model import ImageModel
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.builders.orientation import ImageMeasurements, orient_image
from pbcal.scenarios.prism import simulate_prism_scene


@pytest.fixture(scope="session")
def scene():
    return simulate_prism_scene(0)


@pytest.fixture(scope="session")
def exact_scene():
    s = simulate_prism_scene(0, sigma_px=0.0, sigma_ground=0.0)
    s.sigma_px, s.sigma_ground = 1.0, 0.5      # the sigmas the jobs assume
    return s


@dataclasses.dataclass
class ModelTruth:
    job: object            # noise-free job (exact observations from the model truth)
    estimates: dict        # truth: {label.name: (value, mode)} of the model
    model: ImageModel
    X_true: np.ndarray     # ECEF of all points
    C: np.ndarray
    L: np.ndarray

    def noisy_job(self, rng, sigma_px=1.0, sigma_ground=0.5):
        m = self.job.measurements
        C = self.C + rng.normal(0, sigma_px, self.C.shape)
        L = self.L + rng.normal(0, sigma_px, self.L.shape)
        ccd = self.model.camera.layout.ccd_of_column(C)
        meas = ImageMeasurements(m.point_ids, ccd, C, L, np.full(C.shape, sigma_px))
        X = self.X_true + rng.normal(0, sigma_ground, self.X_true.shape)
        ground = dataclasses.replace(self.job.ground, X=X, sigma=np.full(X.shape, sigma_ground))
        return dataclasses.replace(self.job, measurements=meas, ground=ground)


_cache = {}


@pytest.fixture(scope="session")
def model_truth(exact_scene):
    def make(model, view="nadir", distribution=1):
        key = (model, view, distribution)
        if key not in _cache:
            job = scene_job(exact_scene, view, model, distribution)
            gcp = exact_scene.distributions[distribution][0]
            origin = np.mean(exact_scene.X_true[gcp], axis=0)
            job = dataclasses.replace(job, local_origin=origin)
            fit = orient_image(job)
            model_ = ImageModel(job.camera, platform(model), fit.frame)
            X = exact_scene.X_true
            ccd, C, L = model_.ground_to_image(fit.state(), fit.frame.from_ecef(X))
            meas = ImageMeasurements(job.measurements.point_ids, ccd, C, L, np.ones(C.shape))
            exact = dataclasses.replace(job, measurements=meas)
            _cache[key] = ModelTruth(exact, fit.estimates(), model_, X, C, L)
        return _cache[key]
    return make
