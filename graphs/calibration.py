"""Calibration run: a multi-image orbit-attitude bundle adjustment that estimates interior
orientation, per-CCD and mounting parameters (seed 2 section 7).

Each image has its own trajectory and attitude blocks (OA models; orbit data and star
tracker values enter as priors of weighted parameters); the camera's global interior
block, its per-CCD blocks and the mounting block are shared by all images. Points: GCPs
(Point3 with survey prior), tie points (measured in two or more images, no coordinates,
initialised by multi-ray intersection); checkpoints stay out of the graph and are
intersected at their own height from each image afterwards. The same function serves a
validation orientation: with the interior, CCD and mounting blocks fixed at calibrated (or
nominal) values only the image blocks are estimated.

Judgement: the datum/estimability rules (calibration_design) and the rank check before
solving; after solving sigma0^2 and the chi-square test, unscaled and scaled covariances of
all non-point blocks (QR Bayes tree), every correlation above the threshold, the condition
number of the correlation matrix of the non-point parameters, residual statistics per
CCD, weighted parameters not determined beyond their prior, and checkpoint errors in the
local geodetic frame at the GCP centroid.
"""

from dataclasses import dataclass, field

import gtsam
import numpy as np

from pbcal.factors.collinearity import RAY_CONDITION_LIMIT, intersect_ray_groups
from pbcal.factors.collinearity_factor import ImageObservations
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.orbit_attitude import oa_platform
from pbcal.factors.parameters import WEIGHTED
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY, ImageModel

from .assembly import Solution, Variables
from .solve import solve
from .calibration_design import check_calibration_design
from .keys import attitude_key, ccd_key, interior_key, mounting_key, point_key, trajectory_key
from .orientation import (add_gcp_priors, check_gcps_in_scene, check_ground, evaluate_checkpoints,
                          rows_by_point, validate_measurements)
from .statistics import AdjustmentSummary, chi_square_test, correlation, rmse


METADATA_MARGIN_PX = 3000.0   # laboratory mounting values may be off by minutes of arc


@dataclass
class OAImage:
    """One image of a calibration run: its OA platform model name, trajectory and attitude
    blocks (initial values and modes; weighted parameters carry their metadata priors) and
    measurements (orientation.ImageMeasurements)."""

    name: str
    platform: str
    trajectory: object
    attitude: object
    measurements: object


@dataclass
class CalibrationJob:
    camera: object
    images: list
    ground: object                  # orientation.GroundPoints
    gcp_ids: list
    check_ids: list
    interior: object                # global interior block
    ccds: list                      # per-CCD blocks
    mounting: object                # mounting block
    correlation_threshold: float = 0.9


@dataclass
class CalibrationResult(AdjustmentSummary):
    blocks: dict                    # label -> estimated ParameterBlock
    parameter_names: list
    covariance: np.ndarray          # unscaled (a-priori sigma0 = 1), parameter_names order
    n_obs: int
    redundancy: int
    chi2: object
    ccd_residuals: list             # per CCD: dict(ccd, n, rmse_x_px, rmse_y_px, mean_x_px, mean_y_px)
    correlations: list              # (name_i, name_j, rho) with |rho| above the threshold
    condition: float                # of the correlation matrix of the non-point parameters
    flags: list
    checkpoints: dict               # image name -> orientation.Checkpoints
    iterations: list = field(default_factory=list)
    solution: object = None          # assembly.Solution: the solved graph, for later analyses

    def estimates(self):
        return {f"{label}.{n}": (float(v), m) for label, b in self.blocks.items()
                for n, v, m in zip(b.names, b.values, b.modes)}


def _image_models(job):
    models = []
    for img in job.images:
        platform = oa_platform(img.platform)
        for block, names in ((img.trajectory, platform.trajectory.names), (img.attitude, platform.attitude.names)):
            if tuple(block.names) != tuple(names):
                raise ValueError(f"image {img.name}: block {block.names} does not match model {img.platform}")
        validate_measurements(job.camera, img.measurements)
        models.append(ImageModel(job.camera, platform))
    return models


def _state(img, job):
    return {TRAJECTORY: img.trajectory.values, ATTITUDE: img.attitude.values, MOUNTING: job.mounting.values,
            INTERIOR: job.interior.values, CCD: np.stack([b.values for b in job.ccds])}


def _tie_points(job, models, obs):
    """{id: initial ECEF} for measured points without coordinates: multi-ray intersection
    of their observation rays (one vectorised ray evaluation per image)."""
    known = set(job.gcp_ids) | set(job.check_ids)
    ids, index, group, org, dirs = [], {}, [], [], []
    for img, model, rows in zip(job.images, models, obs):
        m = img.measurements
        sel = [(p, rr[0]) for p, rr in rows.items() if p not in known]
        if not sel:
            continue
        r = np.array([row for _, row in sel])
        o, d = model.rays(_state(img, job), np.asarray(m.ccd)[r], np.asarray(m.C)[r], np.asarray(m.L)[r])
        for p, _ in sel:
            if p not in index:
                index[p] = len(ids)
                ids.append(p)
            group.append(index[p])
        org.append(o)
        dirs.append(d)
    if not ids:
        return {}
    X, cond = intersect_ray_groups(np.array(group), np.concatenate(org), np.concatenate(dirs), len(ids))
    bad = [p for p, c in zip(ids, cond) if not c < RAY_CONDITION_LIMIT]
    if bad:
        raise ValueError(f"point(s) {', '.join(map(str, bad[:10]))} have no coordinates and are not seen by two or "
                         f"more well separated rays; a tie point needs two or more images")
    return dict(zip(ids, X))


def calibrate(job, lm=None, progress=None, robust=None):
    """Solve and judge a calibration run (see module docstring). `robust`: an optional
    gtsam.noiseModel.mEstimator on every observation; then v'Pv, sigma0^2 and the
    covariance are those of the converged reweighted system (said in the flags)."""
    if not job.images:
        raise ValueError("a calibration run needs at least one image")
    if len(job.ccds) != job.camera.layout.n_ccd:
        raise ValueError(f"{len(job.ccds)} CCD blocks for a camera with {job.camera.layout.n_ccd} CCDs")
    names = [img.name for img in job.images]
    if len(set(names)) != len(names):
        raise ValueError(f"repeated image names in {names}")
    flags = check_calibration_design(job.interior, job.ccds)
    models = _image_models(job)
    gcp_idx, chk_idx = check_ground(job.ground, job.gcp_ids, job.check_ids)
    obs = [rows_by_point(img.measurements) for img in job.images]
    if not any(p in rows for rows in obs for p in job.gcp_ids):
        raise ValueError("no GCP is measured in any image")
    ties = _tie_points(job, models, obs)
    local = TopocentricFrame(np.mean(job.ground.X[gcp_idx], axis=0))
    for img, model, rows in zip(job.images, models, obs):
        seen = [i for i, p in zip(gcp_idx, job.gcp_ids) if p in rows]
        check_gcps_in_scene(model, _state(img, job), job.ground.X[seen], [job.ground.ids[i] for i in seen],
                            margin=METADATA_MARGIN_PX)

    var = Variables()
    k_int = var.add("interior", job.interior, interior_key(0))
    k_ccd = [var.add(f"ccd{i}", b, ccd_key(i)) for i, b in enumerate(job.ccds)]
    k_mnt = var.add("mounting", job.mounting, mounting_key(0))
    k_img = [(var.add(f"trajectory[{img.name}]", img.trajectory, trajectory_key(j)),
              var.add(f"attitude[{img.name}]", img.attitude, attitude_key(j))) for j, img in enumerate(job.images)]
    gcp_seen = [p for p in job.gcp_ids if any(p in rows for rows in obs)]
    pkey = {p: point_key(n) for n, p in enumerate(gcp_seen + sorted(ties, key=str))}

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    batches, n_rows = [], 0
    for (img, model, rows), (kT, kA) in zip(zip(job.images, models, obs), k_img):
        m = img.measurements
        sel = np.array([r for p, rr in rows.items() if p in pkey for r in rr], dtype=int)
        if sel.size == 0:
            continue
        batch = ImageObservations(
            model, {TRAJECTORY: (img.trajectory, kT), ATTITUDE: (img.attitude, kA), MOUNTING: (job.mounting, k_mnt),
                    INTERIOR: (job.interior, k_int), CCD: list(zip(job.ccds, k_ccd))},
            np.asarray(m.ccd)[sel], np.asarray(m.C)[sel], np.asarray(m.L)[sel],
            [pkey[m.point_ids[r]] for r in sel], np.asarray(m.sigma_px)[sel] * job.camera.pixel_size)
        for f in batch.factors(robust=robust):
            graph.add(f)
        batches.append((img.name, batch, sel))
        n_rows += 2 * sel.size
    seen_idx = [gcp_idx[job.gcp_ids.index(p)] for p in gcp_seen]
    n_prior = add_gcp_priors(graph, values, job.ground, gcp_seen, seen_idx, pkey, EcefFrame(), local)
    for p, X in ties.items():
        values.insert(pkey[p], X)
    n_prior += var.insert(graph, values)
    image_keys = [k for pair in k_img for k in pair if k is not None]
    camera_keys = [k for k in [k_mnt, k_int] + k_ccd if k is not None]
    sv = solve(graph, values, var, list(pkey.values()), "calibration run", image_keys + camera_keys, lm, progress)
    res, cov, keys, names_by_key = sv.result, sv.covariance, sv.keys, sv.names_by_key

    solved = var.estimated(res.values)
    blocks = {var.labels[k]: solved[k] for k in keys}
    param_names = sv.parameter_names
    redundancy = n_rows + n_prior - sv.n_unknowns
    chi2 = chi_square_test(2.0 * res.error, redundancy)
    corr = correlation(cov)
    flags += _weak_parameters(var, keys, camera_keys, cov, names_by_key)
    if robust is not None:
        flags.append(f"robust kernel {type(robust).__name__}: v'Pv, sigma0^2 and the covariance are those of "
                     f"the converged reweighted system (sigma0^2 is not chi-square distributed)")
    strong = [(param_names[i], param_names[j], float(corr[i, j])) for i in range(len(corr))
              for j in range(i + 1, len(corr)) if abs(corr[i, j]) > job.correlation_threshold]
    strong.sort(key=lambda t: -abs(t[2]))
    if strong:
        flags.append(f"{len(strong)} correlation(s) above {job.correlation_threshold}; highest "
                     f"{strong[0][0]} ~ {strong[0][1]}: {strong[0][2]:+.4f}")
    ev = np.linalg.eigvalsh(corr)
    result = CalibrationResult(blocks, param_names, cov, n_rows // 2, redundancy, chi2,
                               _ccd_statistics(job, batches, res.values), strong, float(ev[-1] / ev[0]),
                               flags, {}, res.iterations,
                               Solution(graph, res.values, res.linear, sv.ordering, var, pkey, batches))
    final = _final_job(job, solved, k_int, k_ccd, k_mnt, k_img)
    for img, model, rows in zip(final.images, models, obs):
        if any(p in rows for p in job.check_ids):
            result.checkpoints[img.name] = evaluate_checkpoints(
                model, _state(img, final), img.measurements, job.ground, job.check_ids, chk_idx, rows, local)
    return result


def _final_job(job, solved, k_int, k_ccd, k_mnt, k_img):
    def pick(key, block):
        return solved[key] if key is not None else block
    images = [OAImage(img.name, img.platform, pick(kT, img.trajectory), pick(kA, img.attitude), img.measurements)
              for img, (kT, kA) in zip(job.images, k_img)]
    return CalibrationJob(job.camera, images, job.ground, job.gcp_ids, job.check_ids, pick(k_int, job.interior),
                          [pick(k, b) for k, b in zip(k_ccd, job.ccds)], pick(k_mnt, job.mounting),
                          job.correlation_threshold)


def _weak_parameters(var, keys, camera_keys, cov, names_by_key):
    """Weighted camera parameters whose posterior sigma is above 90 % of their prior sigma
    (the image blocks are meant to be dominated by their metadata)."""
    out, start = [], 0
    for k in keys:
        b = var.blocks[k]
        n = b.n_variables
        sig = np.sqrt(np.diag(cov)[start:start + n])
        if k not in camera_keys:
            start += n
            continue
        for j, i in enumerate(b.variable_index):
            if b.modes[i] == WEIGHTED and sig[j] > 0.9 * b.sigmas[i]:
                out.append(f"{names_by_key[k][j]} is not determined beyond its prior "
                           f"(sigma {sig[j]:.3g} vs prior {b.sigmas[i]:.3g})")
        start += n
    return out


def _ccd_statistics(job, batches, values):
    px = job.camera.pixel_size
    res = [(batch.ccd, batch.evaluate(values)[0]) for _, batch, _ in batches]
    ccd = np.concatenate([c for c, _ in res])
    r = np.concatenate([v for _, v in res]) / px
    out = []
    for i in range(job.camera.layout.n_ccd):
        v = r[ccd == i]
        if len(v):
            out.append(dict(ccd=i, n=int(len(v)), rmse_x_px=float(rmse(v[:, 0])), rmse_y_px=float(rmse(v[:, 1])),
                            mean_x_px=float(v[:, 0].mean()), mean_y_px=float(v[:, 1].mean())))
    return out
