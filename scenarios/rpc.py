"""Rational polynomial coefficients (RPC00B): evaluation, inversion, reading (``read_rpc``
tells the forms apart: DigitalGlobe RPB text, DIMAP v1 Global_RFM, DIMAP v2 RPC_*.XML,
DigitalGlobe ISD XML, OSSIM/OTB .geom keyword lists, GeoTIFF RPCCoefficientTag) and writing
(RPB text, DIMAP Global_RFM XML); fitting to a rigorous ImageModel is scenarios.rpc_fit.

An RPC maps ground (lon, lat [deg], h [m, ellipsoidal]) to image (col, row) as ratios of
cubic polynomials of normalised coordinates, v_n = (v - offset) / scale. The 20 monomials of
(x, y, z) in RPC00B order (NITF STDI-0002; for ground-to-image x = lon, y = lat, z = h):

    1, x, y, z, xy, xz, yz, x^2, y^2, z^2, xyz, x^3, xy^2, xz^2, x^2y, y^3, yz^2, x^2z, y^2z, z^3

Some products (DIMAP v1 Global_RFM) also carry a fitted *direct* model, image-to-ground:
lon, lat as ratios of the same monomials of (col_n, row_n, h_n) (x = col, y = row).

Pixel convention: the vendor's (col, row) are turned into pbcal's (C, L) = (col, row) -
``pixel_origin`` (1 for DIMAP's 1-based pixel centres, 0 for DigitalGlobe RPB, whose first
pixel centre is (0, 0)). ``ground_to_image`` and ``image_to_ground`` take and give pbcal
pixels; ``evaluate_inverse`` / ``evaluate_direct`` work in the vendor's. Per form: DIMAP v1
and v2 1-based pixel centres; RPB, ISD, GeoTIFF RPC tag and OSSIM .geom 0-based pixel centres
(the .geom and the DIMAP v2 file of the same Pleiades scene differ by exactly 1 in samp_off and
line_off, coefficients identical). GDAL's RPC transformer (gdaltransform -rpc) reads the same
0-based-centre RPB / tag but gives pixel coordinates with (0, 0) at the *corner* of the first
pixel: GDAL (x, y) = pbcal (C, L) + 0.5 (checked in tests/test_real_inputs.py).

Inversion: ``image_to_ground(..., method="newton")`` solves the ground-to-image polynomials
for (lon, lat) at a given height by Newton's method with their analytic derivatives (the
default when the product has no direct model), ``ground_to_image(..., method="newton")``
likewise solves the direct model for (col, row).
"""

import re
from dataclasses import dataclass

import numpy as np
import tifffile

from .atomic import atomic_write_text
from .files import FileError
from .inputs import open_input
from .xmldoc import XmlDoc

__all__ = ["RPC", "monomials", "read_rpc", "read_dimap_global_rfm", "read_dimap_rpc", "read_rpb", "parse_rpb",
           "read_isd_rpb", "read_geom", "parse_geom", "read_geotiff_rpc", "RPC_COEFFICIENT_TAG", "format_rpb",
           "write_rpb", "format_dimap_rfm", "write_dimap_rfm"]


def monomials(x, y, z):
    """RPC00B monomials (N, 20) of normalised (x, y, z) and their derivatives (N, 20, 3)."""
    x, y, z = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (x, y, z))
    x, y, z = np.broadcast_arrays(x, y, z)
    o, zero = np.ones_like(x), np.zeros_like(x)
    m = np.stack([o, x, y, z, x * y, x * z, y * z, x * x, y * y, z * z, x * y * z, x ** 3, x * y * y, x * z * z,
                  x * x * y, y ** 3, y * z * z, x * x * z, y * y * z, z ** 3], -1)
    dx = np.stack([zero, o, zero, zero, y, z, zero, 2 * x, zero, zero, y * z, 3 * x * x, y * y, z * z,
                   2 * x * y, zero, zero, 2 * x * z, zero, zero], -1)
    dy = np.stack([zero, zero, o, zero, x, zero, z, zero, 2 * y, zero, x * z, zero, 2 * x * y, zero,
                   x * x, 3 * y * y, z * z, zero, 2 * y * z, zero], -1)
    dz = np.stack([zero, zero, zero, o, zero, x, y, zero, zero, 2 * z, x * y, zero, zero, 2 * x * z,
                   zero, zero, 2 * y * z, x * x, y * y, 3 * z * z], -1)
    return m, np.stack([dx, dy, dz], -1)


def _ratio(m, dm, num, den):
    """Value (N,) and gradient (N, 3) of (m . num) / (m . den)."""
    p, q = m @ num, m @ den
    dp, dq = np.einsum("nkj,k->nj", dm, num), np.einsum("nkj,k->nj", dm, den)
    return p / q, (dp * q[:, None] - p[:, None] * dq) / (q * q)[:, None]


@dataclass
class RPC:
    """RPC00B model. Offsets/scales: lon, lat [deg], h [m], col, row [vendor pixels].
    inverse: (col_num, col_den, row_num, row_den), each 20 coefficients (ground -> image);
    direct: (lon_num, lon_den, lat_num, lat_den) of (col, row, h) or None."""

    lon_off: float
    lon_scale: float
    lat_off: float
    lat_scale: float
    h_off: float
    h_scale: float
    col_off: float
    col_scale: float
    row_off: float
    row_scale: float
    inverse: tuple = None
    direct: tuple = None
    pixel_origin: float = 0.0
    source: str = ""

    def __post_init__(self):
        for name in ("inverse", "direct"):
            v = getattr(self, name)
            if v is None:
                continue
            v = tuple(np.asarray(c, dtype=float) for c in v)
            if len(v) != 4 or any(c.shape != (20,) for c in v):
                raise ValueError(f"{self.source}: RPC {name} model needs 4 sets of 20 coefficients")
            setattr(self, name, v)
        if self.inverse is None and self.direct is None:
            raise ValueError(f"{self.source}: RPC without coefficients")
        for name in ("lon_off", "lat_off", "h_off", "col_off", "row_off"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"{self.source}: RPC {name} is not finite ({getattr(self, name)})")
        for name in ("lon_scale", "lat_scale", "h_scale", "col_scale", "row_scale"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) == 0:
                raise ValueError(f"{self.source}: RPC {name} is {getattr(self, name)}; a scale is finite and "
                                 f"not zero")
        for name in ("inverse", "direct"):
            v = getattr(self, name)
            if v is not None and not all(np.isfinite(c).all() for c in v):
                part, k = next((i, int(np.flatnonzero(~np.isfinite(c))[0])) for i, c in enumerate(v)
                               if not np.isfinite(c).all())
                raise ValueError(f"{self.source}: RPC {name} model, set {part + 1} of 4, coefficient {k + 1} is "
                                 f"not finite")

    # ---- normalisation
    def _ground_n(self, lon, lat, h):
        return ((np.asarray(lon, dtype=float) - self.lon_off) / self.lon_scale,
                (np.asarray(lat, dtype=float) - self.lat_off) / self.lat_scale,
                (np.asarray(h, dtype=float) - self.h_off) / self.h_scale)

    def _image_n(self, col, row):
        return ((np.asarray(col, dtype=float) - self.col_off) / self.col_scale,
                (np.asarray(row, dtype=float) - self.row_off) / self.row_scale)

    # ---- raw evaluation (vendor pixels)
    def evaluate_inverse(self, lon, lat, h, jacobian=False):
        """Vendor (col, row) of ground points; with `jacobian` also d(col, row)/d(lon, lat)
        (N, 2, 2) [px/deg]."""
        if self.inverse is None:
            raise ValueError(f"{self.source}: RPC has no ground-to-image coefficients")
        x, y, z = self._ground_n(lon, lat, h)
        m, dm = monomials(x, y, z)
        cn, cd, rn, rd = self.inverse
        c, dc = _ratio(m, dm, cn, cd)
        r, dr = _ratio(m, dm, rn, rd)
        col, row = c * self.col_scale + self.col_off, r * self.row_scale + self.row_off
        if not jacobian:
            return col, row
        J = np.stack([dc[:, :2] * self.col_scale, dr[:, :2] * self.row_scale], 1) / np.array([self.lon_scale, self.lat_scale])
        return col, row, J

    def evaluate_direct(self, col, row, h, jacobian=False):
        """(lon, lat) of vendor pixels at height h from the direct model; with `jacobian`
        also d(lon, lat)/d(col, row) (N, 2, 2)."""
        if self.direct is None:
            raise ValueError(f"{self.source}: RPC has no image-to-ground (direct) coefficients")
        x, y = self._image_n(col, row)
        z = (np.asarray(h, dtype=float) - self.h_off) / self.h_scale
        m, dm = monomials(x, y, z)
        ln, ld, an, ad = self.direct
        a, da = _ratio(m, dm, ln, ld)
        b, db = _ratio(m, dm, an, ad)
        lon, lat = a * self.lon_scale + self.lon_off, b * self.lat_scale + self.lat_off
        if not jacobian:
            return lon, lat
        J = np.stack([da[:, :2] * self.lon_scale, db[:, :2] * self.lat_scale], 1) / np.array([self.col_scale, self.row_scale])
        return lon, lat, J

    # ---- pbcal pixels
    def ground_to_image(self, lon, lat, h, method=None, tol=1e-7, max_iter=30):
        """pbcal (C, L) of ground points: the ground-to-image polynomials ("inverse", the
        default when present) or Newton on the direct model ("newton"; `tol`: last step, px)."""
        method = method or ("inverse" if self.inverse is not None else "newton")
        lon, lat, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (lon, lat, h)))
        if method == "inverse":
            col, row = self.evaluate_inverse(lon, lat, h)
        elif method == "newton":
            if self.inverse is not None:
                col, row = self.evaluate_inverse(lon, lat, h)
            else:
                col, row = np.full(lon.shape, self.col_off), np.full(lon.shape, self.row_off)
            for _ in range(max_iter):
                lo, la, J = self.evaluate_direct(col, row, h, jacobian=True)
                r = np.stack([lo - lon, la - lat], -1)
                step = np.linalg.solve(J, -r[..., None])[..., 0]
                col, row = col + step[:, 0], row + step[:, 1]
                if np.max(np.abs(step)) < tol:
                    break
            else:
                raise RuntimeError(f"{self.source}: RPC direct-model inversion did not converge")
        else:
            raise ValueError(f"unknown RPC ground-to-image method {method!r} (inverse, newton)")
        return col - self.pixel_origin, row - self.pixel_origin

    def image_to_ground(self, C, L, h, method=None, tol=1e-7, max_iter=30):
        """(lon, lat) of pbcal pixels at height h: the direct polynomials ("direct", the
        default when present) or Newton on the ground-to-image polynomials ("newton"; `tol`
        in pixels)."""
        method = method or ("direct" if self.direct is not None else "newton")
        C, L, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (C, L, h)))
        col, row = C + self.pixel_origin, L + self.pixel_origin
        if method == "direct":
            return self.evaluate_direct(col, row, h)
        if method != "newton":
            raise ValueError(f"unknown RPC image-to-ground method {method!r} (direct, newton)")
        if self.direct is not None:
            lon, lat = self.evaluate_direct(col, row, h)
        else:
            lon, lat = np.full(C.shape, self.lon_off), np.full(C.shape, self.lat_off)
        for _ in range(max_iter):
            c, r, J = self.evaluate_inverse(lon, lat, h, jacobian=True)
            res = np.stack([c - col, r - row], -1)
            step = np.linalg.solve(J, -res[..., None])[..., 0]
            lon, lat = lon + step[:, 0], lat + step[:, 1]
            if np.max(np.abs(res)) < tol:
                return lon, lat
        raise RuntimeError(f"{self.source}: RPC ground-to-image inversion did not converge to {tol} px")


# ---------------------------------------------------------------- readers

def read_dimap_global_rfm(doc, pixel_origin=1.0):
    """RPC of a DIMAP v1 (Pleiades) document's Geoposition/Rational_Sensor_Model/Global_RFM.

    `doc` is a ``pbcal.scenarios.xmldoc.XmlDoc`` or a path. Direct_Model F_LON, F_LAT (40
    numbers each: 20 numerator then 20 denominator coefficients of (col_n, row_n, h_n)),
    Inverse_Model F_COL, F_ROW (of (lon_n, lat_n, h_n)); RFM_Validity Lon/Lat/Alt/Col/Row
    give A = scale, B = offset. Rows and columns are 1-based pixel centres."""
    if not isinstance(doc, XmlDoc):
        doc = XmlDoc(doc)
    rfm = doc.find("Geoposition/Rational_Sensor_Model/Global_RFM")

    def norm(name):
        return doc.float(f"RFM_Validity/{name}/B", rfm), doc.float(f"RFM_Validity/{name}/A", rfm)

    def pair(path):
        v = doc.floats(path, rfm, n=40)
        return v[:20], v[20:]

    lon, lat, alt, col, row = (norm(n) for n in ("Lon", "Lat", "Alt", "Col", "Row"))
    inverse = pair("Inverse_Model/F_COL") + pair("Inverse_Model/F_ROW")
    direct = pair("Direct_Model/F_LON") + pair("Direct_Model/F_LAT")
    return RPC(*lon, *lat, *alt, *col, *row, inverse=inverse, direct=direct,
               pixel_origin=pixel_origin, source=doc.path)


_RPB_SCALARS = {"lineOffset": "row_off", "sampOffset": "col_off", "latOffset": "lat_off",
                "longOffset": "lon_off", "heightOffset": "h_off", "lineScale": "row_scale",
                "sampScale": "col_scale", "latScale": "lat_scale", "longScale": "lon_scale",
                "heightScale": "h_scale"}
_RPB_LISTS = ("sampNumCoef", "sampDenCoef", "lineNumCoef", "lineDenCoef")


def _rpc_from_fields(fields, source, pixel_origin):
    missing = [k for k in (*_RPB_SCALARS, *_RPB_LISTS) if k not in fields]
    if missing:
        raise ValueError(f"{source}: RPC is missing {', '.join(missing)}")
    kw = {v: float(fields[k]) for k, v in _RPB_SCALARS.items()}
    inv = tuple(np.asarray(fields[k], dtype=float) for k in _RPB_LISTS)
    for k, c in zip(_RPB_LISTS, inv):
        if c.shape != (20,):
            raise ValueError(f"{source}: RPC {k} has {c.size} coefficients, expected 20")
    return RPC(**kw, inverse=inv, pixel_origin=pixel_origin, source=source)


def parse_rpb(text, source="RPB", pixel_origin=0.0):
    """RPC of DigitalGlobe RPB text ('key = value;' and 'key = (c1, ..., c20);')."""
    fields = {}
    for m in re.finditer(r"(\w+)\s*=\s*(\([^)]*\)|[^;]*);", text):
        key, val = m.group(1), m.group(2).strip()
        if val.startswith("("):
            try:
                fields[key] = [float(x) for x in val.strip("()").replace("\n", " ").split(",") if x.strip()]
            except ValueError:
                raise ValueError(f"{source}: RPB list {key} is not numeric") from None
        else:
            fields[key] = val.strip('"')
    if "SpecId" in fields and fields["SpecId"] != "RPC00B":
        raise ValueError(f"{source}: RPB SpecId {fields['SpecId']!r}, only RPC00B is supported")
    try:
        return _rpc_from_fields(fields, source, pixel_origin)
    except (TypeError, ValueError) as e:
        if "missing" in str(e) or "coefficients" in str(e):
            raise
        raise ValueError(f"{source}: malformed RPB ({e})") from None


def read_rpb(path, pixel_origin=0.0):
    try:
        with open_input(path, "r") as fh:
            text = fh.read()
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e})") from None
    return parse_rpb(text, str(path), pixel_origin)


def read_isd_rpb(doc, pixel_origin=0.0):
    """RPC of the <RPB><IMAGE> element of a DigitalGlobe ISD XML (same fields as RPB text,
    tag names upper case, coefficient lists as space-separated text)."""
    if not isinstance(doc, XmlDoc):
        doc = XmlDoc(doc)
    img = doc.find("RPB/IMAGE")
    fields = {}
    for k in _RPB_SCALARS:
        fields[k] = doc.float(k.upper(), img)
    for k in _RPB_LISTS:
        fields[k] = doc.floats(f"{k.upper()}List/{k.upper()}", img, n=20)
    return _rpc_from_fields(fields, doc.path, pixel_origin)


def read_dimap_rpc(doc, pixel_origin=1.0):
    """RPC of a DIMAP v2 RPC file (Pleiades/SPOT 6-7 ``RPC_*.XML``: root Dimap_Document,
    Rational_Function_Model/Global_RFM). Inverse_Model SAMP_/LINE_ NUM_/DEN_ COEFF_1..20 give
    (col, row) of (lon_n, lat_n, h_n); Direct_Model, same names, gives lon (SAMP_) and lat
    (LINE_) of (col_n, row_n, h_n); RFM_Validity holds LONG_/LAT_/HEIGHT_/SAMP_/LINE_ SCALE and
    OFF. RPC00B monomial order; 1-based pixel centres."""
    if not isinstance(doc, XmlDoc):
        doc = XmlDoc(doc)
    rfm = doc.find("Rational_Function_Model/Global_RFM")

    def model(name):
        node = doc.find(name, rfm)
        return tuple(np.array([doc.float(f"{k}_COEFF_{i}", node) for i in range(1, 21)])
                     for k in ("SAMP_NUM", "SAMP_DEN", "LINE_NUM", "LINE_DEN"))

    def norm(name):
        return doc.float(f"RFM_Validity/{name}_OFF", rfm), doc.float(f"RFM_Validity/{name}_SCALE", rfm)

    scalars = [v for n in ("LONG", "LAT", "HEIGHT", "SAMP", "LINE") for v in norm(n)]
    return RPC(*scalars, inverse=model("Inverse_Model"), direct=model("Direct_Model"),
               pixel_origin=pixel_origin, source=doc.path)


_GEOM_SCALARS = {"line_off": "row_off", "samp_off": "col_off", "lat_off": "lat_off", "long_off": "lon_off",
                 "height_off": "h_off", "line_scale": "row_scale", "samp_scale": "col_scale",
                 "lat_scale": "lat_scale", "long_scale": "lon_scale", "height_scale": "h_scale"}
_GEOM_LISTS = ("samp_num_coeff", "samp_den_coeff", "line_num_coeff", "line_den_coeff")


def parse_geom(text, source="geom", pixel_origin=0.0):
    """RPC of an OSSIM / OTB keyword list (``.geom``: one ``key:  value`` a line; offsets and
    scales as in _GEOM_SCALARS, coefficients ``line_num_coeff_00`` .. ``_19`` etc.). Only
    ``polynomial_format: B`` (RPC00B order) is accepted; OSSIM's image space has integer
    coordinates at pixel centres, (0, 0) the first one."""
    fields: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        key, sep, value = line.partition(":")
        if sep:
            if key.strip() in fields:
                raise FileError(source, number, f"{key.strip()} is given twice")
            fields[key.strip()] = value.strip()
    if "polynomial_format" not in fields and "line_num_coeff_00" not in fields:
        raise FileError(source, None, "not an OSSIM RPC keyword list (no polynomial_format, no line_num_coeff_00)")
    if fields.get("polynomial_format", "B") != "B":
        raise FileError(source, None, f"polynomial_format {fields['polynomial_format']!r}, only B (RPC00B) is supported")
    wanted = [*_GEOM_SCALARS, *(f"{k}_{i:02d}" for k in _GEOM_LISTS for i in range(20))]
    missing = [k for k in wanted if k not in fields]
    if missing:
        raise FileError(source, None, f"RPC keyword list is missing {', '.join(missing[:4])}"
                        + (f" and {len(missing) - 4} more" if len(missing) > 4 else ""))
    try:
        values = {k: float(fields[k]) for k in wanted}
    except ValueError:
        bad = next(k for k in wanted if not _is_number(fields[k]))
        raise FileError(source, None, f"{bad} is not a number: {fields[bad]!r}") from None
    kw = {v: values[k] for k, v in _GEOM_SCALARS.items()}
    inverse = tuple(np.array([values[f"{k}_{i:02d}"] for i in range(20)]) for k in _GEOM_LISTS)
    return RPC(**kw, inverse=inverse, pixel_origin=pixel_origin, source=str(source))


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_text(path):
    try:
        with open_input(path, "r", encoding="utf-8", errors="replace") as fh:
            return fh.read()
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None


def read_geom(path, pixel_origin=0.0):
    """``parse_geom`` of the file at `path`."""
    return parse_geom(_read_text(path), str(path), pixel_origin)


RPC_COEFFICIENT_TAG = 50844
"""GeoTIFF RPCCoefficientTag: 92 doubles, errBias, errRand, lineOffset, sampOffset, latOffset,
longOffset, heightOffset, lineScale, sampScale, latScale, longScale, heightScale, then 20 each
of lineNum, lineDen, sampNum, sampDen (the RPB fields, 0-based pixel centres)."""


def read_geotiff_rpc(path, pixel_origin=0.0):
    """RPC of the RPCCoefficientTag (50844) of the first image of a TIFF file."""
    try:
        with tifffile.TiffFile(path) as tif:
            tag = tif.pages[0].tags.get(RPC_COEFFICIENT_TAG)
            values = None if tag is None else np.asarray(tag.value, dtype=float)
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None
    except (tifffile.TiffFileError, ValueError) as e:
        raise FileError(path, None, f"not a readable TIFF ({e})") from None
    if values is None:
        raise FileError(path, None, f"TIFF without an RPC (no RPCCoefficientTag {RPC_COEFFICIENT_TAG})")
    if values.shape != (92,):
        raise FileError(path, None, f"RPCCoefficientTag has {values.size} values, expected 92")
    order = ("lineOffset", "sampOffset", "latOffset", "longOffset", "heightOffset",
             "lineScale", "sampScale", "latScale", "longScale", "heightScale")
    fields = dict(zip(order, values[2:12]))
    for k, i in zip(("lineNumCoef", "lineDenCoef", "sampNumCoef", "sampDenCoef"), range(12, 92, 20)):
        fields[k] = values[i:i + 20]
    return _rpc_from_fields(fields, str(path), pixel_origin)


def read_rpc(path):
    """The RPC of a file in any of the forms pbcal reads, told apart by content, not by name:
    TIFF (RPCCoefficientTag), XML (DIMAP v2 RPC_*.XML, DIMAP v1 Global_RFM, DigitalGlobe ISD
    with an RPB element), RPB text, OSSIM/OTB .geom keyword list. Each form's own pixel
    convention (module docstring) is kept in ``RPC.pixel_origin``. Anything else: FileError
    naming the file."""
    try:
        with open_input(path, "rb") as fh:
            head = fh.read(_MAX_RPC_TEXT + 1)
    except OSError as e:
        raise FileError(path, None, f"cannot read ({e.strerror})") from None
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return read_geotiff_rpc(path)
    if len(head) > _MAX_RPC_TEXT:
        raise FileError(path, None, f"over {_MAX_RPC_TEXT // 1_000_000} MB and not a TIFF: not an RPC file")
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff \t\r\n")
    if text.startswith("<"):
        return _read_xml_rpc(path)
    if re.search(r"\bsampOffset\s*=", text):
        return parse_rpb(text, str(path))
    if re.search(r"^\s*(polynomial_format|line_num_coeff_00)\s*:", text, re.M):
        return parse_geom(text, str(path))
    raise FileError(path, None, "not an RPC file pbcal reads (RPB, DIMAP RPC XML, ISD XML, GeoTIFF RPC tag, "
                    "OSSIM .geom)")


_MAX_RPC_TEXT = 10_000_000      # bytes: larger text files are not RPCs


def _read_xml_rpc(path):
    """read_rpc for XML files: the form from the elements present."""
    doc = XmlDoc(path)
    if doc.root.find("Rational_Function_Model/Global_RFM") is not None:
        return read_dimap_rpc(doc)
    if doc.root.find("Geoposition/Rational_Sensor_Model/Global_RFM") is not None:
        return read_dimap_global_rfm(doc)
    if doc.root.find("RPB/IMAGE") is not None:
        return read_isd_rpb(doc)
    raise FileError(path, None, f"XML <{doc.root.tag}> holds no RPC (no Rational_Function_Model/Global_RFM, "
                    "Geoposition/Rational_Sensor_Model/Global_RFM or RPB/IMAGE)")


# ---------------------------------------------------------------- writers

def _offsets_in(rpc, origin):
    """The RPC's image offsets re-expressed for pixel origin `origin`."""
    return rpc.col_off - rpc.pixel_origin + origin, rpc.row_off - rpc.pixel_origin + origin


def format_rpb(rpc, sat_id="XXX", band_id="NA"):
    """DigitalGlobe / GDAL .RPB text of the ground-to-image model, 0-based pixel centres
    (the RPB convention; an RPC in another convention is shifted). errBias / errRand are
    written as -1 (unknown)."""
    if rpc.inverse is None:
        raise ValueError(f"{rpc.source}: RPC has no ground-to-image coefficients to write as RPB")
    col_off, row_off = _offsets_in(rpc, 0.0)
    scalars = dict(lineOffset=row_off, sampOffset=col_off, latOffset=rpc.lat_off, longOffset=rpc.lon_off,
                   heightOffset=rpc.h_off, lineScale=rpc.row_scale, sampScale=rpc.col_scale,
                   latScale=rpc.lat_scale, longScale=rpc.lon_scale, heightScale=rpc.h_scale)
    cn, cd, rn, rd = rpc.inverse
    lists = dict(lineNumCoef=rn, lineDenCoef=rd, sampNumCoef=cn, sampDenCoef=cd)
    out = [f'satId = "{sat_id}";', f'bandId = "{band_id}";', 'SpecId = "RPC00B";', "BEGIN_GROUP = IMAGE",
           "\terrBias = -1.0;", "\terrRand = -1.0;"]
    out += [f"\t{k} = {v:+.15E};" for k, v in scalars.items()]
    for k, c in lists.items():
        out.append(f"\t{k} = (\n" + ",\n".join(f"\t\t\t{v:+.15E}" for v in c) + ");")
    out += ["END_GROUP = IMAGE", "END;", ""]
    return "\n".join(out)


def write_rpb(rpc, path, sat_id="XXX", band_id="NA"):
    """Write ``format_rpb`` to `path` atomically."""
    atomic_write_text(path, format_rpb(rpc, sat_id, band_id), create_folder=False)


DIMAP_PROFILE = "PBCAL_RPC00B"      # the METADATA_PROFILE of the DIMAP files pbcal export writes


def format_dimap_rfm(rpc):
    """XML with a DIMAP v1 (Pleiades) Geoposition/Rational_Sensor_Model/Global_RFM block:
    Direct_Model F_LON, F_LAT (20 numerator then 20 denominator coefficients of
    (col_n, row_n, h_n)), Inverse_Model F_COL, F_ROW (of (lon_n, lat_n, h_n)), RFM_Validity
    with A = scale, B = offset; 1-based pixel centres (DIMAP's convention)."""
    if rpc.inverse is None or rpc.direct is None:
        raise ValueError(f"{rpc.source}: a DIMAP Global_RFM needs both the direct and the inverse model")
    col_off, row_off = _offsets_in(rpc, 1.0)

    def coeffs(pair):
        return " ".join(f"{v:.17g}" for v in np.r_[pair[0], pair[1]])

    def ab(a, b):
        return f"<A>{a:.17g}</A><B>{b:.17g}</B>"

    ln, ld, an, ad = rpc.direct
    cn, cd, rn, rd = rpc.inverse
    first_col, last_col = col_off - rpc.col_scale, col_off + rpc.col_scale
    first_row, last_row = row_off - rpc.row_scale, row_off + rpc.row_scale
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<PHR_Dimap_Document>",
        "  <Metadata_Identification><METADATA_FORMAT>DIMAP_PHR</METADATA_FORMAT>"
        f"<METADATA_PROFILE>{DIMAP_PROFILE}</METADATA_PROFILE></Metadata_Identification>",
        "  <Geoposition><Rational_Sensor_Model><Global_RFM>",
        f"    <Direct_Model><F_LON>{coeffs((ln, ld))}</F_LON><F_LAT>{coeffs((an, ad))}</F_LAT></Direct_Model>",
        f"    <Inverse_Model><F_COL>{coeffs((cn, cd))}</F_COL><F_ROW>{coeffs((rn, rd))}</F_ROW></Inverse_Model>",
        "    <RFM_Validity>",
        f"      <Direct_Model_Validity_Domain><FIRST_ROW>{first_row:.17g}</FIRST_ROW><FIRST_COL>{first_col:.17g}"
        f"</FIRST_COL><LAST_ROW>{last_row:.17g}</LAST_ROW><LAST_COL>{last_col:.17g}</LAST_COL>"
        "</Direct_Model_Validity_Domain>",
        f"      <Inverse_Model_Validity_Domain><FIRST_LON>{rpc.lon_off - rpc.lon_scale:.17g}</FIRST_LON>"
        f"<FIRST_LAT>{rpc.lat_off - rpc.lat_scale:.17g}</FIRST_LAT><LAST_LON>{rpc.lon_off + rpc.lon_scale:.17g}"
        f"</LAST_LON><LAST_LAT>{rpc.lat_off + rpc.lat_scale:.17g}</LAST_LAT></Inverse_Model_Validity_Domain>",
        f"      <Lon>{ab(rpc.lon_scale, rpc.lon_off)}</Lon>",
        f"      <Lat>{ab(rpc.lat_scale, rpc.lat_off)}</Lat>",
        f"      <Alt>{ab(rpc.h_scale, rpc.h_off)}</Alt>",
        f"      <Col>{ab(rpc.col_scale, col_off)}</Col>",
        f"      <Row>{ab(rpc.row_scale, row_off)}</Row>",
        "    </RFM_Validity>",
        "  </Global_RFM></Rational_Sensor_Model></Geoposition>",
        "</PHR_Dimap_Document>", ""])


def write_dimap_rfm(rpc, path):
    """Write ``format_dimap_rfm`` to `path` atomically."""
    atomic_write_text(path, format_dimap_rfm(rpc), create_folder=False)
