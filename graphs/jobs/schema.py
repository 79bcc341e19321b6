"""The job-file schema: typed access to the document with key paths for the messages,
sensors, parameter specs, camera blocks and solver options (graphs.jobs documents the
whole schema). Every check raises a JobError naming the file, the key and the problem.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import tomllib
from collections.abc import Collection, Mapping
from dataclasses import replace
from typing import Any, NoReturn

import gtsam
import numpy as np

from pbcal.factors.band_alignment import band_block
from pbcal.factors.focal_plane import Band, Camera, CCDLayout
from pbcal.factors.interior import ccd_blocks, interior_block
from pbcal.factors.mounting import mounting_block
from pbcal.factors.parameters import MODES, WEIGHTED, ParameterBlock
from pbcal.scenarios.triplet import triplet_camera

from ..adjustment.sanity import SENSOR_BOUNDS, SENSOR_RANGES, SIGMA_BOUNDS, VALUE_BOUND
from ..adjustment.optimizer import LMParams
from ..adjustment.robust import KERNELS, kernel

KINDS = ("orientation", "calibration", "strip")
BUILTIN_SENSORS = ("prism-nadir", "prism-backward", "prism-forward")   # ALOS PRISM, its three views
# sanity bounds of an ephemeris state: beyond them a number is a typo
ORBIT_RADIUS_M = (6.4e6, 5.0e7)         # geocentric distance of the satellite
SPEED_M_S = (1.0e3, 1.2e4)
SOLVER_KEYS = {"max_iterations": int, "relative_tol": float, "absolute_tol": float, "lambda_initial": float}
SOLVER_BOUNDS = {"max_iterations": 100_000, "relative_tol": 1.0, "absolute_tol": 1e6, "lambda_initial": 1e8}
ROBUST_C = (0.5, 20.0)                  # tuning constants [sigmas] that keep a kernel meaningful
MAX_JOB_BYTES = 16_000_000
BAND_DELAY_S, BAND_OFFSET_M = 60.0, 0.5     # sanity bounds of a band's line delay and focal-plane offsets


# Every table of a job file and its keys: the schema, documented key by key (type, unit,
# default) in docs/job-file.md; tests/test_docs.py fails when the two differ. "ccd<i>"
# stands for ccd0, ccd1, ... (one table per CCD of the sensor).
CAMERA_KEYS = {"interior", "ccd", "ccd<i>", "mounting", "band", "band_<name>"}
TABLES = {
    "top level": {"kind", "name", "sensor", "cameras", "arcs", "observations", "ground_control", "images", "camera",
                  "solver", "output", "history", "priors", "dem", "matching"},
    "[sensor]": {"builtin", "name", "focal_length_m", "pixel_size_m", "line_period_s", "lines", "view_tilt_deg",
                 "mosaic", "bands", "reference_band"},
    "[[sensor.bands]]": {"name", "pixel_size_m", "line_period_s", "line_delay_s", "along_track_offset_m",
                         "across_track_offset_m", "mosaic"},
    "[sensor.mosaic]": {"ccds", "detectors", "overlap", "image_columns", "dummy", "stagger_px"},
    "[camera]": CAMERA_KEYS,
    "[[cameras]]": {"name", "sensor"} | CAMERA_KEYS,
    "[[arcs]]": {"name", "epoch_state", "span_s", "j2", "parameters"},
    "[[images]]": {"id", "camera", "platform", "metadata", "parameters", "product", "corrections", "arc",
                   "t_first_s", "jitter", "rpc", "bias", "image"},
    "[images.metadata]": {"position_m", "velocity_m_s", "rotation"},
    "[images.corrections]": {"attitude", "time_offset", "focal_plane", "tau_ref_s"},
    "[images.bias]": {"model", "a0", "a1", "a2", "b0", "b1", "b2"},
    "[images.camera]": CAMERA_KEYS - {"mounting", "band", "band_<name>"},
    "[images.jitter]": {"knot_spacing_s", "psd_rad2_per_hz", "corner_hz", "axes"},
    "[[observations]]": {"file", "pixel_origin"},
    "[[ground_control]]": {"file", "crs", "axis_order"},
    "[solver]": set(SOLVER_KEYS) | {"robust", "snooping", "gauss_newton_first"},
    "[solver.robust]": {"kernel", "c"},
    "[output]": {"folder", "correlation_threshold"},
    "[history]": {"database", "record"},
    "[dem]": {"file", "geoid", "sigma_m"},
    "[matching]": {"max_features", "ratio", "window_px", "refine_half_px", "min_matches", "outlier_threshold",
                   "chip_half_px", "chip_search_px"},
    "[priors]": {"from_history", "database", "parameters"},
    "parameter spec": {"mode", "value", "sigma"},
}

# The keys whose values name a file or folder (relative to the job file's folder, `~`
# expanded): every file a job reads or writes besides the job file itself, in one place, so
# that graphs.service.archive.check_job_paths can hold a submitted job to its own folder.
# Table names as in TABLES.
PATH_KEYS: dict[str, tuple[str, ...]] = {
    "[[observations]]": ("file",), "[[ground_control]]": ("file",), "[[images]]": ("product", "rpc", "image"),
    "[dem]": ("file", "geoid"), "[output]": ("folder",), "[history]": ("database",), "[priors]": ("database",)}


class JobError(ValueError):
    """A defect in a job: the file, the key (or line) and what is wrong."""

    def __init__(self, path: str | os.PathLike[str], where: str | None, message: str) -> None:
        self.path, self.where = str(path), where
        super().__init__(f"{self.path}: {where + ': ' if where else ''}{message}")


class Doc:
    """Typed access to the job document with key paths for the messages."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = path

    def err(self, where: str | None, message: str) -> JobError:
        return JobError(self.path, where, message)

    def table(self, d: object, where: str, allowed: Collection[str] | None = None) -> dict[str, Any]:
        if not isinstance(d, dict):
            raise self.err(where, f"must be a table, got {_type(d)}")
        if allowed is not None:
            unknown = sorted(set(d) - set(allowed))
            if unknown:
                raise self.err(where, f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
        return d

    def get(self, d: Mapping[str, Any], key: str, where: str | None, kind: type, required: bool = True,
            default: Any = None) -> Any:
        w = f"{where}.{key}" if where else key
        if key not in d:
            if required:
                raise self.err(w, "missing key")
            return default
        v = d[key]
        if kind is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.err(w, f"must be a number, got {_type(v)}")
            if not math.isfinite(v):
                raise self.err(w, f"must be finite, got {v}")
            return float(v)
        if kind is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.err(w, f"must be an integer, got {_type(v)}")
            return v
        if kind is str:
            if not isinstance(v, str) or not v:
                raise self.err(w, f"must be a non-empty string, got {_type(v)}")
            return v
        if kind is bool:
            if not isinstance(v, bool):
                raise self.err(w, f"must be true or false, got {_type(v)}")
            return v
        if kind is list:
            if not isinstance(v, list):
                raise self.err(w, f"must be an array, got {_type(v)}")
            return v
        if kind is dict:
            return self.table(v, w)
        raise TypeError(kind)

    def vector(self, d: Mapping[str, Any], key: str, where: str, n: int) -> np.ndarray:
        v = self.get(d, key, where, list)
        w = f"{where}.{key}"
        if len(v) != n:
            raise self.err(w, f"must have {n} numbers, got {len(v)}")
        return np.array([self.get({"x": x}, "x", None, float) if _num(x) else _bad(self, f"{w}[{i}]", x)
                         for i, x in enumerate(v)])

    def positive(self, d: Mapping[str, Any], key: str, where: str | None, kind: type = float, required: bool = True,
                 default: Any = None) -> Any:
        v = self.get(d, key, where, kind, required, default)
        if v is not None and v <= 0:
            raise self.err(f"{where}.{key}" if where else key, f"must be positive, got {v}")
        return v


def _num(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _bad(doc: Doc, where: str, x: object) -> NoReturn:
    raise doc.err(where, f"must be a finite number, got {x!r}")


def _type(v: object) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean", int: "an integer",
            float: "a number"}.get(type(v), type(v).__name__) + (f" ({v!r})" if isinstance(v, (str, int, float)) else "")


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ValueError(f"duplicate key(s) {', '.join(dup)}")
    return dict(pairs)


def _long_integer(text: str) -> tuple[str | None, str]:
    """(line, message) of the first integer of a TOML text longer than Python converts
    (sys.get_int_max_str_digits(), 4300 digits by default)."""
    limit = sys.get_int_max_str_digits()
    m = re.search(r"[0-9][0-9_]{%d,}" % limit, text)
    if m is None:
        return None, f"not valid TOML: an integer longer than {limit} digits"
    digits = m.group().replace("_", "")
    return (f"line {text.count(chr(10), 0, m.start()) + 1}",
            f"an integer of {len(digits)} digits; pbcal reads integers of at most {limit} digits")
TOO_DEEP = "arrays or tables nested too deeply to be read (hundreds of levels)"


def parse_document(path: str | os.PathLike[str]) -> tuple[dict[str, Any], bytes]:
    """The job document (dict) of a TOML or JSON file; errors name the line."""
    if os.path.exists(path) and not os.path.isfile(path):
        raise JobError(path, None, "is not a regular file (a folder or a device?); a job is a TOML or JSON file")
    try:
        if os.path.getsize(path) > MAX_JOB_BYTES:
            raise JobError(path, None, f"is {os.path.getsize(path) / 1e6:.0f} MB; a job file is at most "
                           f"{MAX_JOB_BYTES / 1e6:.0f} MB (observations and ground control go in CSV files)")
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise JobError(path, None, "job file not found") from None
    except OSError as exc:
        raise JobError(path, None, f"cannot read the job file ({exc})") from None
    if str(path).endswith(".json"):
        try:
            doc = json.loads(raw.decode("utf-8-sig"), object_pairs_hook=_no_duplicate_keys)
        except UnicodeDecodeError as exc:
            raise JobError(path, None, f"not UTF-8 text ({exc})") from None
        except json.JSONDecodeError as exc:
            raise JobError(path, f"line {exc.lineno}", f"not valid JSON: {exc.msg}") from None
        except ValueError as exc:                       # _no_duplicate_keys
            raise JobError(path, None, f"not valid JSON: {exc}") from None
        except RecursionError:
            raise JobError(path, None, f"not a job: {TOO_DEEP}") from None
    else:
        try:
            doc = tomllib.loads(raw.decode("utf-8-sig"))
        except UnicodeDecodeError as exc:
            raise JobError(path, None, f"not UTF-8 text ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise JobError(path, None, f"not valid TOML: {exc}") from None
        except ValueError:                              # an integer longer than Python converts
            raise JobError(path, *_long_integer(raw.decode("utf-8-sig"))) from None
        except RecursionError:
            raise JobError(path, None, f"not a job: {TOO_DEEP}") from None
    if not isinstance(doc, dict):
        raise JobError(path, None, "the job must be a table (a JSON object)")
    return doc, raw


# ---------------------------------------------------------------------------- sensor

def sensor_of(doc: Doc, s: object, where: str = "sensor") -> tuple[str, Camera]:
    """(sensor name, Camera) of a [sensor] table: a built-in sensor or a definition, with
    optional further spectral bands ([[sensor.bands]], _band_of; the definition itself is
    the reference band, named `reference_band`, default "PAN")."""
    s = doc.table(s, where)
    if "builtin" in s:
        doc.table(s, where, {"builtin"})
        name = doc.get(s, "builtin", where, str)
        if name not in BUILTIN_SENSORS:
            raise doc.err(f"{where}.builtin", f"unknown sensor {name!r}; built-in sensors: {', '.join(BUILTIN_SENSORS)}")
        return name, triplet_camera(name.split("-", 1)[1])
    doc.table(s, where, TABLES["[sensor]"] - {"builtin"})
    name = name_of(doc, doc.get(s, "name", where, str), f"{where}.name")
    f = doc.positive(s, "focal_length_m", where)
    px, dt = _ranged(doc, s, "pixel_size_m", where), _ranged(doc, s, "line_period_s", where)
    lines = doc.positive(s, "lines", where, int)
    tilt = doc.get(s, "view_tilt_deg", where, float, required=False, default=0.0)
    for key, v in (("focal_length_m", f), ("view_tilt_deg", tilt)):
        _in_range(doc, f"{where}.{key}", key, v)
    if lines > SENSOR_BOUNDS["lines"]:
        raise doc.err(f"{where}.lines", f"{lines} is beyond the sanity bound {SENSOR_BOUNDS['lines']}")
    layout = _mosaic(doc, s, px, where)
    bands = tuple(_band_of(doc, b, f"{where}.bands[{i}]")
                  for i, b in enumerate(doc.get(s, "bands", where, list, required=False, default=[])))
    reference = _band_name(doc, doc.get(s, "reference_band", where, str, required=False, default="PAN"),
                           f"{where}.reference_band")
    try:
        return name, Camera(name, f, layout, dt, lines, math.radians(tilt), bands=bands, reference_band=reference)
    except ValueError as exc:                          # repeated band names
        raise doc.err(f"{where}.bands", str(exc)) from None


def _in_range(doc: Doc, where: str, key: str, v: float) -> None:
    lo, hi = SENSOR_RANGES[key]
    if not lo <= v <= hi:
        raise doc.err(where, f"{v:g} is outside the sanity range [{lo:g}, {hi:g}]")


def _ranged(doc: Doc, t: Mapping[str, Any], key: str, where: str) -> float:
    v = doc.positive(t, key, where)
    _in_range(doc, f"{where}.{key}", key, v)
    return v


def _mosaic(doc: Doc, s: Mapping[str, Any], px: float, where: str, dx: float | None = None,
            dy: float = 0.0) -> CCDLayout:
    """CCDLayout of the `mosaic` table of a sensor or band (CCDLayout.mosaic); `dx`, `dy`: the
    band's offsets of its CCD centres from the principal point [m]."""
    w = f"{where}.mosaic"
    m = doc.table(doc.get(s, "mosaic", where, dict), w, TABLES["[sensor.mosaic]"])
    n_ccd = doc.positive(m, "ccds", w, int)
    det = doc.positive(m, "detectors", w, int)
    overlap = doc.get(m, "overlap", w, int, required=False, default=0)
    cols = doc.positive(m, "image_columns", w, int, required=False)
    dummy = doc.get(m, "dummy", w, int, required=False, default=0)
    for key, v in (("detectors", det), ("ccds", n_ccd)):
        if v > SENSOR_BOUNDS[key]:
            raise doc.err(f"{w}.{key}", f"{v} is beyond the sanity bound {SENSOR_BOUNDS[key]}")
    offsets = np.full(n_ccd, 0.0 if dx is None else dx)
    if "stagger_px" in m:            # along-track offset of each CCD [px] (a staggered mosaic)
        stagger = doc.vector(m, "stagger_px", w, n_ccd) * px
        if np.any(np.abs(stagger) > 1e4 * px):
            raise doc.err(f"{w}.stagger_px", "offsets beyond 10000 px are not a focal plane")
        offsets = offsets + stagger
    try:
        layout = CCDLayout.mosaic(n_ccd, det, overlap, px, cols,
                                  dx=None if dx is None and "stagger_px" not in m else list(offsets), dummy=dummy)
    except ValueError as exc:
        raise doc.err(w, str(exc)) from None
    if dy:
        layout = replace(layout, dy=tuple(v + dy for v in layout.dy))
    return layout


def name_of(doc: Doc, name: str, where: str) -> str:
    """A name the job gives (its name, a sensor's, a camera's, an arc's, an image id) becomes a
    history key, part of a folder or file name and report text: it must not be blank, begin or
    end with blanks (CSV values are read stripped), hold a line break or another control
    character, or a path separator. JobError naming the key otherwise."""
    why = ("is blank" if not name.strip() else "begins or ends with blanks" if name != name.strip()
           else "holds a line break or another control character" if not name.isprintable()
           else "holds a path separator" if "/" in name or "\\" in name else None)
    if why:
        raise doc.err(where, f"{name!r} {why}; a name is printable text without path separators (it becomes a "
                      f"history key, part of file names and report text)")
    return name


def _band_name(doc: Doc, name: str, where: str) -> str:
    """A band name is printable text without commas or surrounding blanks (it is a CSV value;
    an empty band value is the reference band) and without "[" (it is part of the parameter
    labels, which graphs.adjustment.keys.parse_label reads back: "band_NIR[camera].shift_x").
    Image, camera and arc ids are free strings: every one of them round-trips."""
    if not name or name != name.strip() or "," in name or "[" in name or not name.isprintable():
        raise doc.err(where, f"{name!r} is not a band name (printable text, no commas, no '[', not empty)")
    return name


def _band_of(doc: Doc, b: object, where: str) -> Band:
    """A further spectral band (factors.focal_plane.Band) of a sensor definition: name,
    pixel_size_m, line_period_s, line_delay_s (time of its line 0 after the reference band's),
    along_track_offset_m (x of its CCD line in the focal plane), optional
    across_track_offset_m (default 0) and its mosaic."""
    b = doc.table(b, where, TABLES["[[sensor.bands]]"])
    name = _band_name(doc, doc.get(b, "name", where, str), f"{where}.name")
    px, dt = _ranged(doc, b, "pixel_size_m", where), _ranged(doc, b, "line_period_s", where)
    delay = doc.get(b, "line_delay_s", where, float)
    dx = doc.get(b, "along_track_offset_m", where, float)
    dy = doc.get(b, "across_track_offset_m", where, float, required=False, default=0.0)
    for key, v, bound in (("line_delay_s", delay, BAND_DELAY_S), ("along_track_offset_m", dx, BAND_OFFSET_M),
                          ("across_track_offset_m", dy, BAND_OFFSET_M)):
        if not (math.isfinite(v) and abs(v) <= bound):
            raise doc.err(f"{where}.{key}", f"{v:g} is outside the sanity range [-{bound:g}, {bound:g}]")
    return Band(name, _mosaic(doc, b, px, where, dx, dy), dt, delay)


# ---------------------------------------------------------------------------- parameter specs

def spec(doc: Doc, v: Any, where: str) -> tuple[str, float | None, float | None]:
    """(mode, value or None, sigma or None) of a parameter spec."""
    if isinstance(v, str):
        v = {"mode": v}
    doc.table(v, where, TABLES["parameter spec"])
    mode = doc.get(v, "mode", where, str)
    if mode not in MODES:
        raise doc.err(f"{where}.mode", f"unknown mode {mode!r}; use one of {', '.join(MODES)}")
    value = doc.get(v, "value", where, float, required=False)
    sigma = doc.get(v, "sigma", where, float, required=False)
    if mode == WEIGHTED and sigma is None:
        raise doc.err(where, "a weighted parameter needs a sigma")
    if sigma is not None and sigma <= 0:
        raise doc.err(f"{where}.sigma", f"must be positive, got {sigma}")
    if sigma is not None and not SIGMA_BOUNDS[0] <= sigma <= SIGMA_BOUNDS[1]:
        raise doc.err(f"{where}.sigma", f"{sigma:g} is outside the sanity range [{SIGMA_BOUNDS[0]:g}, "
                      f"{SIGMA_BOUNDS[1]:g}]")
    if value is not None and not abs(value) <= VALUE_BOUND:
        raise doc.err(f"{where}.value", f"{value:g} is beyond the sanity bound +-{VALUE_BOUND:g} of a parameter value")
    return mode, value, sigma


def apply_specs(doc: Doc, block: ParameterBlock, specs: Any, where: str) -> ParameterBlock:
    """A copy of `block` with the specs {name: spec} applied."""
    doc.table(specs, where)
    for name, v in specs.items():
        if name not in block.names:
            raise doc.err(f"{where}.{name}", f"unknown parameter; known: {', '.join(block.names)}")
        mode, value, sigma = spec(doc, v, f"{where}.{name}")
        block = block.with_mode(name, mode, value, sigma)
    return block


def camera_blocks(doc: Doc, c: object, camera: Camera, where: str = "camera",
                  mounting: bool = True) -> tuple[ParameterBlock, list[ParameterBlock], ParameterBlock | None]:
    """(interior, ccds, mounting) of a camera table: the nominal fixed blocks with its specs
    applied (apply_camera_specs); band specs are band_blocks_of's."""
    return apply_camera_specs(doc, c, interior_block(), ccd_blocks(camera.layout),
                              mounting_block() if mounting else None, where, _band_keys(camera))


def _band_keys(camera: Camera) -> set[str]:
    return {"band", *(f"band_{n}" for n in camera.band_names)} if camera.bands else set()


def band_blocks_of(doc: Doc, c: object, camera: Camera, where: str = "camera") -> list[ParameterBlock] | None:
    """The band-alignment blocks (one per band, nominal zero, fixed) of a multi-band camera
    with the specs of its camera table: `band` (every band but the reference) then
    `band_<name>` (that band); None for a single-band camera."""
    if not camera.bands:
        return None
    c = doc.table(c, where)
    out = []
    for b, name in enumerate(camera.band_names):
        block = band_block()
        if b > 0:
            block = apply_specs(doc, block, c.get("band", {}), f"{where}.band")
        out.append(apply_specs(doc, block, c.get(f"band_{name}", {}), f"{where}.band_{name}"))
    return out


def apply_camera_specs(doc: Doc, c: object, interior: ParameterBlock, ccds: list[ParameterBlock],
                       mounting: ParameterBlock | None, where: str, band_keys: Collection[str] = frozenset()
                       ) -> tuple[ParameterBlock, list[ParameterBlock], ParameterBlock | None]:
    """Copies of the blocks with the specs of a camera table applied: `interior`, `ccd`
    (every CCD) then `ccd<i>` (CCD i), `mounting` (refused when `mounting` is None);
    `band_keys` are allowed too (band_blocks_of reads them)."""
    c = doc.table(c, where)
    ccd_keys = {f"ccd{i}" for i in range(len(ccds))}
    allowed = (CAMERA_KEYS - {"ccd<i>", "mounting", "band", "band_<name>"}) | ccd_keys | set(band_keys) \
        | ({"mounting"} if mounting is not None else set())
    unknown = sorted(set(c) - allowed)
    if unknown:
        bad = unknown[0]
        hint = (" (mounting is estimated in calibration jobs only)" if bad == "mounting" else
                f" (the sensor has CCDs 0..{len(ccds) - 1})" if bad.startswith("ccd") else "")
        raise doc.err(f"{where}.{bad}", f"unknown key{hint}; allowed: {', '.join(sorted(allowed))}")
    interior = apply_specs(doc, interior, c.get("interior", {}), f"{where}.interior")
    out = []
    for i, b in enumerate(ccds):
        b = apply_specs(doc, b, c.get("ccd", {}), f"{where}.ccd")
        out.append(apply_specs(doc, b, c.get(f"ccd{i}", {}), f"{where}.ccd{i}"))
    if mounting is not None:
        mounting = apply_specs(doc, mounting, c.get("mounting", {}), f"{where}.mounting")
    return interior, out, mounting


def state_bounds(doc: Doc, where: str, pos: np.ndarray, vel: np.ndarray) -> None:
    """An ECEF ephemeris state must be an orbit: radius and speed within their sanity bounds
    (a coordinate of 1e300 is an infinite radius, refused without numpy's overflow warning)."""
    with np.errstate(over="ignore"):
        r, v = np.linalg.norm(pos), np.linalg.norm(vel)
    if not ORBIT_RADIUS_M[0] <= r <= ORBIT_RADIUS_M[1]:
        raise doc.err(f"{where}.position_m", f"lies {r / 1e3:.0f} km from the Earth's centre, not on an orbit "
                      f"({ORBIT_RADIUS_M[0] / 1e3:.0f} .. {ORBIT_RADIUS_M[1] / 1e3:.0f} km); ECEF metres expected")
    if not SPEED_M_S[0] <= v <= SPEED_M_S[1]:
        raise doc.err(f"{where}.velocity_m_s", f"speed {v:.4g} m/s is not an orbital speed ({SPEED_M_S[0]:g} .. "
                      f"{SPEED_M_S[1]:g} m/s); ECEF m/s expected")


def spec_value(v: object) -> Any:
    return v.get("value") if isinstance(v, dict) else None


def rel_path(base: str, p: str | None) -> str | None:
    return None if p is None else os.path.join(base, os.path.expanduser(p))


def solver_of(doc: Doc, d: Mapping[str, Any]) -> tuple[LMParams, gtsam.noiseModel.mEstimator.Base | None]:
    """(LMParams, robust kernel or None) of the [solver] table; robust = "huber" or
    {kernel = "huber", c = 1.345} (tuning constant in sigmas; graphs.analysis.reliability.kernel);
    gauss_newton_first (default true: optimizer's module docstring)."""
    s = doc.table(d.get("solver", {}), "solver", TABLES["[solver]"])
    kw = {}
    for k, t in SOLVER_KEYS.items():
        if k in s:
            kw[k] = doc.positive(s, k, "solver", t)
            if kw[k] > SOLVER_BOUNDS[k]:
                raise doc.err(f"solver.{k}", f"{kw[k]} is beyond the sanity bound {SOLVER_BOUNDS[k]:g}")
    kw["gauss_newton_first"] = bool(doc.get(s, "gauss_newton_first", "solver", bool, required=False, default=True))
    robust = None
    if "robust" in s:
        r = s["robust"]
        r = {"kernel": r} if isinstance(r, str) else doc.table(r, "solver.robust", TABLES["[solver.robust]"])
        name = doc.get(r, "kernel", "solver.robust", str)
        if name not in KERNELS:
            raise doc.err("solver.robust.kernel", f"unknown robust kernel {name!r}; use one of "
                          f"{', '.join(KERNELS)}")
        c = doc.positive(r, "c", "solver.robust", float, required=False)
        if c is not None and not ROBUST_C[0] <= c <= ROBUST_C[1]:
            raise doc.err("solver.robust.c", f"{c:g} is outside [{ROBUST_C[0]:g}, {ROBUST_C[1]:g}] (sigmas of the "
                          f"whitened residual; e.g. huber 1.345, cauchy 2.385, tukey 4.685)")
        robust = kernel(name, c)
    return LMParams(**kw), robust




def snooping_of(doc: Doc, d: Mapping[str, Any]) -> bool:
    """[solver] snooping (default false): iterative data snooping in `pbcal run`
    (graphs.analysis.reliability.data_snooping); a least-squares test, so not with a robust kernel."""
    s = doc.table(d.get("solver", {}), "solver", TABLES["[solver]"])
    snooping = bool(doc.get(s, "snooping", "solver", bool, required=False, default=False))
    if snooping and "robust" in s:
        raise doc.err("solver.snooping", "data snooping tests a least-squares solve; it does not go with "
                      "[solver] robust (use one or the other)")
    return snooping
