"""The input files of a job: observation and ground-control CSVs read, checked against the
job and the sensor, and turned into per-image measurements and ECEF ground points.

Used by graphs.jobs.load_job. Every step is linear in the number of rows (vectorised
checks, dictionaries; no per-row scans of lists), so that a job with millions of
observations is read and validated in seconds (bench/read_observations.py).

CRS of a ground-control file (``crs``: an EPSG code or a PROJ string):

- geocentric (ECEF, e.g. EPSG:4978, EPSG:4988): x, y, z = X, Y, Z [m];
- projected (e.g. EPSG:31982) or geographic 2D/3D (e.g. EPSG:4326, EPSG:4979): z is the
  *ellipsoidal* height [m];
- axis order (``axis_order``): ``"xy"`` (default) reads x = easting or longitude and y =
  northing or latitude whatever the CRS defines (pyproj's always_xy); ``"crs"`` follows the
  CRS's own axis order, so EPSG:4326 in its official latitude, longitude order is
  ``crs = "EPSG:4326"`` with ``axis_order = "crs"`` (x = latitude, y = longitude);
- compound and vertical CRSs (e.g. EPSG:31982+5720, orthometric heights) are refused:
  their heights need a geoid model to become ellipsoidal, and pbcal does not download PROJ
  grids. Convert the heights to ellipsoidal ones and give the horizontal CRS.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt
from pyproj import CRS
from pyproj.exceptions import CRSError

from pbcal.scenarios.files import (FileError, GroundRows, ObservationRows, Origins, paused_gc, read_ground,
                                   read_observations)
from pbcal.scenarios.geodesy import to_ecef

from .schema import TABLES
from ..builders.orientation import ImageMeasurements

if TYPE_CHECKING:
    from pbcal.factors.focal_plane import Camera

    from .schema import Doc

T = TypeVar("T")

AXIS_ORDERS = ("xy", "crs")
EARTH_RADIUS_M = (6_344_000.0, 6_479_000.0)   # geocentric distance of a point with h in [-12 km, +100 km]
AXIS_HINT = ('pbcal reads x = easting/longitude, y = northing/latitude (axis_order = "xy"); for the CRS\'s own '
             'axis order (e.g. EPSG:4326 as latitude, longitude) set axis_order = "crs"')


@dataclass
class GroundInput:
    """Ground points of all ground-control files, in ECEF."""

    ids: list[str]
    X: np.ndarray                 # (n, 3) ECEF
    sigma: np.ndarray             # (n, 3) E, N, U [m]
    roles: dict[str, str]         # id -> "gcp" | "checkpoint"
    index: dict[str, int]         # id -> row (built when first needed, see row())
    origins: list[tuple[int, Origins]]   # (first row, Origins) per file
    geographic: bool              # some file is in a geographic CRS
    gcp: np.ndarray               # (n,) bool: the point is a GCP
    chips: dict[str, str] = field(default_factory=dict)   # id -> its reference chip file (the chip column)
    crs: str = "EPSG:4978"        # the CRS of the first ground-control file (ECEF when there is none)

    def origin(self, p: str) -> tuple[str, int]:
        """(path, line) of point `p`."""
        return origins_of(self.origins, self.row(p))

    def row(self, p: str) -> int:
        if not self.index:
            self.index.update(zip(self.ids, range(len(self.ids))))
        return self.index[p]


def file_list(doc: Doc, d: Mapping[str, Any], key: str, allowed: Collection[str],
              base: str) -> list[tuple[str, str, dict[str, Any]]]:
    """(where, path, table) of the file tables under `key` (at least one)."""
    items = doc.get(d, key, "", list)
    if not items:
        raise doc.err(key, "needs at least one file")
    out: list[tuple[str, str, dict[str, Any]]] = []
    seen: dict[str, str] = {}
    for i, t in enumerate(items):
        w = f"{key}[{i}]"
        doc.table(t, w, allowed)
        f = os.path.join(base, os.path.expanduser(doc.get(t, "file", w, str)))
        real = os.path.realpath(f)
        if real in seen:
            raise doc.err(f"{w}.file", f"{f} is listed twice (also {seen[real]}): its rows would count twice")
        seen[real] = w
        out.append((w, f, t))
    return out


def read_file(doc: Doc, where: str, reader: Callable[..., T], path: str, *args: object) -> T:
    try:
        return reader(path, *args)
    except FileError as exc:
        if exc.line is None and "not found" in str(exc):
            raise doc.err(f"{where}.file", f"file not found: {path}") from None
        raise


def crs_of(doc: Doc, where: str, text: str) -> CRS:
    """The CRS of a ground-control file (see module docstring); vertical parts are refused."""
    try:
        crs = CRS.from_user_input(text)
    except CRSError as exc:
        raise doc.err(where, f"unknown CRS {text!r} ({str(exc).splitlines()[0]})") from None
    vertical = [s.name for s in crs.sub_crs_list if s.is_vertical] if crs.is_compound else []
    if crs.is_vertical or vertical:
        raise doc.err(where, f"CRS {text!r} has a vertical part ({', '.join(vertical) or crs.name}): its heights "
                      f"are not ellipsoidal, and converting them needs a geoid model (PROJ grid) that pbcal "
                      f"does not download; convert z to ellipsoidal heights and give the horizontal CRS "
                      f"({crs.sub_crs_list[0].to_string() if vertical else 'e.g. EPSG:4979'})")
    if not (crs.is_geocentric or crs.is_projected or crs.is_geographic):
        raise doc.err(where, f"CRS {text!r} is neither geocentric, geographic nor projected")
    return crs


def read_observation_files(doc: Doc, d: Mapping[str, Any], base: str) -> tuple[list[ObservationRows], list[str]]:
    """([ObservationRows] per file, [paths])."""
    obs: list[ObservationRows] = []
    files: list[str] = []
    for w, fpath, t in file_list(doc, d, "observations", TABLES["[[observations]]"], base):
        origin = doc.get(t, "pixel_origin", w, int, required=False, default=0)
        if origin not in (0, 1):
            raise doc.err(f"{w}.pixel_origin", f"must be 0 or 1, got {origin}")
        obs.append(read_file(doc, w, read_observations, fpath, origin))
        files.append(fpath)
    return obs, files


def read_ground_files(doc: Doc, d: Mapping[str, Any], base: str) -> tuple[GroundInput, list[str]]:
    """(GroundInput, [paths]) of every ground-control file; ids unique over all files."""
    ids: list[str] = []
    X: list[np.ndarray] = []
    sig: list[np.ndarray] = []
    gcp: list[np.ndarray] = []
    roles: dict[str, str] = {}
    index: dict[str, int] = {}
    origins: list[tuple[int, Origins]] = []
    files: list[str] = []
    chips: dict[str, str] = {}
    geographic = False
    crs_texts: list[str] = []
    for w, fpath, t in file_list(doc, d, "ground_control", TABLES["[[ground_control]]"], base):
        crs = crs_of(doc, f"{w}.crs", doc.get(t, "crs", w, str))
        crs_texts.append(t["crs"])
        order = doc.get(t, "axis_order", w, str, required=False, default="xy")
        if order not in AXIS_ORDERS:
            raise doc.err(f"{w}.axis_order", f"must be \"xy\" (x = easting/longitude) or \"crs\" (the CRS's own "
                          f"axis order), got {order!r}")
        g: GroundRows = read_file(doc, w, read_ground, fpath)
        files.append(fpath)
        first = len(ids)
        if first:                                   # ids are unique within a file (read_ground)
            with paused_gc():
                if not index:
                    index.update(zip(ids, range(first)))
                if index.keys() & g.ids:
                    k = next(k for k, p in enumerate(g.ids) if p in index)
                    where = origins_of(origins, index[g.ids[k]])
                    raise FileError(*g.origin[k], f"duplicate point id {g.ids[k]} (also {where[0]}, line "
                                    f"{where[1]})")
                index.update(zip(g.ids, range(first, first + len(g.ids))))
        origins.append((first, g.origin))
        x, y, z = g.xyz[:, 0], g.xyz[:, 1], g.xyz[:, 2]
        if order == "crs" and crs.axis_info and crs.axis_info[0].direction.lower() in ("north", "south"):
            x, y = y, x
        geographic |= bool(crs.is_geographic)
        if crs.is_geographic:
            bad = np.flatnonzero(np.abs(y) > 90.0)
            if bad.size:
                k = int(bad[0])
                raise FileError(*g.origin[k], f"point {g.ids[k]}: latitude {y[k]:g} is outside [-90, 90] deg "
                                f"in {t['crs']}; {AXIS_HINT}")
        try:
            P = to_ecef(crs, x, y, z)
        except Exception as exc:                       # pyproj raises several types
            raise doc.err(f"{w}.crs", f"cannot transform the coordinates to ECEF: {exc}") from None
        bad = np.flatnonzero(~np.all(np.isfinite(P), axis=1))
        if bad.size:
            raise FileError(*g.origin[int(bad[0])], f"coordinates of point {g.ids[int(bad[0])]} are not valid "
                            f"in {t['crs']}")
        with np.errstate(all="ignore"):
            r = np.sqrt(np.sum(P ** 2, axis=1))
        off = np.flatnonzero((r < EARTH_RADIUS_M[0]) | (r > EARTH_RADIUS_M[1]))
        if off.size:
            k = int(off[0])
            raise FileError(*g.origin[k], f"point {g.ids[k]} lies {r[k] / 1e3:.6g} km from the Earth's centre, not "
                            f"on the Earth's surface ({EARTH_RADIUS_M[0] / 1e3:g} .. {EARTH_RADIUS_M[1] / 1e3:g} km; "
                            f"ellipsoidal heights -12 .. +100 km); check z and the CRS {t['crs']}")
        ids += g.ids
        X.append(P)
        sig.append(g.sigma)
        gcp.append(np.asarray(g.roles) == "gcp")
        chips.update(g.chips)
        with paused_gc():
            roles.update(zip(g.ids, g.roles))
    return GroundInput(ids, np.concatenate(X), np.concatenate(sig), roles, index, origins, geographic,
                       np.concatenate(gcp), chips, crs_texts[0]), files


def origins_of(origins: Sequence[tuple[int, Origins]], i: int) -> tuple[str, int]:
    first, org = max((o for o in origins if o[0] <= i), key=lambda o: o[0])
    return org[i - first]


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def measurements_per_image(doc: Doc, obs: Sequence[ObservationRows], ids: Sequence[str], cameras: Mapping[str, Camera],
                           sensors: Mapping[str, str],
                           roles: Mapping[str, str] | None = None) -> dict[str, ImageMeasurements]:
    """{image id: ImageMeasurements} of the observation files, every row checked against the
    job's images and the camera of its image (`cameras`, `sensors`: image id -> Camera,
    sensor name); with `roles` (orientation) every measured point must have ground
    coordinates."""
    with paused_gc():
        return _measurements(doc, obs, ids, cameras, sensors, roles)


def _measurements(doc: Doc, obs: Sequence[ObservationRows], ids: Sequence[str], cameras: Mapping[str, Camera],
                  sensors: Mapping[str, str], roles: Mapping[str, str] | None) -> dict[str, ImageMeasurements]:
    code = {iid: i for i, iid in enumerate(ids)}
    groups: dict[int, tuple[Camera, str, list[int]]] = {}                                  # id(camera) -> (camera, sensor, image codes)
    for iid in ids:
        cam = cameras[iid]
        groups.setdefault(id(cam), (cam, sensors[iid], []))[2].append(code[iid])
    parts = []
    for rows in obs:
        names = set(rows.image_ids)
        if len(names) == 1 and names <= code.keys():
            img = np.full(len(rows.image_ids), code[rows.image_ids[0]], dtype=np.int64)
        else:
            img = np.array(list(map(lambda i: code.get(i, -1), rows.image_ids)), dtype=np.int64)
        if np.any(img < 0):
            bad = _first(img < 0)
            raise FileError(*rows.origin[bad], f"unknown image id {rows.image_ids[bad]!r}; the job's images: "
                            f"{', '.join(ids)}")
        band = np.zeros(len(rows.point_ids), dtype=int)
        for camera, sensor, codes in groups.values():
            mask = np.isin(img, codes)
            band[mask] = _band_of_rows(rows, mask, camera, sensor)
            for b in np.unique(band[mask]):
                _check_rows(rows, mask & (band == b), camera.band_camera(b), sensor)
        if roles is not None and not set(rows.point_ids) <= roles.keys():
            missing = next((k for k, p in enumerate(rows.point_ids) if p not in roles), None)
            if missing is not None:
                raise FileError(*rows.origin[missing], f"point {rows.point_ids[missing]} is not in any ground control file "
                                f"(a single image cannot determine a point without coordinates)")
        parts.append((rows, img, band))
    measurements: dict[str, ImageMeasurements] = {}
    for i, iid in enumerate(ids):
        sel = [(rows, np.flatnonzero(img == i), band) for rows, img, band in parts]
        if not any(len(k) for _, k, _ in sel):
            raise doc.err("observations", f"image {iid!r} has no observation")
        pid: list[str] = []
        for rows, k, _ in sel:
            pid.extend(rows.point_ids if len(k) == len(rows.point_ids) else map(rows.point_ids.__getitem__, k.tolist()))
        image_band = None
        if any(rows.band is not None for rows, _, _ in sel):      # a band column in some file
            image_band = np.concatenate([b[k] for _, k, b in sel])
        ccd, C, L, sigma_px = (np.concatenate([getattr(r, a)[k] for r, k, _ in sel])
                               for a in ("ccd", "C", "L", "sigma_px"))
        measurements[iid] = ImageMeasurements(pid, ccd, C, L, sigma_px, image_band)
    return measurements


def _band_of_rows(rows: ObservationRows, mask: np.ndarray, camera: Camera, sensor: str) -> np.ndarray:
    """Band indices of the rows `mask` of an observation file (0 without a band column or
    for an empty value); FileError naming the row of an unknown band."""
    if rows.band is None or not np.any(mask):
        return np.zeros(int(np.sum(mask)), dtype=int)
    names = [rows.band[k] for k in np.flatnonzero(mask)]
    index = {n: i for i, n in enumerate(camera.band_names)} if camera.bands else {}
    index[""] = 0
    bad = next((k for k, n in zip(np.flatnonzero(mask), names) if n not in index), None)
    if bad is not None:
        known = ", ".join(camera.band_names) if camera.bands else "none (a single-band camera: leave band empty)"
        raise FileError(*rows.origin[bad], f"unknown band {rows.band[bad]!r}; sensor {sensor} has bands {known}")
    return np.array([index[n] for n in names], dtype=int)


def _check_rows(rows: ObservationRows, mask: np.ndarray, camera: Camera, sensor: str) -> None:
    """The rows `mask` of an observation file lie in `camera`'s image, on the CCD they name."""
    if not np.any(mask):
        return
    layout, ncol, nlin = camera.layout, camera.layout.n_image_columns, camera.n_lines
    c, C, L = rows.ccd, rows.C, rows.L
    bad_ccd = (c < 0) | (c >= layout.n_ccd)
    out = ~((C >= -0.5) & (C <= ncol - 0.5) & (L >= -0.5) & (L <= nlin - 0.5))
    on = layout.ccd_of_column(C)
    wrong = (on != c) & ~layout.on_detectors(np.clip(c, 0, layout.n_ccd - 1).astype(int), C)   # overlap detectors allowed
    bad = mask & (bad_ccd | out | wrong)
    if np.any(bad):
        k = _first(bad)
        where = rows.origin[k]
        if bad_ccd[k]:
            raise FileError(*where, f"unknown CCD {c[k]}; sensor {sensor} has CCDs 0..{layout.n_ccd - 1}")
        if out[k]:
            raise FileError(*where, f"column {C[k]:.7g}, line {L[k]:.7g} lie outside the image "
                            f"({ncol} columns x {nlin} lines, 0-based pixel centres)")
        raise FileError(*where, f"CCD {c[k]} given but column {C[k]:.2f} lies on CCD {on[k]}")


def check_ground_near(doc: Doc, where: str, ground: GroundInput, position: npt.ArrayLike) -> None:
    """Orientation: every GCP must see the satellite (position_m, ECEF) above its horizon, or
    it cannot be in the image. A GCP beyond the horizon is nearly always swapped axes or a
    wrong CRS; say so, rather than later 'outside the scene'."""
    gcp = np.flatnonzero(ground.gcp)
    if not gcp.size:
        return
    P = ground.X[gcp]
    up = P / np.linalg.norm(P, axis=1, keepdims=True)
    elevation = np.einsum("ij,ij->i", np.asarray(position, dtype=float) - P, up)
    below = np.flatnonzero(elevation <= 0)
    if below.size:
        k = int(gcp[below[0]])
        path, line = origins_of(ground.origins, k)
        hint = f"; {AXIS_HINT}" if ground.geographic else "; check the coordinates and the CRS of the file"
        raise FileError(path, line, f"GCP {ground.ids[k]} lies beyond the horizon of the satellite at "
                        f"{where}.position_m ({below.size} of {gcp.size} GCPs do), so no image can show it{hint}")
