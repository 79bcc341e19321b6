"""An adjustment as data: its cameras with their blocks, its images with their platforms,
blocks and measurements, its orbit arcs, ground points and options. Every builder configures
one (graphs.builders, graphs.jobs.load) and graphs.adjustment.assembler.assemble makes its
factor graph; the modules the assembler uses (ground, tie_points, jitter_graph) read it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from pbcal.factors.band_alignment import band_block
from pbcal.factors.focal_plane import Camera
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.jitter import JitterSeries
from pbcal.factors.parameters import ParameterBlock
from pbcal.factors.platforms import Platform

from .ground import GroundPoints, ImageMeasurements, Surface

if TYPE_CHECKING:
    from pbcal.factors.interior import Interior


@dataclass
class CameraBlocks:
    name: str
    camera: Camera
    interior: ParameterBlock | None = None        # global interior block (None: the model has none)
    ccds: list[ParameterBlock] | None = None      # per-CCD blocks
    mounting: ParameterBlock | None = None        # boresight and lever arm (OA platforms)
    interior_model: Interior | None = None        # default InteriorModel(camera)
    bands: list[ParameterBlock] | None = None     # band-alignment blocks, one per band (default fixed at zero)

    def band_blocks(self) -> list[ParameterBlock]:
        """One band-alignment block per band of the camera ([] for a single-band camera)."""
        if not self.camera.bands:
            if self.bands:
                raise ValueError(f"camera {self.name}: band-alignment blocks for a camera without bands")
            return []
        n = len(self.camera.band_names)
        blocks = self.bands if self.bands is not None else [band_block() for _ in range(n)]
        if len(blocks) != n:
            raise ValueError(f"camera {self.name}: {len(blocks)} band-alignment blocks for {n} bands")
        return blocks


@dataclass
class ImageBlocks:
    name: str
    camera: str
    platform: Platform
    blocks: dict[str, ParameterBlock]    # role -> own block of the image
    measurements: ImageMeasurements
    arc: str | None = None               # orbit arc whose epoch state is this image's trajectory
    # role -> vector: parameter-free platform state (a product's)
    fixed: dict[str, np.ndarray] = field(default_factory=dict)
    jitter: JitterSeries | None = None   # composed onto the platform's rotation


@dataclass
class OrbitArc:
    name: str
    state: ParameterBlock


@dataclass
class Adjustment:
    cameras: list[CameraBlocks]
    images: list[ImageBlocks]
    ground: GroundPoints                 # ECEF
    gcp_ids: list[str]
    check_ids: list[str]
    arcs: list[OrbitArc] = field(default_factory=list)
    frame: EcefFrame | TopocentricFrame | None = None   # object frame of the points (default ECEF)
    local_origin: np.ndarray | None = None   # ECEF origin of the local geodetic frame (default: GCP centroid)
    # (labels, mean (n,), covariance (n, n))
    joint_priors: list[tuple[Sequence[str], np.ndarray, np.ndarray]] = field(default_factory=list)
    robust: gtsam.noiseModel.mEstimator.Base | None = None   # robust kernel of every observation
    scene_margin_px: float = 500.0       # how far outside an image its metadata may put a surveyed point
    what: str = "adjustment"             # named in error messages
    flags: list[str] = field(default_factory=list)     # design remarks made by the configuration
    correlation_threshold: float = 0.9
    surface: Surface | None = None       # a DEM: initial tie-point heights, with sigma_m a height prior per tie point
