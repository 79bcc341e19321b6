"""Strip triangulation: joint orientation of the images of one or more passes with tie points,
GCPs and checkpoints (the issue "strip triangulation").

Blocks and keys (graphs.keys):
    T(ARC_KEY0 + a)   epoch state (X0, Y0, Z0, VX0, VY0, VZ0) of orbit arc a, shared by every image
                      on it (each image a view OrbitArcTrajectory of ONE OrbitArcPropagator,
                      t = t_first + tau; factors.orbit_arc: STM Jacobians)
    T(j)              own trajectory block of image j (OA-P / OA-K / OA-J2 orbit-attitude models,
                      or the ECEF position-rotation models K1, K2, J2-1, J2-2)
    A(j)              attitude block of image j
    I(c), C(c*100+i), M(c)   interior, per-CCD and mounting blocks of camera c (shared by all
                      images of that camera: the forward / nadir / backward cameras of a
                      three-line sensor)
    P(n)              ground point n: GCPs (survey prior) and tie points, Point3 in ECEF
Images on an arc use the orbit-attitude composition R = R_O(X, V) R_P^O(roll, pitch, yaw) R_C^P,
X_C = X + R_O R_P^O d (factors.orbit_attitude) with X, V from the propagated arc
(factors.orbit_arc.ArcOATrajectory), so the attitude block must be RPYPolynomialAttitude's.
Each parameter is free, fixed or weighted (orbit data and star tracker values are priors).

Tie points (measured, no coordinates) start at the least-squares multi-ray intersection of
their metadata rays, argmin_X sum_k |(I - d_k d_k^T)(X - o_k)|^2 (factors.collinearity.
intersect_rays, vectorised here over all points); GCPs enter with their survey prior, given
in any CRS (ground_from_crs: pyproj via scenarios.geodesy.to_ecef) with E, N, U sigmas.
Checkpoints stay out of the graph and are judged (a) by multi-image intersection of all their
rays with the solved orientation: 3D error in the local geodetic frame (E, N, U, origin the
GCP centroid, or the centroid of the measured surveyed points without GCPs), and (b) per
image by single-image intersection at their own ellipsoidal height (orientation.
evaluate_checkpoints).

The solve is the project's LM loop (graphs.optimizer) with the ordering points first, then
image blocks, arcs and camera blocks; covariance of all non-point blocks from the QR Bayes
tree (graphs.covariance). Redundancy r = 2 n_obs + prior rows - unknowns (statistics).
No dense rank check: its Jacobian would not fit (30,000 unknowns); a singular design shows
as a failed elimination.
"""

from dataclasses import dataclass, field

import gtsam
import numpy as np

from pbcal.factors.collinearity import RAY_CONDITION_LIMIT, intersect_ray_groups
from pbcal.factors.collinearity_factor import ImageObservations
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.interior import CCD, INTERIOR, ccd_blocks, interior_block
from pbcal.factors.mounting import MOUNTING, mounting_block
from pbcal.factors.orbit_attitude import OA_MODELS, oa_platform
from pbcal.factors.parameters import FIXED, WEIGHTED, ParameterBlock
from pbcal.factors.platform_models import ECEF, platform_model
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY, ImageModel
from pbcal.scenarios.geodesy import to_ecef
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.scenarios.triplet import ATTITUDE_SIGMA, FREE_INTERIOR, ORBIT_SIGMA, arc_platform

from .assembly import Solution, Variables
from .covariance import joint_covariance
from .keys import attitude_key, ccd_key, interior_key, mounting_key, point_key, trajectory_key
from .optimizer import LMParams, OptimizationError, key_dimensions, levenberg_marquardt
from .orientation import (GroundPoints, ImageMeasurements, add_gcp_priors, check_ground, evaluate_checkpoints,
                          rows_by_point, validate_measurements)
from .statistics import AdjustmentSummary, chi_square_test, rmse

ARC_KEY0 = 1000


# --------------------------------------------------------------------------- job
@dataclass
class StripCamera:
    """A camera of the strip and its blocks (default: nominal, fixed)."""
    name: str
    camera: object
    interior: ParameterBlock = None
    ccds: list = None
    mounting: ParameterBlock = None

    def __post_init__(self):
        self.interior = self.interior if self.interior is not None else interior_block()
        self.ccds = self.ccds if self.ccds is not None else ccd_blocks(self.camera.layout)
        self.mounting = self.mounting if self.mounting is not None else mounting_block()
        if len(self.ccds) != self.camera.layout.n_ccd:
            raise ValueError(f"camera {self.name}: {len(self.ccds)} CCD blocks for {self.camera.layout.n_ccd} CCDs")


@dataclass
class StripArc:
    """A shared orbit arc: its propagator (covering every image on it, with padding) and the
    epoch-state block (names OrbitArcPropagator.names; orbit data as a weighted prior)."""
    name: str
    propagator: object
    state: ParameterBlock


@dataclass
class StripImage:
    """One image: `camera` (name), attitude block, measurements (orientation.ImageMeasurements)
    and EITHER `arc` (name) with `t_first` (arc time of line 0 [s]) OR its own `platform`
    (OA-P, OA-K, OA-J2, K1, K2, J2-1, J2-2) with a `trajectory` block."""
    name: str
    camera: str
    attitude: ParameterBlock
    measurements: object
    arc: str = None
    t_first: float = None
    platform: str = None
    trajectory: ParameterBlock = None


@dataclass
class StripJob:
    cameras: list
    images: list
    ground: GroundPoints                # ECEF (ground_from_crs for other CRSs)
    gcp_ids: list
    check_ids: list
    arcs: list = field(default_factory=list)


def ground_from_crs(ids, crs, xyz, sigma_enu):
    """GroundPoints from coordinates (N, 3) in `crs` (EPSG code, PROJ string or pyproj CRS;
    projected / geographic CRSs take z as ellipsoidal height) and sigmas (N, 3) or (3,) as E, N, U [m]."""
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.shape[0] != len(ids):
        raise ValueError(f"ground coordinates must be ({len(ids)}, 3), got {xyz.shape}")
    X = to_ecef(crs, xyz[:, 0], xyz[:, 1], xyz[:, 2])
    sigma = np.broadcast_to(np.asarray(sigma_enu, dtype=float), xyz.shape).copy()
    return GroundPoints(list(ids), np.asarray(X, dtype=float).reshape(-1, 3), sigma)


# --------------------------------------------------------------------------- models
def _image_model(img, cams, arcs):
    cam = cams[img.camera]
    if (img.arc is None) == (img.platform is None):
        raise ValueError(f"image {img.name}: give exactly one of arc (shared orbit) or platform (own trajectory)")
    if img.arc is not None:
        if img.arc not in arcs:
            raise ValueError(f"image {img.name}: unknown arc {img.arc!r}; arcs: {', '.join(arcs) or 'none'}")
        if img.t_first is None or not np.isfinite(img.t_first):
            raise ValueError(f"image {img.name}: an image on an arc needs a finite t_first (arc time of line 0)")
        platform = arc_platform(arcs[img.arc].propagator, float(img.t_first), cam.camera, name=f"arc-{img.arc}")
        traj_block = arcs[img.arc].state
    else:
        if img.trajectory is None:
            raise ValueError(f"image {img.name}: platform {img.platform} needs a trajectory block")
        if img.platform in OA_MODELS:
            platform = oa_platform(img.platform)
        else:
            platform = platform_model(img.platform)
            if platform.frame != ECEF:
                raise ValueError(f"image {img.name}: model {img.platform} works in a local frame; a strip "
                                 f"works in ECEF (use K1, K2, J2-1, J2-2 or an OA model)")
        traj_block = img.trajectory
    for role, block in ((TRAJECTORY, traj_block), (ATTITUDE, img.attitude)):
        if tuple(block.names) != tuple(platform.blocks[role]):
            raise ValueError(f"image {img.name}: {role} block {block.names} does not match model "
                             f"{platform.name} {platform.blocks[role]}")
    return ImageModel(cam.camera, platform), traj_block


def _state(img_blocks, cam):
    s = {r: b.values for r, b in img_blocks.items()}
    s[INTERIOR] = cam.interior.values
    s[CCD] = np.stack([b.values for b in cam.ccds])
    s[MOUNTING] = cam.mounting.values           # read by the OA models only
    return s


def _ids(ids):
    ids = list(ids)
    return ", ".join(map(str, ids[:10])) + (f" (and {len(ids) - 10} more)" if len(ids) > 10 else "")


# --------------------------------------------------------------------------- build
@dataclass
class StripProblem:
    """The assembled graph of a strip job, before solving (bench: phases timed apart)."""
    job: StripJob
    graph: object
    values: object
    ordering: object
    variables: Variables
    point_keys: dict                 # point id -> key (GCPs and tie points)
    tie_ids: list
    batches: list                    # (image name, ImageObservations, measurement rows)
    models: dict                     # image name -> ImageModel
    image_keys: dict                 # image name -> {role: key or None}
    nonpoint_keys: list
    n_rows: int
    n_prior: int
    local: object                    # TopocentricFrame of the checkpoint errors
    priors: object = None            # the graph's prior factors alone (GCP and parameter priors)

    def error(self, values):
        """graph.error(values) without a callback per observation: 0.5 sum |r / sigma|^2 from the
        batches' vectorised evaluation (cached per Values, so the linearization at an accepted
        step reuses it) + the prior factors' error."""
        e = self.priors.error(values)
        for _, batch, _ in self.batches:
            r = batch.evaluate(values)[0] / batch.sigma[:, None]
            e += 0.5 * float(np.sum(r * r))
        return e


def build_strip(job):
    """Validate the job and assemble its factor graph (module docstring)."""
    if not job.images:
        raise ValueError("a strip needs at least one image")
    cams = {c.name: c for c in job.cameras}
    arcs = {a.name: a for a in job.arcs}
    for what, names in (("camera", [c.name for c in job.cameras]), ("arc", [a.name for a in job.arcs]),
                        ("image", [i.name for i in job.images])):
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"repeated {what} name(s) {', '.join(dup)}")
    for img in job.images:
        if img.camera not in cams:
            raise ValueError(f"image {img.name}: unknown camera {img.camera!r}; cameras: {', '.join(cams)}")
        validate_measurements(cams[img.camera].camera, img.measurements)
    gcp_idx, chk_idx = check_ground(job.ground, job.gcp_ids, job.check_ids)
    models, traj = {}, {}
    for img in job.images:
        models[img.name], traj[img.name] = _image_model(img, cams, arcs)

    var = Variables()
    cam_index = {c.name: n for n, c in enumerate(job.cameras)}
    cam_keys = {}
    for c in job.cameras:
        n = cam_index[c.name]
        cam_keys[c.name] = (var.add(f"interior[{c.name}]", c.interior, interior_key(n)),
                            [var.add(f"ccd{i}[{c.name}]", b, ccd_key(i, camera=n)) for i, b in enumerate(c.ccds)],
                            var.add(f"mounting[{c.name}]", c.mounting, mounting_key(n)))
    arc_keys = {a.name: var.add(f"orbit[{a.name}]", a.state, trajectory_key(ARC_KEY0 + n))
                for n, a in enumerate(job.arcs)}
    used_arcs = {img.arc for img in job.images if img.arc is not None}
    unused = [a for a in arcs if a not in used_arcs]
    if unused:
        raise ValueError(f"arc(s) {', '.join(unused)} have no image")
    image_keys = {}
    for j, img in enumerate(job.images):
        kT = arc_keys[img.arc] if img.arc is not None else var.add(f"trajectory[{img.name}]", img.trajectory,
                                                                     trajectory_key(j))
        image_keys[img.name] = {TRAJECTORY: kT, ATTITUDE: var.add(f"attitude[{img.name}]", img.attitude,
                                                                  attitude_key(j))}

    # points: GCPs seen, tie points (measured, neither GCP nor checkpoint)
    obs = {img.name: rows_by_point(img.measurements) for img in job.images}
    known = set(job.gcp_ids) | set(job.check_ids)
    surveyed = set(job.ground.ids)
    gcp_seen = [p for p in job.gcp_ids if any(p in o for o in obs.values())]
    tie_ids = sorted({p for o in obs.values() for p in o if p not in known}, key=str)
    pkey = {p: point_key(n) for n, p in enumerate(gcp_seen + tie_ids)}
    index = {p: n for n, p in enumerate(gcp_seen + tie_ids)}
    # tie-point initial values: multi-ray intersection of the metadata rays
    tie_set = set(tie_ids)
    group, org, dirs = [], [], []
    for img in job.images:
        m = img.measurements
        rows = np.array([r for r, p in enumerate(m.point_ids) if p in tie_set], dtype=int)
        if rows.size == 0:
            continue
        st = _state({TRAJECTORY: traj[img.name], ATTITUDE: img.attitude}, cams[img.camera])
        o, d = models[img.name].rays(st, np.asarray(m.ccd)[rows], np.asarray(m.C)[rows],
                          np.asarray(m.L)[rows])
        group.append([index[m.point_ids[r]] - len(gcp_seen) for r in rows])
        org.append(o)
        dirs.append(d)
    X_tie = np.zeros((0, 3))
    if tie_ids:
        X_tie, cond = intersect_ray_groups(np.concatenate(group), np.concatenate(org), np.concatenate(dirs),
                                           len(tie_ids))
        single = [p for p, c in zip(tie_ids, cond) if not np.isfinite(c)]
        if single:
            hint = " (surveyed points: list them as GCPs or checkpoints)" if any(p in surveyed for p in single) else ""
            raise ValueError(f"point(s) {_ids(single)} have no coordinates and are measured in only one image; "
                             f"a tie point needs two or more{hint}")
        flat = [p for p, c in zip(tie_ids, cond) if c >= RAY_CONDITION_LIMIT]
        if flat:
            raise ValueError(f"tie point(s) {_ids(flat)}: rays are (nearly) parallel, cannot intersect")
    if not job.gcp_ids and not job.arcs and not any(b.weighted_index.size for b in var.blocks.values()):
        raise ValueError("no GCP and no weighted orbit/attitude parameters: the strip has no datum")

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    batches, n_rows = [], 0
    for img in job.images:
        m, cam = img.measurements, cams[img.camera]
        sel = np.array([r for r, p in enumerate(m.point_ids) if p in pkey], dtype=int)
        if sel.size == 0:
            continue
        kI, kC, kM = cam_keys[img.camera]
        blocks = {TRAJECTORY: (traj[img.name], image_keys[img.name][TRAJECTORY]),
                  ATTITUDE: (img.attitude, image_keys[img.name][ATTITUDE]),
                  INTERIOR: (cam.interior, kI), CCD: list(zip(cam.ccds, kC))}
        if MOUNTING in models[img.name].platform.blocks:
            blocks[MOUNTING] = (cam.mounting, kM)
        batch = ImageObservations(models[img.name], blocks, np.asarray(m.ccd)[sel], np.asarray(m.C)[sel],
                                  np.asarray(m.L)[sel], [pkey[m.point_ids[r]] for r in sel],
                                  np.asarray(m.sigma_px, dtype=float)[sel] * cam.camera.pixel_size)
        for f in batch.factors():
            graph.add(f)
        batches.append((img.name, batch, sel))
        n_rows += 2 * sel.size
    if not gcp_seen and job.gcp_ids:
        raise ValueError("no GCP is measured in any image")
    ref = (job.ground.X[gcp_idx] if len(gcp_idx) else
           job.ground.X[[i for i, p in zip(chk_idx, job.check_ids)]] if len(chk_idx) else X_tie)
    local = TopocentricFrame(np.mean(ref, axis=0))
    seen_idx = [gcp_idx[list(job.gcp_ids).index(p)] for p in gcp_seen]
    priors = gtsam.NonlinearFactorGraph()
    n_prior = add_gcp_priors(priors, values, job.ground, gcp_seen, seen_idx, pkey, EcefFrame(), local)
    for p, X in zip(tie_ids, X_tie):
        values.insert(pkey[p], X)
    n_prior += var.insert(priors, values)
    for i in range(priors.size()):
        graph.add(priors.at(i))
    img_keys = [k for img in job.images for r, k in image_keys[img.name].items()
                if k is not None and not (r == TRAJECTORY and img.arc is not None)]
    arc_k = [k for k in arc_keys.values() if k is not None]
    camera_k = [k for c in job.cameras for k in [cam_keys[c.name][2], cam_keys[c.name][0]] + cam_keys[c.name][1]
                if k is not None]
    nonpoint = img_keys + arc_k + camera_k
    ordering = gtsam.Ordering()
    for k in list(pkey.values()) + nonpoint:
        ordering.push_back(k)
    return StripProblem(job, graph, values, ordering, var, pkey, tie_ids, batches, models, image_keys, nonpoint,
                        n_rows, n_prior, local, priors)


# --------------------------------------------------------------------------- solve and judge
@dataclass
class StripCheckpoints:
    ids: list                        # checkpoints intersected from two or more images
    n_rays: np.ndarray
    error_enu: np.ndarray            # (n, 3) multi-image intersection - surveyed [m], local frame
    rmse_enu: np.ndarray             # (3,)
    rmse_3d: float                   # sqrt(mean |error|^2)
    per_image: dict                  # image name -> orientation.Checkpoints (single-image, own height)


@dataclass
class StripResult(AdjustmentSummary):
    blocks: dict                     # label -> estimated ParameterBlock (non-point blocks)
    parameter_names: list
    covariance: np.ndarray           # unscaled, parameter_names order
    points: dict                     # point id -> estimated ECEF (GCPs and tie points)
    n_obs: int
    redundancy: int
    chi2: object
    rmse_px: tuple                   # residual RMSE x, y [px]
    checkpoints: StripCheckpoints
    iterations: list
    converged: bool
    solution: object                 # assembly.Solution
    timings: dict = field(default_factory=dict)

    def estimates(self):
        return {f"{label}.{n}": float(v) for label, b in self.blocks.items() for n, v in zip(b.names, b.values)}


def solve_strip(problem, lm=None, progress=None, covariance=True):
    """Solve a built strip with the project's LM loop and judge it (module docstring)."""
    pb = problem
    try:
        res = levenberg_marquardt(pb.graph, pb.values, pb.ordering, lm or LMParams(), progress, error=pb.error)
        cov = joint_covariance(res.linear, pb.ordering, pb.nonpoint_keys) if covariance else None
    except (RuntimeError, OptimizationError) as exc:
        raise OptimizationError(f"strip triangulation failed: {exc}") from None
    if not res.converged:
        raise OptimizationError(f"strip triangulation did not converge: {res.reason} (error {res.error:.6g})")
    var = pb.variables
    solved = var.estimated(res.values)
    dims = key_dimensions(res.values)
    names = [n for k in pb.nonpoint_keys for n in var.names(k)]
    redundancy = pb.n_rows + pb.n_prior - sum(dims.values())
    chi2 = chi_square_test(2.0 * res.error, redundancy)
    r = np.concatenate([b.evaluate(res.values)[0] / b.model.camera.pixel_size for _, b, _ in pb.batches])
    points = {p: np.asarray(res.values.atPoint3(k)) for p, k in pb.point_keys.items()}
    result = StripResult({var.labels[k]: solved[k] for k in var.keys}, names, cov, points, pb.n_rows // 2, redundancy,
                         chi2, (float(rmse(r[:, 0])), float(rmse(r[:, 1]))), None, res.iterations, res.converged,
                         Solution(pb.graph, res.values, res.linear, pb.ordering, var, pb.point_keys, pb.batches))
    if pb.job.check_ids:
        result.checkpoints = strip_checkpoints(pb, solved)
    return result


def solved_states(problem, solved):
    """{image name: model state} at the solution (`solved`: Variables.estimated)."""
    job = problem.job
    cams = {c.name: c for c in job.cameras}
    arcs = {a.name: a for a in job.arcs}
    out = {}
    for img in job.images:
        cam = cams[img.camera]
        kI = interior_key(job.cameras.index(cam))
        camb = StripCamera(cam.name, cam.camera, solved.get(kI, cam.interior),
                           [solved.get(ccd_key(i, camera=job.cameras.index(cam)), b) for i, b in enumerate(cam.ccds)],
                           solved.get(mounting_key(job.cameras.index(cam)), cam.mounting))
        keys = problem.image_keys[img.name]
        traj0 = arcs[img.arc].state if img.arc is not None else img.trajectory
        blocks = {TRAJECTORY: solved.get(keys[TRAJECTORY], traj0), ATTITUDE: solved.get(keys[ATTITUDE], img.attitude)}
        out[img.name] = _state(blocks, camb)
    return out


def strip_checkpoints(problem, solved):
    """Checkpoint errors: multi-image intersection (3D, local ENU) and single-image per image."""
    job = problem.job
    states = solved_states(problem, solved)
    chk = {p: n for n, p in enumerate(job.check_ids)}
    gidx = {p: i for i, p in enumerate(job.ground.ids)}
    group, org, dirs, per_image = [], [], [], {}
    chk_idx = np.array([gidx[p] for p in job.check_ids], dtype=int)
    for img in job.images:
        m = img.measurements
        rows = np.array([r for r, p in enumerate(m.point_ids) if p in chk], dtype=int)
        if rows.size == 0:
            continue
        model, st = problem.models[img.name], states[img.name]
        o, d = model.rays(st, np.asarray(m.ccd)[rows], np.asarray(m.C)[rows], np.asarray(m.L)[rows])
        group.append([chk[m.point_ids[r]] for r in rows])
        org.append(o)
        dirs.append(d)
        per_image[img.name] = evaluate_checkpoints(model, st, m, job.ground, job.check_ids, chk_idx,
                                                   rows_by_point(m), problem.local)
    if not group:
        raise ValueError("no checkpoint has an image measurement")
    g = np.concatenate(group)
    X, cond = intersect_ray_groups(g, np.concatenate(org), np.concatenate(dirs), len(job.check_ids))
    ok = np.isfinite(cond) & (cond < RAY_CONDITION_LIMIT)
    ids = [p for p, k in zip(job.check_ids, ok) if k]
    ref = job.ground.X[chk_idx[ok]]
    err = problem.local.from_ecef(X[ok]) - problem.local.from_ecef(ref)
    return StripCheckpoints(ids, np.bincount(g, minlength=len(job.check_ids))[ok], err,
                            rmse(err), float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), per_image)


def point_covariances(result, ids):
    """Marginal covariances (n, 3, 3) [m^2, ECEF, unscaled] of solved points `ids`, from one
    QR elimination of the final linearization with the job's ordering."""
    sol = result.solution
    bt = sol.linear.eliminateMultifrontal(sol.ordering, gtsam.EliminateQR)
    return np.array([bt.marginalCovariance(sol.point_keys[p]) for p in ids])


def orient_strip(job, lm=None, progress=None):
    """build_strip + solve_strip."""
    return solve_strip(build_strip(job), lm, progress)


# --------------------------------------------------------------------------- the simulated triplet
INTERIOR_LAB_SIGMA = {"x0": 3 * 7.1e-6, "y0": 3 * 7.1e-6, "df": 50e-6, "K1": 0.03}   # laboratory calibration


def triplet_job(strip, gcp_set="rich", trajectories="shared", platform="OA-J2", interior="weighted",
                orbit_sigma_scale=1.0):
    """A StripJob from scenarios.triplet.simulate_triplet_strip: `gcp_set` rich / poor / none;
    `trajectories` 'shared' (one arc, one key, for all images) or 'per-image' (own `platform`
    model per image, initial values and priors from the same orbit data at each first line,
    prior sigmas ORBIT_SIGMA * orbit_sigma_scale).
    Interior x0, y0, df, K1 per camera: `interior` 'weighted' (laboratory prior at the nominal
    zero, INTERIOR_LAB_SIGMA) or 'free' (a free df / K1 has a datum defect without GCPs: a
    common focal change is matched by scaling the points across track); attitude: angles and rates weighted by the star
    tracker, 2nd-order terms fixed at zero; GCP coordinates given in the strip's survey CRS."""
    if gcp_set not in strip.gcp_sets:
        raise ValueError(f"unknown GCP set {gcp_set!r}; known: {', '.join(strip.gcp_sets)}")
    if trajectories not in ("shared", "per-image"):
        raise ValueError(f"trajectories must be 'shared' or 'per-image', got {trajectories!r}")
    views = []
    for im in strip.images:
        if im.view not in views:
            views.append(im.view)
    if interior not in ("weighted", "free"):
        raise ValueError(f"interior must be 'weighted' or 'free', got {interior!r}")
    mode = WEIGHTED if interior == "weighted" else "free"
    iop = interior_block(modes={n: mode for n in FREE_INTERIOR},
                         sigmas=INTERIOR_LAB_SIGMA if interior == "weighted" else None)
    cams = [StripCamera(v, next(im.camera for im in strip.images if im.view == v), iop) for v in views]
    att_sig = np.array([ATTITUDE_SIGMA[0], ATTITUDE_SIGMA[1], np.nan] * 3)
    att_modes = [WEIGHTED, WEIGHTED, FIXED] * 3
    prop = strip.propagator
    images = []
    for im in strip.images:
        o = im.observations
        ids = [strip.point_ids[i] for i in o["point"]]
        meas = ImageMeasurements(ids, o["ccd"], o["C"], o["L"], np.full(len(ids), strip.sigma_px))
        att = ParameterBlock(("roll0", "roll1", "roll2", "pitch0", "pitch1", "pitch2", "yaw0", "yaw1", "yaw2"),
                             im.star_tracker, att_modes, att_sig)
        if trajectories == "shared":
            images.append(StripImage(im.name, im.view, att, meas, arc="pass", t_first=im.t_first))
        else:
            s = prop.state(strip.orbit_data, [im.t_first])[0]
            model = oa_platform(platform) if platform in OA_MODELS else platform_model(platform)
            tr = model.trajectory
            p0 = tr.initial(s[:3], s[3:], None) if platform != "OA-P" else None
            if p0 is None:
                raise ValueError("triplet_job supports OA-K / OA-J2 / K1 / K2 / J2-1 / J2-2 per-image models")
            traj = ParameterBlock(tr.names, p0, [WEIGHTED] * 6, np.array(ORBIT_SIGMA) * orbit_sigma_scale, tr.units)
            images.append(StripImage(im.name, im.view, att, meas, platform=platform, trajectory=traj))
    arcs = []
    if trajectories == "shared":
        arcs = [StripArc("pass", prop, ParameterBlock(OrbitArcPropagator.names, strip.orbit_data,
                                                      [WEIGHTED] * 6, np.array(ORBIT_SIGMA)))]
    sids = [strip.point_ids[i] for i in strip.surveyed]
    ground = ground_from_crs(sids, strip.survey_crs, strip.survey_xyz, strip.sigma_ground)
    return StripJob(cams, images, ground, list(strip.gcp_sets[gcp_set]), list(strip.check_ids), arcs)
