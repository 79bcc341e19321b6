"""CSV files of a job: image observations and ground control (readers and writers).

Pixel convention (pbcal's, factors.focal_plane): column C and line L are 0-based and
continuous with integer values at pixel *centres*; (0, 0) is the centre of the first pixel
of the first line. A file written with 1-based pixel centres (column 1 = first pixel) is
read with ``pixel_origin=1`` (1 is subtracted from C and L); ``pixel_origin=0`` is pbcal's.

Observation file (one row per measurement; a header line, comma separated):

    point_id,image_id,ccd,column,line,sigma_px

Ground control file (coordinates in the CRS the job gives for the file: an EPSG code or a
PROJ string; projected and geographic CRSs take z as ellipsoidal height; geographic CRSs
take x = longitude, y = latitude in degrees):

    point_id,x,y,z,sigma_e,sigma_n,sigma_u,role

Sigmas are metres in the local east, north, up directions; role is GCP or checkpoint
(case-insensitive). A GCP needs finite positive sigmas; a checkpoint's may be empty.

Every error is a FileError naming the file and the line (1-based, the header is line 1).
"""

import csv
import io
import math
from dataclasses import dataclass

import numpy as np

OBSERVATION_COLUMNS = ("point_id", "image_id", "ccd", "column", "line", "sigma_px")
GROUND_COLUMNS = ("point_id", "x", "y", "z", "sigma_e", "sigma_n", "sigma_u", "role")
ROLES = ("gcp", "checkpoint")


class FileError(ValueError):
    """A defect in an input file: `path`, `line` (or None) and what is wrong."""

    def __init__(self, path, line, message):
        self.path, self.line = str(path), line
        where = f"{self.path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {message}")


@dataclass
class ObservationRows:
    """Observations read from files: parallel lists/arrays, plus where each row came from."""

    point_ids: list
    image_ids: list
    ccd: np.ndarray
    C: np.ndarray
    L: np.ndarray
    sigma_px: np.ndarray
    origin: list              # (path, line) of every row


@dataclass
class GroundRows:
    """Ground points read from a file (coordinates still in the file's CRS)."""

    ids: list
    xyz: np.ndarray            # (n, 3)
    sigma: np.ndarray          # (n, 3) E, N, U [m]; NaN where not given
    roles: list                # "gcp" or "checkpoint"
    origin: list


def _rows(path, columns):
    """(line number, dict) of the data rows; checks the header."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise FileError(path, None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileError(path, None, f"cannot be read ({exc})") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip().lower() for h in next(reader)]
    except StopIteration:
        raise FileError(path, None, f"empty file; expected a header {','.join(columns)}") from None
    missing = [c for c in columns if c not in header]
    if missing:
        raise FileError(path, 1, f"header lacks column(s) {', '.join(missing)}; expected {','.join(columns)}")
    out = []
    for row in reader:
        line = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise FileError(path, line, f"{len(row)} fields, the header has {len(header)}")
        out.append((line, {h: c.strip() for h, c in zip(header, row)}))
    if not out:
        raise FileError(path, None, "no data rows")
    return out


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


def read_observations(path, pixel_origin=0):
    """Observations of one file (see module docstring); C, L converted to pbcal's convention."""
    if pixel_origin not in (0, 1):
        raise ValueError(f"pixel_origin must be 0 or 1, got {pixel_origin!r}")
    pid, img, ccd, C, L, sig, origin = [], [], [], [], [], [], []
    seen = {}
    for line, r in _rows(path, OBSERVATION_COLUMNS):
        if not r["point_id"] or not r["image_id"]:
            raise FileError(path, line, "point_id and image_id must not be empty")
        key = (r["point_id"], r["image_id"])
        if key in seen:
            raise FileError(path, line, f"point {key[0]} measured twice in image {key[1]} (also line {seen[key]})")
        seen[key] = line
        s = _number(path, line, "sigma_px", r["sigma_px"])
        if s <= 0:
            raise FileError(path, line, f"column 'sigma_px' must be positive, got {s:g}")
        pid.append(r["point_id"])
        img.append(r["image_id"])
        ccd.append(_number(path, line, "ccd", r["ccd"], integer=True))
        C.append(_number(path, line, "column", r["column"]) - pixel_origin)
        L.append(_number(path, line, "line", r["line"]) - pixel_origin)
        sig.append(s)
        origin.append((str(path), line))
    return ObservationRows(pid, img, np.array(ccd, dtype=int), np.array(C), np.array(L), np.array(sig), origin)


def read_ground(path):
    """Ground points of one file (see module docstring)."""
    ids, xyz, sig, roles, origin = [], [], [], [], []
    seen = {}
    for line, r in _rows(path, GROUND_COLUMNS):
        p = r["point_id"]
        if not p:
            raise FileError(path, line, "point_id must not be empty")
        if p in seen:
            raise FileError(path, line, f"duplicate point id {p} (first on line {seen[p]})")
        seen[p] = line
        role = r["role"].lower()
        if role not in ROLES:
            raise FileError(path, line, f"column 'role': {r['role']!r} is not GCP or checkpoint")
        xyz.append([_number(path, line, k, r[k]) for k in ("x", "y", "z")])
        s = [_number(path, line, k, r[k], required=(role == "gcp")) for k in ("sigma_e", "sigma_n", "sigma_u")]
        if role == "gcp" and not all(v > 0 for v in s):
            raise FileError(path, line, f"GCP {p} needs positive sigmas (sigma_e, sigma_n, sigma_u), got "
                            f"{', '.join(f'{v:g}' for v in s)}")
        ids.append(p)
        sig.append(s)
        roles.append(role)
        origin.append((str(path), line))
    return GroundRows(ids, np.array(xyz, dtype=float), np.array(sig, dtype=float), roles, origin)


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
