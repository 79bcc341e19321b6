"""CSV files of a job: image observations and ground control (readers and writers).

Pixel convention (pbcal's, factors.focal_plane): column C and line L are 0-based and
continuous with integer values at pixel *centres*; (0, 0) is the centre of the first pixel
of the first line. A file written with 1-based pixel centres (column 1 = first pixel) is
read with ``pixel_origin=1`` (1 is subtracted from C and L); ``pixel_origin=0`` is pbcal's.

Observation file (one row per measurement; a header line, comma separated):

    point_id,image_id,ccd,column,line,sigma_px[,band]

The optional column band names the spectral band of a multi-band camera a row is measured
in (its ccd, column, line and sigma_px are those of that band's image); an empty value is
the camera's reference band. A point is measured once per image and band.

Ground control file (coordinates in the CRS the job gives for the file, see
graphs.jobs.inputs for the CRSs accepted and the axis order; z is an ellipsoidal height):

    point_id,x,y,z,sigma_e,sigma_n,sigma_u,role[,chip]

Sigmas are metres in the local east, north, up directions; role is GCP or checkpoint
(case-insensitive). The optional column chip names the point's reference chip: a
georeferenced orthoimage GeoTIFF (scenarios.ortho) whose centre is the point, its path
relative to the CSV file's folder (empty: no chip); ``pbcal match`` measures it in the images
(graphs.jobs.matching). A chip file that does not exist is an error of the row.
A GCP needs finite positive sigmas; a checkpoint's may be empty. Sigmas must lie within physical sanity bounds (SIGMA_PX_RANGE, SIGMA_GROUND_RANGE): a
sigma of 1e-300 px or 1e308 m is a typo, not a measurement, and would break the numerics.

Files are UTF-8 text; a UTF-8 byte-order mark (as spreadsheet programs write it) is
accepted. Reading is linear in the number of rows and keeps only the columns (numpy
arrays, shared ids), so millions of rows read in seconds (bench/read_observations.py).
Every error is a FileError naming the file and the line (1-based, the header is line 1).
A header that names a column twice is refused (checked_header, used by every reader of CSV
input): which of the two holds the values would be a guess.
"""

import contextlib
import csv
import gc
import io
import itertools
import math
import os
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import SupportsIndex

import numpy as np

from .atomic import atomic_write_text
from .inputs import open_input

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

    def __getitem__(self, k: SupportsIndex) -> tuple[str, int]:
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
    band: list = None         # band name of every row ("" = reference band), None without the column


@dataclass
class GroundRows:
    """Ground points read from a file (coordinates still in the file's CRS)."""

    ids: list
    xyz: np.ndarray            # (n, 3)
    sigma: np.ndarray          # (n, 3) E, N, U [m]; NaN where not given
    roles: list                # "gcp" or "checkpoint"
    origin: Origins
    chips: dict = None         # point id -> path of its reference chip (the chip column; {} without one)


def _open(path):
    """The file opened as UTF-8 text (BOM accepted); a binary file is refused by name."""
    try:
        with open_input(path, "rb") as f:
            head = f.read(8192)
        if b"\0" in head:
            raise FileError(path, None, "is a binary file, not CSV text")
        return open_input(path, "r", newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise FileError(path, None, "file not found") from None
    except IsADirectoryError:
        raise FileError(path, None, "is a folder, not a CSV file") from None
    except OSError as exc:
        raise FileError(path, None, f"cannot be read ({exc.strerror or exc})") from None


class _NotContiguous(Exception):
    """A quoted field spans lines: the row -> line map needs the row-by-row read."""


@contextlib.contextmanager
def paused_gc():
    """The cyclic garbage collector paused: building millions of row objects otherwise
    triggers full collections over them again and again (quadratic time)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _table(path, columns, kinds):
    """The data rows of a CSV by column: {name: list of stripped strings (kind "text") or numpy
    array (kinds "float", "float?" (empty -> NaN), "int")}, and the line of every row.
    Checks the header (extra columns are ignored) and the number of fields of every row;
    blank rows are skipped. Rows are read and converted CHUNK at a time."""
    with paused_gc():
        fast = _plain_table(path, columns, kinds)
        if fast is not None:
            return fast
        try:
            return _read_table(path, columns, kinds, fast=True)
        except _NotContiguous:
            return _read_table(path, columns, kinds, fast=False)


def _plain_table(path, columns, kinds):
    """_table of a plain file by numpy's C parser (np.loadtxt), or None: plain means ASCII
    text without quote characters, one row per line, no blank line, exactly the header's number of fields on
    every line, and every value valid. Any other file (or defect) goes the row-by-row way,
    which names the defect and its line."""
    with _open(path) as f:
        try:
            header = [h.strip().lower() for h in next(csv.reader([f.readline()]))]
        except (StopIteration, UnicodeDecodeError, csv.Error):
            return None
    if any(c not in header for c in columns) or len(header) < 2 or len(set(header)) != len(header):
        return None
    nh, newlines, commas, last = len(header), 0, 0, b"\n"
    with open_input(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 24), b""):
            if b'"' in block or not block.isascii():    # (numpy 2.4 crashes on some non-ASCII integers)
                return None
            newlines += block.count(b"\n")
            commas += block.count(b",")
            last = block[-1:]
    n = newlines - 1 + (last != b"\n")            # data lines
    if n < 1 or commas != (nh - 1) * (n + 1):
        return None
    text_cols = [n_ for n_, k in kinds.items() if k == "text"]
    num_cols = [n_ for n_, k in kinds.items() if k != "text"]
    use = [header.index(c) for c in text_cols]
    if nh - 1 not in use:
        use.append(nh - 1)                          # every line has all the fields
    opts = dict(delimiter=",", skiprows=1, comments=None, ndmin=1, encoding="utf-8-sig")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            texts = np.loadtxt(path, usecols=use, dtype=str, ndmin=2, **{k: v for k, v in opts.items() if k != "ndmin"})
            nums = np.loadtxt(path, usecols=[header.index(c) for c in num_cols],
                              dtype=[(c, np.int64 if kinds[c] == "int" else float) for c in num_cols], **opts)
    except (ValueError, UnicodeDecodeError, OverflowError):
        return None
    if len(texts) != n or len(nums) != n:
        return None                                  # blank lines
    out = {c: list(map(str.strip, texts[:, j].tolist())) for j, c in enumerate(text_cols)}
    for c in num_cols:
        a = np.ascontiguousarray(nums[c])
        if kinds[c] != "int" and not np.all(np.isfinite(a)):
            return None
        out[c] = a
    return out, np.arange(2, n + 2, dtype=np.int64)


def _read_table(path, columns, kinds, fast):
    parts, lines = {n: [] for n in kinds}, []
    with _open(path) as f:
        reader = csv.reader(f)
        try:
            try:
                header = checked_header(path, [h.strip().lower() for h in next(reader)])
            except StopIteration:
                raise FileError(path, None, f"empty file; expected a header {','.join(columns)}") from None
            missing = [c for c in columns if c not in header]
            if missing:
                raise FileError(path, 1, f"header lacks column(s) {', '.join(missing)}; expected {','.join(columns)}")
            idx = {n: header.index(n) for n in kinds}
            while True:
                start = reader.line_num
                if fast:
                    rows = list(itertools.islice(reader, CHUNK))
                    if reader.line_num != start + len(rows):
                        raise _NotContiguous
                    ln = np.arange(start + 1, start + 1 + len(rows))
                else:
                    rows, ln, prev = [], [], reader.line_num
                    for row in reader:
                        rows.append(row)
                        ln.append(prev + 1)                  # the line the row starts on
                        prev = reader.line_num
                        if len(rows) >= CHUNK:
                            break
                    ln = np.asarray(ln, dtype=np.int64)
                if not rows:
                    break
                rows, ln = _checked_rows(path, rows, ln, len(header))
                if rows:
                    _convert(path, rows, ln, idx, kinds, parts)
                    lines.append(ln)
        except UnicodeDecodeError as exc:
            raise FileError(path, None, f"is not UTF-8 text ({exc.reason}); save it as UTF-8 CSV") from None
        except csv.Error as exc:
            raise FileError(path, reader.line_num, f"not valid CSV ({exc})") from None
    if not lines:
        raise FileError(path, None, "no data rows")
    out = {n: ([v for part in parts[n] for v in part] if k == "text" else np.concatenate(parts[n]))
           for n, k in kinds.items()}
    return out, np.concatenate(lines)


def checked_header(path: "str | os.PathLike[str]", header: Sequence[str]) -> list[str]:
    """The column names of the header of the CSV file `path`, refused (FileError naming the
    file and the column) when a name is given twice: which column holds the values would be
    a guess. Every reader of pbcal's CSV input checks its header here."""
    seen: dict[str, int] = {}
    for k, name in enumerate(header, start=1):
        first = seen.setdefault(name, k)
        if first != k and name.strip():
            raise FileError(path, 1, f"the header names column {name!r} twice (fields {first} and {k}); "
                            f"rename or remove one")
    return list(header)


def _checked_rows(path, rows, ln, nh):
    """Rows without blank ones; a row with the wrong number of fields is an error."""
    odd = [k for k, r in enumerate(rows) if len(r) != nh or not r[0].strip()]
    if not odd:
        return rows, ln
    drop = set()
    for k in odd:
        r = rows[k]
        if not r or all(not c.strip() for c in r):
            drop.add(k)                         # blank line (e.g. a spreadsheet's trailing line)
        elif len(r) != nh:
            raise FileError(path, int(ln[k]), f"{len(r)} fields, the header has {nh}")
    if not drop:
        return rows, ln
    keep = [k for k in range(len(rows)) if k not in drop]
    return [rows[k] for k in keep], ln[keep]


def _convert(path, rows, ln, idx, kinds, parts):
    cols = list(zip(*rows))
    for n, kind in kinds.items():
        texts = cols[idx[n]]
        if kind == "text":
            parts[n].append(list(map(str.strip, texts)))
        else:
            parts[n].append(_column(path, ln, texts, n, integer=(kind == "int"), required=(kind != "float?")))


def _number(path, line, name, text, integer=False, required=True):
    if text == "":
        if required:
            raise FileError(path, line, f"column {name!r} is empty")
        return math.nan
    try:
        v = int(text) if integer else float(text)
    except ValueError:
        raise FileError(path, line, f"column {name!r}: {text!r} is not {'an integer' if integer else 'a number'}") from None
    if integer and not -2 ** 31 <= v < 2 ** 31:
        raise FileError(path, line, f"column {name!r}: {text} is out of range")
    if not math.isfinite(v):
        raise FileError(path, line, f"column {name!r} is {text} (NaN or infinite)")
    return v


def _column(path, lines, texts, name, integer=False, required=True):
    """A numeric column (vectorised; the row-by-row parse only finds the first defect)."""
    try:
        a = np.asarray(texts, dtype=str).astype(np.int64 if integer else float)
    except (ValueError, OverflowError):
        a = np.array([_number(path, int(n), name, t.strip(), integer, required) for n, t in zip(lines, texts)],
                     dtype=np.int64 if integer else float)
    if not integer:
        bad = ~np.isfinite(a)
        if not required and bad.any():
            bad &= np.array([t.strip() != "" for t in texts], dtype=bool)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FileError(path, int(lines[k]), f"column {name!r} is {texts[k].strip()} (NaN or infinite)")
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


def _printable(path, lines, ids, name):
    """Ids are printable text: a line break, tab or other control character in an id is a
    damaged file (and would break every message and output that names the id)."""
    if not "".join(ids).isprintable():
        k = next(k for k, p in enumerate(ids) if not p.isprintable())
        raise FileError(path, int(lines[k]), f"column {name!r}: {ids[k]!r} contains a line break or another "
                        f"control character")


def _shared(texts):
    """The strings with equal values shared (an image id is stored once, not once per row)."""
    table = {}
    return list(map(table.setdefault, texts, texts))


def read_observations(path, pixel_origin=0):
    """Observations of one file (see module docstring); C, L converted to pbcal's convention."""
    if pixel_origin not in (0, 1):
        raise ValueError(f"pixel_origin must be 0 or 1, got {pixel_origin!r}")
    kinds = {"point_id": "text", "image_id": "text", "sigma_px": "float", "ccd": "int", "column": "float",
             "line": "float"}
    columns = OBSERVATION_COLUMNS
    if "band" in _header(path):
        columns, kinds = columns + ("band",), {**kinds, "band": "text"}
    t, lines = _table(path, columns, kinds)
    with paused_gc():
        pid, img = t["point_id"], _shared(t["image_id"])
        band = _shared(t["band"]) if "band" in t else None
        if band is not None:
            _printable(path, lines, band, "band")
        for ids, name in ((pid, "point_id"), (img, "image_id")):
            if "" in ids:
                raise FileError(path, int(lines[ids.index("")]), "point_id and image_id must not be empty")
            _printable(path, lines, ids, name)
        sig = t["sigma_px"]
        _bounds(path, lines, "sigma_px", sig, *SIGMA_PX_RANGE, "px")
        one_image = len(set(img)) == 1 and band is None
        ccd = t["ccd"].astype(int).tolist()      # a point may be measured on two CCDs (staggered overlaps)
        if len(set(zip(pid, ccd)) if one_image else set(zip(pid, img, band or img, ccd))) != len(pid):
            seen = {}
            for r, key in enumerate(zip(pid, img, band or img, ccd)):
                first = seen.setdefault(key, r)
                if first != r:
                    in_band = f" band {band[r] or '(reference)'}" if band is not None else ""
                    raise FileError(path, int(lines[r]), f"point {pid[r]} measured twice in image {img[r]}{in_band} "
                                    f"(also line {int(lines[first])})")
    return ObservationRows(pid, img, t["ccd"].astype(int), t["column"] - pixel_origin, t["line"] - pixel_origin,
                           sig, Origins(path, lines), band)


def _header(path):
    """The lower-case column names of a CSV's header ([] when it cannot be read: _table then
    names the defect)."""
    try:
        with _open(path) as f:
            return [h.strip().lower() for h in next(csv.reader([f.readline()]))]
    except (StopIteration, UnicodeDecodeError, csv.Error):
        return []


def read_ground(path):
    """Ground points of one file (see module docstring)."""
    kinds = {"point_id": "text", "role": "text", **{k: "float" for k in ("x", "y", "z")},
             **{k: "float?" for k in ("sigma_e", "sigma_n", "sigma_u")}}
    columns = GROUND_COLUMNS
    if "chip" in _header(path):
        columns, kinds = columns + ("chip",), {**kinds, "chip": "text"}
    t, lines = _table(path, columns, kinds)
    ids = t["point_id"]
    with paused_gc():
        if "" in ids:
            raise FileError(path, int(lines[ids.index("")]), "point_id must not be empty")
        _printable(path, lines, ids, "point_id")
        if len(set(ids)) != len(ids):
            seen = {}
            for k, p in enumerate(ids):
                first = seen.setdefault(p, k)
                if first != k:
                    raise FileError(path, int(lines[k]), f"duplicate point id {p} (first on line {int(lines[first])})")
        roles = _shared(list(map(str.lower, t["role"])))
    bad = [k for k, r in enumerate(roles) if r not in ROLES] if set(roles) - set(ROLES) else []
    if bad:
        raise FileError(path, int(lines[bad[0]]), f"column 'role': {t['role'][bad[0]]!r} is not GCP or checkpoint")
    gcp = np.asarray(roles) == "gcp"
    xyz = np.stack([t[k] for k in ("x", "y", "z")], -1)
    sig = np.stack([t[k] for k in ("sigma_e", "sigma_n", "sigma_u")], -1)
    empty = gcp[:, None] & np.isnan(sig)
    if empty.any():
        i, j = np.argwhere(empty)[0]
        raise FileError(path, int(lines[i]), f"column {('sigma_e', 'sigma_n', 'sigma_u')[j]!r} is empty")
    notpos = gcp & ~np.all(sig > 0, axis=1)
    if notpos.any():
        i = int(np.flatnonzero(notpos)[0])
        raise FileError(path, int(lines[i]), f"GCP {ids[i]} needs positive sigmas (sigma_e, sigma_n, sigma_u), "
                        f"got {', '.join(f'{v:g}' for v in sig[i])}")
    for j, k in enumerate(("sigma_e", "sigma_n", "sigma_u")):
        _bounds(path, lines, k, sig[:, j], *SIGMA_GROUND_RANGE, "m")
    return GroundRows(ids, xyz, sig, roles, Origins(path, lines), _chips(path, lines, ids, t.get("chip")))


def _chips(path, lines, ids, names):
    """{point id: chip path} of the chip column (relative paths from the CSV's folder);
    FileError naming the row of a chip file that does not exist."""
    if names is None:
        return {}
    base = os.path.dirname(os.path.abspath(path))
    out = {}
    for k, name in enumerate(names):
        if name:
            chip = os.path.join(base, os.path.expanduser(name))
            if not os.path.isfile(chip):
                raise FileError(path, int(lines[k]), f"point {ids[k]}: chip file {chip} not found")
            out[ids[k]] = chip
    return out


def csv_text(rows: Iterable[Mapping[str, object]], columns: Sequence[str]) -> str:
    """The text of a CSV file pbcal writes: the header `columns`, then one line per row of
    `rows` (mappings; a missing key or None is an empty field, keys outside `columns` are
    left out), lines ended by "\\n". The one float rule of pbcal's CSV files: a float is
    written as repr(float(v)), the shortest decimal that reads back as the same double."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    w.writerows([_field(r.get(c)) for c in columns] for r in rows)
    return buf.getvalue()


def _field(v):
    return repr(float(v)) if isinstance(v, (float, np.floating)) else v


def write_observations(path, point_ids, image_ids, ccd, C, L, sigma_px, band=None):
    """Write an observation file in pbcal's pixel convention (atomically); `band`: band
    names of the rows (the optional band column)."""
    columns = OBSERVATION_COLUMNS + (("band",) if band is not None else ())
    rows = zip(point_ids, image_ids, map(int, ccd), C, L, sigma_px, *([band] if band is not None else []))
    atomic_write_text(path, csv_text([dict(zip(columns, r)) for r in rows], columns))


def write_ground(path, ids, xyz, sigma, roles, chips=None):
    """Write a ground control file (atomically; coordinates as given, in the CRS the job
    states; a non-finite sigma is an empty field); `chips`: {point id: chip path, relative to
    the file's folder} gives the chip column."""
    rows = [dict(zip(GROUND_COLUMNS, (p, *x, *(v if np.isfinite(v) else None for v in s), role)), chip=(chips or {}).get(p))
            for p, x, s, role in zip(ids, xyz, sigma, roles)]
    atomic_write_text(path, csv_text(rows, GROUND_COLUMNS + (("chip",) if chips else ())))
