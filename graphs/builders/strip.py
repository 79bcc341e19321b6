"""Strip triangulation: joint orientation of the images of one or more passes with tie points,
GCPs and checkpoints, as a configuration of the one assembler (graphs.adjustment.assembler).

Blocks and keys (graphs.adjustment.keys):
    T(ORBIT_KEY0 + a) epoch state (X0, Y0, Z0, VX0, VY0, VZ0) of orbit arc a, shared by every image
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
Tie points start at the multi-ray intersection of their metadata rays; GCPs are given in any
CRS (ground_from_crs) with E, N, U sigmas; checkpoints are judged by multi-image
intersection (3D, local E, N, U) and per image at their own height (graphs.adjustment.checkpoints).
The rank check (points eliminated per point), the LM loop and the covariance are the shared
solve step's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from pbcal.factors.focal_plane import Camera
from pbcal.factors.interior import ccd_blocks, interior_block
from pbcal.factors.mounting import mounting_block
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.parameters import FIXED, WEIGHTED, ParameterBlock
from pbcal.factors.platform_models import ECEF
from pbcal.factors.platforms import platform as platform_of
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY
from pbcal.scenarios.geodesy import to_ecef
from pbcal.scenarios.triplet import ATTITUDE_SIGMA, FREE_INTERIOR, ORBIT_SIGMA, arc_platform

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment, CameraBlocks, ImageBlocks, OrbitArc
from ..adjustment.ground import GroundPoints, ImageMeasurements
from ..adjustment.keys import ORBIT_KEY0

if TYPE_CHECKING:
    import numpy.typing as npt
    from pyproj import CRS

    from pbcal.factors.orbit_attitude import OrbitAttitudePlatform
    from pbcal.factors.platform_models import PlatformModel
    from pbcal.factors.platforms import Platform
    from pbcal.scenarios.block import TripletBlock
    from pbcal.scenarios.triplet import TripletStrip

    from ..adjustment.assembler import Assembled
    from ..adjustment.variables import Solution
    from ..adjustment.checkpoints import MultiImageCheckpoints
    from ..adjustment.optimizer import Iteration, LMParams

ARC_KEY0 = ORBIT_KEY0


# --------------------------------------------------------------------------- job
@dataclass
class StripCamera:
    """A camera of the strip and its blocks (default: nominal, fixed)."""
    name: str
    camera: Camera
    interior: ParameterBlock | None = None      # a block after __post_init__
    ccds: list[ParameterBlock] | None = None    # likewise
    mounting: ParameterBlock | None = None      # likewise

    def __post_init__(self) -> None:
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
    propagator: OrbitArcPropagator
    state: ParameterBlock


@dataclass
class StripImage:
    """One image: `camera` (name), attitude block, measurements (orientation.ImageMeasurements)
    and EITHER `arc` (name) with `t_first` (arc time of line 0 [s]) OR its own `platform`
    (OA-P, OA-K, OA-J2, K1, K2, J2-1, J2-2) with a `trajectory` block."""
    name: str
    camera: str
    attitude: ParameterBlock
    measurements: ImageMeasurements
    arc: str | None = None
    t_first: float | None = None
    platform: str | None = None
    trajectory: ParameterBlock | None = None


@dataclass
class StripJob:
    cameras: list[StripCamera]
    images: list[StripImage]
    ground: GroundPoints                # ECEF (ground_from_crs for other CRSs)
    gcp_ids: list[str]
    check_ids: list[str]
    arcs: list[StripArc] = field(default_factory=list)


def ground_from_crs(ids: Sequence[str], crs: int | str | CRS, xyz: npt.ArrayLike,
                    sigma_enu: npt.ArrayLike) -> GroundPoints:
    """GroundPoints from coordinates (N, 3) in `crs` (EPSG code, PROJ string or pyproj CRS;
    projected / geographic CRSs take z as ellipsoidal height) and sigmas (N, 3) or (3,) as E, N, U [m]."""
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.shape[0] != len(ids):
        raise ValueError(f"ground coordinates must be ({len(ids)}, 3), got {xyz.shape}")
    X = to_ecef(crs, xyz[:, 0], xyz[:, 1], xyz[:, 2])
    sigma = np.broadcast_to(np.asarray(sigma_enu, dtype=float), xyz.shape).copy()
    return GroundPoints(list(ids), np.asarray(X, dtype=float).reshape(-1, 3), sigma)


def strip_adjustment(job: StripJob) -> Adjustment:
    """The Adjustment of a StripJob."""
    cams = {c.name: c for c in job.cameras}
    arcs = {a.name: a for a in job.arcs}
    images: list[ImageBlocks] = []
    for img in job.images:
        if (img.arc is None) == (img.platform is None):
            raise ValueError(f"image {img.name}: give exactly one of arc (shared orbit) or platform (own trajectory)")
        if img.camera not in cams:
            raise ValueError(f"image {img.name}: unknown camera {img.camera!r}; cameras: {', '.join(cams)}")
        if img.arc is not None:
            if img.arc not in arcs:
                raise ValueError(f"image {img.name}: unknown arc {img.arc!r}; arcs: {', '.join(arcs) or 'none'}")
            if img.t_first is None or not np.isfinite(img.t_first):
                raise ValueError(f"image {img.name}: an image on an arc needs a finite t_first (arc time of line 0)")
            platform: Platform = arc_platform(arcs[img.arc].propagator, float(img.t_first), cams[img.camera].camera,
                                    name=f"arc-{img.arc}")
            blocks = {ATTITUDE: img.attitude}
        else:
            if img.trajectory is None:
                raise ValueError(f"image {img.name}: platform {img.platform} needs a trajectory block")
            platform = platform_of(cast(str, img.platform))
            if platform.frame != ECEF:
                raise ValueError(f"image {img.name}: model {img.platform} works in a local frame; a strip "
                                 f"works in ECEF (use K1, K2, J2-1, J2-2 or an OA model)")
            blocks = {TRAJECTORY: img.trajectory, ATTITUDE: img.attitude}
        images.append(ImageBlocks(img.name, img.camera, platform, blocks, img.measurements, arc=img.arc))
    cameras = [CameraBlocks(c.name, c.camera, c.interior, c.ccds, c.mounting) for c in job.cameras]
    return Adjustment(cameras, images, job.ground, job.gcp_ids, job.check_ids,
                      arcs=[OrbitArc(a.name, a.state) for a in job.arcs], what="strip triangulation")


def build_strip(job: StripJob) -> Assembled:
    """Validate the job and assemble its factor graph -> adjustment.Assembled."""
    if not job.images:
        raise ValueError("a strip needs at least one image")
    return assemble(strip_adjustment(job))


@dataclass
class StripResult(AdjustmentResult):
    """The adjustment result of a strip; `checkpoints`: the multi-image checkpoints."""

    @property
    def checkpoints(self) -> MultiImageCheckpoints | None:
        return self.multi_checkpoints

    @property
    def rmse_px(self) -> tuple[float, float]:
        r = np.concatenate(list(self.residuals_px.values()))
        return float(np.sqrt(np.mean(r[:, 0] ** 2))), float(np.sqrt(np.mean(r[:, 1] ** 2)))


def solve_strip(problem: Assembled, lm: LMParams | None = None,
                progress: Callable[[Iteration], object] | None = None) -> StripResult:
    """Solve a built strip (build_strip) and judge it (graphs.adjustment.result)."""
    return StripResult(**vars(solve_adjustment(problem, lm, progress)))


def point_covariances(result: StripResult, ids: Sequence[str]) -> np.ndarray:
    """Marginal covariances (n, 3, 3) [m^2, ECEF, unscaled] of solved points `ids`
    (of the final linearization: schur.SchurSystem's, or covariance.point_covariances)."""
    sol = cast("Solution", result.solution)      # a solved result has its solution
    return sol.system.point_covariances([sol.point_keys[p] for p in ids], sol.variables.keys)


# --------------------------------------------------------------------------- the simulated triplet
INTERIOR_LAB_SIGMA = {"x0": 3 * 7.1e-6, "y0": 3 * 7.1e-6, "df": 50e-6, "K1": 0.03}   # laboratory calibration


def triplet_job(strip: TripletStrip, gcp_set: str = "rich", trajectories: str = "shared", platform: str = "OA-J2",
                interior: str = "weighted", orbit_sigma_scale: float = 1.0) -> StripJob:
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
    views: list[str] = []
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
    images: list[StripImage] = []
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
            model = platform_of(platform)
            tr = cast("PlatformModel | OrbitAttitudePlatform", model).trajectory      # a model with a trajectory
            # A (None) is unused by the Kepler trajectories of the supported models
            p0 = tr.initial(s[:3], s[3:], cast("npt.ArrayLike", None)) if platform != "OA-P" else None
            if p0 is None:
                raise ValueError("triplet_job supports OA-K / OA-J2 / K1 / K2 / J2-1 / J2-2 per-image models")
            traj = ParameterBlock(tr.names, p0, [WEIGHTED] * 6, np.array(ORBIT_SIGMA) * orbit_sigma_scale, tr.units)
            images.append(StripImage(im.name, im.view, att, meas, platform=platform, trajectory=traj))
    arcs: list[StripArc] = []
    if trajectories == "shared":
        arcs = [StripArc("pass", prop, ParameterBlock(OrbitArcPropagator.names, strip.orbit_data,
                                                      [WEIGHTED] * 6, np.array(ORBIT_SIGMA)))]
    sids = [strip.point_ids[i] for i in strip.surveyed]
    ground = ground_from_crs(sids, strip.survey_crs, strip.survey_xyz, strip.sigma_ground)
    return StripJob(cams, images, ground, list(strip.gcp_sets[gcp_set]), list(strip.check_ids), arcs)


def block_job(block: TripletBlock, gcp_set: str = "rich", interior: str = "free") -> StripJob:
    """A StripJob of a scenarios.block block of parallel passes: triplet_job of each pass (its
    own shared arc), images and arcs named p<k>.<name>; the cameras and the pooled ground are
    the passes' common ones."""
    jobs = [triplet_job(s, gcp_set, "shared", interior=interior) for s in block.passes]
    images: list[StripImage] = []
    arcs: list[StripArc] = []
    for k, j in enumerate(jobs):
        arcs += [dataclasses.replace(a, name=f"p{k}.{a.name}") for a in j.arcs]
        images += [dataclasses.replace(im, name=f"p{k}.{im.name}", arc=f"p{k}.{im.arc}") for im in j.images]
    return StripJob(jobs[0].cameras, images, jobs[0].ground, jobs[0].gcp_ids, jobs[0].check_ids, arcs)
