"""Calibration run: a multi-image orbit-attitude bundle adjustment that estimates interior
orientation, per-CCD and mounting parameters (the calibration paper, section 7), as a
configuration of the one assembler (graphs.adjustment.assembler).

Each image has its own trajectory and attitude blocks (OA models; orbit data and star
tracker values enter as priors of weighted parameters); the camera's global interior
block, its per-CCD blocks and the mounting block are shared by all images, and so are
the band-alignment blocks of a multi-band camera (ABE, the paper's third kind of on-orbit
calibration; calibration_design rules 7-9). Points: GCPs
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

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pbcal.factors.focal_plane import Camera
from pbcal.factors.jitter import JitterSeries
from pbcal.factors.parameters import ParameterBlock
from pbcal.factors.platforms import ORBIT_ATTITUDE, family, platform as platform_of
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment, CameraBlocks, ImageBlocks
from ..adjustment.ground import GroundPoints, ImageMeasurements
from .calibration_design import check_band_design, check_calibration_design

if TYPE_CHECKING:
    import gtsam

    from ..adjustment.checkpoints import Checkpoints
    from ..adjustment.optimizer import Iteration, LMParams

METADATA_MARGIN_PX = 3000.0   # laboratory mounting values may be off by minutes of arc


@dataclass
class OAImage:
    """One image of a calibration run: its OA platform model name, trajectory and attitude
    blocks (initial values and modes; weighted parameters carry their metadata priors) and
    measurements (ground.ImageMeasurements)."""

    name: str
    platform: str
    trajectory: ParameterBlock
    attitude: ParameterBlock
    measurements: ImageMeasurements
    jitter: JitterSeries | None = None   # composed onto the platform's rotation


@dataclass
class CalibrationJob:
    camera: Camera
    images: list[OAImage]
    ground: GroundPoints
    gcp_ids: list[str]
    check_ids: list[str]
    interior: ParameterBlock        # global interior block
    ccds: list[ParameterBlock]      # per-CCD blocks
    mounting: ParameterBlock
    correlation_threshold: float = 0.9
    # (labels, mean, covariance): e.g. a previous run's estimates
    joint_priors: list[tuple[Sequence[str], np.ndarray, np.ndarray]] | None = None
    bands: list[ParameterBlock] | None = None   # band-alignment blocks of a multi-band camera (one per band)


@dataclass
class CalibrationResult(AdjustmentResult):
    """The adjustment result of a calibration run; `checkpoints`: image name ->
    checkpoints.Checkpoints."""

    @property
    def checkpoints(self) -> dict[str, Checkpoints]:
        return self.image_checkpoints


def calibration_adjustment(job: CalibrationJob,
                           robust: gtsam.noiseModel.mEstimator.Base | None = None) -> Adjustment:
    """The Adjustment of a calibration run: one camera, one OA image per OAImage."""
    if not job.images:
        raise ValueError("a calibration run needs at least one image")
    if len(job.ccds) != job.camera.layout.n_ccd:
        raise ValueError(f"{len(job.ccds)} CCD blocks for a camera with {job.camera.layout.n_ccd} CCDs")
    names = [img.name for img in job.images]
    if len(set(names)) != len(names):
        raise ValueError(f"repeated image names in {names}")
    flags = check_calibration_design(job.interior, job.ccds)
    flags += check_band_design(job.camera, job.bands, [img.measurements for img in job.images], job.gcp_ids)
    images: list[ImageBlocks] = []
    for img in job.images:
        if family(img.platform) != ORBIT_ATTITUDE:
            raise ValueError(f"image {img.name}: {img.platform} is not an orbit-attitude model (OA-P, OA-K, OA-J2)")
        images.append(ImageBlocks(img.name, job.camera.name, platform_of(img.platform),
                                  {TRAJECTORY: img.trajectory, ATTITUDE: img.attitude}, img.measurements,
                                  jitter=img.jitter))
    return Adjustment([CameraBlocks(job.camera.name, job.camera, job.interior, job.ccds, job.mounting,
                                    bands=job.bands)], images,
                      job.ground, job.gcp_ids, job.check_ids, joint_priors=list(job.joint_priors or []),
                      robust=robust, scene_margin_px=METADATA_MARGIN_PX, what="calibration run", flags=flags,
                      correlation_threshold=job.correlation_threshold)


def calibrate(job: CalibrationJob, lm: LMParams | None = None, progress: Callable[[Iteration], object] | None = None,
              robust: gtsam.noiseModel.mEstimator.Base | None = None) -> CalibrationResult:
    """Solve and judge a calibration run (see module docstring). `robust`: an optional
    gtsam.noiseModel.mEstimator on every observation; then v'Pv, sigma0^2 and the
    covariance are those of the converged reweighted system (said in the flags)."""
    res = solve_adjustment(assemble(calibration_adjustment(job, robust)), lm, progress)
    return CalibrationResult(**vars(res))
