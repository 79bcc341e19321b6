"""RPC products as an image source: reading an RPC file and its ground-to-image function in
pbcal pixels for factors.rpc_image (the RPC image model with its bias block).

``read_rpc_file(path)`` reads any RPC form of scenarios.rpc.read_rpc (RPB, DIMAP RPC XML,
ISD, GeoTIFF RPC tag, OSSIM .geom; each form's pixel convention in RPC.pixel_origin) and
refuses one that cannot serve as an image source. ``RpcProjection`` evaluates the ground-to-image ratios with the full
Jacobian d(C, L)/d(lon, lat, h) (scenarios.rpc's evaluate_inverse gives lon and lat only)
and converts the product's pixel convention to pbcal's, (C, L) = (col, row) - pixel_origin.
"""

from __future__ import annotations

import os

import numpy as np

from .rpc import RPC, _ratio, monomials, read_rpc

class RpcFileError(ValueError):
    """An RPC file that cannot be used: the message names the file and the problem."""


def read_rpc_file(path: str) -> RPC:
    """The RPC of an RPC image source: scenarios.rpc.read_rpc (every form pbcal reads, told
    apart by content), refused with one line naming the file when it is missing or has no
    ground-to-image coefficients (an image source projects ground points)."""
    if not os.path.isfile(path):
        raise RpcFileError(f"{path}: RPC file not found" if not os.path.exists(path) else
                           f"{path}: not a regular file")
    try:
        rpc = read_rpc(path)
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        message = str(exc)
        raise RpcFileError(message if message.startswith(str(path)) else f"{path}: {message}") from None
    if rpc.inverse is None:
        raise RpcFileError(f"{path}: the RPC has no ground-to-image coefficients")
    return rpc


class RpcProjection:
    """The ground-to-image function of an RPC in pbcal pixels (factors.rpc_image.GroundProjection)."""

    def __init__(self, rpc: RPC) -> None:
        if rpc.inverse is None:
            raise RpcFileError(f"{rpc.source}: the RPC has no ground-to-image coefficients")
        self.rpc = rpc
        self.source = rpc.source
        self.height_range = (rpc.h_off - rpc.h_scale, rpc.h_off + rpc.h_scale)

    def image_size(self) -> tuple[int, int]:
        """(columns, lines) of the image the RPC's normalisation spans: off - scale .. off +
        scale in pbcal pixels (what scenarios.rpc_fit writes for an image of n pixels)."""
        r = self.rpc
        return (max(1, int(round(r.col_off - r.pixel_origin + r.col_scale + 1))),
                max(1, int(round(r.row_off - r.pixel_origin + r.row_scale + 1))))

    def project(self, lon: np.ndarray, lat: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """pbcal (C, L) (N,) of ground points and d(C, L)/d(lon [deg], lat [deg], h [m]) (N, 2, 3)."""
        r = self.rpc
        x, y, z = r._ground_n(lon, lat, h)
        m, dm = monomials(x, y, z)
        cn, cd, rn, rd = r.inverse
        c, dc = _ratio(m, dm, cn, cd)
        w, dw = _ratio(m, dm, rn, rd)
        scale = np.array([r.lon_scale, r.lat_scale, r.h_scale])
        J = np.stack([dc * r.col_scale, dw * r.row_scale], 1) / scale
        return c * r.col_scale + r.col_off - r.pixel_origin, w * r.row_scale + r.row_off - r.pixel_origin, J

    def locate(self, C: np.ndarray, L: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) [deg] of pbcal pixels at heights h [m]: Newton on the ground-to-image
        ratios (the product's direct model, when it has one, is only its start)."""
        return self.rpc.image_to_ground(C, L, h, method="newton")
