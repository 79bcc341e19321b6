"""Single-image orientation with ground control (Rodrigues, Mitishita & Ferreira,
"Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma": the first
use case), as a configuration of the one assembler (graphs.adjustment.assembler).

A job names the camera, the platform model, the image measurements, the ground points with
their roles (GCP / checkpoint) and the image's metadata (ephemeris state and nominal
camera attitude at the first line, used for the initial values). ``orient_image`` checks
the points (every measured point must be surveyed: a single image cannot determine a point
without coordinates), builds the initial blocks (model-specific absolute constraints:
``constrain_attitude``), checks that the free parameters leave a positive redundancy, and
hands one camera and one image to the assembler; the result (graphs.adjustment.result) carries
sigma0^2 and the chi-square test, the covariances (unscaled and sigma0^2-scaled) and the
checkpoint errors in the local geodetic frame (E = X_L, N = Y_L, U) with RMSE and the
Student t bias test. The local geodetic frame has its origin at the mean of the GCPs
(section 5.1 of the paper) unless the job gives one (``local_origin``); the ON/P models
work in it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from pbcal.factors.focal_plane import Camera
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.gravity import frame_acceleration, gravity
from pbcal.factors.interior import CCD, ccd_blocks, interior_block
from pbcal.factors.parameters import FIXED, ParameterBlock
from pbcal.factors.platform_models import ECEF, PlatformModel
from pbcal.factors.platforms import POSITION_ROTATION, family, platform as platform_of
from pbcal.factors.rotation import angles_from_rotation
from pbcal.factors.sensor_model import ATTITUDE, INTERIOR, TRAJECTORY, ImageModel

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment, CameraBlocks, ImageBlocks
from .calibration_design import check_band_design
from ..adjustment.ground import (GroundPoints, ImageMeasurements, check_points,  # noqa: F401
                                 validate_measurements)

if TYPE_CHECKING:
    import gtsam

    from pbcal.factors.platforms import Platform

    from ..adjustment.checkpoints import Checkpoints
    from ..adjustment.optimizer import Iteration, LMParams


@dataclass
class Metadata:
    """Image metadata for the initial values: ECEF position, velocity and camera->ECEF
    rotation at the first line."""

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray


@dataclass
class OrientationJob:
    camera: Camera
    model: str
    measurements: ImageMeasurements
    ground: GroundPoints
    gcp_ids: list[str]
    check_ids: list[str]
    metadata: Metadata
    # name -> (mode, value or None, sigma or None)
    modes: dict[str, tuple[str, float | None, float | None]] = field(default_factory=dict)
    interior: ParameterBlock | None = None          # global interior block (default: nominal, fixed)
    ccds: list[ParameterBlock] | None = None        # per-CCD blocks (default: nominal, fixed)
    local_origin: np.ndarray | None = None          # ECEF origin of the local frame (default: GCP mean)
    image: str | None = None                        # image id (default: the model name)
    bands: list[ParameterBlock] | None = None       # band-alignment blocks of a multi-band camera
    constraints: dict[str, float] | None = None     # values of the model's absolute constraints (constrain_attitude)


@dataclass
class OrientationResult(AdjustmentResult):
    """The adjustment result of a single image, with its single-image read-outs."""

    model: str | None = None
    frame: EcefFrame | TopocentricFrame | None = None
    image: str | None = None
    n_gcp: int = 0
    pixel_size: float = 0.0

    @property
    def checkpoints(self) -> Checkpoints | None:
        return self.image_checkpoints.get(cast(str, self.image))

    @property
    def residuals(self) -> np.ndarray:
        """(n_obs, 2) [m] predicted - measured in the focal plane."""
        return self.residuals_px[cast(str, self.image)] * self.pixel_size

    @property
    def rmse_x(self) -> float:
        return float(np.sqrt(np.mean(self.residuals[:, 0] ** 2)))

    @property
    def rmse_y(self) -> float:
        return float(np.sqrt(np.mean(self.residuals[:, 1] ** 2)))

    @property
    def ccds(self) -> list[ParameterBlock]:
        return [self.blocks[label] for label, bid in self.block_ids.items() if bid.kind == CCD]

    def state(self) -> dict[str, np.ndarray]:
        """The model state (full block vectors) at the solution."""
        return self.states[cast(str, self.image)]


def initial_blocks(platform: Platform, camera: Camera, frame: EcefFrame | TopocentricFrame, metadata: Metadata,
                   modes: Mapping[str, str | Sequence[str | float | None]]) -> dict[str, ParameterBlock]:
    """Trajectory and attitude blocks with initial values from the metadata and the job's
    mode overrides (absolute constraints of the model itself: see constrain_attitude)."""
    platform = cast(PlatformModel, platform)     # a position-rotation model: trajectory and attitude
    Rf = frame.rotation
    X = frame.from_ecef(metadata.position)
    V = Rf.T @ metadata.velocity
    A = Rf.T @ (gravity(metadata.position) + frame_acceleration(metadata.position, metadata.velocity))
    traj = ParameterBlock(platform.trajectory.names, platform.trajectory.initial(X, V, A),
                          units=platform.trajectory.units)
    angles = [float(a) for a in angles_from_rotation(Rf.T @ metadata.rotation)]
    att = ParameterBlock(platform.attitude.names, platform.attitude.initial(*angles),
                         units=platform.attitude.units)
    blocks = {TRAJECTORY: traj, ATTITUDE: att}
    for name, spec in modes.items():
        role = TRAJECTORY if name in traj.names else ATTITUDE if name in att.names else None
        if role is None:
            raise ValueError(f"model {platform.name} has no parameter {name!r}; it has "
                             f"{', '.join(traj.names + att.names)}")
        spec = (spec,) if isinstance(spec, str) else tuple(spec)
        mode, value, sigma = cast("tuple[str, float | None, float | None]", (spec + (None, None))[:3])
        blocks[role] = blocks[role].with_mode(name, mode, value, sigma)
    return blocks


def constrain_attitude(model: ImageModel, blocks: dict[str, ParameterBlock], ccds: Sequence[ParameterBlock],
                       ground_z: float, values: Mapping[str, float] | None = None) -> dict[str, ParameterBlock]:
    """Apply the model's absolute constraints (ON: omega = 0, phi = view tilt, the PRISM
    paper's Table 2; `values` {name: rad} replace them, e.g. for a what-if study) and move the
    initial trajectory so that the image centre still sees the ground it saw with the
    metadata attitude (at local height `ground_z`), keeping the initial values consistent."""
    platform, camera = cast(PlatformModel, model.platform), model.camera     # a position-rotation model
    if not platform.fixed_attitude:
        return blocks
    nominal = {"omega": 0.0, "phi": camera.view_tilt, **(values or {})}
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


def _state(blocks: Mapping[str, ParameterBlock], ccds: Sequence[ParameterBlock]) -> dict[str, np.ndarray]:
    """Model state: full vectors of the image blocks and the stacked per-CCD blocks."""
    return {**{role: block.values for role, block in blocks.items()}, CCD: np.stack([b.values for b in ccds])}




def orientation_adjustment(job: OrientationJob, robust: gtsam.noiseModel.mEstimator.Base | None = None) -> Adjustment:
    """The Adjustment of a single-image orientation: one camera, one image (module docstring)."""
    if family(job.model) != POSITION_ROTATION:
        raise ValueError(f"unknown platform model {job.model!r} for a single-image orientation; known models: "
                         f"K1, K2, J2-1, J2-2, ON1, ON2, P1, P2")
    platform = platform_of(job.model)
    camera, m = job.camera, job.measurements
    validate_measurements(camera, m)
    gcp_idx, chk_idx, obs_of = check_points(job.ground, job.gcp_ids, job.check_ids, job.measurements)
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
    blocks = constrain_attitude(model, blocks, ccds, float(np.mean(X_gcp[:, 2])), job.constraints)
    n_rows = 2 * sum(len(obs_of[p]) for p in job.gcp_ids)
    every = list(blocks.values()) + list(ccds)
    n_free = sum(b.n_variables for b in every)
    n_weighted = sum(b.weighted_index.size for b in every)
    if n_rows + n_weighted <= n_free:     # redundancy (GCP coordinates cancel out)
        raise ValueError(f"model {job.model} has {n_free} free parameters ({n_weighted} weighted) and needs "
                         f"at least {(n_free - n_weighted) // 2 + 1} GCPs observed in the image for a "
                         f"positive redundancy; got {len(job.gcp_ids)} ({n_rows // 2} observations)")
    name = job.image or job.model
    flags = check_band_design(camera, job.bands, [m], job.gcp_ids)
    adj = Adjustment([CameraBlocks(camera.name, camera, blocks[INTERIOR], ccds, bands=job.bands)],
                     [ImageBlocks(name, camera.name, platform, {TRAJECTORY: blocks[TRAJECTORY],
                                                                 ATTITUDE: blocks[ATTITUDE]}, m)],
                     job.ground, job.gcp_ids, job.check_ids, frame=frame, local_origin=local.origin,
                     robust=robust, what=f"orientation with model {job.model}", flags=flags)
    return adj


def orient_image(job: OrientationJob, lm: LMParams | None = None, progress: Callable[[Iteration], object] | None = None,
                 robust: gtsam.noiseModel.mEstimator.Base | None = None) -> OrientationResult:
    """Solve and judge a single-image orientation (see module docstring). `robust`: an
    optional gtsam.noiseModel.mEstimator on every observation (reliability.kernel); then
    v'Pv, sigma0^2 and the covariance are those of the converged reweighted system
    (result.robust names the kernel)."""
    adj = orientation_adjustment(job, robust)
    res = solve_adjustment(assemble(adj), lm, progress)
    return OrientationResult(**vars(res), model=job.model, frame=adj.frame, image=adj.images[0].name,
                             n_gcp=len(job.gcp_ids), pixel_size=job.camera.pixel_size)
