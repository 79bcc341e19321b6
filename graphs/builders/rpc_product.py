"""An RPC product as an image of the one assembler: the vendor RPC is the reference and a
bias-compensation block in image space is estimated (Grodecki & Dial 2003; the model and its
equations: factors.rpc_image, docs/models.md "RPC images"). ``rpc_image`` makes the camera
(one CCD, unit pixel size: residuals in pixels) and the image (platform RpcSensor, block
rpc_bias) of an Adjustment, so RPC images mix with rigorous ones in one strip job: they
share tie points and GCPs, and the structured Schur solve, the bulk linearisation and the
covariance treat their batches like any other.

Measurements are in pbcal's pixel convention (0-based pixel centres, graphs.jobs.inputs
converts the observation files' `pixel_origin`); the RPC's own convention is its
`pixel_origin` (1 for DIMAP, 0 for RPB), converted by scenarios.rpc_source.RpcProjection.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pbcal.factors.parameters import ParameterBlock
from pbcal.factors.rpc_image import RPC_BIAS, RpcSensor, bias_block, rpc_camera
from pbcal.scenarios.rpc_source import RpcProjection

from ..adjustment.problem import CameraBlocks, ImageBlocks

if TYPE_CHECKING:
    from pbcal.scenarios.rpc import RPC

    from ..adjustment.ground import ImageMeasurements


def rpc_image(iid: str, rpc: RPC, measurements: ImageMeasurements, bias: ParameterBlock | None = None,
              size: tuple[int, int] | None = None) -> tuple[CameraBlocks, ImageBlocks]:
    """(CameraBlocks, ImageBlocks) of RPC image `iid`: its camera named after it, `bias` the
    rpc_bias block (default: factors.rpc_image.bias_block("offset"), offsets free), `size`
    (columns, lines) of the image (default: the RPC's normalisation domain,
    RpcProjection.image_size)."""
    projection = RpcProjection(rpc)
    n_columns, n_lines = size if size is not None else projection.image_size()
    camera = CameraBlocks(iid, rpc_camera(iid, n_columns, n_lines))
    image = ImageBlocks(iid, iid, RpcSensor(projection, f"RPC {rpc.source}"),
                        {RPC_BIAS: bias if bias is not None else bias_block("offset")}, measurements)
    return camera, image
