"""Image chips on disk and the chip list of `pbcal measure`.

Chip images: single-band TIFF or GeoTIFF (``.tif``, ``.tiff``; read by tifffile, which reads
every TIFF layout, 8- to 64-bit samples and GeoTIFF's tags without GDAL) or PNG (``.png``;
imageio with Pillow, the only common PNG reader that keeps 16-bit samples). Accepted samples:
unsigned 8- or 16-bit integers (saturated at 255 or 65535) and 32- or 64-bit floats (no
saturation level unless one is given). Refused, each by a `ChipError` naming the file: a file
that cannot be read as an image (corrupt, truncated, another format), an empty image, more than
one band, any other sample type (1-bit, signed or 32-bit integers, complex), NaN or infinite
pixels, and a chip over MAX_CHIP_SIDE (4096) pixels on a side, told from the file's header
before its pixels are read (chip_shape).

Chip list (CSV, one row per chip, a header line; extra columns are ignored):

    chip,point_id,image_id,ccd,column,line,chip_column,chip_line,target,size_px,width_px

`chip`: the image file, relative to the list's folder; `column`, `line`: the approximate
position of the target in the full image (pbcal's convention: 0-based, integers at pixel
centres); `chip_column`, `chip_line`: the full-image position of the chip's first pixel
centre (integers); `target`: circle, cross or L; `size_px`: the target's size in column
pixels (circle: diameter; cross: span of a bar; L: outer extent); `width_px`: the bar width of
a cross or L (empty for a circle).
"""

import logging
import os
import struct
import warnings
from dataclasses import dataclass

import numpy as np

from .files import FileError, _printable, _table

CHIP_COLUMNS = ("chip", "point_id", "image_id", "ccd", "column", "line", "chip_column", "chip_line", "target",
                "size_px", "width_px")
FORMATS = {".tif": "tiff", ".tiff": "tiff", ".png": "png"}
SATURATION = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}
FLOATS = (np.dtype(np.float32), np.dtype(np.float64))
MAX_CHIP_SIDE = 4096            # px (128 MiB as float64); the largest target of a chip list (size_px 1000) needs less


class ChipError(FileError):
    """A chip image that cannot be measured as given (unreadable, empty, wrong sample type,
    NaN pixels, smaller than its target); the message names the file."""

    def __init__(self, path, message):
        super().__init__(path, None, message)


def _format(path):
    ext = os.path.splitext(str(path))[1].lower()
    if ext not in FORMATS:
        raise ChipError(path, f"unsupported image format {ext or '(no extension)'!r}; chips are TIFF/GeoTIFF "
                        f"(.tif, .tiff) or PNG (.png)")
    return FORMATS[ext]


def chip_shape(path):
    """(lines, columns) of a chip from its file's header, before any pixel is read: ChipError
    for a missing or unreadable file, more than one band, an empty chip, or a side over
    MAX_CHIP_SIDE (a window around one target; a 30000 x 30000 chip would take 6.7 GiB as
    float64)."""
    kind = _format(path)
    if not os.path.isfile(path):
        raise ChipError(path, "chip image not found" if not os.path.exists(path) else "is not a regular file")
    return _check_shape(path, _reading(path, kind, _tiff_shape if kind == "tiff" else _png_shape))


def read_chip(path):
    """(pixels as float64 (lines, columns), saturation level or None) of a chip file; its size
    is checked from the header first (chip_shape)."""
    chip_shape(path)
    kind = _format(path)
    a = np.asarray(_reading(path, kind, _read_tiff if kind == "tiff" else _read_png))
    _check_shape(path, a.shape)
    if a.ndim == 3:
        a = a[..., 0]
    if a.dtype == np.bool_:
        raise ChipError(path, "has 1-bit samples; chips need 8- or 16-bit unsigned integers or 32/64-bit floats")
    if a.dtype not in SATURATION and a.dtype not in FLOATS:
        raise ChipError(path, f"has {a.dtype} samples ({a.dtype.itemsize * 8}-bit); chips need 8- or 16-bit "
                        f"unsigned integers or 32/64-bit floats")
    bad = int(np.count_nonzero(~np.isfinite(a))) if a.dtype in FLOATS else 0
    if bad:
        raise ChipError(path, f"has {bad} NaN or infinite pixel(s); mask-free chips only")
    return a.astype(np.float64), SATURATION.get(a.dtype)


def _reading(path, kind, reader):
    """reader(path); any error of a reader on a damaged file (they raise many types) a ChipError."""
    try:
        return reader(path)
    except ChipError:
        raise
    except Exception as exc:
        raise ChipError(path, f"cannot read the image (corrupt, truncated or not a {kind.upper()} file): "
                        f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None


def _check_shape(path, shape):
    """(lines, columns) of an image of array shape `shape` (a header's or the pixels'); ChipError
    unless it is one band, not empty, at most MAX_CHIP_SIDE on a side."""
    shape = tuple(shape)
    if len(shape) == 3 and shape[-1] in (2, 3, 4):
        raise ChipError(path, f"has {shape[-1]} bands (colour or alpha); a chip must be a single band")
    if not (len(shape) == 2 or len(shape) == 3 and shape[-1] == 1):
        raise ChipError(path, f"is not a single-band 2-D image (array shape {shape})")
    h, w = shape[:2]
    if h * w == 0:
        raise ChipError(path, f"is an empty chip ({w} x {h} pixels)")
    if max(h, w) > MAX_CHIP_SIDE:
        raise ChipError(path, f"is {w} x {h} pixels; a chip is at most {MAX_CHIP_SIDE} pixels on a side (a window "
                        f"around one target)")
    return h, w


def _tiff(path, read):
    """read(TiffFile) of a TIFF; tifffile's warnings about a damaged file (it logs them and
    reads what it can) become a ChipError."""
    import tifffile
    log, caught = logging.getLogger("tifffile"), _Caught()
    log.addHandler(caught)
    log.propagate = False
    try:
        with tifffile.TiffFile(path) as tif:
            if not tif.pages:
                raise ChipError(path, "cannot read the image (corrupt or truncated TIFF: it holds no image)")
            out = read(tif)
    finally:
        log.removeHandler(caught)
        log.propagate = True
    if caught.messages:
        raise ChipError(path, f"cannot read the image (corrupt or truncated TIFF): {caught.messages[0]}")
    return out


def _tiff_shape(path):
    """The array shape of the first image of a TIFF, from its tags."""
    return _tiff(path, lambda tif: tif.series[0].shape)


def _read_tiff(path):
    """The pixels of the first image of a TIFF."""
    return _tiff(path, lambda tif: tif.asarray())


def _png_shape(path):
    """The array shape of a PNG from its IHDR chunk (W3C, "Portable Network Graphics (PNG)
    Specification", 11.2.2: width, height, bit depth, colour type)."""
    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ChipError(path, "cannot read the image (corrupt, truncated or not a PNG file: no PNG header)")
    width, height = struct.unpack(">II", head[16:24])
    bands = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(head[25], 1)      # grey, RGB, palette, grey + alpha, RGBA
    return (height, width) if bands == 1 else (height, width, bands)


def _read_png(path):
    import imageio.v3 as iio
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # a truncated or odd PNG: an error, not a warning
        return iio.imread(path)


class _Caught(logging.Handler):
    """Collects the warnings a reader logs."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def write_chip(path, pixels):
    """Write a chip (TIFF or PNG by the extension of `path`; uint8/uint16 or float for TIFF)."""
    if _format(path) == "tiff":
        import tifffile
        tifffile.imwrite(path, pixels)
    else:
        import imageio.v3 as iio
        iio.imwrite(path, pixels)


@dataclass
class ChipRow:
    chip: str                   # path as given in the list
    path: str                   # resolved path
    point_id: str
    image_id: str
    ccd: int
    approx: tuple               # (column, line) in the full image
    origin: tuple               # (column, line) of the chip's first pixel in the full image
    target: str
    size_px: float
    width_px: float
    line: int                   # line of the list


def read_chip_list(path):
    """The rows of a chip list (module docstring)."""
    kinds = {"chip": "text", "point_id": "text", "image_id": "text", "ccd": "int", "column": "float",
             "line": "float", "chip_column": "int", "chip_line": "int", "target": "text", "size_px": "float",
             "width_px": "float?"}
    t, lines = _table(path, CHIP_COLUMNS, kinds)
    base = os.path.dirname(os.path.abspath(path))
    for name in ("chip", "point_id", "image_id", "target"):
        _printable(path, lines, t[name], name)
        if "" in t[name]:
            raise FileError(path, int(lines[t[name].index("")]), f"column {name!r} must not be empty")
    rows = []
    for k in range(len(t["chip"])):
        where = int(lines[k])
        vals = {n: float(t[n][k]) for n in ("column", "line", "size_px")}
        if not all(np.isfinite(v) for v in vals.values()):
            raise FileError(path, where, "column, line and size_px must be finite numbers")
        if not 2.0 <= vals["size_px"] <= 1000.0:
            raise FileError(path, where, f"size_px {vals['size_px']:g} is outside [2, 1000] px")
        target, width = t["target"][k], float(t["width_px"][k])
        if target in ("cross", "L") and not (np.isfinite(width) and 0.5 <= width < vals["size_px"] / 2):
            raise FileError(path, where, f"a {target} target needs width_px in [0.5, size_px / 2), got "
                            f"{t['width_px'][k]}")
        rows.append(ChipRow(t["chip"][k], os.path.join(base, os.path.expanduser(t["chip"][k])), t["point_id"][k],
                            t["image_id"][k], int(t["ccd"][k]), (vals["column"], vals["line"]),
                            (int(t["chip_column"][k]), int(t["chip_line"][k])), target, vals["size_px"],
                            width if np.isfinite(width) else 0.0, where))
    seen = {}
    for r in rows:
        first = seen.setdefault((r.point_id, r.image_id), r.line)
        if first != r.line:
            raise FileError(path, r.line, f"point {r.point_id} listed twice in image {r.image_id} (also line {first})")
    return rows
