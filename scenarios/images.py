"""Image files in: TIFF / GeoTIFF (tifffile) and JPEG 2000 (imagecodecs), as a numpy array
with the place of the image in its full product, so that a pixel of a crop is a pixel of the
product its RPC or rigorous model describes.

Pixel convention (docs/conventions.md, "Image files, RPC files and DEMs"): inside the array,
pbcal's own, 0-based with integer values at pixel centres; ``Image.origin`` (column, line) is
where the crop's first pixel centre lies in the full product, in pbcal's convention too, so
that product pixel (C, L) = (origin[0] + c, origin[1] + l) and the product's own pixels
(1-based for DIMAP) are (C, L) + the RPC's ``pixel_origin``.

The origin is read from ModelTransformationTag (34264, a 4x4 matrix taking raster (i, j) to
model (X, Y); a crop's is a pure shift: unit diagonal, origin (X, Y) of raster (0, 0)) or, where
a writer stores it as one tie point, ModelTiepointTag (33922: raster (I, J) is model (X, Y),
origin (X - I, Y - J)) without ModelPixelScaleTag. GeoTIFF's default raster type PixelIsArea
puts raster (0, 0) at the first pixel's corner and the product's model space is then in corner
coordinates as well; PixelIsPoint puts both at centres: either way the first pixel centre of
the crop is product pixel (X, Y) in 0-based centres, i.e. the model coordinates of raster
(0, 0) (GDAL: gdaltransform of crop (0.5, 0.5) gives (X + 0.5, Y + 0.5), corner coordinates).
A transformation that scales or rotates, a pixel scale, or GeoKeys declaring a map (projected
or geographic model) are map georeferencing, not a crop origin, and are refused.

JPEG 2000 (full Pleiades / SPOT 6-7 products) is decoded by imagecodecs, tifffile's own codec
library, which bundles OpenJPEG in its wheels (nothing to install beside pip) and is maintained
with tifffile; glymur needs a system libopenjp2. The whole image is decoded in memory (a full
Pleiades pan product is about 3 GB as uint16): crop large products first, e.g.
``gdal_translate -srcwin`` to a GeoTIFF, which also records the crop origin. A JPEG 2000 file
is taken as a whole product: its GeoJP2/GMLJP2 boxes are not read as a crop origin, since GDAL
3.6 writes a pixel-space crop's (gdal_translate -of JP2OpenJPEG -srcwin) with the line axis
flipped (gdalinfo then reports pixel size (1, -1)); ``crop=True`` refuses a JPEG 2000 file.
"""

import logging
from dataclasses import dataclass

import imagecodecs
import numpy as np
import tifffile

from .files import FileError
from .inputs import open_input

__all__ = ["Image", "read_image", "crop_origin"]

TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
JP2_MAGIC = (b"\x00\x00\x00\x0cjP  \r\n\x87\n", b"\xff\x4f\xff\x51")      # JP2 file, raw J2K codestream
MODEL_TRANSFORMATION, MODEL_TIEPOINT, MODEL_PIXEL_SCALE, GEO_KEY_DIRECTORY = 34264, 33922, 33550, 34735
GT_MODEL_TYPE = 1024                  # GeoKey: 1 projected, 2 geographic, 3 geocentric


@dataclass(frozen=True)
class Image:
    """Pixels (lines, columns) or (lines, columns, bands) of an image file; `origin` (column,
    line) [px]: the product pixel of the first pixel centre (module docstring; (0, 0) for a
    file that is the whole product)."""

    pixels: np.ndarray
    origin: tuple[float, float]
    path: str

    def product_pixel(self, c: np.ndarray | float, l: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """pbcal pixel (C, L) of the full product of the image's pixel (c, l) (both 0-based,
        integers at centres)."""
        return np.asarray(c, dtype=float) + self.origin[0], np.asarray(l, dtype=float) + self.origin[1]


def read_image(path: str, crop: bool = False) -> Image:
    """The image at `path` (TIFF, GeoTIFF, JPEG 2000; told apart by content). With `crop`, the
    file must record its origin in the full product (else FileError); without, a file with no
    origin is taken as the whole product, origin (0, 0)."""
    try:
        with open_input(path, "rb") as fh:
            head = fh.read(12)
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None
    if head[:4] in TIFF_MAGIC:
        pixels, origin = _read_tiff(path)
    elif head.startswith(JP2_MAGIC):
        if crop:
            raise FileError(path, None, "a JPEG 2000 file records no crop origin pbcal reads; crop to a GeoTIFF "
                            "with gdal_translate -srcwin, which records it")
        pixels, origin = _read_jpeg2000(path), None
    else:
        raise FileError(path, None, "not a TIFF or JPEG 2000 image")
    if origin is None:
        if crop:
            raise FileError(path, None, "an image crop without its origin in the full product (no "
                            "ModelTransformationTag or ModelTiepointTag); crop with gdal_translate -srcwin, "
                            "which records it")
        origin = (0.0, 0.0)
    return Image(pixels, origin, str(path))


MAX_IMAGE_BYTES = 8e9       # a full Pleiades panchromatic product is about 3.2 GB of uint16


def _read_tiff(path: str) -> tuple[np.ndarray, tuple[float, float] | None]:
    """Pixels of the first image of a TIFF file and its crop origin (or None)."""
    quiet = logging.getLogger("tifffile")          # its header warnings: the FileError below says it once
    level, quiet.level = quiet.level, logging.ERROR + 10
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            tags = {code: page.tags[code].value for code in
                    (MODEL_TRANSFORMATION, MODEL_TIEPOINT, MODEL_PIXEL_SCALE, GEO_KEY_DIRECTORY) if code in page.tags}
            n = int(np.prod(page.shape)) * page.dtype.itemsize if page.dtype is not None else 0
            if n > MAX_IMAGE_BYTES:
                raise FileError(path, None, f"an image of {' x '.join(map(str, page.shape))} px "
                                f"({n / 1e9:.3g} GB) is beyond {MAX_IMAGE_BYTES / 1e9:.0f} GB: not an image crop "
                                f"pbcal reads (or a damaged header)")
            pixels = page.asarray()
    except (tifffile.TiffFileError, ValueError, KeyError, IndexError) as e:
        if isinstance(e, FileError):
            raise
        raise FileError(path, None, f"unreadable TIFF ({e})") from None
    except MemoryError:
        raise FileError(path, None, "unreadable TIFF: its pixels do not fit in memory (a damaged header?)") from None
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror or e})") from None
    finally:
        quiet.level = level
    return pixels, crop_origin(tags, path)


def crop_origin(tags: dict[int, tuple[float, ...]], path: str) -> tuple[float, float] | None:
    """Crop origin (column, line) [px] from GeoTIFF tag values by tag code (module docstring),
    None if the tags give none; FileError for map georeferencing."""
    keys = tags.get(GEO_KEY_DIRECTORY)
    if keys is not None:
        entries = np.asarray(keys, dtype=int)[4:].reshape(-1, 4)
        model = {int(k): int(v) for k, loc, _, v in entries if loc == 0}.get(GT_MODEL_TYPE)
        if model in (1, 2, 3):
            kind = {1: "projected", 2: "geographic", 3: "geocentric"}[model]
            raise FileError(path, None, f"a map-georeferenced image ({kind} GeoKeys), not a crop of a sensor product")
    if MODEL_TRANSFORMATION in tags:
        m = np.asarray(tags[MODEL_TRANSFORMATION], dtype=float)
        if m.shape != (16,):
            raise FileError(path, None, f"ModelTransformationTag has {m.size} values, expected 16")
        m = m.reshape(4, 4)
        if not np.array_equal(m[:2, :2], np.eye(2)):
            raise FileError(path, None, f"ModelTransformationTag scales or rotates ({m[0, 0]:g}, {m[0, 1]:g}; "
                            f"{m[1, 0]:g}, {m[1, 1]:g}): map georeferencing, not a crop origin")
        return _finite_origin(path, float(m[0, 3]), float(m[1, 3]))
    if MODEL_TIEPOINT in tags:
        if MODEL_PIXEL_SCALE in tags:
            raise FileError(path, None, "ModelTiepointTag with ModelPixelScaleTag: map georeferencing, not a crop origin")
        t = np.asarray(tags[MODEL_TIEPOINT], dtype=float)
        if t.size != 6:
            raise FileError(path, None, f"ModelTiepointTag has {t.size} values; a crop origin is one tie point (6)")
        return _finite_origin(path, float(t[3] - t[0]), float(t[4] - t[1]))
    return None


def _finite_origin(path: str, column: float, line: float) -> tuple[float, float]:
    if not (np.isfinite(column) and np.isfinite(line)):
        raise FileError(path, None, f"the crop origin ({column:g}, {line:g}) is not finite")
    return column, line


def _read_jpeg2000(path: str) -> np.ndarray:
    """Pixels of a JPEG 2000 file (JP2 or raw codestream) decoded by imagecodecs (OpenJPEG)."""
    try:
        with open_input(path, "rb") as fh:
            data = fh.read()
        return np.asarray(imagecodecs.jpeg2k_decode(data))
    except imagecodecs.Jpeg2kError as e:
        raise FileError(path, None, f"undecodable JPEG 2000 ({e}); convert it with gdal_translate to a GeoTIFF") from None
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None
