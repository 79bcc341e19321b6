"""Shared fixtures: the simulated PRISM scene, scenes whose truth is a platform model, and
the job folders of `pbcal simulate`.

`model_truth` gives, for a platform model and view, a truth parameter set of that model (the
model fitted to the noise-free physical scene), exact observations of all 23 points
generated from it by ground-to-image, and a function that makes a noisy job from them.

`simulated_job` copies a job folder of `pbcal simulate` (and, if asked, its solved result)
that is simulated and solved once per session, so that the test files which all start from
the same simulated job do not each simulate and solve it again.
"""

import pbcal  # noqa: F401  (first: sets the BLAS thread default before numpy loads)

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from pbcal.factors.platforms import platform
from pbcal.factors.sensor_model import ImageModel
from pbcal.graphs.cli import main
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


class SimulatedJobs:
    """Job folders of `pbcal simulate SCENARIO -q` (seed 0), each written once per session,
    solved once by `pbcal run job.toml -q --no-history` when a test asks for the result."""

    def __init__(self, base: Path):
        self.base = base

    def _folder(self, scenario: str, solved: bool) -> Path:
        folder = self.base / (f"{scenario}-solved" if solved else scenario)
        if not folder.exists():
            assert main(["simulate", scenario, "-o", str(folder), "-q"]) == 0
            if solved:
                assert main(["run", str(folder / "job.toml"), "-q", "--no-history"]) == 0
        return folder

    def copy(self, scenario: str, dest: Path, solved: bool = False) -> Path:
        """`dest`: a copy of the simulated folder of `scenario` (with its result folder
        `result/` if `solved`; its results.json names the shared job file, which no test
        changes). The test may change everything in its copy."""
        shutil.copytree(self._folder(scenario, solved), dest)
        return dest


@pytest.fixture(scope="session")
def simulated_job(tmp_path_factory) -> SimulatedJobs:
    return SimulatedJobs(tmp_path_factory.mktemp("simulated"))


@pytest.fixture(scope="session")
def postgres_url():
    """The URL of a database on a temporary PostgreSQL server of this test session (one per
    xdist worker; tests/postgres.py), stopped when the session ends."""
    from postgres import temporary_server
    with temporary_server() as url:
        yield url


@pytest.fixture(scope="module")
def strip_assembly():
    """A small assembled strip (2 nadir scenes, one forward and one backward, 300 tie
    points, interior free), one per test module (it is evaluated in place)."""
    from pbcal.graphs.adjustment.assembler import assemble
    from pbcal.graphs.builders.strip import strip_adjustment, triplet_job
    from pbcal.scenarios.triplet import simulate_triplet_strip
    strip = simulate_triplet_strip(seed=0, n_points=300, spacing=0.5,
                                   scenes_of_view={"nadir": 2, "forward": [0], "backward": [1]})
    return assemble(strip_adjustment(triplet_job(strip, "rich", "shared", interior="free")))
