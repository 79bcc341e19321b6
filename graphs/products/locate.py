"""``pbcal locate``: geolocation of image pixels of a real product, and its inverse.

    locate(metadata, row, col, height)         -> (lon, lat)   ray of the pixel meets the
                                                               ellipsoidal height
    locate_inverse(metadata, lon, lat, height) -> (row, col)   the rigorous ground-to-image
    locate_table(metadata, points_csv)         -> rows, bad    a file of points, either way
                                                               (read_points), the product
                                                               opened once

Ground coordinates are WGS84 / ITRF geodetic longitude and latitude [deg] and ellipsoidal
height [m] (pbcal's GRS80 ellipsoid; GRS80 and WGS84 differ by < 0.1 mm in height).
Pixels are in the product's own convention, with integers at pixel centres:

    Pleiades DIMAP v1, SPOT 5 DIMAP, SPOT 6/7 DIMAP v2   1-based (first pixel centre (1, 1))
    DigitalGlobe ISD XML (WorldView, QuickBird, GeoEye)  0-based (first pixel centre (0, 0))
    RPB text (RPC00B only)                               0-based

The product is recognised by content, not by name: XML goes to
``pbcal.scenarios.readers.read_product`` (the rigorous physical model of the metadata);
anything else must be RPB text and is evaluated through its RPC (Newton on the
ground-to-image polynomials for ``locate``).

A result folder of ``pbcal run`` with ``--image ID`` is the solved model of that image
(``graphs.products.solved.solved_image``: the job reloaded, its hash checked, every block set to the
run's estimates), in the image's own pixel convention: a vendor product's (as above), a
simulated sensor's pbcal 0-based pixel centres. ``locate`` intersects the ray of the pixel
with the ellipsoid of height h, ``--inverse`` is the rigorous ground-to-image (Newton).
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
import numpy.typing as npt

from pbcal.factors.frames import ecef_to_geodetic, geodetic_to_ecef
from pbcal.scenarios.files import checked_header
from pbcal.scenarios.inputs import open_input
from pbcal.scenarios.readers import read_product
from pbcal.scenarios.rpc import read_dimap_global_rfm, read_rpb

if TYPE_CHECKING:
    from pbcal.scenarios.readers.metadata import MetadataImage

    from .solved import SolvedImage

HEIGHT_RANGE = (-12_000.0, 100_000.0)    # ellipsoidal height [m]: deepest geoid low/trench .. edge of space


class _RpcProduct:
    """An RPC-only file seen through the interface ``locate`` uses: RPB text (0-based pixels,
    pbcal's own convention) or a DIMAP document with only its Global_RFM (1-based, as pbcal
    export writes it); the image extent taken as the RPC's normalisation domain
    col_off +- col_scale, row_off +- row_scale (neither states the image size)."""

    def __init__(self, path: str | os.PathLike[str], dimap: bool = False) -> None:
        self.path = str(path)
        self.rpc = read_dimap_global_rfm(self.path) if dimap else read_rpb(path)
        self.pixel_origin = 1.0 if dimap else 0.0

    def extent(self) -> tuple[float, float, float, float]:
        """(C_min, C_max, L_min, L_max) in pbcal pixels: the RPC's normalisation domain."""
        r, o = self.rpc, self.rpc.pixel_origin
        return (r.col_off - r.col_scale - o, r.col_off + r.col_scale - o, r.row_off - r.row_scale - o,
                r.row_off + r.row_scale - o)

    def to_pbcal(self, col: npt.ArrayLike, row: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(col, dtype=float) - self.pixel_origin, np.asarray(row, dtype=float) - self.pixel_origin

    def to_vendor(self, C: npt.ArrayLike, L: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(C, dtype=float) + self.pixel_origin, np.asarray(L, dtype=float) + self.pixel_origin

    def image_to_lonlat(self, C: npt.ArrayLike, L: npt.ArrayLike, h: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.rpc.image_to_ground(C, L, h, method="newton")

    def lonlat_to_image(self, lon: npt.ArrayLike, lat: npt.ArrayLike,
                        h: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.rpc.ground_to_image(lon, lat, h)


class SolvedProduct:
    """The solved model of one image of a result folder seen through the interface ``locate``
    uses. Vendor (col, row) = pbcal (C, L) + pixel_origin; ground is ECEF via the model's
    object frame (ECEF for products, a local frame for simulated scenes)."""

    def __init__(self, solved: SolvedImage) -> None:
        self.solved = solved
        self.path = f"{solved.result_dir} --image {solved.name}"
        self.pixel_origin = float(solved.pixel_origin)
        self.n_columns, self.n_lines = int(solved.n_columns), int(solved.n_lines)

    def to_pbcal(self, col: npt.ArrayLike, row: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(col, dtype=float) - self.pixel_origin, np.asarray(row, dtype=float) - self.pixel_origin

    def to_vendor(self, C: npt.ArrayLike, L: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(C, dtype=float) + self.pixel_origin, np.asarray(L, dtype=float) + self.pixel_origin

    def image_to_lonlat(self, C: npt.ArrayLike, L: npt.ArrayLike, h: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        m = self.solved.model
        C, L, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (C, L, h)))
        X = m.frame.to_ecef(m.image_to_ground(self.solved.state, m.camera.layout.ccd_of_column(C), C, L, height=h))
        lon, lat, _ = ecef_to_geodetic(X)
        return lon, lat

    def lonlat_to_image(self, lon: npt.ArrayLike, lat: npt.ArrayLike,
                        h: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        m = self.solved.model
        _, C, L = m.ground_to_image(self.solved.state, m.frame.from_ecef(geodetic_to_ecef(lon, lat, h)))
        return C, L


Product: TypeAlias = "MetadataImage | _RpcProduct | SolvedProduct"     # what ``locate`` works on


def open_solved(result_dir: str, image_id: str) -> SolvedProduct:
    """SolvedProduct of image `image_id` of the result folder `result_dir`."""
    from .solved import solved_image       # here: locating on a product alone must not import the solver (gtsam)
    if not os.path.isdir(result_dir):
        raise ValueError(f"{result_dir}: no such result folder")
    return SolvedProduct(solved_image(result_dir, image_id))


def _result_images(folder: str) -> list[str]:
    """The image ids of a result folder as its results.json lists them ([] when it has none or
    cannot be read: the folder's own error is then the message)."""
    try:
        with open(os.path.join(folder, "results.json"), encoding="utf-8") as f:
            images = json.load(f)["run"]["images"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return []
    return [str(i) for i in images] if isinstance(images, list) else []


def _head(path: str, limit: int = 4_000_000) -> bytes:
    """The first `limit` bytes of a file (enough to see what an XML document holds)."""
    with open_input(path, "rb") as fh:
        return fh.read(limit)


def open_product(path: str, image: str | None = None) -> Product:
    """The product of `path` by content: XML -> the reader's MetadataImage, else RPB text;
    a result folder with `image` -> that image's SolvedProduct."""
    if image is not None or os.path.isdir(path):
        if image is None:
            raise ValueError(f"{path}: is a folder; a result folder needs --image ID (the image to locate in"
                             + "".join(f"; images: {', '.join(ids)}" for ids in [_result_images(path)] if ids) + ")")
        if not os.path.exists(path):
            raise ValueError(f"{path}: no such result folder")
        if not os.path.isdir(path):
            raise ValueError(f"{path}: --image needs a result folder of pbcal run, not a file")
        return open_solved(path, image)
    try:
        with open_input(path, "rb") as fh:
            head = fh.read(512).lstrip()
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    if b"\0" in head:
        raise ValueError(f"{path}: is a binary file, not product metadata (DIMAP or ISD XML, or RPB text)")
    try:
        if head.startswith(b"<"):
            try:
                return read_product(path)
            except ValueError:
                text = _head(path)
                if b"Global_RFM" not in text or b"Sensor_Model_Characteristics" in text:
                    raise
                return _RpcProduct(path, dimap=True)            # a DIMAP RPC without a sensor model
        return _RpcProduct(path)
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: is not text ({e.reason}); expected DIMAP or ISD XML, or RPB text") from None


def _floats(what: str, **values: float | np.ndarray) -> tuple[np.ndarray, ...]:
    out = []
    for name, v in values.items():
        a = np.atleast_1d(np.asarray(v, dtype=float))
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what}: {name} must be finite, got {v}")
        out.append(a)
    h = out[-1]
    if np.any((h < HEIGHT_RANGE[0]) | (h > HEIGHT_RANGE[1])):
        raise ValueError(f"{what}: height {v} m is outside the physical range {HEIGHT_RANGE[0]:g} .. "
                         f"{HEIGHT_RANGE[1]:g} m (ellipsoidal height of a point on or above the ground)")
    return np.broadcast_arrays(*out)


def _model_call(product: Product, f: Callable[..., Any], *args: np.ndarray) -> Any:
    """A call into the sensor model; its numerical failures become a ValueError naming the product."""
    try:
        with np.errstate(all="ignore"):
            return f(*args)
    except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as e:
        raise ValueError(f"{product.path}: {e}") from None


def _distance_km(lon1: npt.ArrayLike, lat1: npt.ArrayLike, lon2: npt.ArrayLike, lat2: npt.ArrayLike) -> np.ndarray:
    p1, p2, dl = np.radians(lat1), np.radians(lat2), np.radians(np.asarray(lon2) - lon1)
    c = np.sin(p1) * np.sin(p2) + np.cos(p1) * np.cos(p2) * np.cos(dl)
    return 6371.0 * np.arccos(np.clip(c, -1.0, 1.0))


def _far_from_scene(product: Product, lon: float, lat: float, h: float,
                    order: str = "--inverse takes LON LAT HEIGHT (longitude first)") -> str | None:
    """A message if ground point (lon, lat) lies far from the scene's footprint (None if near
    or unknown): the usual cause is longitude and latitude swapped (`order`: the words on the
    order the values are given in)."""
    c0, c1, l0, l1 = _extent(product)
    C = np.array([(c0 + c1) / 2, c0, c1, c0, c1])
    L = np.array([(l0 + l1) / 2, l0, l0, l1, l1])
    try:
        with np.errstate(all="ignore"):
            flon, flat = (np.asarray(v, dtype=float) for v in product.image_to_lonlat(C, L, np.full(5, h)))
    except (ValueError, RuntimeError, ArithmeticError):
        return None
    if not np.all(np.isfinite(flon) & np.isfinite(flat)):
        return None
    radius = max(float(np.max(_distance_km(flon[0], flat[0], flon[1:], flat[1:]))), 1.0)
    d = float(_distance_km(flon[0], flat[0], lon, lat))
    if d <= 3 * radius + 20.0:
        return None
    msg = (f"{product.path}: ground point (lon {lon:g}, lat {lat:g}) lies {d:.0f} km from the scene (centre lon "
           f"{flon[0]:.4f}, lat {flat[0]:.4f}, radius {radius:.0f} km), not in the image")
    if abs(lon) <= 90 and float(_distance_km(flon[0], flat[0], lat, lon)) <= 3 * radius + 20.0:
        msg += f"; the values look swapped: {order}"
    return msg


def _scalar_or_array(like: npt.ArrayLike, *arrays: np.ndarray) -> tuple[float, ...] | tuple[np.ndarray, ...]:
    if np.ndim(like) == 0:
        return tuple(float(a[0]) for a in arrays)
    return arrays


def _extent(product: Product) -> tuple[float, float, float, float]:
    """(C_min, C_max, L_min, L_max) of the image in pbcal pixels: its pixels' outer edges
    (an RPB: its normalisation domain)."""
    if isinstance(product, _RpcProduct):
        return product.extent()
    return -0.5, product.n_columns - 0.5, -0.5, product.n_lines - 0.5


def _check_inside(product: Product, C: np.ndarray, L: np.ndarray, what: str) -> None:
    """ValueError unless pbcal pixels (C, L) lie on the image."""
    c0, c1, l0, l1 = _extent(product)
    out = (C < c0) | (C > c1) | (L < l0) | (L > l1)
    if np.any(out):
        i = int(np.flatnonzero(out)[0])
        col, row = product.to_vendor(C[i], L[i])
        (cv0, cv1), (rv0, rv1) = (np.r_[product.to_vendor([c0, c1], [l0, l1])].reshape(2, 2))
        raise ValueError(f"{product.path}: {what} (row {float(row):.10g}, col {float(col):.10g}) is outside the "
                         f"image (rows {rv0:g} .. {rv1:g}, columns {cv0:g} .. {cv1:g}, pixel edges)")


def locate(metadata_path: str, row: float | np.ndarray, col: float | np.ndarray, height: float | np.ndarray,
           image: str | None = None) -> tuple[float, ...] | tuple[np.ndarray, ...]:
    """(lon, lat) [deg] where the ray of pixel (row, col) (product convention) meets the
    ellipsoidal `height` [m]; `image`: an image of the result folder `metadata_path`.
    Scalars give floats, arrays give arrays."""
    row_, col_, h = _floats("locate", row=row, col=col, height=height)
    product = open_product(metadata_path, image)
    C, L = product.to_pbcal(col_, row_)
    _check_inside(product, C, L, "pixel")
    lon, lat = _model_call(product, product.image_to_lonlat, C, L, h)
    return _scalar_or_array(row, np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))


def locate_inverse(metadata_path: str, lon: float | np.ndarray, lat: float | np.ndarray, height: float | np.ndarray,
                   image: str | None = None) -> tuple[float, ...] | tuple[np.ndarray, ...]:
    """(row, col) (product convention) of the ground point (lon, lat [deg], ellipsoidal
    height [m]); `image`: an image of the result folder `metadata_path`. Scalars give
    floats, arrays give arrays."""
    lon_, lat_, h = _floats("locate --inverse", lon=lon, lat=lat, height=height)
    if np.any(np.abs(lat_) > 90.0):
        raise ValueError(f"locate --inverse: latitude must be within [-90, 90] deg, got {lat} (the values are "
                         f"LON LAT HEIGHT, longitude first)")
    product = open_product(metadata_path, image)
    try:
        C, L = _model_call(product, product.lonlat_to_image, lon_, lat_, h)
        _check_inside(product, np.asarray(C), np.asarray(L), "the ground point projects to")
    except ValueError:
        far = next((m for m in map(lambda i: _far_from_scene(product, lon_[i], lat_[i], h[i]), range(lon_.size))
                    if m), None)
        if far:
            raise ValueError(far) from None
        raise
    col, row = product.to_vendor(C, L)
    return _scalar_or_array(lon, np.asarray(row, dtype=float), np.asarray(col, dtype=float))


# ---------------------------------------------------------------------------- many points at once

POINT_COLUMNS = {"image-to-ground": ("column", "line", "height_m"), "ground-to-image": ("lon_deg", "lat_deg", "height_m")}
TABLE_COLUMNS = ("point_id", "column", "line", "lon_deg", "lat_deg", "height_m")   # what locate_table returns
Point: TypeAlias = "tuple[int, str, float, float, float]"     # line number, point id, the three values


def read_points(path: str) -> tuple[str, list[Point], list[tuple[int, str]]]:
    """(direction, points, bad) of the points file `path`: a CSV whose header holds column,
    line, height_m (pixels in the product's convention, to ground: image-to-ground) or
    lon_deg, lat_deg, height_m (to pixels: ground-to-image), and optionally point_id. points:
    (line number, point id -- the file's, else the row's number --, the three values); bad:
    (line number, message naming the file and line) of every row that is not three finite
    numbers, a height within HEIGHT_RANGE and a latitude within +-90 deg. A file without
    either header is a ValueError."""
    try:
        with open_input(path, "r", newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            header = checked_header(path, reader.fieldnames or [])
            raw = [(reader.line_num, r) for r in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path}: cannot read the points file ({exc})") from None
    found = [d for d, cols in POINT_COLUMNS.items() if set(cols) <= set(header)]
    if len(found) != 1:
        raise ValueError(f"{path}: the header must hold {', '.join(POINT_COLUMNS['image-to-ground'])} (pixels to "
                         f"ground) or {', '.join(POINT_COLUMNS['ground-to-image'])} (ground to pixels), not "
                         f"{'both' if found else ', '.join(header) or 'nothing'}")
    direction = found[0]
    names = POINT_COLUMNS[direction]
    points: list[Point] = []
    bad: list[tuple[int, str]] = []
    for n, (line, r) in enumerate(raw, start=1):
        def refuse(message: str) -> None:
            bad.append((line, f"{path}, line {line}: {message}"))
        if None in r or any(v is None for v in r.values()):
            refuse("wrong number of fields")
            continue
        try:
            a, b, h = (float(r[c]) for c in names)
        except ValueError:
            refuse(f"{', '.join(names)} must be numbers, got {', '.join(repr(r[c]) for c in names)}")
            continue
        if not all(np.isfinite((a, b, h))):
            refuse(f"the values must be finite, got {a:g}, {b:g}, {h:g}")
        elif not HEIGHT_RANGE[0] <= h <= HEIGHT_RANGE[1]:
            refuse(f"height {h:g} m is outside the physical range {HEIGHT_RANGE[0]:g} .. {HEIGHT_RANGE[1]:g} m")
        elif direction == "ground-to-image" and abs(b) > 90.0:
            refuse(f"latitude {b:g} deg is outside [-90, 90] (lon_deg is the longitude, lat_deg the latitude)")
        else:
            points.append((line, (r.get("point_id") or "").strip() or str(n), a, b, h))
    return direction, points, bad


def _project_each(product: Product, lon: np.ndarray, lat: np.ndarray,
                  h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(C, L, refused): the ground points projected in one call, or, when the model refuses that
    call (a ValueError: a point behind the camera, ...), one by one, `refused` marking those it
    refuses (their C, L NaN)."""
    try:
        C, L = _model_call(product, product.lonlat_to_image, lon, lat, h)
        return np.asarray(C, dtype=float), np.asarray(L, dtype=float), np.zeros(len(lon), dtype=bool)
    except ValueError:
        pass
    C, L, refused = np.full(len(lon), np.nan), np.full(len(lon), np.nan), np.zeros(len(lon), dtype=bool)
    for i in range(len(lon)):
        try:
            c, l = _model_call(product, product.lonlat_to_image, lon[i:i + 1], lat[i:i + 1], h[i:i + 1])
            C[i], L[i] = float(np.asarray(c).ravel()[0]), float(np.asarray(l).ravel()[0])
        except ValueError:
            refused[i] = True
    return C, L, refused


def locate_table(metadata_path: str, points_path: str,
                 image: str | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """Every point of the points file `points_path` (read_points) located through the product
    (or the solved image `image` of a result folder), opened once: (rows of TABLE_COLUMNS, bad),
    bad holding, in the file's order, one line per row that cannot be located (read_points'
    defects, a pixel off the image, a ground point that projects off it), naming the file
    and line."""
    direction, points, bad = read_points(points_path)
    product = open_product(metadata_path, image)
    if not points:
        return [], [m for _, m in bad] or [f"{points_path}: has no points"]
    lines = [p[0] for p in points]
    a, b, h = (np.array([p[k] for p in points], dtype=float) for k in (2, 3, 4))
    c0, c1, l0, l1 = _extent(product)
    (cv0, cv1), (rv0, rv1) = np.r_[product.to_vendor([c0, c1], [l0, l1])].reshape(2, 2)
    extent = f"columns {cv0:g} .. {cv1:g}, lines {rv0:g} .. {rv1:g}, pixel edges"
    refused = np.zeros(len(points), dtype=bool)      # ground points a model refuses (behind the camera, ...)
    if direction == "image-to-ground":
        C, L = product.to_pbcal(a, b)
    else:
        C, L, refused = _project_each(product, a, b, h)
    ok = ~refused & np.isfinite(C) & np.isfinite(L) & (C >= c0) & (C <= c1) & (L >= l0) & (L <= l1)
    for i in np.flatnonzero(~ok):
        where = f"{points_path}, line {lines[i]}: "
        if direction == "image-to-ground":
            bad.append((lines[i], f"{where}pixel (column {a[i]:g}, line {b[i]:g}) is outside the image ({extent})"))
        else:
            far = _far_from_scene(product, a[i], b[i], h[i], "lon_deg is the longitude, lat_deg the latitude")
            bad.append((lines[i], where + (far.split(": ", 1)[1] if far else f"ground point (lon {a[i]:g}, lat "
                                           f"{b[i]:g}) projects outside the image ({extent})")))
    keep = np.flatnonzero(ok)
    if not keep.size:
        return [], [m for _, m in sorted(bad)]
    if direction == "image-to-ground":
        lon, lat = (np.asarray(v, dtype=float) for v in
                    _model_call(product, product.image_to_lonlat, C[keep], L[keep], h[keep]))
        col, line = a[keep], b[keep]
    else:
        (col, line), lon, lat = product.to_vendor(C[keep], L[keep]), a[keep], b[keep]
    rows = [dict(zip(TABLE_COLUMNS, (points[i][1], float(col[k]), float(line[k]), float(lon[k]), float(lat[k]),
                                     float(h[i])))) for k, i in enumerate(keep)]
    return rows, [m for _, m in sorted(bad)]
