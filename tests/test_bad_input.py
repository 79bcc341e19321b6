"""Bad input to orient_image stops with a ValueError (or subclass) whose message names the
problem -- never a traceback from inside GTSAM / numpy, never a silent wrong answer."""

import copy
import dataclasses

import numpy as np
import pytest

from pbcal.factors.interior import interior_block
from pbcal.graphs.adjustment.estimability import SingularDesignError
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.builders.orientation import orient_image
from pbcal.scenarios.prism import simulate_prism_scene


@pytest.fixture(scope="module")
def scene():
    return simulate_prism_scene(0)


@pytest.fixture(scope="module")
def jobs(scene):
    return {m: scene_job(scene, "backward", m, 1) for m in ("K1", "P1")}


@pytest.fixture
def job(jobs):
    """A fresh deep copy of the K1 job (distribution 1: 14 GCP + 9 checkpoints)."""
    return copy.deepcopy(jobs["K1"])


def _set(job, column, row, value):
    m = job.measurements
    a = np.array(getattr(m, column), dtype=float if column != "ccd" else None)
    a[row] = value
    setattr(m, column, a)
    return job


def _move(job, pid, delta):
    g = job.ground
    g.X = np.array(g.X, dtype=float)
    g.X[g.ids.index(pid)] += delta
    return job


def _drop_measurements(job, pid):
    m = job.measurements
    keep = [i for i, p in enumerate(m.point_ids) if p != pid]
    job.measurements = dataclasses.replace(
        m, point_ids=[m.point_ids[i] for i in keep], ccd=np.asarray(m.ccd)[keep],
        C=np.asarray(m.C)[keep], L=np.asarray(m.L)[keep], sigma_px=np.asarray(m.sigma_px)[keep])
    return job


def test_reference_job_solves(jobs):
    """The uncorrupted jobs solve, so each failure below is due to its corruption."""
    for j in jobs.values():
        res = orient_image(copy.deepcopy(j))
        assert res.converged and res.redundancy > 0


# 1. model name

def test_unknown_model_lists_known_models(job):
    job.model = "K3"
    with pytest.raises(ValueError, match=r"unknown platform model 'K3'.*K1, K2, J2-1, J2-2, ON1, ON2, P1, P2"):
        orient_image(job)


# 2. parameter modes

@pytest.mark.parametrize("model", ["P1", "K1"])
def test_free_interior_is_singular_and_names_parameters(jobs, model):
    job = copy.deepcopy(jobs[model])
    job.interior = interior_block(modes={"x0": "free", "y0": "free", "df": "free"})
    with pytest.raises(SingularDesignError, match="singular") as exc:
        orient_image(job)
    # a principal-point shift along track is a pitch rotation of the line of sight
    assert "interior.x0" in str(exc.value) and "attitude.phi" in str(exc.value)


def test_weighted_interior_is_not_singular(jobs):
    """The same design with a prior on x0 is determined (the rank check is not over-eager)."""
    job = copy.deepcopy(jobs["P1"])
    ps = job.camera.pixel_size
    job.interior = interior_block(modes={"x0": "weighted", "y0": "free"}, sigmas={"x0": ps})
    res = orient_image(job)
    assert res.converged
    assert res.sigmas()["interior.x0"] == pytest.approx(ps, rel=1e-3)


def test_invalid_mode_string(job):
    job.modes = {"d1": ("loose",)}
    with pytest.raises(ValueError, match=r"d1: unknown mode 'loose'.*free, fixed, weighted"):
        orient_image(job)


def test_invalid_interior_mode_string(job):
    with pytest.raises(ValueError, match=r"x0: unknown mode 'loose'"):
        job.interior = interior_block(modes={"x0": "loose"})
        orient_image(job)


def test_weighted_without_sigma(job):
    job.modes = {"d1": ("weighted",)}
    with pytest.raises(ValueError, match=r"parameter d1 is weighted but has no positive sigma"):
        orient_image(job)


# 3. too few GCPs

def test_too_few_gcps_says_how_many_are_needed(job):
    job.check_ids = job.check_ids + job.gcp_ids[4:]
    job.gcp_ids = job.gcp_ids[:4]
    with pytest.raises(ValueError, match=r"model K1 has 10 free parameters.*needs at least 6 GCPs.*got 4"):
        orient_image(job)


def test_gcps_without_redundancy_refused_before_solving(job):
    job.check_ids = job.check_ids + job.gcp_ids[5:]
    job.gcp_ids = job.gcp_ids[:5]
    with pytest.raises(ValueError, match=r"needs at least 6 GCPs.*got 5"):
        orient_image(job)


# 4. image measurements

@pytest.mark.parametrize("column", ["C", "L", "sigma_px"])
def test_nan_observation(job, column):
    _set(job, column, 3, np.nan)
    with pytest.raises(ValueError, match=rf"{column} NaN or infinite, first row 3 \(point P03"):
        orient_image(job)


@pytest.mark.parametrize("column, value", [("C", 20000.0), ("L", -10.0)])
def test_observation_outside_image(job, column, value):
    _set(job, column, 3, value)
    with pytest.raises(ValueError, match=r"outside the image \(14496 columns x 16000 lines\), first row 3 \(point P03"):
        orient_image(job)


def test_unknown_ccd_index(job):
    _set(job, "ccd", 3, 7)
    with pytest.raises(ValueError, match=r"unknown CCD index \(the camera has CCDs 0..3\), first row 3 \(point P03: CCD 7"):
        orient_image(job)


def test_ccd_does_not_match_column(job):
    _set(job, "ccd", 3, 0)
    with pytest.raises(ValueError, match=r"row 3 \(point P03\) gives CCD 0 but column 9112.67 lies on CCD 2"):
        orient_image(job)


def test_non_positive_sigma(job):
    _set(job, "sigma_px", 2, 0.0)
    with pytest.raises(ValueError, match=r"sigma that is not positive, first row 2 \(point P02"):
        orient_image(job)


def test_measurement_column_length(job):
    job.measurements.C = job.measurements.C[:-1]
    with pytest.raises(ValueError, match=r"C has shape \(22,\), expected \(23,\)"):
        orient_image(job)


# 5. ground points outside the scene

@pytest.mark.parametrize("delta", [
    (6e4, 8e4, 0.0),          # 100 km sideways
    (6e5, 8e5, 0.0),          # 1000 km sideways
    "up",                     # 1000 km up, above the satellite: cannot be projected at all
])
def test_gcp_outside_scene_named(job, delta):
    pid = job.gcp_ids[2]
    if delta == "up":
        X = job.ground.X[job.ground.ids.index(pid)]
        delta = X / np.linalg.norm(X) * 1e6
    _move(job, pid, np.asarray(delta))
    with pytest.raises(ValueError, match=rf"GCP\(s\) {pid} lie outside the scene"):
        orient_image(job)


def test_gcp_outside_scene_local_frame_model(jobs):
    job = copy.deepcopy(jobs["P1"])
    pid = job.gcp_ids[2]
    _move(job, pid, np.array([6e4, 8e4, 0.0]))
    with pytest.raises(ValueError, match=rf"GCP\(s\) {pid} lie outside the scene"):
        orient_image(job)


def test_checkpoint_outside_scene_named(job):
    """A checkpoint blunder of 100 km is refused, not reported as a 30 km RMSE."""
    pid = job.check_ids[2]
    _move(job, pid, np.array([6e4, 8e4, 0.0]))
    with pytest.raises(ValueError, match=rf"checkpoint\(s\) {pid} lie outside the scene"):
        orient_image(job)


# 6. point bookkeeping

@pytest.mark.parametrize("role", ["gcp", "check"])
def test_nan_coordinates_named(job, role):
    pid = (job.gcp_ids if role == "gcp" else job.check_ids)[2]
    job.ground.X = np.array(job.ground.X, dtype=float)
    job.ground.X[job.ground.ids.index(pid), 1] = np.nan
    what = "GCP" if role == "gcp" else "checkpoint"
    with pytest.raises(ValueError, match=rf"{what}\(s\) {pid} have NaN or infinite coordinates"):
        orient_image(job)


def test_nan_gcp_sigma_named(job):
    pid = job.gcp_ids[0]
    job.ground.sigma = np.array(job.ground.sigma, dtype=float)
    job.ground.sigma[job.ground.ids.index(pid), 2] = np.nan
    with pytest.raises(ValueError, match=rf"GCP\(s\) {pid} need finite positive sigmas"):
        orient_image(job)


def test_gcp_without_measurement(job):
    pid = job.gcp_ids[1]
    _drop_measurements(job, pid)
    with pytest.raises(ValueError, match=rf"GCP\(s\) {pid} have no image measurement"):
        orient_image(job)


def test_measured_point_neither_gcp_nor_checkpoint(job):
    pid = job.check_ids[0]
    job.check_ids = job.check_ids[1:]
    with pytest.raises(ValueError, match=rf"measured point\(s\) {pid} are neither GCP nor checkpoint"):
        orient_image(job)


def test_unknown_gcp_id(job):
    job.gcp_ids = job.gcp_ids + ["X99"]
    with pytest.raises(ValueError, match=r"GCPs: unknown point id\(s\) X99"):
        orient_image(job)


def test_unknown_checkpoint_id(job):
    job.check_ids = job.check_ids + ["X98"]
    with pytest.raises(ValueError, match=r"checkpoints: unknown point id\(s\) X98"):
        orient_image(job)


def test_repeated_gcp_id(job):
    job.gcp_ids = job.gcp_ids + [job.gcp_ids[0]]
    with pytest.raises(ValueError, match=rf"GCPs: repeated id\(s\) {job.gcp_ids[0]}"):
        orient_image(job)


def test_repeated_ground_id(job):
    job.ground.ids[1] = job.ground.ids[0]
    with pytest.raises(ValueError, match=rf"ground points: repeated id\(s\) {job.ground.ids[0]}"):
        orient_image(job)


def test_point_both_gcp_and_checkpoint(job):
    """A GCP listed as checkpoint would be judged against itself: refused."""
    pid = job.gcp_ids[0]
    job.check_ids = job.check_ids + [pid]
    with pytest.raises(ValueError, match=rf"point\(s\) {pid} are both GCP and checkpoint"):
        orient_image(job)


def test_ground_coordinates_shape(job):
    job.ground.X = job.ground.X[:-1]
    with pytest.raises(ValueError, match=r"ground points: X has shape \(22, 3\), expected \(23, 3\)"):
        orient_image(job)


# 7. overrides

def test_override_of_unknown_parameter(job):
    job.modes = {"d7": ("free",)}
    with pytest.raises(ValueError, match=r"model K1 has no parameter 'd7'; it has .*omega, phi, kappa, d1"):
        orient_image(job)


def test_mode_given_as_a_bare_string(job):
    job.modes = {"d1": "fixed"}
    res = orient_image(job)
    assert res.blocks["attitude"].modes[3] == "fixed" and "attitude.d1" not in res.parameter_names


def test_weak_design_that_does_not_converge_is_refused(job):
    """A free focal-length change on one image trades against the height of the orbit: the
    design passes the rank check but LM cannot settle; the run stops with the reason."""
    from pbcal.graphs.adjustment.optimizer import OptimizationError
    job.interior = interior_block(modes={"df": "free"})
    with pytest.raises(OptimizationError, match="did not converge.*too weak"):
        orient_image(job)
