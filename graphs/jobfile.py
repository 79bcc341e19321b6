"""Job files: the schema, its validation, and the OrientationJob / CalibrationJob it becomes.

A job file is TOML (``.toml``, read with the standard library's tomllib) or JSON (``.json``,
same structure). It describes a job completely; relative file names are relative to the
job file's folder. Every key is checked (unknown keys are errors, they are usually typos),
every referenced file is read and checked, and only then does anything run. Every error
is a JobError naming the file, the key (or the file and line) and what is wrong.

    kind = "orientation"          # orientation | calibration  (strip: reserved, see KINDS)
    name = "my job"               # optional label

    [sensor]                      # a built-in sensor ...
    builtin = "prism-nadir"       # prism-nadir | prism-backward
    # ... or a definition (all SI):
    # name = "CAM"; focal_length_m = 1.939; pixel_size_m = 7.1e-6; line_period_s = 3.7e-4
    # lines = 16000; view_tilt_deg = 0.0
    # mosaic = {ccds = 4, detectors = 4992, overlap = 32, image_columns = 14496, dummy = 0}

    [[observations]]              # CSV: point_id,image_id,ccd,column,line,sigma_px
    file = "observations.csv"
    pixel_origin = 0              # 0: pbcal (0-based pixel centres), 1: 1-based centres

    [[ground_control]]            # CSV: point_id,x,y,z,sigma_e,sigma_n,sigma_u,role
    file = "ground.csv"
    crs = "EPSG:31982"            # EPSG code or PROJ string: geocentric, projected or geographic;
                                  # z is the ellipsoidal height (vertical/compound CRSs refused)
    axis_order = "xy"             # "xy" (default): x = easting/longitude, y = northing/latitude
                                  # for every CRS; "crs": the CRS's own order (EPSG:4326: lat, lon)

    [[images]]
    id = "nadir"
    platform = "K1"               # orientation: K1 K2 J2-1 J2-2 ON1 ON2 P1 P2; calibration: OA-P OA-K OA-J2
    [images.metadata]             # orientation: ephemeris state and nominal attitude at line 0
    position_m = [x, y, z]        # ECEF
    velocity_m_s = [vx, vy, vz]   # ECEF
    rotation = [[...], [...], [...]]  # camera -> ECEF rotation matrix
    [images.parameters]           # per-parameter modes (orientation: optional overrides;
    kappa = "free"                #  calibration: every parameter, with its value)
    roll0 = {mode = "weighted", value = 1e-4, sigma = 1e-5}

    [camera]                      # interior, per-CCD and mounting blocks (default: fixed nominal)
    interior = {df = "free", K1 = "free"}
    ccd = {delta = "free"}        # every CCD ...
    ccd1 = {a0 = "fixed"}         # ... then CCD 1 overrides
    mounting = {bX = {mode = "weighted", value = 0.0, sigma = 1.5e-3}}   # calibration only

    [solver]                      # max_iterations, relative_tol, absolute_tol, lambda_initial
    [output]                      # folder (default <job name>-result), correlation_threshold
    [history]                     # calibration: database (path), record (default true)
    [priors]                      # calibration: from_history = "latest" or a run id,
                                  # database, parameters = ["interior.df", ...] (default all)

Geographic CRSs: with the default axis_order = "xy" an EPSG:4326 file gives x = longitude,
y = latitude (degrees), although EPSG defines latitude first; give axis_order = "crs" for
files in the official latitude, longitude order (graphs.job_inputs). Sigmas (sigma_px,
sigma_e/n/u) and sensor sizes have sanity bounds (scenarios.files, SENSOR_BOUNDS).

A parameter spec is a mode string ("free", "fixed", "weighted") or a table
{mode, value, sigma}; "weighted" needs a positive sigma.
"""

import hashlib
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from itertools import compress

import numpy as np

from pbcal.factors.focal_plane import Camera, CCDLayout
from pbcal.factors.interior import ccd_blocks, interior_block
from pbcal.factors.mounting import mounting_block
from pbcal.factors.orbit_attitude import OA_MODELS, oa_platform
from pbcal.factors.parameters import FIXED, MODES, WEIGHTED, ParameterBlock
from pbcal.factors.platform_models import PLATFORM_MODELS, platform_model
from pbcal.scenarios.files import FileError
from pbcal.scenarios.sensors import prism_camera

from .calibration import CalibrationJob, OAImage
from .job_inputs import check_ground_near, measurements_per_image, read_ground_files, read_observation_files
from .optimizer import LMParams
from .orientation import GroundPoints, Metadata, OrientationJob

KINDS = ("orientation", "calibration")        # the keys of JOB_BUILDERS ("strip" will join them)
BUILTIN_SENSORS = {"prism-nadir": "nadir", "prism-backward": "backward"}
TOP_KEYS = {"kind", "name", "sensor", "observations", "ground_control", "images", "camera", "solver", "output",
            "history", "priors"}
# sanity bounds of a sensor definition and an ephemeris state: beyond them a number is a typo
SENSOR_BOUNDS = {"lines": 10_000_000, "detectors": 1_000_000, "ccds": 1_000}
ORBIT_RADIUS_M = (6.4e6, 5.0e7)         # geocentric distance of the satellite
SPEED_M_S = (1.0e3, 1.2e4)
SOLVER_KEYS = {"max_iterations": int, "relative_tol": float, "absolute_tol": float, "lambda_initial": float}
SOLVER_BOUNDS = {"max_iterations": 100_000, "relative_tol": 1.0, "absolute_tol": 1e6, "lambda_initial": 1e8}


class JobError(ValueError):
    """A defect in a job: the file, the key (or line) and what is wrong."""

    def __init__(self, path, where, message):
        self.path, self.where = str(path), where
        super().__init__(f"{self.path}: {where + ': ' if where else ''}{message}")


@dataclass
class LoadedJob:
    """A validated job: the OrientationJob / CalibrationJob and what the service needs around it."""

    kind: str
    path: str
    name: str
    sensor: str                     # sensor name (history key)
    job: object                     # OrientationJob | CalibrationJob
    lm: LMParams
    output: str                     # result folder
    image_ids: list
    ground_ids: list
    ground_ecef: np.ndarray
    roles: dict                     # point id -> "gcp" | "checkpoint"
    job_hash: str                   # sha256 of the job file and every file it reads
    files: list = field(default_factory=list)
    history: dict = field(default_factory=dict)      # database, record
    priors: dict = None             # {run id, database, parameters} when taken from the history


class _Doc:
    """Typed access to the job document with key paths for the messages."""

    def __init__(self, path):
        self.path = path

    def err(self, where, message):
        return JobError(self.path, where, message)

    def table(self, d, where, allowed=None):
        if not isinstance(d, dict):
            raise self.err(where, f"must be a table, got {_type(d)}")
        if allowed is not None:
            unknown = sorted(set(d) - set(allowed))
            if unknown:
                raise self.err(where, f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
        return d

    def get(self, d, key, where, kind, required=True, default=None):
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

    def vector(self, d, key, where, n):
        v = self.get(d, key, where, list)
        w = f"{where}.{key}"
        if len(v) != n:
            raise self.err(w, f"must have {n} numbers, got {len(v)}")
        return np.array([self.get({"x": x}, "x", None, float) if _num(x) else _bad(self, f"{w}[{i}]", x)
                         for i, x in enumerate(v)])

    def positive(self, d, key, where, kind=float, required=True, default=None):
        v = self.get(d, key, where, kind, required, default)
        if v is not None and v <= 0:
            raise self.err(f"{where}.{key}" if where else key, f"must be positive, got {v}")
        return v


def _num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _bad(doc, where, x):
    raise doc.err(where, f"must be a finite number, got {x!r}")


def _type(v):
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean", int: "an integer",
            float: "a number"}.get(type(v), type(v).__name__) + (f" ({v!r})" if isinstance(v, (str, int, float)) else "")


def parse_document(path):
    """The job document (dict) of a TOML or JSON file; errors name the line."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise JobError(path, None, "job file not found") from None
    except OSError as exc:
        raise JobError(path, None, f"cannot read the job file ({exc})") from None
    if str(path).endswith(".json"):
        try:
            doc = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise JobError(path, None, f"not UTF-8 text ({exc})") from None
        except json.JSONDecodeError as exc:
            raise JobError(path, f"line {exc.lineno}", f"not valid JSON: {exc.msg}") from None
    else:
        try:
            doc = tomllib.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise JobError(path, None, f"not UTF-8 text ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise JobError(path, None, f"not valid TOML: {exc}") from None
    if not isinstance(doc, dict):
        raise JobError(path, None, "the job must be a table (a JSON object)")
    return doc, raw


# ---------------------------------------------------------------------------- sensor

def _sensor(doc, d):
    s = doc.get(d, "sensor", "", dict)
    if "builtin" in s:
        doc.table(s, "sensor", {"builtin"})
        name = doc.get(s, "builtin", "sensor", str)
        if name not in BUILTIN_SENSORS:
            raise doc.err("sensor.builtin", f"unknown sensor {name!r}; built-in sensors: {', '.join(BUILTIN_SENSORS)}")
        return name, prism_camera(BUILTIN_SENSORS[name])
    doc.table(s, "sensor", {"name", "focal_length_m", "pixel_size_m", "line_period_s", "lines", "view_tilt_deg",
                            "mosaic"})
    name = doc.get(s, "name", "sensor", str)
    f = doc.positive(s, "focal_length_m", "sensor")
    px = doc.positive(s, "pixel_size_m", "sensor")
    dt = doc.positive(s, "line_period_s", "sensor")
    lines = doc.positive(s, "lines", "sensor", int)
    tilt = doc.get(s, "view_tilt_deg", "sensor", float, required=False, default=0.0)
    m = doc.table(doc.get(s, "mosaic", "sensor", dict), "sensor.mosaic",
                  {"ccds", "detectors", "overlap", "image_columns", "dummy"})
    n_ccd = doc.positive(m, "ccds", "sensor.mosaic", int)
    det = doc.positive(m, "detectors", "sensor.mosaic", int)
    overlap = doc.get(m, "overlap", "sensor.mosaic", int, required=False, default=0)
    cols = doc.positive(m, "image_columns", "sensor.mosaic", int, required=False)
    dummy = doc.get(m, "dummy", "sensor.mosaic", int, required=False, default=0)
    for key, v, table in (("lines", lines, "sensor"), ("detectors", det, "sensor.mosaic"),
                          ("ccds", n_ccd, "sensor.mosaic")):
        if v > SENSOR_BOUNDS[key]:
            raise doc.err(f"{table}.{key}", f"{v} is beyond the sanity bound {SENSOR_BOUNDS[key]}")
    try:
        layout = CCDLayout.mosaic(n_ccd, det, overlap, px, cols, dummy=dummy)
    except ValueError as exc:
        raise doc.err("sensor.mosaic", str(exc)) from None
    return name, Camera(name, f, layout, dt, lines, math.radians(tilt))


# ---------------------------------------------------------------------------- parameter specs

def _spec(doc, v, where):
    """(mode, value or None, sigma or None) of a parameter spec."""
    if isinstance(v, str):
        v = {"mode": v}
    doc.table(v, where, {"mode", "value", "sigma"})
    mode = doc.get(v, "mode", where, str)
    if mode not in MODES:
        raise doc.err(f"{where}.mode", f"unknown mode {mode!r}; use one of {', '.join(MODES)}")
    value = doc.get(v, "value", where, float, required=False)
    sigma = doc.get(v, "sigma", where, float, required=False)
    if mode == WEIGHTED and sigma is None:
        raise doc.err(where, "a weighted parameter needs a sigma")
    if sigma is not None and sigma <= 0:
        raise doc.err(f"{where}.sigma", f"must be positive, got {sigma}")
    return mode, value, sigma


def _apply(doc, block, specs, where):
    """A copy of `block` with the specs {name: spec} applied."""
    doc.table(specs, where)
    for name, v in specs.items():
        if name not in block.names:
            raise doc.err(f"{where}.{name}", f"unknown parameter; known: {', '.join(block.names)}")
        mode, value, sigma = _spec(doc, v, f"{where}.{name}")
        block = block.with_mode(name, mode, value, sigma)
    return block


def _camera_blocks(doc, d, camera, kind):
    c = doc.table(d.get("camera", {}), "camera")
    ccd_keys = {f"ccd{i}" for i in range(camera.layout.n_ccd)}
    allowed = {"interior", "ccd", *ccd_keys} | ({"mounting"} if kind == "calibration" else set())
    unknown = sorted(set(c) - allowed)
    if unknown:
        bad = unknown[0]
        hint = (" (mounting is estimated in calibration jobs only)" if bad == "mounting" else
                f" (the sensor has CCDs 0..{camera.layout.n_ccd - 1})" if bad.startswith("ccd") else "")
        raise doc.err(f"camera.{bad}", f"unknown key{hint}; allowed: {', '.join(sorted(allowed))}")
    interior = _apply(doc, interior_block(), c.get("interior", {}), "camera.interior")
    ccds = []
    for i, b in enumerate(ccd_blocks(camera.layout)):
        b = _apply(doc, b, c.get("ccd", {}), "camera.ccd")
        ccds.append(_apply(doc, b, c.get(f"ccd{i}", {}), f"camera.ccd{i}"))
    mounting = _apply(doc, mounting_block(), c.get("mounting", {}), "camera.mounting")
    return interior, ccds, mounting


# ---------------------------------------------------------------------------- the job

def load_job(path, output=None):
    """Validate the job file at `path` and everything it references -> LoadedJob."""
    path = str(path)
    d, raw = parse_document(path)
    doc = _Doc(path)
    base = os.path.dirname(os.path.abspath(path))
    hasher = hashlib.sha256(raw)
    doc.table(d, "", TOP_KEYS)
    kind = doc.get(d, "kind", "", str)
    if kind not in KINDS:
        raise doc.err("kind", f"unknown kind {kind!r}; known kinds: {', '.join(KINDS)}")
    name = doc.get(d, "name", "", str, required=False,
                   default=os.path.splitext(os.path.basename(path))[0])
    sensor, camera = _sensor(doc, d)

    # images
    images = doc.get(d, "images", "", list)
    if not images:
        raise doc.err("images", "needs at least one image")
    if kind == "orientation" and len(images) != 1:
        raise doc.err("images", f"an orientation job has exactly one image, got {len(images)}")
    ids = []
    for i, im in enumerate(images):
        w = f"images[{i}]"
        doc.table(im, w, {"id", "platform", "metadata", "parameters"})
        iid = doc.get(im, "id", w, str)
        if iid in ids:
            raise doc.err(f"{w}.id", f"duplicate image id {iid!r}")
        ids.append(iid)

    # observation and ground control files (graphs.job_inputs), measurements checked against the sensor
    obs, files = read_observation_files(doc, d, base)
    gin, gfiles = read_ground_files(doc, d, base)
    files += gfiles
    gids, gX, gsig, roles = gin.ids, gin.X, gin.sigma, gin.roles
    for f in files:
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                hasher.update(block)
    measurements = measurements_per_image(doc, obs, ids, camera, sensor, roles if kind == "orientation" else None)
    measured = set().union(*(m.point_ids for m in measurements.values()))
    gcp_ids, check_ids = list(compress(gids, gin.gcp)), list(compress(gids, ~gin.gcp))
    if not gcp_ids:
        raise doc.err("ground_control", "no point has the role GCP")
    unseen = [p for p in gcp_ids if p not in measured]
    if kind == "orientation" and unseen:
        raise FileError(*gin.origin(unseen[0]), f"GCP {unseen[0]} has no image observation")
    ground = GroundPoints(list(gids), gX, gsig)

    interior, ccds, mounting = _camera_blocks(doc, d, camera, kind)
    lm = _solver(doc, d)
    out = doc.table(d.get("output", {}), "output", {"folder", "correlation_threshold"})
    folder = output or os.path.join(base, doc.get(out, "folder", "output", str, required=False,
                                                  default=f"{name}-result"))
    threshold = doc.get(out, "correlation_threshold", "output", float, required=False, default=0.9)
    if not 0 < threshold < 1:
        raise doc.err("output.correlation_threshold", f"must lie in (0, 1), got {threshold}")
    history = doc.table(d.get("history", {}), "history", {"database", "record"})
    if kind != "calibration" and history:
        raise doc.err("history", "only calibration runs are recorded in the history")
    hist = {"database": _rel(base, doc.get(history, "database", "history", str, required=False)),
            "record": doc.get(history, "record", "history", bool, required=False, default=True)}

    parts = dict(ground_input=gin, camera=camera, images=images, ids=ids, measurements=measurements, ground=ground, gcp_ids=gcp_ids,
                 check_ids=check_ids, interior=interior, ccds=ccds, mounting=mounting, threshold=threshold,
                 history=hist, sensor=sensor)
    job, priors = JOB_BUILDERS[kind](doc, d, base, parts)
    return LoadedJob(kind, path, name, sensor, job, lm, folder, ids, list(gids), gX, roles, hasher.hexdigest(),
                     files, hist, priors)


def _state_bounds(doc, where, pos, vel):
    r, v = np.linalg.norm(pos), np.linalg.norm(vel)
    if not ORBIT_RADIUS_M[0] <= r <= ORBIT_RADIUS_M[1]:
        raise doc.err(f"{where}.position_m", f"lies {r / 1e3:.0f} km from the Earth's centre, not on an orbit "
                      f"({ORBIT_RADIUS_M[0] / 1e3:.0f} .. {ORBIT_RADIUS_M[1] / 1e3:.0f} km); ECEF metres expected")
    if not SPEED_M_S[0] <= v <= SPEED_M_S[1]:
        raise doc.err(f"{where}.velocity_m_s", f"speed {v:.4g} m/s is not an orbital speed ({SPEED_M_S[0]:g} .. "
                      f"{SPEED_M_S[1]:g} m/s); ECEF m/s expected")


def _orientation_job(doc, d, base, p):
    """OrientationJob of a validated document (`p`: the parts common to every kind)."""
    camera, images, ids, measurements, ground = p["camera"], p["images"], p["ids"], p["measurements"], p["ground"]
    gcp_ids, check_ids, interior, ccds = p["gcp_ids"], p["check_ids"], p["interior"], p["ccds"]
    if "priors" in d:
        raise doc.err("priors", "priors from the history apply to calibration jobs only")
    im = images[0]
    w = "images[0]"
    model = doc.get(im, "platform", w, str)
    if model not in PLATFORM_MODELS:
        raise doc.err(f"{w}.platform", f"unknown platform model {model!r}; orientation models: "
                      f"{', '.join(PLATFORM_MODELS)}")
    meta = doc.table(doc.get(im, "metadata", w, dict), f"{w}.metadata", {"position_m", "velocity_m_s", "rotation"})
    pos = doc.vector(meta, "position_m", f"{w}.metadata", 3)
    vel = doc.vector(meta, "velocity_m_s", f"{w}.metadata", 3)
    _state_bounds(doc, f"{w}.metadata", pos, vel)
    check_ground_near(doc, f"{w}.metadata", p["ground_input"], pos)
    rot_rows = doc.get(meta, "rotation", f"{w}.metadata", list)
    if len(rot_rows) != 3:
        raise doc.err(f"{w}.metadata.rotation", f"must be a 3 x 3 matrix, got {len(rot_rows)} rows")
    R = np.array([doc.vector({"r": r}, "r", f"{w}.metadata.rotation[{k}]", 3) for k, r in enumerate(rot_rows)])
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise doc.err(f"{w}.metadata.rotation", "is not a rotation matrix (R R^T = I, det R = +1)")
    platform = platform_model(model)
    names = platform.trajectory.names + platform.attitude.names
    specs = doc.table(im.get("parameters", {}), f"{w}.parameters")
    modes = {}
    for pname, v in specs.items():
        if pname not in names:
            raise doc.err(f"{w}.parameters.{pname}", f"model {model} has no such parameter; it has "
                          f"{', '.join(names)}")
        if pname in platform.fixed_attitude:
            raise doc.err(f"{w}.parameters.{pname}", f"model {model} fixes {pname} itself (absolute constraint)")
        modes[pname] = _spec(doc, v, f"{w}.parameters.{pname}")
    job = OrientationJob(camera, model, measurements[ids[0]], ground, gcp_ids, check_ids,
                         Metadata(pos, vel, R), modes, interior, ccds)
    return job, None


def _calibration_job(doc, d, base, p):
    """CalibrationJob of a validated document (`p`: the parts common to every kind)."""
    camera, images, ids, measurements, ground = p["camera"], p["images"], p["ids"], p["measurements"], p["ground"]
    gcp_ids, check_ids, interior, ccds, mounting = (p["gcp_ids"], p["check_ids"], p["interior"], p["ccds"],
                                                     p["mounting"])
    hist, sensor, threshold = p["history"], p["sensor"], p["threshold"]
    oa = []
    for i, im in enumerate(images):
        w = f"images[{i}]"
        model = doc.get(im, "platform", w, str)
        if model not in OA_MODELS:
            raise doc.err(f"{w}.platform", f"unknown platform model {model!r}; calibration (orbit-attitude) "
                          f"models: {', '.join(OA_MODELS)}")
        if "metadata" in im:
            raise doc.err(f"{w}.metadata", "a calibration image gives its initial values and priors in "
                          f"{w}.parameters (orbit data, star tracker)")
        platform = oa_platform(model)
        specs = doc.table(doc.get(im, "parameters", w, dict), f"{w}.parameters")
        blocks = []
        for pm in (platform.trajectory, platform.attitude):
            missing = [n for n in pm.names if n not in specs or _value(specs[n]) is None]
            if missing:
                raise doc.err(f"{w}.parameters", f"needs a value for every {model} parameter; missing "
                              f"{', '.join(missing)}")
            b = ParameterBlock(pm.names, np.zeros(len(pm.names)), [FIXED] * len(pm.names), units=pm.units)
            blocks.append(_apply(doc, b, {n: specs[n] for n in pm.names}, f"{w}.parameters"))
        extra = sorted(set(specs) - set(platform.trajectory.names) - set(platform.attitude.names))
        if extra:
            raise doc.err(f"{w}.parameters.{extra[0]}", f"model {model} has no such parameter")
        oa.append(OAImage(ids[i], model, blocks[0], blocks[1], measurements[ids[i]]))
    priors = _priors(doc, d, base, hist, sensor)
    if priors is not None:
        interior, ccds, mounting = apply_priors(doc, priors, interior, ccds, mounting)
    job = CalibrationJob(camera, oa, ground, gcp_ids, check_ids, interior, ccds, mounting, threshold)
    return job, priors


# kind -> builder(doc, document, job folder, common parts) -> (job, priors). A new kind (strip:
# several images sharing an orbit arc) adds its builder here and its solver in cli.SOLVERS.
JOB_BUILDERS = {"orientation": _orientation_job, "calibration": _calibration_job}


def _value(v):
    return v.get("value") if isinstance(v, dict) else None


def _rel(base, p):
    return None if p is None else os.path.join(base, os.path.expanduser(p))


def _solver(doc, d):
    s = doc.table(d.get("solver", {}), "solver", set(SOLVER_KEYS))
    kw = {}
    for k, t in SOLVER_KEYS.items():
        if k in s:
            kw[k] = doc.positive(s, k, "solver", t)
            if kw[k] > SOLVER_BOUNDS[k]:
                raise doc.err(f"solver.{k}", f"{kw[k]} is beyond the sanity bound {SOLVER_BOUNDS[k]:g}")
    return LMParams(**kw)


# ---------------------------------------------------------------------------- priors from the history

def _priors(doc, d, base, hist, sensor):
    if "priors" not in d:
        return None
    p = doc.table(d["priors"], "priors", {"from_history", "database", "parameters"})
    run = p.get("from_history")
    if run is None:
        raise doc.err("priors.from_history", "missing key")
    if not (run == "latest" or (isinstance(run, int) and not isinstance(run, bool))):
        raise doc.err("priors.from_history", f"must be \"latest\" or a run id, got {run!r}")
    from .history import History, HistoryError
    db = _rel(base, doc.get(p, "database", "priors", str, required=False)) or hist["database"]
    try:
        rec = History(db).get_run(sensor, None if run == "latest" else run)
    except HistoryError as exc:
        raise doc.err("priors.from_history", str(exc)) from None
    names = doc.get(p, "parameters", "priors", list, required=False)
    if names is not None:
        unknown = [n for n in names if n not in rec["parameters"]]
        if unknown:
            raise doc.err("priors.parameters", f"{', '.join(map(str, unknown))} not estimated in run {rec['id']}")
    return {"run": rec["id"], "database": db, "record": rec, "parameters": names}


def apply_priors(doc, priors, interior, ccds, mounting):
    """Make the camera parameters weighted with a previous run's estimates and sigmas as
    priors: those listed (default: every camera parameter that is not fixed in the job and
    was estimated in that run). The priors are independent (the diagonal of the run's
    covariance); the correlations between them are reported in that run's results."""
    rec = priors["record"]
    est = dict(zip(rec["parameters"], zip(rec["values"], np.sqrt(np.diag(rec["covariance"])))))
    blocks = {"interior": interior, "mounting": mounting, **{f"ccd{i}": b for i, b in enumerate(ccds)}}
    wanted = priors["parameters"]
    used = []
    for label, b in blocks.items():
        for n, m in zip(b.names, b.modes):
            key = f"{label}.{n}"
            if key in est and (key in wanted if wanted is not None else m != FIXED):
                b = b.with_mode(n, WEIGHTED, est[key][0], est[key][1])
                used.append(key)
        blocks[label] = b
    if not used:
        raise doc.err("priors", f"run {rec['id']} estimated none of the job's camera parameters")
    priors["used"] = used
    return blocks["interior"], [blocks[f"ccd{i}"] for i in range(len(ccds))], blocks["mounting"]


# ---------------------------------------------------------------------------- writing jobs

def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _toml_key(k):
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def toml_text(d):
    """TOML text of a job document (tables of scalars, arrays of tables one level deep)."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, (dict, list))
             or (isinstance(v, list) and not (v and isinstance(v[0], dict)))]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + _table_lines(k, v)
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + _table_lines(k, item)
    return "\n".join(lines) + "\n"


def _table_lines(prefix, t):
    simple = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in t.items() if not (isinstance(v, dict) and len(v) > 3)]
    for k, v in t.items():
        if isinstance(v, dict) and len(v) > 3:
            simple += ["", f"[{prefix}.{k}]"] + [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()]
    return simple


def block_specs(block, only_changed_from=None):
    """{name: spec} of a ParameterBlock (every parameter, or those differing from a base)."""
    out = {}
    for i, (n, v, m, s) in enumerate(zip(block.names, block.values, block.modes, block.sigmas)):
        if only_changed_from is not None and m == only_changed_from.modes[i] and v == only_changed_from.values[i]:
            continue
        spec = {"mode": m, "value": float(v)}
        if m == WEIGHTED:
            spec["sigma"] = float(s)
        out[n] = spec
    return out


# ---------------------------------------------------------------------------- jobs from built-in scenarios

SIMULATED_GROUND_CRS = {"orientation": "EPSG:31982",                     # SIRGAS 2000 / UTM 22S
                        "calibration": "+proj=geocent +ellps=GRS80 +units=m +no_defs"}


def _write_ground(path, ground, gcp_ids, check_ids, crs):
    from pbcal.scenarios.files import write_ground
    from pbcal.scenarios.geodesy import from_ecef
    keep = set(gcp_ids) | set(check_ids)
    idx = [i for i, p in enumerate(ground.ids) if p in keep]
    x, y, z = from_ecef(crs, ground.X[idx])
    roles = ["GCP" if ground.ids[i] in set(gcp_ids) else "checkpoint" for i in idx]
    write_ground(path, [ground.ids[i] for i in idx], np.stack([x, y, z], -1), ground.sigma[idx], roles)


def _write_observations(path, images):
    from pbcal.scenarios.files import write_observations
    pid, iid, ccd, C, L, s = [], [], [], [], [], []
    for name, m in images:
        pid += list(m.point_ids)
        iid += [name] * len(m.point_ids)
        ccd += list(m.ccd)
        C += list(m.C)
        L += list(m.L)
        s += list(m.sigma_px)
    write_observations(path, pid, iid, ccd, C, L, s)


def write_orientation_job(folder, job, view, name):
    """Job file + CSV files of an OrientationJob of a built-in PRISM view (job.toml)."""
    os.makedirs(folder, exist_ok=True)
    _write_observations(os.path.join(folder, "observations.csv"), [(view, job.measurements)])
    crs = SIMULATED_GROUND_CRS["orientation"]
    _write_ground(os.path.join(folder, "ground.csv"), job.ground, job.gcp_ids, job.check_ids, crs)
    m = job.metadata
    doc = {"kind": "orientation", "name": name, "sensor": {"builtin": f"prism-{view}"},
           "images": [{"id": view, "platform": job.model,
                       "metadata": {"position_m": list(m.position), "velocity_m_s": list(m.velocity),
                                    "rotation": [list(r) for r in m.rotation]}}],
           "observations": [{"file": "observations.csv", "pixel_origin": 0}],
           "ground_control": [{"file": "ground.csv", "crs": crs}],
           "solver": {"max_iterations": 100}, "output": {"folder": "result"}}
    path = os.path.join(folder, "job.toml")
    with open(path, "w", encoding="utf-8") as f:
        f.write(f"# pbcal job: single-image orientation of the simulated PRISM {view} scene\n" + toml_text(doc))
    return path


def write_calibration_job(folder, job, name, sensor="prism-nadir"):
    """Job file + CSV files of a CalibrationJob (e.g. calibration_runs.field_job) (job.toml).
    Every image and camera parameter is written with its mode, value and sigma."""
    os.makedirs(folder, exist_ok=True)
    _write_observations(os.path.join(folder, "observations.csv"), [(im.name, im.measurements) for im in job.images])
    crs = SIMULATED_GROUND_CRS["calibration"]
    _write_ground(os.path.join(folder, "ground.csv"), job.ground, job.gcp_ids, job.check_ids, crs)
    base_ccd = ccd_blocks(job.camera.layout)
    camera = {"interior": block_specs(job.interior, interior_block()),
              **{f"ccd{i}": block_specs(b, base_ccd[i]) for i, b in enumerate(job.ccds)},
              "mounting": block_specs(job.mounting)}
    doc = {"kind": "calibration", "name": name, "sensor": {"builtin": sensor},
           "images": [{"id": im.name, "platform": im.platform,
                       "parameters": {**block_specs(im.trajectory), **block_specs(im.attitude)}}
                      for im in job.images],
           "observations": [{"file": "observations.csv"}],
           "ground_control": [{"file": "ground.csv", "crs": crs}],
           "camera": {k: v for k, v in camera.items() if v},
           "solver": {"max_iterations": 100},
           "output": {"folder": "result", "correlation_threshold": job.correlation_threshold}}
    path = os.path.join(folder, "job.toml")
    with open(path, "w", encoding="utf-8") as f:
        f.write("# pbcal job: calibration run on the simulated PRISM calibration field\n" + toml_text(doc))
    return path
