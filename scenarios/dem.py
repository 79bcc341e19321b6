"""Digital elevation models in: SRTM .hgt tiles and GeoTIFF DEMs on a longitude/latitude grid,
bilinear heights at (lon, lat), and orthometric heights (above the EGM96 geoid, as SRTM gives
them) turned into heights above the WGS84 ellipsoid, h = H + N, the geoid undulation N
interpolated by PROJ (pyproj) in a geoid grid given as a file (e.g. egm96_15.gtx).

Grid convention: ``DEM.heights[i, j]`` is the height at the *node* lon = lon0 + j * dlon,
lat = lat0 - i * dlat (row 0 the northern edge), in degrees. SRTM tiles are node-registered:
N44E005.hgt has 1201 x 1201 (3") or 3601 x 3601 (1") big-endian int16 samples from lat 45 (first
row) to 44, lon 5 to 6, voids -32768; GDAL reports such a tile with pixel corners half a sample
outside (origin 5 - 1/2400 deg). A GeoTIFF DEM is read from ModelTiepointTag and
ModelPixelScaleTag; with the default raster type PixelIsArea its tie point is a pixel corner
and the node is the pixel centre, half a sample in; with PixelIsPoint it is the node itself.
Voids (SRTM -32768, a GeoTIFF's GDAL_NODATA) are NaN, and a height interpolated from a void is
NaN.

Bilinear interpolation in (lon, lat) between the four nodes around the point; a point outside
the nodes' extent is refused (FileError naming the file and both extents).
"""

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyproj
import tifffile

from .files import FileError
from .inputs import open_input
from .images import GEO_KEY_DIRECTORY, GT_MODEL_TYPE, MODEL_PIXEL_SCALE, MODEL_TIEPOINT, TIFF_MAGIC

__all__ = ["DEM", "read_dem", "read_hgt", "read_geotiff_dem", "read_geographic_tiff", "geoid_undulation"]

HGT_VOID = -32768
GDAL_NODATA = 42113
GT_RASTER_TYPE = 1025                 # GeoKey: 1 PixelIsArea (default), 2 PixelIsPoint
GEOGRAPHIC_TYPE, PROJECTED_CS_TYPE = 2048, 3072   # GeoKeys: GeographicTypeGeoKey, ProjectedCSTypeGeoKey
WGS84, WGS84_3D = 4326, 4979        # EPSG codes of the WGS 84 lon/lat grids a DEM or a chip may be on


@dataclass(frozen=True)
class DEM:
    """Heights [m] at the nodes of a lon/lat grid (module docstring): lon0, lat0 [deg] the
    node heights[0, 0] (north-west), dlon, dlat [deg] > 0 the spacing; `datum` names what the
    heights are above ("EGM96 geoid" or "WGS84 ellipsoid")."""

    heights: np.ndarray
    lon0: float
    lat0: float
    dlon: float
    dlat: float
    datum: str
    path: str

    def extent(self) -> tuple[float, float, float, float]:
        """(lon_min, lon_max, lat_min, lat_max) [deg] of the nodes."""
        rows, cols = self.heights.shape
        return self.lon0, self.lon0 + (cols - 1) * self.dlon, self.lat0 - (rows - 1) * self.dlat, self.lat0

    def height(self, lon: np.ndarray | float, lat: np.ndarray | float) -> np.ndarray:
        """Bilinear height [m] at (lon, lat) [deg]; FileError for points outside the grid."""
        lon, lat = np.broadcast_arrays(np.atleast_1d(np.asarray(lon, dtype=float)),
                                       np.atleast_1d(np.asarray(lat, dtype=float)))
        lo0, lo1, la0, la1 = self.extent()
        if not (np.all((lon >= lo0) & (lon <= lo1)) and np.all((lat >= la0) & (lat <= la1))):
            raise FileError(self.path, None, f"DEM covers lon {lo0:.6f}..{lo1:.6f}, lat {la0:.6f}..{la1:.6f} deg; "
                            f"asked lon {lon.min():.6f}..{lon.max():.6f}, lat {lat.min():.6f}..{lat.max():.6f}")
        rows, cols = self.heights.shape
        x, y = (lon - self.lon0) / self.dlon, (self.lat0 - lat) / self.dlat
        j, i = np.minimum(np.floor(x).astype(int), cols - 2), np.minimum(np.floor(y).astype(int), rows - 2)
        u, v = x - j, y - i
        z = self.heights
        return ((1 - v) * ((1 - u) * z[i, j] + u * z[i, j + 1])
                + v * ((1 - u) * z[i + 1, j] + u * z[i + 1, j + 1]))

    def ellipsoidal(self, geoid_grid: str | Path) -> "DEM":
        """This DEM of orthometric heights H as heights above the WGS84 ellipsoid, h = H + N at
        every node, N from `geoid_grid` (geoid_undulation)."""
        if self.datum != "EGM96 geoid":
            raise FileError(self.path, None, f"heights above the {self.datum}, not the EGM96 geoid")
        rows, cols = self.heights.shape
        lon, lat = np.meshgrid(self.lon0 + self.dlon * np.arange(cols), self.lat0 - self.dlat * np.arange(rows))
        N = geoid_undulation(lon.ravel(), lat.ravel(), geoid_grid).reshape(rows, cols)
        return replace(self, heights=self.heights + N, datum="WGS84 ellipsoid")


def geoid_undulation(lon: np.ndarray, lat: np.ndarray, geoid_grid: str | Path) -> np.ndarray:
    """Geoid undulation N [m] (geoid above the WGS84 ellipsoid) at (lon, lat) [deg] from a PROJ
    vertical grid file (.gtx, GeoTIFF): PROJ's vgridshift with multiplier +1 takes
    z = H to H + N (its interpolation, its grid reading); FileError if the grid is missing or
    does not cover the points."""
    grid = Path(geoid_grid).resolve()
    if not grid.is_file():
        raise FileError(geoid_grid, None, "geoid grid not found")
    try:
        to_ellipsoid = pyproj.Transformer.from_pipeline(f"+proj=vgridshift +grids={grid} +multiplier=1")
        lon, lat = np.broadcast_arrays(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
        _, _, N = to_ellipsoid.transform(lon, lat, np.zeros(lon.shape), errcheck=True)
    except pyproj.exceptions.ProjError as e:
        raise FileError(geoid_grid, None, f"PROJ cannot use it as a geoid grid here ({e})") from None
    N = np.asarray(N, dtype=float)
    if not np.all(np.isfinite(N)):
        raise FileError(geoid_grid, None, "geoid grid does not cover the points asked")
    return N


def read_dem(path: str | Path) -> DEM:
    """An SRTM .hgt tile (by name and size) or a GeoTIFF DEM (by content)."""
    try:
        with open_input(path, "rb") as fh:
            head = fh.read(4)
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None
    if head in TIFF_MAGIC:
        return read_geotiff_dem(path)
    if Path(path).suffix.lower() == ".hgt":
        return read_hgt(path)
    raise FileError(path, None, "not a DEM pbcal reads (SRTM .hgt, GeoTIFF)")


def read_hgt(path: str | Path) -> DEM:
    """An SRTM tile (name [NS]dd[EW]ddd.hgt: its south-west corner; module docstring),
    heights above the EGM96 geoid."""
    name = Path(path).stem.upper()
    try:
        lat, lon = int(name[1:3]) * (1 if name[0] == "N" else -1), int(name[4:7]) * (1 if name[3] == "E" else -1)
        if name[0] not in "NS" or name[3] not in "EW" or len(name) != 7:
            raise ValueError
    except ValueError:
        raise FileError(path, None, "an SRTM tile is named like N44E005.hgt (its south-west corner)") from None
    try:
        raw = np.fromfile(path, dtype=">i2")
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None
    n = {1201 * 1201: 1201, 3601 * 3601: 3601}.get(raw.size)
    if n is None:
        raise FileError(path, None, f"{raw.size * 2} bytes, not an SRTM tile (1201 x 1201 or 3601 x 3601 int16)")
    heights = raw.reshape(n, n).astype(float)
    heights[raw.reshape(n, n) == HGT_VOID] = np.nan
    step = 1.0 / (n - 1)
    return DEM(heights, float(lon), float(lat + 1), step, step, "EGM96 geoid", str(path))


def read_geotiff_dem(path: str | Path, datum: str = "EGM96 geoid") -> DEM:
    """A GeoTIFF DEM on a geographic (lon/lat) grid (module docstring); its heights above
    `datum` (GeoTIFF DEMs seldom say it)."""
    heights, lon0, lat0, dlon, dlat = read_geographic_tiff(path, "DEM")
    return DEM(heights, lon0, lat0, dlon, dlat, datum, str(path))


def read_geographic_tiff(path: str | Path, what: str) -> tuple[np.ndarray, float, float, float, float]:
    """The one band of a GeoTIFF on a geographic (lon/lat) grid as floats (GDAL_NODATA values
    NaN) with the lon0, lat0 [deg] of the node values[0, 0] (north-west) and the spacing dlon,
    dlat [deg] > 0 (module docstring: PixelIsArea tie points are corners, nodes at pixel
    centres); `what` names the file's role ("DEM", "reference chip") in the FileErrors."""
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            tags = {code: page.tags[code].value for code in
                    (MODEL_TIEPOINT, MODEL_PIXEL_SCALE, GEO_KEY_DIRECTORY, GDAL_NODATA) if code in page.tags}
            values = page.asarray().astype(float)
    except (tifffile.TiffFileError, ValueError, KeyError, IndexError) as e:
        raise FileError(path, None, f"unreadable TIFF ({e})") from None
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror or e})") from None
    if values.ndim != 2:
        raise FileError(path, None, f"a {what} has one band; this TIFF has shape {values.shape}")
    if MODEL_TIEPOINT not in tags or MODEL_PIXEL_SCALE not in tags:
        raise FileError(path, None, f"{what} GeoTIFF without ModelTiepointTag and ModelPixelScaleTag (no georeferencing)")
    keys = np.asarray(tags.get(GEO_KEY_DIRECTORY, [1, 1, 0, 0]), dtype=int)[4:].reshape(-1, 4)
    geokeys = {int(k): int(v) for k, loc, _, v in keys if loc == 0}
    if geokeys.get(GT_MODEL_TYPE) != 2 or PROJECTED_CS_TYPE in geokeys \
            or geokeys.get(GEOGRAPHIC_TYPE, WGS84) not in (WGS84, WGS84_3D):
        raise FileError(path, None, f"{what} not on a WGS 84 lon/lat grid (GeoKeys: model type "
                        f"{geokeys.get(GT_MODEL_TYPE)}, geographic type {geokeys.get(GEOGRAPHIC_TYPE)}, projected "
                        f"type {geokeys.get(PROJECTED_CS_TYPE)}); reproject it with gdalwarp -t_srs EPSG:4326")
    I, J, _, X, Y, _ = np.asarray(tags[MODEL_TIEPOINT], dtype=float)[:6]
    sx, sy = np.asarray(tags[MODEL_PIXEL_SCALE], dtype=float)[:2]
    if not (sx > 0 and sy > 0):
        raise FileError(path, None, f"{what} GeoTIFF pixel scale ({sx:g}, {sy:g}) is not positive")
    half = 0.5 if geokeys.get(GT_RASTER_TYPE, 1) == 1 else 0.0
    if GDAL_NODATA in tags:
        values[values == float(str(tags[GDAL_NODATA]).strip("\x00 "))] = np.nan
    return values, float(X + (half - I) * sx), float(Y - (half - J) * sy), float(sx), float(sy)
