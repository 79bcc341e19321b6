"""CSV files of a job: image observations and ground control (readers and writers).

Pixel convention (pbcal's, factors.focal_plane): column C and line L are 0-based and
continuous with integer values at pixel *centres*; (0, 0) is the centre of the first pixel
of the first line. A file written with 1-based pixel centres (column 1 = first pixel) is
read with ``pixel_origin=1`` (1 is subtracted from C and L); ``pixel_origin=0`` is pbcal's.

Observation file (one row per measurement; a header line, comma separated):

    point_id,image_id,ccd,column,line,sigma_px

Ground control file (coordinates in the CRS the job gives for the file, see
graphs.job_inputs for the CRSs accepted and the axis order; z is an ellipsoidal height):

    point_id,x,y,z,sigma_e,sigma_n,sigma_u,role

Sigmas are metres in the local east, north, up directions; role is GCP or checkpoint
(case-insensitive). A GCP needs finite positive sigmas; a checkpoint's may be empty.
Sigmas must lie within physical sanity bounds (SIGMA_PX_RANGE, SIGMA_GROUND_RANGE): a
sigma of 1e-300 px or 1e308 m is a typo, not a measurement, and would break the numerics.

Files are UTF-8 text; a UTF-8 byte-order mark (as spreadsheet programs write it) is
accepted. Reading is linear in the number of rows and keeps only the columns (numpy
arrays, interned ids), so millions of rows read in seconds (bench/read_observations.py).
Every error is a FileError naming the file and the line (1-based, the header is line 1).
"""

import csv
import math
from dataclasses import dataclass

import numpy as np

OBSERVATION_COLUMNS = ("point_id", "image_id", "ccd", "column", "line", "sigma_px")
GROUND_COLUMNS = ("point_id", "x", "y", "z", "sigma_e", "sigma_n", "sigma_u", "role")
ROLES = ("gcp", "checkpoint")
SIGMA_PX_RANGE = (1e-4, 1e4)          # image measurement sigma [px]
SIGMA_GROUND_RANGE = (1e-5, 1e5)      # ground point sigma E, N, U [m]
CHUNK = 100_000                       # rows converted at a time


class FileError(ValueError):
    """A defect in an input file: `path`, `line` (or None) and what is wrong."""

    def __init__(self, path, line, message):
        self.path, self.line = str(path), line
        where = f"{self.path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {message}")


class Origins:
    """Where each row came from: a sequence of (path, line) backed by one array of lines."""

    def __init__(self, path, lines):
        self.path, self.lines = str(path), np.asarray(lines, dtype=np.int64)

    def __len__(self):
        return len(self.lines)

    def __getitem__(self, k):
        return self.path, int(self.lines[k])

    def __iter__(self):
        return ((self.path, int(n)) for n in self.lines)


@dataclass
class ObservationRows:
    """Observations read from files: parallel lists/arrays, plus where each row came from."""

    point_ids: list
    image_ids: list
    ccd: np.ndarray
    C: np.ndarray
    L: np.ndarray
    sigma_px: np.ndarray
    origin: Origins           # (path, line) of every row


@dataclass
class GroundRows:
    """Ground points read from a file (coordinates still in the file's CRS)."""

    ids: list
    xyz: np.ndarray            # (n, 3)
    sigma: np.ndarray          # (n, 3) E, N, U [m]; NaN where not given
    roles: list                # "gcp" or "checkpoint"
    origin: Origins


def _open(path):
    """The file opened as UTF-8 text (BOM accepted); a binary file is refused by name."""
    try:
        with open(path, "rb") as f:
            head = f.read(8192)
        if b"\0" in head:
            raise FileError(path, None, "is a binary file, not CSV text")
        return open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise FileError(path, None, "file not found") from None
    except IsADirectoryError:
        raise FileError(path, None, "is a folder, not a CSV file") from None
    except OSError as exc:
        raise FileError(path, None, f"cannot be read ({exc.strerror or exc})") from None


def _table(path, columns, names):
    """Columns {name: tuple of stripped strings} of `names`, and the line of every data row.
    Checks the header (extra columns are ignored) and the number of fields of every row."""
    f = _open(path)
    reader = csv.reader(f)
    out = {n: [] for n in names}
    lines = []
    try:
        with f:
            try:
                header = [h.strip().lower() for h in next(reader)]
            except StopIteration:
                raise FileError(path, None, f"empty file; expected a header {','.join(columns)}") from None
            missing = [c for c in columns if c not in header]
            if missing:
                raise FileError(path, 1, f"header lacks column(s) {', '.join(missing)}; expected {','.join(columns)}")
            idx = [header.index(n) for n in names]
            nh = len(header)
            chunk = []
            for row in reader:
                if len(row) != nh or not row[0].strip():
                    if not row or all(not c.strip() for c in row):
                        continue                     # blank line (e.g. a spreadsheet's trailing line)
                    if len(row) != nh:
                        raise FileError(path, reader.line_num, f"{len(row)} fields, the header has {nh}")
                lines.append(reader.line_num)
                chunk.append(row)
                if len(chunk) >= CHUNK:
                    _flush(chunk, idx, names, out)
            _flush(chunk, idx, names, out)
    except UnicodeDecodeError as exc:
        raise FileError(path, None, f"is not UTF-8 text ({exc.reason}); save it as UTF-8 CSV") from None
    except csv.Error as exc:
        raise FileError(path, reader.line_num, f"not valid CSV ({exc})") from None
    if not lines:
        raise FileError(path, None, "no data rows")
    return out, np.asarray(lines, dtype=np.int64)


def _flush(chunk, idx, names, out):
    if chunk:
        cols = list(zip(*chunk))
        for n, i in zip(names, idx):
            out[n] += [c.strip() for c in cols[i]]
        chunk.clear()


def _number(path, line, name, text, integer=False, required=True):
    if text == "":
        if required:
            raise FileError(path, line, f"column {name!r} is empty")
        return math.nan
    try:
        v = int(text) if integer else float(text)
    except ValueError:
        raise FileError(path, line, f"column {name!r}: {text!r} is not {'an integer' if integer else 'a number'}") from None
    if not math.isfinite(v):
        raise FileError(path, line, f"column {name!r} is {text} (NaN or infinite)")
    return v


def _column(path, lines, texts, name, integer=False, required=True):
    """A numeric column (vectorised; the row-by-row parse only finds the first defect)."""
    try:
        a = np.asarray(texts, dtype=str).astype(np.int64 if integer else float)
    except (ValueError, OverflowError):
        a = np.array([_number(path, int(n), name, t, integer, required) for n, t in zip(lines, texts)],
                     dtype=np.int64 if integer else float)
    if not integer:
        bad = ~np.isfinite(a)
        if not required:
            bad &= np.array([t != "" for t in texts], dtype=bool)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FileError(path, int(lines[k]), f"column {name!r} is {texts[k]} (NaN or infinite)")
    return a


def _bounds(path, lines, name, values, lo, hi, unit):
    """Physical sanity bound lo <= value <= hi (NaN: not given, passes)."""
    bad = (values < lo) | (values > hi)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        v = values[k]
        if v <= 0:
            raise FileError(path, int(lines[k]), f"column {name!r} must be positive, got {v:g}")
        raise FileError(path, int(lines[k]), f"column {name!r} = {v:g} {unit} is outside the physical "
                        f"sanity range [{lo:g}, {hi:g}] {unit}")


def _shared(texts):
    """The strings with equal values shared (an image id is stored once, not once per row)."""
    table = {}
    return [table.setdefault(t, t) for t in texts]


def _first_duplicate(codes):
    """Index of the first row repeating an earlier row's code, and that earlier row; or None."""
    order = np.argsort(codes, kind="stable")
    s = codes[order]
    rep = np.flatnonzero(s[1:] == s[:-1])
    if rep.size == 0:
        return None
    later = order[1:][rep]
    r = int(later.min())
    return r, int(np.flatnonzero(codes == codes[r])[0])


def read_observations(path, pixel_origin=0):
    """Observations of one file (see module docstring); C, L converted to pbcal's convention."""
    if pixel_origin not in (0, 1):
        raise ValueError(f"pixel_origin must be 0 or 1, got {pixel_origin!r}")
    t, lines = _table(path, OBSERVATION_COLUMNS, OBSERVATION_COLUMNS)
    pid, img = t["point_id"], _shared(t["image_id"])
    empty = [k for k, (p, i) in enumerate(zip(pid, img)) if not p or not i]
    if empty:
        raise FileError(path, int(lines[empty[0]]), "point_id and image_id must not be empty")
    sig = _column(path, lines, t["sigma_px"], "sigma_px")
    _bounds(path, lines, "sigma_px", sig, *SIGMA_PX_RANGE, "px")
    ccd = _column(path, lines, t["ccd"], "ccd", integer=True)
    C = _column(path, lines, t["column"], "column") - pixel_origin
    L = _column(path, lines, t["line"], "line") - pixel_origin
    pcode, icode = {}, {}
    pc = np.fromiter((pcode.setdefault(p, len(pcode)) for p in pid), dtype=np.int64, count=len(pid))
    ic = np.fromiter((icode.setdefault(i, len(icode)) for i in img), dtype=np.int64, count=len(img))
    dup = _first_duplicate(pc * len(icode) + ic)
    if dup is not None:
        r, first = dup
        raise FileError(path, int(lines[r]), f"point {pid[r]} measured twice in image {img[r]} "
                        f"(also line {int(lines[first])})")
    return ObservationRows(pid, img, ccd.astype(int), C, L, sig, Origins(path, lines))


def read_ground(path):
    """Ground points of one file (see module docstring)."""
    t, lines = _table(path, GROUND_COLUMNS, GROUND_COLUMNS)
    ids = t["point_id"]
    seen = {}
    for k, p in enumerate(ids):
        if not p:
            raise FileError(path, int(lines[k]), "point_id must not be empty")
        first = seen.setdefault(p, k)
        if first != k:
            raise FileError(path, int(lines[k]), f"duplicate point id {p} (first on line {int(lines[first])})")
    roles = _shared([r.lower() for r in t["role"]])
    bad = [k for k, r in enumerate(roles) if r not in ROLES]
    if bad:
        raise FileError(path, int(lines[bad[0]]), f"column 'role': {t['role'][bad[0]]!r} is not GCP or checkpoint")
    gcp = np.array([r == "gcp" for r in roles], dtype=bool)
    xyz = np.stack([_column(path, lines, t[k], k) for k in ("x", "y", "z")], -1)
    sig = []
    for k in ("sigma_e", "sigma_n", "sigma_u"):
        texts = t[k]
        empty = np.array([s == "" for s in texts], dtype=bool)
        if np.any(empty & gcp):
            raise FileError(path, int(lines[np.flatnonzero(empty & gcp)[0]]), f"column {k!r} is empty")
        sig.append(_column(path, lines, texts, k, required=False))
    sig = np.stack(sig, -1)
    notpos = gcp & ~np.all(sig > 0, axis=1)
    if notpos.any():
        i = int(np.flatnonzero(notpos)[0])
        raise FileError(path, int(lines[i]), f"GCP {ids[i]} needs positive sigmas (sigma_e, sigma_n, sigma_u), "
                        f"got {', '.join(f'{v:g}' for v in sig[i])}")
    for j, k in enumerate(("sigma_e", "sigma_n", "sigma_u")):
        _bounds(path, lines, k, sig[:, j], *SIGMA_GROUND_RANGE, "m")
    return GroundRows(ids, xyz, sig, roles, Origins(path, lines))


def _g(v):
    return repr(float(v))


def write_observations(path, point_ids, image_ids, ccd, C, L, sigma_px):
    """Write an observation file in pbcal's pixel convention (full float precision)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(OBSERVATION_COLUMNS)
        for row in zip(point_ids, image_ids, ccd, C, L, sigma_px):
            w.writerow([row[0], row[1], int(row[2]), _g(row[3]), _g(row[4]), _g(row[5])])


def write_ground(path, ids, xyz, sigma, roles):
    """Write a ground control file (coordinates as given, in the CRS the job states)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(GROUND_COLUMNS)
        for p, x, s, role in zip(ids, xyz, sigma, roles):
            w.writerow([p, *map(_g, x), *("" if not np.isfinite(v) else _g(v) for v in s), role])
