"""Single-image orientation with ground control (seed 1, the first use case).

A job names the camera, the platform model, the image measurements, the ground points with
their roles (GCP / checkpoint) and the image's metadata (ephemeris state and nominal
camera attitude at the first line, used for the initial values). ``orient_image`` builds
the factor graph -- one collinearity factor per GCP observation, a Point3 per GCP with its
survey prior, priors for weighted parameters -- checks the design, solves it with the
Python-driven LM loop, and judges it: residual RMSE, sigma0^2 and the chi-square test,
covariances and correlations (unscaled and sigma0^2-scaled), checkpoint errors in the
local geodetic frame (E = X_L, N = Y_L, U) with RMSE and the Student t bias test.
Checkpoints are not in the graph: each is intersected from its image measurement at its
own height (ECEF models: its ellipsoidal height; local-frame models: its local Z).
The local geodetic frame has its origin at the mean of the GCPs (seed 1 section 5.1)
unless the job gives one (``local_origin``); the ON/P models work in it.
"""

from dataclasses import dataclass, field

import gtsam
import numpy as np

from pbcal.factors.collinearity_factor import ImageObservations
from pbcal.factors.frames import EcefFrame, TopocentricFrame, ecef_to_geodetic
from pbcal.factors.gravity import frame_acceleration, gravity
from pbcal.factors.interior import CCD, ccd_blocks, interior_block
from pbcal.factors.parameters import FIXED, ParameterBlock
from pbcal.factors.platform_models import ECEF, platform_model
from pbcal.factors.rotation import angles_from_rotation
from pbcal.factors.sensor_model import ATTITUDE, INTERIOR, TRAJECTORY, ImageModel
from pbcal.scenarios.files import SIGMA_GROUND_RANGE, SIGMA_PX_RANGE, paused_gc

from .assembly import Solution, Variables
from .solve import solve
from .keys import attitude_key, ccd_key, interior_key, point_key, trajectory_key
from .statistics import AdjustmentSummary, bias_t_test, chi_square_test, rmse

OUTSIDE_MARGIN_PX = 500.0   # how far outside the image the initial geometry may put a GCP


@dataclass
class GroundPoints:
    """Surveyed ground points: ids, ECEF coordinates (N, 3), sigmas (N, 3) as E, N, U [m]."""

    ids: list
    X: np.ndarray
    sigma: np.ndarray


@dataclass
class ImageMeasurements:
    """Image observations: point id, CCD, column, line (pbcal pixel convention), sigma [px]."""

    point_ids: list
    ccd: np.ndarray
    C: np.ndarray
    L: np.ndarray
    sigma_px: np.ndarray


@dataclass
class Metadata:
    """Image metadata for the initial values: ECEF position, velocity and camera->ECEF
    rotation at the first line."""

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray


@dataclass
class OrientationJob:
    camera: object
    model: str
    measurements: ImageMeasurements
    ground: GroundPoints
    gcp_ids: list
    check_ids: list
    metadata: Metadata
    modes: dict = field(default_factory=dict)      # name -> (mode, value or None, sigma or None)
    interior: ParameterBlock = None                 # global interior block (default: nominal, fixed)
    ccds: list = None                               # per-CCD blocks (default: nominal, fixed)
    local_origin: np.ndarray = None                 # ECEF origin of the local frame (default: GCP mean)


@dataclass
class Checkpoints:
    ids: list
    error_enu: np.ndarray            # (n, 3) estimated - surveyed [m], local geodetic frame
    rmse_e: float
    rmse_n: float
    t_e: float
    t_n: float
    t_critical: float


@dataclass
class OrientationResult(AdjustmentSummary):
    model: str
    frame: object
    blocks: dict                     # role -> ParameterBlock with the estimated values
    ccds: list                       # per-CCD ParameterBlocks with the estimated values
    parameter_names: list            # of the estimated (non-fixed) non-point parameters
    covariance: np.ndarray           # unscaled (a-priori sigma0 = 1), same order
    n_obs: int
    n_gcp: int
    redundancy: int
    chi2: object                     # statistics.ChiSquareTest
    residuals: np.ndarray            # (n_obs, 2) [m] predicted - measured
    rmse_x: float                    # [m]
    rmse_y: float
    condition: float
    iterations: list
    converged: bool
    checkpoints: Checkpoints = None
    pixel_size: float = 0.0
    solution: object = None          # assembly.Solution: the solved graph, for later analyses
    robust: str = None               # robust kernel used (statistics of the reweighted system)

    @property
    def labelled_blocks(self):
        """{label: block}: the image blocks by role, the CCD blocks as ccd0, ccd1, ..."""
        return {**self.blocks, **{f"ccd{i}": b for i, b in enumerate(self.ccds)}}

    def estimates(self):
        """{label.name: (value, mode)} of every parameter, fixed ones included."""
        return {f"{label}.{n}": (float(v), m) for label, block in self.labelled_blocks.items()
                for n, v, m in zip(block.names, block.values, block.modes)}

    def state(self):
        """The model state (full block vectors) at the solution."""
        return _state(self.blocks, self.ccds)


def _index(ids, wanted, what):
    pos = {p: i for i, p in enumerate(ids)}
    missing = [w for w in wanted if w not in pos]
    if missing:
        raise ValueError(f"{what}: unknown point id(s) {_ids(missing)} (not among the ground points)")
    return np.array([pos[w] for w in wanted], dtype=int)


def _ids(ids):
    ids = list(ids)
    return ", ".join(map(str, ids[:10])) + (f" (and {len(ids) - 10} more)" if len(ids) > 10 else "")


def _first_bad(m, bad, what):
    rows = np.flatnonzero(bad)
    r = rows[0]
    return (f"measurements: {len(rows)} row(s) {what}, first row {r} (point {m.point_ids[r]}: "
            f"CCD {m.ccd[r]}, column {m.C[r]:.2f}, line {m.L[r]:.2f}, sigma {m.sigma_px[r]})")


def validate_measurements(camera, m):
    n = len(m.point_ids)
    for name in ("ccd", "C", "L", "sigma_px"):
        a = np.asarray(getattr(m, name))
        if a.shape != (n,):
            raise ValueError(f"measurements: {name} has shape {a.shape}, expected ({n},) like point_ids")
        bad = ~np.isfinite(a.astype(float))
        if np.any(bad):
            raise ValueError(_first_bad(m, bad, f"with {name} NaN or infinite"))
    ncol, nlin = camera.layout.n_image_columns, camera.n_lines
    C, L, ccd = np.asarray(m.C, dtype=float), np.asarray(m.L, dtype=float), np.asarray(m.ccd, dtype=float)
    out = (C < -0.5) | (C > ncol - 0.5) | (L < -0.5) | (L > nlin - 0.5)
    if np.any(out):
        raise ValueError(_first_bad(m, out, f"outside the image ({ncol} columns x {nlin} lines)"))
    n_ccd = camera.layout.n_ccd
    unknown = (ccd < 0) | (ccd >= n_ccd) | (ccd != np.round(ccd))
    if np.any(unknown):
        raise ValueError(_first_bad(m, unknown, f"with an unknown CCD index (the camera has CCDs 0..{n_ccd - 1})"))
    expected = camera.layout.ccd_of_column(C)
    wrong = expected != ccd
    if np.any(wrong):
        r = np.flatnonzero(wrong)[0]
        raise ValueError(f"measurements: row {r} (point {m.point_ids[r]}) gives CCD {m.ccd[r]} "
                         f"but column {C[r]:.2f} lies on CCD {expected[r]}")
    sig = np.asarray(m.sigma_px, dtype=float)
    not_positive = sig <= 0
    if np.any(not_positive):
        raise ValueError(_first_bad(m, not_positive, "with a sigma that is not positive"))
    lo, hi = SIGMA_PX_RANGE
    implausible = (sig < lo) | (sig > hi)
    if np.any(implausible):
        raise ValueError(_first_bad(m, implausible, f"with a sigma outside the physical sanity range [{lo:g}, {hi:g}] px"))


def initial_blocks(platform, camera, frame, metadata, modes):
    """Trajectory and attitude blocks with initial values from the metadata and the job's
    mode overrides (absolute constraints of the model itself: see constrain_attitude)."""
    Rf = frame.rotation
    X = frame.from_ecef(metadata.position)
    V = Rf.T @ metadata.velocity
    A = Rf.T @ (gravity(metadata.position) + frame_acceleration(metadata.position, metadata.velocity))
    traj = ParameterBlock(platform.trajectory.names, platform.trajectory.initial(X, V, A),
                          units=platform.trajectory.units)
    angles = angles_from_rotation(Rf.T @ metadata.rotation)
    att = ParameterBlock(platform.attitude.names, platform.attitude.initial(*angles),
                         units=platform.attitude.units)
    blocks = {TRAJECTORY: traj, ATTITUDE: att}
    for name, spec in modes.items():
        role = TRAJECTORY if name in traj.names else ATTITUDE if name in att.names else None
        if role is None:
            raise ValueError(f"model {platform.name} has no parameter {name!r}; it has "
                             f"{', '.join(traj.names + att.names)}")
        spec = (spec,) if isinstance(spec, str) else tuple(spec)
        mode, value, sigma = (spec + (None, None))[:3]
        blocks[role] = blocks[role].with_mode(name, mode, value, sigma)
    return blocks


def constrain_attitude(model, blocks, ccds, ground_z):
    """Apply the model's absolute constraints (ON: omega = 0, phi = view tilt) and move the
    initial trajectory so that the image centre still sees the ground it saw with the
    metadata attitude (at local height `ground_z`), keeping the initial values consistent."""
    platform, camera = model.platform, model.camera
    if not platform.fixed_attitude:
        return blocks
    nominal = {"omega": 0.0, "phi": camera.view_tilt}
    att = blocks[ATTITUDE]
    for name in platform.fixed_attitude:
        att = att.with_mode(name, FIXED, value=nominal[name])
    before = _state(blocks, ccds)
    after_blocks = {**blocks, ATTITUDE: att}
    after = _state(after_blocks, ccds)
    C = np.array([(camera.layout.n_image_columns - 1) / 2.0])
    L = np.array([(camera.n_lines - 1) / 2.0])
    ccd = camera.layout.ccd_of_column(C)
    G = model.image_to_ground(before, ccd, C, L, plane_z=ground_z)[0]
    rho = np.linalg.norm(G - model.exterior(before, L).XS[0])
    ext = model.exterior(after, L)
    x_c, y_c, _ = model.interior.correct(after, ccd, C)
    d = ext.R[0] @ np.array([x_c[0], y_c[0], -model.interior.focal_length])
    shift = G - rho * d / np.linalg.norm(d) - ext.XS[0]
    traj = blocks[TRAJECTORY]
    after_blocks[TRAJECTORY] = traj.with_values(platform.trajectory.translate(traj.values, shift))
    return after_blocks


def check_gcps_in_scene(model, state, X, ids, what="GCP", margin=OUTSIDE_MARGIN_PX):
    """Points projected with the metadata geometry must fall in (or near) the image; a point
    that cannot be projected at all (behind the camera, no convergence) is outside too."""
    camera = model.camera
    try:
        _, C, L = model.ground_to_image(state, X)
    except (ValueError, RuntimeError):
        C, L = np.full(len(X), np.nan), np.full(len(X), np.nan)
        for i in range(len(X)):
            try:
                _, C[i:i + 1], L[i:i + 1] = model.ground_to_image(state, X[i:i + 1])
            except (ValueError, RuntimeError):
                pass
    m = margin
    inside = (C >= -m) & (C <= camera.layout.n_image_columns + m) & (L >= -m) & (L <= camera.n_lines + m)
    if not np.all(inside):
        bad = [ids[i] for i in np.flatnonzero(~inside)]
        raise ValueError(f"{what}(s) {_ids(bad)} lie outside the scene (projected with the metadata "
                         f"geometry, margin {m:g} px); check their coordinates")


def check_ground(g, gcp_ids, check_ids):
    """Index the ground points of a job: refuse bad shapes, repeated or unknown ids, points
    that are both GCP and checkpoint, NaN coordinates and missing GCP sigmas."""
    n = len(g.ids)
    for name in ("X", "sigma"):
        shape = np.shape(getattr(g, name))
        if shape != (n, 3):
            raise ValueError(f"ground points: {name} has shape {shape}, expected ({n}, 3) for {n} ids")
    for what, ids in (("ground points", g.ids), ("GCPs", gcp_ids), ("checkpoints", check_ids)):
        seen, dup = set(), {}
        for p in (ids if len(set(ids)) != len(ids) else ()):
            if p in seen:
                dup[p] = None
            seen.add(p)
        if dup:
            raise ValueError(f"{what}: repeated id(s) {_ids(sorted(dup, key=str))}")
    checks = set(check_ids)
    both = [p for p in gcp_ids if p in checks]
    if both:
        raise ValueError(f"point(s) {_ids(both)} are both GCP and checkpoint; a checkpoint must stay "
                         f"out of the adjustment")
    pos = dict(zip(g.ids, range(n)))
    gcp_idx, chk_idx = (_index(g.ids, wanted, what) if not pos.keys() >= set(wanted) else
                        np.fromiter(map(pos.__getitem__, wanted), dtype=int, count=len(wanted))
                        for what, wanted in (("GCPs", gcp_ids), ("checkpoints", check_ids)))
    X, sigma = np.asarray(g.X, dtype=float), np.asarray(g.sigma, dtype=float)
    for what, ids, idx in (("GCP", gcp_ids, gcp_idx), ("checkpoint", check_ids, chk_idx)):
        bad = np.flatnonzero(~np.all(np.isfinite(X[idx]), axis=1)) if len(idx) else []
        if len(bad):
            raise ValueError(f"{what}(s) {_ids(ids[i] for i in bad)} have NaN or infinite coordinates")
    s = sigma[gcp_idx] if len(gcp_idx) else np.ones((0, 3))
    bad = np.flatnonzero(~np.all(np.isfinite(s) & (s > 0), axis=1))
    if len(bad):
        raise ValueError(f"GCP(s) {_ids(gcp_ids[i] for i in bad)} need finite positive sigmas (E, N, U)")
    lo, hi = SIGMA_GROUND_RANGE
    bad = np.flatnonzero(np.any((s < lo) | (s > hi), axis=1))
    if len(bad):
        raise ValueError(f"GCP(s) {_ids(gcp_ids[i] for i in bad)} have sigmas outside the physical sanity range "
                         f"[{lo:g}, {hi:g}] m")
    return gcp_idx, chk_idx


def rows_by_point(m):
    """{point id: [rows of the measurements]}."""
    out = {}
    for row, pid in enumerate(m.point_ids):
        out.setdefault(pid, []).append(row)
    return out


def check_points(job):
    """Index the job's points (check_ground); refuse unmeasured GCPs and stray points."""
    m = job.measurements
    gcp_idx, chk_idx = check_ground(job.ground, job.gcp_ids, job.check_ids)
    with paused_gc():
        obs_of = rows_by_point(m)
    not_seen = [p for p in job.gcp_ids if p not in obs_of]
    if not_seen:
        raise ValueError(f"GCP(s) {_ids(not_seen)} have no image measurement")
    known = set(job.gcp_ids) | set(job.check_ids)
    stray = [p for p in obs_of if p not in known]
    if stray:
        raise ValueError(f"measured point(s) {_ids(stray)} are neither GCP nor checkpoint; "
                         f"a single image cannot determine a point without coordinates")
    return gcp_idx, chk_idx, obs_of


def add_gcp_priors(graph, values, ground, gcp_ids, gcp_idx, gcp_key, frame, local):
    """Point3 variable and survey prior per GCP; sigmas are E, N, U in the local frame.
    Returns the number of prior rows."""
    g = ground
    X = frame.from_ecef(g.X[gcp_idx])
    Rfe = frame.rotation.T @ local.rotation                  # ENU -> model frame
    for i, p in enumerate(gcp_ids):
        cov = Rfe @ np.diag(g.sigma[gcp_idx[i]] ** 2) @ Rfe.T
        graph.add(gtsam.PriorFactorPoint3(gcp_key[p], X[i], gtsam.noiseModel.Gaussian.Covariance(cov)))
        values.insert(gcp_key[p], X[i])
    return 3 * len(gcp_ids)


def orient_image(job, lm=None, progress=None, robust=None):
    """Solve and judge a single-image orientation (see module docstring). `robust`: an
    optional gtsam.noiseModel.mEstimator on every observation (reliability.kernel); then
    v'Pv, sigma0^2 and the covariance are those of the converged reweighted system
    (result.robust names the kernel)."""
    platform = platform_model(job.model)
    camera, m = job.camera, job.measurements
    validate_measurements(camera, m)
    gcp_idx, chk_idx, obs_of = check_points(job)

    local = TopocentricFrame(np.mean(job.ground.X[gcp_idx], axis=0) if job.local_origin is None
                             else np.asarray(job.local_origin, dtype=float))
    frame = EcefFrame() if platform.frame == ECEF else local
    model = ImageModel(camera, platform, frame)
    blocks = initial_blocks(platform, camera, frame, job.metadata, job.modes)
    blocks[INTERIOR] = job.interior if job.interior is not None else interior_block()
    ccds = job.ccds if job.ccds is not None else ccd_blocks(camera.layout)
    if len(ccds) != camera.layout.n_ccd:
        raise ValueError(f"{len(ccds)} CCD blocks given for a camera with {camera.layout.n_ccd} CCDs")
    X_gcp = frame.from_ecef(job.ground.X[gcp_idx])
    check_gcps_in_scene(model, _state(blocks, ccds), X_gcp, job.gcp_ids)
    if job.check_ids:
        check_gcps_in_scene(model, _state(blocks, ccds), frame.from_ecef(job.ground.X[chk_idx]), job.check_ids,
                            "checkpoint")
    blocks = constrain_attitude(model, blocks, ccds, float(np.mean(X_gcp[:, 2])))

    rows = np.array([r for p in job.gcp_ids for r in obs_of[p]], dtype=int)
    n_free = sum(b.n_variables for b in list(blocks.values()) + list(ccds))
    n_weighted = sum(b.weighted_index.size for b in list(blocks.values()) + list(ccds))
    if 2 * len(rows) + n_weighted <= n_free:     # redundancy (GCP coordinates cancel out)
        raise ValueError(f"model {job.model} has {n_free} free parameters ({n_weighted} weighted) and needs "
                         f"at least {(n_free - n_weighted) // 2 + 1} GCPs observed in the image for a "
                         f"positive redundancy; got {len(job.gcp_ids)} ({len(rows)} observations)")

    var = Variables()
    keys = {r: var.add(r, blocks[r], k) for r, k in
            ((TRAJECTORY, trajectory_key(0)), (ATTITUDE, attitude_key(0)), (INTERIOR, interior_key(0)))}
    ccds = job.ccds if job.ccds is not None else ccd_blocks(camera.layout)
    ccd_keys = [var.add(f"ccd{i}", b, ccd_key(i)) for i, b in enumerate(ccds)]
    gcp_key = {p: point_key(i) for i, p in enumerate(job.gcp_ids)}
    batch = ImageObservations(
        model, {**{r: (blocks[r], keys[r]) for r in keys}, CCD: list(zip(ccds, ccd_keys))},
        np.asarray(m.ccd)[rows], np.asarray(m.C)[rows], np.asarray(m.L)[rows],
        [gcp_key[m.point_ids[r]] for r in rows], np.asarray(m.sigma_px)[rows] * camera.pixel_size)
    graph = gtsam.NonlinearFactorGraph()
    for f in batch.factors(robust=robust):
        graph.add(f)
    values = gtsam.Values()
    n_prior_rows = add_gcp_priors(graph, values, job.ground, job.gcp_ids, gcp_idx, gcp_key, frame, local)
    n_prior_rows += var.insert(graph, values)
    sv = solve(graph, values, var, [gcp_key[p] for p in job.gcp_ids], f"orientation with model {job.model}",
               lm=lm, progress=progress)
    res, cov, names = sv.result, sv.covariance, sv.parameter_names

    solved = var.estimated(res.values)
    blocks = {r: solved.get(keys[r], b) for r, b in blocks.items()}
    ccds = [solved.get(k, b) for b, k in zip(ccds, ccd_keys)]
    r_obs, _ = batch.evaluate(res.values)
    redundancy = 2 * len(rows) + n_prior_rows - sv.n_unknowns
    chi2 = chi_square_test(2.0 * res.error, redundancy)
    result = OrientationResult(job.model, frame, blocks, ccds, names, cov, len(rows), len(job.gcp_ids), redundancy,
                               chi2, r_obs, float(rmse(r_obs[:, 0])), float(rmse(r_obs[:, 1])), sv.condition,
                               res.iterations, res.converged, pixel_size=camera.pixel_size,
                               solution=Solution(graph, res.values, res.linear, sv.ordering, var, gcp_key,
                                                 [(job.model, batch, rows)]),
                               robust=None if robust is None else type(robust).__name__)
    if job.check_ids:
        result.checkpoints = evaluate_checkpoints(model, _state(blocks, ccds), m, job.ground, job.check_ids,
                                                  chk_idx, obs_of, local)
    return result


def _state(blocks, ccds):
    """Model state: full vectors of the image blocks and the stacked per-CCD blocks."""
    return {**{role: block.values for role, block in blocks.items()}, CCD: np.stack([b.values for b in ccds])}


def evaluate_checkpoints(model, state, m, g, check_ids, chk_idx, obs_of, local):
    """Intersect every checkpoint measurement (m: ImageMeasurements) at the point's own
    height (ECEF models: its ellipsoidal height; local-frame models: its local Z); errors
    against the surveyed coordinates (g: GroundPoints) in `local` (E, N, U)."""
    pairs = [(p, i, r) for i, p in zip(chk_idx, check_ids) for r in obs_of.get(p, [])]
    if not pairs:
        raise ValueError("no checkpoint has an image measurement")
    ids = [p for p, _, _ in pairs]
    ref = g.X[[i for _, i, _ in pairs]]
    rows = [r for _, _, r in pairs]
    ccd, C, L = (np.asarray(v)[rows] for v in (m.ccd, m.C, m.L))
    if model.platform.frame == ECEF:
        est = model.image_to_ground(state, ccd, C, L, height=ecef_to_geodetic(ref)[2])
    else:
        local_z = model.frame.from_ecef(ref)[:, 2]
        est = model.frame.to_ecef(model.image_to_ground(state, ccd, C, L, plane_z=local_z))
    err = local.from_ecef(est) - local.from_ecef(ref)
    t_e, tc = bias_t_test(err[:, 0])
    t_n, _ = bias_t_test(err[:, 1])
    return Checkpoints(ids, err, float(rmse(err[:, 0])), float(rmse(err[:, 1])), t_e, t_n, tc)

