"""Reference chips: orthoimage chips on a lon/lat grid made from a sensor image through its
RPC over a DEM, their GeoTIFF files, and their resampling into the geometry of another image
(the calibration paper, section 6: ground control measured on chips of reference imagery, as
CNES measures its calibration fields). docs/models.md, "Reference chips", gives the chain.

Grid: ``OrthoChip.pixels[i, j]`` is the image value at the cell centre lon = lon0 + j dlon,
lat = lat0 - i dlat [deg] (row 0 the northern edge), the height of each cell the DEM's there
(ellipsoidal: a DEM of orthometric heights is given as ``DEM.ellipsoidal(geoid grid)``).

Orthorectification (`orthorectify`): for each cell, its DEM height h, its pbcal pixel in the
full product through the RPC, (C, L) = RPC(lon, lat, h) (closed form), minus the crop origin,
and the image's cubic B-spline interpolant there (scipy.ndimage.map_coordinates, order 3,
mirror boundary; Unser 1999, "Splines: a perfect fit", IEEE SPM 16(6)).

Back into an image (`chip_in_image`): for each pixel q of a (2 half + 1)^2 template around the
predicted position of the chip centre, its ground point on the DEM (`locate_on_dem`), found by
iterating h_(k+1) = DEM(RPC^-1(q, h_k)) from the centre's height (RPC^-1 by Newton on the
ground-to-image ratios, RPC.image_to_ground): the iteration contracts by the DEM slope times
the tangent of the view angle per step (0.06 to 0.07 over the right Ventoux crop: 5 to 6 iterations
to DEM_TOLERANCE_M), then the chip's cubic B-spline interpolant at that ground point.

File (`write_chip`, `read_chip`): a one-band float64 GeoTIFF, ModelPixelScaleTag (dlon, dlat,
0), ModelTiepointTag raster (0, 0) -> (lon0 - dlon / 2, lat0 + dlat / 2) (PixelIsArea: the
first pixel's corner), GeoKeys GTModelType 2 (geographic), GTRasterType 1 (PixelIsArea),
GeographicType 4326 (WGS84); docs/conventions.md, "Reference chips". GDAL reads it as EPSG:4326
with the same cell centres (tests/test_reference_chips.py).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import tifffile
from scipy import ndimage

from .atomic import atomic_write_bytes
from .dem import DEM, GEOGRAPHIC_TYPE, GT_RASTER_TYPE, WGS84, read_geographic_tiff
from .files import FileError
from .images import GEO_KEY_DIRECTORY, GT_MODEL_TYPE, MODEL_PIXEL_SCALE, MODEL_TIEPOINT, Image
from .rpc import RPC

__all__ = ["Projection", "OrthoChip", "orthorectify", "chip_around", "write_chip", "read_chip", "locate_on_dem", "chip_in_image"]

DEM_TOLERANCE_M = 1e-3          # the DEM iteration of chip_in_image stops when no height changes more [m]
DEM_MAX_ITERATIONS = 30
M_PER_DEG_LAT = 111132.0        # metres per degree of latitude (mean; chip cells are square to 1e-3)
SPLINE_MARGIN_PX = 8            # image pixels kept around a chip's footprint for the B-spline prefilter


class Projection(Protocol):
    """An image's geometry in its product pixels (pbcal convention): an RPC
    (scenarios.rpc.RPC) or a solved model (graphs.jobs.matching.ModelProjection)."""

    def ground_to_image(self, lon: np.ndarray, lat: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, L) [px] of ground points (lon, lat [deg], ellipsoidal h [m])."""
        ...

    def image_to_ground(self, C: np.ndarray, L: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) [deg] of pixels (C, L) at ellipsoidal heights h [m]."""
        ...


@dataclass(frozen=True)
class OrthoChip:
    """Values on a lon/lat grid (module docstring): `pixels` (rows, columns), lon0, lat0
    [deg] the centre of cell [0, 0] (north-west), dlon, dlat [deg] > 0 the spacing; `path`
    the file it was read from or written to ("" for none)."""

    pixels: np.ndarray
    lon0: float
    lat0: float
    dlon: float
    dlat: float
    path: str = ""

    def lonlat(self, j: np.ndarray | float, i: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) [deg] of the (fractional) cell (column j, row i)."""
        return self.lon0 + np.asarray(j, dtype=float) * self.dlon, self.lat0 - np.asarray(i, dtype=float) * self.dlat

    def cell(self, lon: np.ndarray | float, lat: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (column j, row i) of (lon, lat) [deg]."""
        return (np.asarray(lon, dtype=float) - self.lon0) / self.dlon, (self.lat0 - np.asarray(lat, dtype=float)) / self.dlat

    def centre(self) -> tuple[float, float]:
        """(lon, lat) [deg] of the chip's centre (a cell centre for odd sizes)."""
        rows, cols = self.pixels.shape
        lon, lat = self.lonlat((cols - 1) / 2, (rows - 1) / 2)
        return float(lon), float(lat)

    def label(self) -> str:
        """How messages name the chip: "the chip <its file>", or "the chip" for one in memory."""
        return f"the chip {self.path}" if self.path else "the chip"


def _dem_heights(dem: DEM, lon: np.ndarray, lat: np.ndarray, what: str) -> np.ndarray:
    """Ellipsoidal DEM heights [m] under `what`; one FileError naming the DEM file for a DEM
    of orthometric heights, points outside it or voids."""
    if dem.datum != "WGS84 ellipsoid":
        raise FileError(dem.path, None, f"heights above the {dem.datum}; a chip needs ellipsoidal heights "
                        "(DEM.ellipsoidal(geoid grid))")
    lo0, lo1, la0, la1 = dem.extent()
    if not (lon.min() >= lo0 and lon.max() <= lo1 and lat.min() >= la0 and lat.max() <= la1):
        raise FileError(dem.path, None, f"{what} (lon {lon.min():.6f}..{lon.max():.6f}, lat {lat.min():.6f}.."
                        f"{lat.max():.6f} deg) is outside the DEM (lon {lo0:.6f}..{lo1:.6f}, lat {la0:.6f}..{la1:.6f})")
    h = dem.height(lon, lat).reshape(lon.shape)
    if not np.all(np.isfinite(h)):
        raise FileError(dem.path, None, f"{what} lies over voids of the DEM ({np.count_nonzero(~np.isfinite(h))} points)")
    return h


def _spline_sample(values: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The cubic B-spline interpolant of `values` (rows, columns) at columns x, rows y (all
    inside), computed on the window around the points only (SPLINE_MARGIN_PX beyond it: the
    prefilter's influence decays by 0.268 per pixel, 3e-5 at 8 px)."""
    rows, cols = values.shape
    j0, j1 = max(0, int(np.floor(x.min())) - SPLINE_MARGIN_PX), min(cols, int(np.ceil(x.max())) + SPLINE_MARGIN_PX + 1)
    i0, i1 = max(0, int(np.floor(y.min())) - SPLINE_MARGIN_PX), min(rows, int(np.ceil(y.max())) + SPLINE_MARGIN_PX + 1)
    window = np.asarray(values[i0:i1, j0:j1], dtype=float)
    return ndimage.map_coordinates(window, [y - i0, x - j0], order=3, mode="mirror")


def _inside(x: np.ndarray, y: np.ndarray, shape: tuple[int, ...]) -> bool:
    """Whether every (x, y) lies between the first and last pixel centres of `shape`."""
    return bool(x.min() >= 0 and y.min() >= 0 and x.max() <= shape[1] - 1 and y.max() <= shape[0] - 1)


def orthorectify(image: Image, rpc: RPC, dem: DEM, lon_range: tuple[float, float], lat_range: tuple[float, float],
                 gsd_deg: float | tuple[float, float]) -> OrthoChip:
    """The orthoimage chip of `image` (its pixels and crop origin; scenarios.images) through
    its `rpc` over the ellipsoidal `dem` (module docstring): cell centres from lon_range[0]
    (west) to lon_range[1] (east) and from lat_range[1] (north) to lat_range[0] (south) [deg],
    spaced by gsd_deg [deg], one value or (dlon, dlat) (the last cell is the last one inside
    the range, to 1e-6 of a cell: the rounding of lon/lat near 44 deg is 1e-9 of a 0.5 m
    cell). FileError naming the DEM (outside it, voids, orthometric heights) or the
    image (the chip does not fall in it)."""
    dlon, dlat = (float(gsd_deg), float(gsd_deg)) if np.isscalar(gsd_deg) else map(float, gsd_deg)
    if not (dlon > 0 and dlat > 0 and lon_range[1] >= lon_range[0] and lat_range[1] >= lat_range[0]):
        raise ValueError(f"orthorectify: ranges {lon_range}, {lat_range} must be (min, max) and gsd_deg {gsd_deg} positive")
    cols = int(np.floor((lon_range[1] - lon_range[0]) / dlon + 1e-6)) + 1
    rows = int(np.floor((lat_range[1] - lat_range[0]) / dlat + 1e-6)) + 1
    grid = OrthoChip(np.zeros((rows, cols)), float(lon_range[0]), float(lat_range[1]), dlon, dlat)
    lon, lat = grid.lonlat(*np.meshgrid(np.arange(cols), np.arange(rows)))
    h = _dem_heights(dem, lon, lat, "the chip")
    C, L = rpc.ground_to_image(lon.ravel(), lat.ravel(), h.ravel())
    x, y = C - image.origin[0], L - image.origin[1]
    if not _inside(x, y, image.pixels.shape):
        raise FileError(image.path, None, f"the chip (lon {lon.min():.6f}..{lon.max():.6f}, lat {lat.min():.6f}.."
                        f"{lat.max():.6f} deg) projects to columns {x.min():.1f}..{x.max():.1f}, lines {y.min():.1f}.."
                        f"{y.max():.1f}, not inside the image ({image.pixels.shape[1]} x {image.pixels.shape[0]} px)")
    return OrthoChip(_spline_sample(image.pixels, x, y).reshape(rows, cols), grid.lon0, grid.lat0, dlon, dlat)


def chip_around(image: Image, rpc: RPC, dem: DEM, xy: tuple[float, float], cells: int, gsd_m: float,
                h0: float = 0.0) -> OrthoChip:
    """The orthoimage chip (`orthorectify`) of cells x cells (odd) square cells of about
    gsd_m [m] centred on the ground point of crop pixel xy = (column, line) of `image` on the
    `dem` (locate_on_dem from height h0 [m]): its centre cell is that point. Cell size:
    dlat = gsd_m / M_PER_DEG_LAT, dlon = dlat / cos(lat) (square to 1e-3)."""
    if cells < 1 or cells % 2 == 0:
        raise ValueError(f"chip_around: cells must be odd and positive, got {cells}")
    C, L = image.product_pixel(np.array([float(xy[0])]), np.array([float(xy[1])]))
    lon, lat, _ = locate_on_dem(rpc, dem, C, L, h0, f"crop pixel ({xy[0]:.1f}, {xy[1]:.1f}) of {image.path}")
    dlat = gsd_m / M_PER_DEG_LAT
    dlon = dlat / np.cos(np.radians(lat[0]))
    k = (cells - 1) / 2
    return orthorectify(image, rpc, dem, (lon[0] - k * dlon, lon[0] + k * dlon), (lat[0] - k * dlat, lat[0] + k * dlat),
                        (dlon, dlat))


def chip_tiff_bytes(chip: OrthoChip) -> bytes:
    """The GeoTIFF of `chip` (module docstring), as bytes."""
    keys = [1, 1, 0, 3, GT_MODEL_TYPE, 0, 1, 2, GT_RASTER_TYPE, 0, 1, 1, GEOGRAPHIC_TYPE, 0, 1, WGS84]
    tags = [(MODEL_PIXEL_SCALE, "d", 3, (chip.dlon, chip.dlat, 0.0), True),
            (MODEL_TIEPOINT, "d", 6, (0.0, 0.0, 0.0, chip.lon0 - chip.dlon / 2, chip.lat0 + chip.dlat / 2, 0.0), True),
            (GEO_KEY_DIRECTORY, "H", len(keys), keys, True)]
    buffer = io.BytesIO()
    tifffile.imwrite(buffer, np.asarray(chip.pixels, dtype=np.float64), extratags=tags)
    return buffer.getvalue()


def write_chip(chip: OrthoChip, path: str | Path) -> OrthoChip:
    """Write `chip` to `path` as its GeoTIFF (atomically); the chip with that path."""
    atomic_write_bytes(path, chip_tiff_bytes(chip))
    return OrthoChip(chip.pixels, chip.lon0, chip.lat0, chip.dlon, chip.dlat, str(path))


def read_chip(path: str | Path) -> OrthoChip:
    """The reference chip at `path`: a one-band GeoTIFF on a lon/lat grid (any writer's:
    scenarios.dem.read_geographic_tiff); FileError naming the file when it is not one, has no
    georeferencing or holds NaN (nodata) cells."""
    values, lon0, lat0, dlon, dlat = read_geographic_tiff(path, "reference chip")
    if not np.all(np.isfinite(values)):
        raise FileError(path, None, f"reference chip with {np.count_nonzero(~np.isfinite(values))} NaN or nodata cells")
    return OrthoChip(values, lon0, lat0, dlon, dlat, str(path))


def locate_on_dem(rpc: Projection, dem: DEM, C: np.ndarray, L: np.ndarray, h0: float,
                  what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground points (lon, lat [deg], h [m]) of the product pixels (C, L) (pbcal convention)
    on the ellipsoidal `dem`: h_(k+1) = DEM(RPC^-1(C, L, h_k)) from h0 until no height
    changes by DEM_TOLERANCE_M (module docstring); `what` names the points in the FileErrors
    (outside the DEM, voids, no convergence in DEM_MAX_ITERATIONS)."""
    C, L = np.atleast_1d(np.asarray(C, dtype=float)), np.atleast_1d(np.asarray(L, dtype=float))
    h = np.full(C.shape, float(h0))
    for _ in range(DEM_MAX_ITERATIONS):
        lon, lat = rpc.image_to_ground(C, L, h)
        h_next = _dem_heights(dem, lon, lat, what)
        step, h = float(np.max(np.abs(h_next - h))), h_next
        if step < DEM_TOLERANCE_M:
            lon, lat = rpc.image_to_ground(C, L, h)
            return lon, lat, h
    raise FileError(dem.path, None, f"the ground of {what} does not converge on the DEM in {DEM_MAX_ITERATIONS} "
                    f"iterations (last change {step:.3g} m): terrain too steep for the view")


def chip_in_image(chip: OrthoChip, image: Image, rpc: Projection, dem: DEM, half: int) -> tuple[np.ndarray, np.ndarray]:
    """The chip resampled into the geometry of `image` (module docstring) through the image's
    `rpc` (its RPC or any Projection) over the ellipsoidal `dem`: the template (2 half + 1, 2 half + 1) on the image pixels
    round(xy) + (-half..half)^2 (crop pixels, pbcal convention), xy (2,) the predicted crop
    pixel of the chip centre (its ground point at the DEM height through the RPC). FileError
    naming the image (the template does not fall in it), the chip (the template leaves the
    chip) or the DEM."""
    lon_c, lat_c = chip.centre()
    h_c = _dem_heights(dem, np.array([lon_c]), np.array([lat_c]), chip.label())
    C, L = rpc.ground_to_image(lon_c, lat_c, h_c)
    xy = np.array([C[0] - image.origin[0], L[0] - image.origin[1]])
    v, u = np.mgrid[-half:half + 1, -half:half + 1]
    x, y = np.rint(xy[0]) + u.ravel(), np.rint(xy[1]) + v.ravel()
    if not _inside(x, y, image.pixels.shape):
        raise FileError(image.path, None, f"{chip.label()} (centre lon {lon_c:.6f}, lat {lat_c:.6f}) projects to "
                        f"column {xy[0]:.1f}, line {xy[1]:.1f}: its {2 * half + 1} px template is not inside the "
                        f"image ({image.pixels.shape[1]} x {image.pixels.shape[0]} px)")
    lon, lat, _ = locate_on_dem(rpc, dem, x + image.origin[0], y + image.origin[1], h_c[0], f"the template of {chip.label()}")
    j, i = chip.cell(lon, lat)
    if not _inside(j, i, chip.pixels.shape):
        raise FileError(chip.path or "chip", None, f"the {2 * half + 1} px template in {image.path} leaves the chip "
                        f"({chip.pixels.shape[1]} x {chip.pixels.shape[0]} cells): a smaller template or a larger chip")
    return _spline_sample(chip.pixels, j, i).reshape(2 * half + 1, 2 * half + 1), xy
