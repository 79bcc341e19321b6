"""Adjustment of a real vendor product to ground control: the vendor geometry is the reference
and small corrections to it are estimated (``pbcal.factors.ephemeris.CorrectedPlatform``,
``pbcal.factors.interior_correction.CorrectedInterior``), as a configuration of the one
assembler (graphs.adjustment.assembler). ``product_image`` turns a product into a camera and an
image of an Adjustment, so products can be mixed with other images in one job.

    R(tau) = R_vendor(tau + dt) Q(bias + rate (tau - tau_ref)),  X_S = X_vendor(tau + dt)

Variables: the attitude-correction block A(0) (roll, pitch, yaw bias [rad] and rates
[rad/s] about the camera axes; by default weighted, a-priori 0 +- 10 arcsec and
0 +- 1 arcsec/s, star-tracker-level knowledge), the line-time offset block D(0) (dt [s],
default weighted 0 +- 1e-4 s: along track, dt and the pitch bias move the image almost
identically, so one of them needs a prior), and one Point3 per GCP with its survey prior.
One collinearity factor per GCP observation (ImageObservations) with the product's own
interior (look angles or focal plane); optionally a focal-plane correction block F(0)
(across-track scale and offset of the array, CorrectedInterior), and for a focal-plane
product (WorldView) its interior and per-CCD blocks as the camera's (fixed by default,
so they can be calibrated). Solved with pbcal's LM loop; covariance of the correction blocks from the QR
Bayes tree (joint_covariance); sigma0^2 = v'Pv / r with r = 2 n_obs + prior rows - unknowns,
the chi-square test; checkpoints (not in the graph) intersected at their own ellipsoidal
height with the reference geometry (before) and the adjusted one (after), errors E, N, U
in the local geodetic frame at the GCP centroid.

Measurements are in pbcal's pixel convention (MetadataImage.to_pbcal converts the
product's); residuals are reported in pixels (focal-plane residual / angular pixel size).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np
import numpy.typing as npt

from pbcal.factors.ephemeris import ATTITUDE_CORRECTION, ATTITUDE_CORRECTION_NAMES, TIME_OFFSET, CorrectedPlatform
from pbcal.factors.interior import CCD, CCD_NAMES, CCD_UNITS, INTERIOR, NAMES as INTERIOR_NAMES, UNITS as INTERIOR_UNITS
from pbcal.factors.interior_correction import FOCAL_PLANE_CORRECTION, FOCAL_PLANE_CORRECTION_NAMES, CorrectedInterior
from pbcal.factors.parameters import FIXED, WEIGHTED, ParameterBlock
from pbcal.factors.sensor_model import ImageModel

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment, CameraBlocks, ImageBlocks
from ..adjustment.ground import GroundPoints, ImageMeasurements, check_points

if TYPE_CHECKING:
    import gtsam

    from pbcal.scenarios.readers.metadata import MetadataImage

    from ..adjustment.checkpoints import Checkpoints
    from ..adjustment.optimizer import Iteration, LMParams

ARCSEC = np.pi / 180.0 / 3600.0
_DISPLAY = {"rad": (1 / ARCSEC, "arcsec"), "rad/s": (1 / ARCSEC, "arcsec/s"), "s": (1e6, "us"), "-": (1e6, "ppm")}


def correction_blocks(sigma_bias: float | None = 10 * ARCSEC, sigma_rate: float | None = 1 * ARCSEC,
                      sigma_dt: float | None = 1e-4,
                      values: npt.ArrayLike | None = None) -> tuple[ParameterBlock, ParameterBlock]:
    """(attitude correction, time offset) ParameterBlocks, weighted with prior mean 0 (or
    `values`: 7 numbers, the six attitude corrections then dt) and the given sigmas
    [rad, rad/s, s]; a sigma of None makes those parameters free, 0 fixes them."""
    v = np.zeros(7) if values is None else np.asarray(values, dtype=float).reshape(-1)
    if v.shape != (7,):
        raise ValueError(f"correction values: need 7 numbers ({', '.join(ATTITUDE_CORRECTION_NAMES)}, dt), "
                         f"got {v.size}")

    def mode(s: float | None) -> str:
        return "free" if s is None else FIXED if s == 0 else WEIGHTED

    sig = [sigma_bias] * 3 + [sigma_rate] * 3 + [sigma_dt]
    modes = [mode(s) for s in sig]
    sigmas = [np.nan if s is None else s for s in sig]
    att = ParameterBlock(ATTITUDE_CORRECTION_NAMES, v[:6], modes[:6], sigmas[:6], ("rad",) * 3 + ("rad/s",) * 3)
    dt = ParameterBlock(("dt",), v[6:], modes[6:], sigmas[6:], ("s",))
    return att, dt


def focal_plane_block(modes: str | Sequence[str] = FIXED, sigmas: npt.ArrayLike | None = None,
                      values: npt.ArrayLike = (0.0, 0.0)) -> ParameterBlock:
    """The focal-plane correction block (across_scale [-], across_offset [rad or m]);
    `modes`: one mode for both or a pair; `sigmas`: prior sigmas of weighted ones."""
    modes = (modes, modes) if isinstance(modes, str) else tuple(modes)
    sig = (np.nan, np.nan) if sigmas is None else sigmas
    return ParameterBlock(FOCAL_PLANE_CORRECTION_NAMES, values, modes, sig, ("-", "rad"))


@dataclass
class RealImageJob:
    """image: a MetadataImage (reader output); measurements: ground.ImageMeasurements
    (pbcal pixels); ground: ground.GroundPoints (ECEF, sigmas E, N, U); attitude /
    time_offset: correction blocks (default ``correction_blocks()``); focal_plane: the
    focal-plane correction block (default none); tau_ref: epoch of the attitude biases
    [s from the first line] (default: the scene's centre line)."""

    image: MetadataImage
    measurements: ImageMeasurements
    ground: GroundPoints
    gcp_ids: list[str]
    check_ids: list[str] = field(default_factory=list)
    attitude: ParameterBlock | None = None
    time_offset: ParameterBlock | None = None
    tau_ref: float | None = None
    focal_plane: ParameterBlock | None = None
    name: str | None = None          # image id (default: the product's path)


@dataclass
class RealGeometryResult(AdjustmentResult):
    """The adjustment result of one product image, with its read-outs."""

    image: str | None = None
    n_gcp: int = 0

    @property
    def checkpoints(self) -> Checkpoints | None:
        return self.image_checkpoints.get(cast(str, self.image))

    @property
    def checkpoints_before(self) -> Checkpoints | None:
        return self.image_checkpoints_initial.get(cast(str, self.image))

    @property
    def rmse_px(self) -> tuple[float, float]:
        r = self.residuals_px[cast(str, self.image)]
        return float(np.sqrt(np.mean(r[:, 0] ** 2))), float(np.sqrt(np.mean(r[:, 1] ** 2)))

    def summary(self) -> str:
        """Text report: estimates with unscaled and sigma0-scaled sigmas (arcsec, arcsec/s,
        microseconds), sigma0^2 and the chi-square test, residual and checkpoint RMSE."""
        est = self.estimates()
        lines: list[str] = []
        for p, s, ss in zip(self.parameter_ids, self.sigmas().values(), self.sigmas(scaled=True).values()):
            name = p.label
            f, u = _DISPLAY[p.unit]
            lines.append(f"{name:32s} {est[name][0] * f:+10.4f} +- {s * f:.4f} (scaled {ss * f:.4f}) {u}")
        c = self.chi2
        lines.append(f"sigma0^2 {c.sigma0_sq:.4f}: v'Pv {c.vtpv:.2f}, r = {c.redundancy}, chi-square "
                     f"[{c.lower:.1f}, {c.upper:.1f}] {'passed' if c.passed else 'FAILED'}")
        lines.append(f"{self.n_obs} observations of {self.n_gcp} GCPs: residual RMSE {self.rmse_px[0]:.3f} px "
                     f"(along), {self.rmse_px[1]:.3f} px (across)")
        for what, ck in (("before", self.checkpoints_before), ("after", self.checkpoints)):
            if ck is not None:
                lines.append(f"checkpoints {what} ({len(ck.ids)}): RMSE E {ck.rmse_e:.3f} m, N {ck.rmse_n:.3f} m")
        return "\n".join(lines)


def _check_blocks(att: ParameterBlock, dt: ParameterBlock) -> None:
    for block, names in ((att, ATTITUDE_CORRECTION_NAMES), (dt, ("dt",))):
        if tuple(block.names) != names:
            raise ValueError(f"correction block {block.names} does not match the corrected platform's {names}")


def corrected_model(image: MetadataImage, tau_ref: float | None = None) -> ImageModel:
    """ImageModel of `image` (MetadataImage) whose platform is the vendor's with correction
    blocks; tau_ref default: the scene's centre line."""
    own = cast(ImageModel, image.model)
    camera = own.camera
    if tau_ref is None:
        tau_ref = 0.5 * (camera.n_lines - 1) * camera.line_period
    platform = CorrectedPlatform(own.platform, tau_ref)
    return ImageModel(camera, platform, frame=own.frame, interior=own.interior)


def _camera_of(image: MetadataImage, name: str, focal_plane: ParameterBlock | None) -> CameraBlocks:
    """CameraBlocks of a product: its camera, its own interior model (with the focal-plane
    correction when asked for) and, for a focal-plane interior, its interior and per-CCD
    state as fixed blocks."""
    st, own = image.state, cast(ImageModel, image.model)
    interior: ParameterBlock | None = None
    ccds: list[ParameterBlock] | None = None
    if INTERIOR in st:
        interior = ParameterBlock(INTERIOR_NAMES, st[INTERIOR], [FIXED] * len(INTERIOR_NAMES), units=INTERIOR_UNITS)
    if CCD in st:
        ccds = [ParameterBlock(CCD_NAMES, r, [FIXED] * len(CCD_NAMES), units=CCD_UNITS) for r in np.atleast_2d(st[CCD])]
    model = own.interior if focal_plane is None else CorrectedInterior(own.interior)
    return CameraBlocks(name, own.camera, interior, ccds, interior_model=model)


def product_image(name: str, image: MetadataImage, measurements: ImageMeasurements, attitude: ParameterBlock | None = None,
                  time_offset: ParameterBlock | None = None, focal_plane: ParameterBlock | None = None,
                  tau_ref: float | None = None) -> tuple[CameraBlocks, ImageBlocks]:
    """(CameraBlocks, ImageBlocks) of a vendor product (MetadataImage) with its correction
    blocks (default ``correction_blocks()``; focal_plane: None for none)."""
    default_att, default_dt = correction_blocks()
    att = attitude if attitude is not None else default_att
    dtb = time_offset if time_offset is not None else default_dt
    _check_blocks(att, dtb)
    model = corrected_model(image, tau_ref)
    blocks = {ATTITUDE_CORRECTION: att, TIME_OFFSET: dtb}
    if focal_plane is not None:
        if tuple(focal_plane.names) != FOCAL_PLANE_CORRECTION_NAMES:
            raise ValueError(f"focal-plane correction block {focal_plane.names} does not match "
                             f"{FOCAL_PLANE_CORRECTION_NAMES}")
        blocks[FOCAL_PLANE_CORRECTION] = focal_plane
    fixed = {r: v for r, v in image.state.items() if r not in (INTERIOR, CCD)}
    return (_camera_of(image, name, focal_plane),
            ImageBlocks(name, name, model.platform, blocks, measurements, fixed=fixed))


def product_adjustment(job: RealImageJob, robust: gtsam.noiseModel.mEstimator.Base | None = None,
                       blocks: tuple[CameraBlocks, ImageBlocks] | None = None) -> Adjustment:
    """The Adjustment of one product image (RealImageJob); see the module docstring.
    `blocks`: its (CameraBlocks, ImageBlocks) when already made (a job file's, with the
    product camera's own specs), else product_image of the job's."""
    gcp_idx, _, obs_of = check_points(job.ground, job.gcp_ids, job.check_ids, job.measurements)
    camera, image = blocks or product_image(job.name or job.image.path, job.image, job.measurements, job.attitude,
                                            job.time_offset, job.focal_plane, job.tau_ref)
    every = [*image.blocks.values(), *(b for b in [camera.interior, *(camera.ccds or [])] if b is not None)]
    if not any(b.n_variables for b in every):
        raise ValueError("every correction parameter is fixed: nothing to adjust")
    n_rows = 2 * sum(len(obs_of[p]) for p in job.gcp_ids)
    n_var = sum(b.n_variables for b in every)
    n_weighted = sum(b.weighted_index.size for b in every)
    if n_rows + n_weighted <= n_var:
        raise ValueError(f"redundancy {n_rows + n_weighted - n_var}: {n_rows // 2} GCP observations cannot determine "
                         f"{n_var} corrections; add GCPs or priors")
    return Adjustment([camera], [image], job.ground, job.gcp_ids, job.check_ids, robust=robust,
                      what=f"real-geometry adjustment of {job.image.path}")


def adjust_real_image(job: RealImageJob, lm: LMParams | None = None,
                      progress: Callable[[Iteration], object] | None = None) -> RealGeometryResult:
    """Solve and judge the adjustment of `job` (RealImageJob); see the module docstring."""
    adj = product_adjustment(job)
    res = solve_adjustment(assemble(adj), lm, progress)
    return RealGeometryResult(**vars(res), image=adj.images[0].name, n_gcp=len(job.gcp_ids))
