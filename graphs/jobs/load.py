"""Turning a job document into an adjustment: ``load_job`` validates the document and every
file it names (graphs.jobs documents the schema), and builds the kind's Adjustment:

- orientation: one image, from platform + metadata (OrientationJob -> orientation_adjustment)
  or from a vendor product (RealImageJob -> product_adjustment);
- calibration: orbit-attitude images of one camera (CalibrationJob -> calibration_adjustment),
  recorded in the calibration history, optionally with priors from an earlier run (the
  run's estimates with their full covariance: one joint Gaussian prior);
- strip: any number of cameras and images of any source (job_images), orbit arcs, tie points.

A ValueError raised while building (a design the configuration refuses) becomes a JobError
naming the job file, so that nothing runs on a job that cannot be adjusted.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast
from itertools import compress

import numpy as np

from pbcal.factors.ephemeris import CorrectedPlatform
from pbcal.factors.frames import EcefFrame
from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.parameters import FIXED, WEIGHTED, ParameterBlock
from pbcal.factors.platform_models import PlatformModel
from pbcal.factors.platforms import ORBIT_ATTITUDE, POSITION_ROTATION, PLATFORMS, family, platform as platform_of
from pbcal.factors.focal_plane import Camera
from pbcal.factors.rpc_image import rpc_camera
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY, ImageModel
from pbcal.scenarios.files import FileError
from pbcal.scenarios.rpc_source import RpcProjection

from ..adjustment.problem import Adjustment, CameraBlocks, ImageBlocks
from ..builders.calibration import CalibrationJob, OAImage, calibration_adjustment
from ..builders.calibration_design import check_band_design
from ..adjustment.ground import GroundPoints, ImageMeasurements
from ..adjustment.keys import block_label, parameter_label
from .jitter import jitter_of
from .images import (arc_image, arcs_of, cameras_of, parameter_image, product_of, read_product_of,
                         read_rpc_of, rpc_of, source_of)
from .inputs import GroundInput, check_ground_near, measurements_per_image, read_ground_files, read_observation_files
from .schema import (KINDS, TABLES, Doc, JobError, name_of, parse_document, rel_path, snooping_of, solver_of, spec,
                     state_bounds)
from .terrain import MatchingOptions, dem_of, matching_of
from ..adjustment.optimizer import LMParams
from ..builders.orientation import Metadata, OrientationJob, initial_blocks, orientation_adjustment
from ..builders.product import RealImageJob, product_adjustment

if TYPE_CHECKING:
    from pbcal.scenarios.dem import DEM
    from pbcal.scenarios.readers.metadata import MetadataImage
    from pbcal.scenarios.rpc import RPC
from ..history.schema import is_url
from ..history.store import History, HistoryError, database_name



@dataclass
class LoadedJob:
    """A validated job: its Adjustment (what `pbcal run` solves, for every kind), the kind's
    own job object (OrientationJob, RealImageJob, CalibrationJob, or the Adjustment itself
    for a strip) and what the service needs around it."""

    kind: str
    path: str
    name: str
    sensor: str                     # sensor name (history key)
    job: OrientationJob | RealImageJob | CalibrationJob | Adjustment
    lm: LMParams
    output: str                     # result folder
    image_ids: list[str]
    ground_ids: list[str]
    ground_ecef: np.ndarray
    roles: dict[str, str]           # point id -> "gcp" | "checkpoint"
    job_hash: str                   # sha256 of the job file and every file it reads
    adjustment: Adjustment
    files: list[str] = field(default_factory=list)
    history: dict[str, Any] = field(default_factory=dict)   # database, record (, run_id once reserved)
    priors: dict[str, Any] | None = None   # {run, database, utc, record, parameters, used, joint} from the history
    products: dict[str, MetadataImage] = field(default_factory=dict)   # image id -> product image
    planned: bool = False           # no observations: placeholder measurements (load_job's plan)
    dem: DEM | None = None          # [dem], heights above the ellipsoid
    matching: MatchingOptions = field(default_factory=MatchingOptions)    # [matching]
    image_files: dict[str, str] = field(default_factory=dict)   # image id -> its pixels (`image`)
    chips: dict[str, tuple[str, tuple[str, int]]] = field(default_factory=dict)   # point id -> (chip file, its CSV row)
    snooping: bool = False          # [solver] snooping: iterative data snooping in `pbcal run`
    ground_crs: str = "EPSG:4978"   # the CRS the job's ground points are given in (its first ground-control file)

    def run_history(self) -> dict[str, Any] | None:
        """results.json run.history: the database of a calibration run (its priors and its
        record) and the run id it is recorded as (None: not recorded)."""
        if self.kind != "calibration":
            return None
        used = self.history.get("record") or self.priors
        db = self.history.get("database")
        return {"database": database_name(db) if used and db else None, "run_id": self.history.get("run_id")}

    def run_priors(self) -> dict[str, Any] | None:
        """results.json run.priors: the history run the priors came from (with its sigma0^2
        and redundancy: the prior covariance is that run's unscaled one), or None."""
        if not self.priors:
            return None
        rec = self.priors["record"]
        return {**{k: self.priors.get(k) for k in ("run", "utc", "used")}, "database": database_name(self.priors["database"]),
                "sigma0_sq": rec.get("sigma0_sq"), "redundancy": rec.get("redundancy")}


def load_job(path: str | os.PathLike[str], output: str | None = None, history: str | None = None,
             plan: bool = False, observations: bool = True) -> LoadedJob:
    """Validate the job file at `path` and everything it references -> LoadedJob.
    `output`: the result folder (default: the job's); `history`: the history database of the
    run (command line --history; it wins over the job's, see graphs.jobs); `plan`: a
    pre-analysis (graphs.analysis.job_analysis) may have no [[observations]]: every surveyed point is then
    listed in every image, at its centre, until the analysis predicts where it falls;
    `observations` False (pbcal match, which writes them): the observation files are not
    read and the images have no measurement."""
    path = str(path)
    d, raw = parse_document(path)
    doc = Doc(path)
    base = os.path.dirname(os.path.abspath(path))
    hasher = hashlib.sha256(raw)
    doc.table(d, "", TABLES["top level"])
    kind = doc.get(d, "kind", "", str)
    if kind not in KINDS:
        raise doc.err("kind", f"unknown kind {kind!r}; known kinds: {', '.join(KINDS)}")
    name = doc.get(d, "name", "", str, required=False, default=os.path.splitext(os.path.basename(path))[0])
    if "name" in d:
        name_of(doc, name, "name")
    if kind != "strip":
        for key in ("cameras", "arcs"):
            if key in d:
                raise doc.err(key, f"[[{key}]] belong to strip jobs; a {kind} job has one [sensor]")
    cameras = cameras_of(doc, d, mounting_allowed=kind != "orientation")

    images = doc.get(d, "images", "", list)
    if not images:
        raise doc.err("images", "needs at least one image")
    if kind == "orientation" and len(images) != 1:
        raise doc.err("images", f"an orientation job has exactly one image, got {len(images)}")
    ids: list[str] = []
    sources: dict[str, str] = {}
    products: dict[str, MetadataImage] = {}
    rpcs: dict[str, RPC] = {}
    image_files: dict[str, str] = {}
    camera_of: dict[str, tuple[str, Camera]] = {}
    for i, im in enumerate(images):
        w = f"images[{i}]"
        doc.table(im, w, TABLES["[[images]]"])
        iid = name_of(doc, doc.get(im, "id", w, str), f"{w}.id")
        if iid in ids:
            raise doc.err(f"{w}.id", f"duplicate image id {iid!r}")
        ids.append(iid)
        sources[iid] = source_of(doc, im, w)
        if "jitter" in im and kind == "orientation":
            raise doc.err(f"{w}.jitter", "jitter is observed through tie points (staggered-CCD overlaps, band-to-band "
                          "features), which an orientation job does not take: write the image as a one-image strip "
                          'job (kind = "strip")')
        if sources[iid] == "product":
            products[iid] = read_product_of(doc, im, w, base)
            camera_of[iid] = (products[iid].sensor, cast(ImageModel, products[iid].model).camera)   # a reader's model
        elif sources[iid] == "rpc":
            rpcs[iid] = read_rpc_of(doc, im, w, base)
            camera_of[iid] = ("RPC", rpc_camera(iid, *RpcProjection(rpcs[iid]).image_size()))
        else:
            camera_of[iid] = _sensor_camera(doc, im, w, cameras)
        if "image" in im:
            image_files[iid] = os.path.join(base, os.path.expanduser(doc.get(im, "image", w, str)))
            if not os.path.isfile(image_files[iid]):
                raise doc.err(f"{w}.image", f"{image_files[iid]}: image file not found")
            same = [k for k, f in image_files.items() if k != iid and os.path.samefile(f, image_files[iid])]
            if same:
                raise doc.err(f"{w}.image", f"{image_files[iid]}: already the pixels of image {same[0]}; each image "
                              f"needs its own file")
    files = [p.path for p in products.values()] + [r.source for r in rpcs.values()]
    terrain = dem_of(doc, d, base)
    matching = matching_of(doc, d)
    files += terrain[2] if terrain is not None else []

    planned = plan and "observations" not in d
    unread = planned or not observations
    obs, ofiles = ([], []) if unread else read_observation_files(doc, d, base)
    gfiles: list[str] = []
    if kind == "strip" and "ground_control" not in d:
        gin = GroundInput([], np.zeros((0, 3)), np.zeros((0, 3)), {}, {}, [], False, np.zeros(0, bool))
    else:
        gin, gfiles = read_ground_files(doc, d, base)
    files += ofiles + gfiles
    for f in files:
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                hasher.update(block)
    roles = gin.roles
    if unread:
        measurements = {i: _centre_measurements(c, gin.ids if planned else []) for i, (_, c) in camera_of.items()}
    else:
        measurements = measurements_per_image(doc, obs, ids, {i: c for i, (_, c) in camera_of.items()},
                                              {i: s for i, (s, _) in camera_of.items()},
                                              roles if kind == "orientation" else None)
    measured = set().union(*(m.point_ids for m in measurements.values()))
    gcp_ids, check_ids = list(compress(gin.ids, gin.gcp)), list(compress(gin.ids, ~gin.gcp))
    if not gcp_ids and kind != "strip":
        raise doc.err("ground_control", "no point has the role GCP")
    unseen = [p for p in gcp_ids if p not in measured]
    if kind == "orientation" and unseen:
        raise FileError(*gin.origin(unseen[0]), f"GCP {unseen[0]} has no image observation")
    ground = GroundPoints(list(gin.ids), gin.X, gin.sigma)

    lm, robust = solver_of(doc, d)
    snooping = snooping_of(doc, d)
    out = doc.table(d.get("output", {}), "output", TABLES["[output]"])
    folder = output or os.path.join(base, os.path.expanduser(doc.get(out, "folder", "output", str, required=False,
                                                                      default=f"{name}-result")))
    threshold = doc.get(out, "correlation_threshold", "output", float, required=False, default=0.9)
    if not 0 < threshold < 1:
        raise doc.err("output.correlation_threshold", f"must lie in (0, 1), got {threshold}")
    htab = doc.table(d.get("history", {}), "history", TABLES["[history]"])
    if kind != "calibration" and htab:
        raise doc.err("history", "only calibration runs are recorded in the history")
    if kind != "calibration" and "priors" in d:
        raise doc.err("priors", "priors from the history apply to calibration jobs only")
    hist = {"database": _locator(base, doc.get(htab, "database", "history", str, required=False)),
            "record": doc.get(htab, "record", "history", bool, required=False, default=True)}
    if kind == "calibration":
        hist["database"] = _database(doc, d, base, hist["database"], history)
    check_utf8_paths([("job file", os.path.abspath(path)), ("result folder", os.path.abspath(folder)),
                      ("history database", hist["database"] or ""), *(("input file", f) for f in files),
                      *(("image file", f) for f in image_files.values())])
    sensors = sorted({s for s, _ in camera_of.values()})
    parts = dict(d=d, base=base, cameras=cameras, images=images, ids=ids, sources=sources, products=products, rpcs=rpcs,
                 camera_of=camera_of, measurements=measurements, ground=ground, ground_input=gin, gcp_ids=gcp_ids,
                 check_ids=check_ids, threshold=threshold, history=hist, sensor="+".join(sensors), robust=robust)
    job, adjustment, priors = BUILDERS[kind](doc, parts)
    if terrain is not None:
        adjustment.surface = terrain[1]
    return LoadedJob(kind, path, name, parts["sensor"], job, lm, folder, ids, list(gin.ids), gin.X, roles,
                     hasher.hexdigest(), adjustment, files, hist, priors, products, planned,
                     None if terrain is None else terrain[0], matching, image_files,
                     {p: (f, gin.origin(p)) for p, f in gin.chips.items()}, ground_crs=gin.crs, snooping=snooping)


def check_utf8_paths(paths: Sequence[tuple[str, str]]) -> None:
    """JobError naming the first path of `paths` ((what, path)) whose name is not valid UTF-8
    (a byte the file system encoding could not decode, held as a surrogate): a run writes the
    paths of its job, inputs and result folder into results.json, its reports and the history
    as UTF-8 text, which cannot hold it. Checked before the solve."""
    for what, p in paths:
        raw = os.fsencode(p)
        try:
            raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            shown = raw.decode("utf-8", "backslashreplace")
            raise JobError(shown, None, f"the path of the {what} is not valid UTF-8 (byte {raw[exc.start]:#04x}); "
                           f"pbcal writes the paths of a run as UTF-8 text (results.json, report, history): "
                           f"rename the file or folder") from None


def _centre_measurements(camera: Camera, ids: Sequence[str]) -> ImageMeasurements:
    """Every point of `ids` at the image centre (a plan's placeholder measurements)."""
    C = np.full(len(ids), (camera.layout.n_image_columns - 1) / 2.0)
    L = np.full(len(ids), (camera.n_lines - 1) / 2.0)
    return ImageMeasurements(list(ids), camera.layout.ccd_of_column(C), C, L, np.ones(len(ids)))


def _sensor_camera(doc: Doc, im: Mapping[str, Any], w: str,
                   cameras: Mapping[str, tuple[str, CameraBlocks]]) -> tuple[str, Camera]:
    """(sensor name, Camera) of a non-product image: its `camera`, or the job's only camera."""
    if not cameras:
        raise doc.err(w, "the job has no [sensor] or [[cameras]]; only product images bring their own camera")
    if "camera" in im:
        cname = doc.get(im, "camera", w, str)
        if cname not in cameras:
            raise doc.err(f"{w}.camera", f"unknown camera {cname!r}; cameras: {', '.join(cameras)}")
    elif len(cameras) == 1:
        cname = next(iter(cameras))
    else:
        raise doc.err(f"{w}.camera", f"missing key: the job has several cameras ({', '.join(cameras)})")
    return cameras[cname][0], cameras[cname][1].camera


def _camera_key(im: Mapping[str, Any], cameras: Mapping[str, object]) -> str:
    return im["camera"] if "camera" in im else next(iter(cameras))


def _building(doc: Doc, build: Callable[[], Adjustment]) -> Adjustment:
    """Run `build`; a ValueError of a configuration becomes a JobError of the job file."""
    try:
        return build()
    except JobError:
        raise
    except ValueError as exc:
        raise doc.err(None, str(exc)) from None


def _metadata(doc: Doc, im: Mapping[str, Any], w: str, gin: GroundInput) -> Metadata:
    """Metadata of a platform + metadata image (ECEF state and camera rotation at line 0)."""
    meta = doc.table(doc.get(im, "metadata", w, dict), f"{w}.metadata", TABLES["[images.metadata]"])
    pos = doc.vector(meta, "position_m", f"{w}.metadata", 3)
    vel = doc.vector(meta, "velocity_m_s", f"{w}.metadata", 3)
    state_bounds(doc, f"{w}.metadata", pos, vel)
    check_ground_near(doc, f"{w}.metadata", gin, pos)
    rot_rows = doc.get(meta, "rotation", f"{w}.metadata", list)
    if len(rot_rows) != 3:
        raise doc.err(f"{w}.metadata.rotation", f"must be a 3 x 3 matrix, got {len(rot_rows)} rows")
    R = np.array([doc.vector({"r": r}, "r", f"{w}.metadata.rotation[{k}]", 3) for k, r in enumerate(rot_rows)])
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise doc.err(f"{w}.metadata.rotation", "is not a rotation matrix (R R^T = I, det R = +1)")
    return Metadata(pos, vel, R)


def _modes(doc: Doc, im: Mapping[str, Any], w: str, model: str) -> dict[str, tuple[str, float | None, float | None]]:
    """Mode overrides of a platform + metadata image."""
    platform = cast(PlatformModel, platform_of(model))      # a position-rotation model (_model)
    names = platform.trajectory.names + platform.attitude.names
    specs = doc.table(im.get("parameters", {}), f"{w}.parameters")
    modes: dict[str, tuple[str, float | None, float | None]] = {}
    for pname, v in specs.items():
        if pname not in names:
            raise doc.err(f"{w}.parameters.{pname}", f"model {model} has no such parameter; it has "
                          f"{', '.join(names)}")
        if pname in platform.fixed_attitude:
            raise doc.err(f"{w}.parameters.{pname}", f"model {model} fixes {pname} itself (absolute constraint)")
        modes[pname] = spec(doc, v, f"{w}.parameters.{pname}")
    return modes


def _model(doc: Doc, im: Mapping[str, Any], w: str, fam: str, what: str) -> str:
    model = doc.get(im, "platform", w, str)
    if model not in PLATFORMS or family(model) != fam:
        known = [n for n in PLATFORMS if family(n) == fam]
        raise doc.err(f"{w}.platform", f"unknown platform model {model!r}; {what} models: {', '.join(known)}")
    return model


def _orientation_job(doc: Doc, p: dict[str, Any]) -> tuple[OrientationJob | RealImageJob | Adjustment, Adjustment, None]:
    """One image: platform + metadata (OrientationJob), a product (RealImageJob) or an RPC
    (its Adjustment)."""
    im, w, iid = p["images"][0], "images[0]", p["ids"][0]
    m, ground = p["measurements"][iid], p["ground"]
    if p["sources"][iid] == "rpc":
        cam, img = rpc_of(doc, im, w, iid, p["rpcs"][iid], m)
        adj = _building(doc, lambda: Adjustment([cam], [img], ground, p["gcp_ids"], p["check_ids"], robust=p["robust"],
                                                what="RPC image orientation", correlation_threshold=p["threshold"]))
        return adj, adj, None
    if p["sources"][iid] == "product":
        cam, img = product_of(doc, im, w, iid, p["products"][iid], m)
        blocks = img.blocks
        tau_ref = cast(CorrectedPlatform, img.platform).tau_ref      # product_image's platform
        real = RealImageJob(p["products"][iid], m, ground, p["gcp_ids"], p["check_ids"], blocks["attitude_correction"],
                            blocks["time_offset"], tau_ref, blocks.get("focal_plane_correction"), name=iid)
        return real, _building(doc, lambda: product_adjustment(real, p["robust"], (cam, img))), None
    if p["sources"][iid] != "metadata":
        raise doc.err(w, "an orientation image gives platform + metadata, a product or an rpc")
    model = _model(doc, im, w, POSITION_ROTATION, "orientation")
    cam = p["cameras"][_camera_key(im, p["cameras"])][1]
    job = OrientationJob(cam.camera, model, m, ground, p["gcp_ids"], p["check_ids"], _metadata(doc, im, w,
                         p["ground_input"]), _modes(doc, im, w, model), cam.interior, cam.ccds, image=iid,
                         bands=cam.bands)
    return job, _building(doc, lambda: orientation_adjustment(job, p["robust"])), None


def _calibration_job(doc: Doc, p: dict[str, Any]) -> tuple[CalibrationJob, Adjustment, dict[str, Any] | None]:
    """Orbit-attitude images of one camera (CalibrationJob), priors from the history."""
    if len(p["cameras"]) != 1:
        raise doc.err("sensor", "a calibration job calibrates one camera: give one [sensor]")
    cam = next(iter(p["cameras"].values()))[1]
    oa = []
    for i, im in enumerate(p["images"]):
        w, iid = f"images[{i}]", p["ids"][i]
        if p["sources"][iid] != "parameters":
            raise doc.err(w, "a calibration image gives platform + parameters (orbit data, star tracker); "
                          "products, arcs and metadata images belong to strip jobs")
        model = _model(doc, im, w, ORBIT_ATTITUDE, "calibration (orbit-attitude)")
        img = parameter_image(doc, im, w, iid, cam.name, p["measurements"][iid])
        oa.append(jitter_of(doc, im, w, OAImage(iid, model, img.blocks[TRAJECTORY], img.blocks[ATTITUDE],
                                                img.measurements), cam.camera))
    interior, ccds, mounting, joint = cam.interior, cam.ccds, cam.mounting, None
    priors = _priors(doc, p["d"], p["base"], p["history"], p["sensor"])
    if priors is not None:
        interior, ccds, mounting, joint = apply_priors(doc, priors, interior, ccds, mounting)
    job = CalibrationJob(cam.camera, oa, p["ground"], p["gcp_ids"], p["check_ids"], interior, ccds, mounting,
                         p["threshold"], [(joint["names"], joint["mean"], joint["covariance"])] if joint else None,
                         cam.bands)
    return job, _building(doc, lambda: calibration_adjustment(job, p["robust"])), priors


def _strip_job(doc: Doc, p: dict[str, Any]) -> tuple[Adjustment, Adjustment, None]:
    """Any cameras and images of any source, orbit arcs, tie points (job_images)."""
    arcs = arcs_of(doc, p["d"])
    cameras: dict[str, CameraBlocks] = {}
    images: list[ImageBlocks] = []
    for i, im in enumerate(p["images"]):
        w, iid = f"images[{i}]", p["ids"][i]
        m, src = p["measurements"][iid], p["sources"][iid]
        if src == "product":
            cam, img = product_of(doc, im, w, iid, p["products"][iid], m)
            cameras[cam.name] = cam
            images.append(jitter_of(doc, im, w, img, cam.camera))
            continue
        if src == "rpc":
            cam, img = rpc_of(doc, im, w, iid, p["rpcs"][iid], m)
            cameras[cam.name] = cam
            images.append(img)
            continue
        cname = _camera_key(im, p["cameras"])
        cam = p["cameras"][cname][1]
        cameras[cname] = cam
        if src == "arc":
            images.append(arc_image(doc, im, w, iid, cname, cam, arcs, m))
        elif src == "parameters":
            images.append(parameter_image(doc, im, w, iid, cname, m))
        else:
            model = _model(doc, im, w, POSITION_ROTATION, "ECEF position-rotation")
            platform = platform_of(model)
            if platform.frame != "ecef":
                raise doc.err(f"{w}.platform", f"model {model} works in a local frame; a strip works in ECEF "
                              f"(K1 K2 J2-1 J2-2)")
            blocks = initial_blocks(platform, cam.camera, EcefFrame(), _metadata(doc, im, w, p["ground_input"]),
                                    _modes(doc, im, w, model))
            images.append(ImageBlocks(iid, cname, platform, blocks, m))
        images[-1] = jitter_of(doc, im, w, images[-1], cam.camera)
    idle = [c for c in p["cameras"] if c not in cameras]
    if idle:
        raise doc.err("cameras", f"camera(s) {', '.join(idle)} have no image")
    used = {img.arc for img in images if img.arc is not None}
    unused = [a for a in arcs if a not in used]
    if unused:
        raise doc.err("arcs", f"arc(s) {', '.join(unused)} have no image")
    flags = [f for name, cam in cameras.items() for f in check_band_design(
        cam.camera, cam.band_blocks(), [img.measurements for img in images if img.camera == name], p["gcp_ids"])]
    adj = Adjustment(list(cameras.values()), images, p["ground"], p["gcp_ids"], p["check_ids"],
                     arcs=[a for _, a in arcs.values()], robust=p["robust"], what="strip triangulation",
                     correlation_threshold=p["threshold"], flags=flags)
    return adj, adj, None


# kind -> builder(doc, parts) -> (the kind's job, Adjustment, priors)
BUILDERS: dict[str, Callable[[Doc, dict[str, Any]], tuple[OrientationJob | RealImageJob | CalibrationJob | Adjustment,
                                                           Adjustment, dict[str, Any] | None]]] = {
    "orientation": _orientation_job, "calibration": _calibration_job, "strip": _strip_job}
assert set(BUILDERS) == set(KINDS)


# ---------------------------------------------------------------------------- priors from the history

def _locator(base: str, value: str | None) -> str | None:
    """A history database named by the job file: a postgresql:// URL as it is, a path relative
    to the job file's folder."""
    return value if value is not None and is_url(value) else rel_path(base, value)


def _same_file(a: str, b: str) -> bool:
    """`a` and `b` (absolute paths) name the same file: one path, or one existing file by two paths."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _database(doc: Doc, d: Mapping[str, Any], base: str, job_db: str | None, given: str | None) -> str:
    """The history database of a calibration run (module docstring), an absolute path."""
    pri = d.get("priors")
    pdb = (_locator(base, doc.get(pri, "database", "priors", str, required=False)) if isinstance(pri, dict)
           else None)
    if given and pdb and not _same_file(History(given).path, History(pdb).path):
        raise doc.err("priors.database", f"{History(pdb).name} is not the run's history database "
                      f"{History(given).name} (--history): priors come from the database the run is recorded in")
    if given:
        return History(given).path
    if pdb and job_db and not _same_file(os.path.abspath(pdb), os.path.abspath(job_db)):
        raise doc.err("priors.database", f"{pdb} is not the run's history database {job_db} ([history] "
                      f"database): priors come from the database the run is recorded in")
    return History(pdb or job_db).path


def _priors(doc: Doc, d: Mapping[str, Any], base: str, hist: Mapping[str, Any],
            sensor: str) -> dict[str, Any] | None:
    if "priors" not in d:
        return None
    p = doc.table(d["priors"], "priors", TABLES["[priors]"])
    run = p.get("from_history")
    if run is None:
        raise doc.err("priors.from_history", "missing key")
    if not (run == "latest" or (isinstance(run, int) and not isinstance(run, bool))):
        raise doc.err("priors.from_history", f"must be \"latest\" or a run id, got {run!r}")
    db = hist["database"]                     # the run's database (_database)
    try:
        rec = History(db).get_run(sensor, None if run == "latest" else run)
    except HistoryError as exc:
        raise doc.err("priors.from_history", str(exc)) from None
    names = doc.get(p, "parameters", "priors", list, required=False)
    if names is not None:
        unknown = [n for n in names if n not in rec["parameters"]]
        if unknown:
            raise doc.err("priors.parameters", f"{', '.join(map(str, unknown))} not estimated in run {rec['id']}")
    return {"run": rec["id"], "database": db, "utc": rec["utc"], "record": rec, "parameters": names}


def apply_priors(doc: Doc, priors: dict[str, Any], interior: ParameterBlock, ccds: Sequence[ParameterBlock],
                 mounting: ParameterBlock) -> tuple[ParameterBlock, list[ParameterBlock], ParameterBlock,
                                                    dict[str, Any]]:
    """Priors from a previous run -> (interior, ccds, mounting, joint).

    The camera parameters listed (default: every camera parameter that is not fixed in the
    job and was estimated in that run) become weighted with that run's estimate as value and
    its marginal sigma (sqrt of the diagonal of the run's unscaled covariance) as sigma, so
    that a graph built from the blocks alone has independent priors.

    `joint` describes the full prior: {"names": [...], "mean": [...], "covariance": [[...]]},
    the selected parameters (names as in results.json, e.g. "ccd2.b0"), the run's estimates and
    the run's covariance submatrix of them. The graph assembler adds ONE joint factor instead
    of the diagonal priors of these parameters: graphs.adjustment.joint_prior.joint_prior_factor(
    joint_prior_entries(joint["names"], labels, blocks), joint["mean"], joint["covariance"]),
    and leaves those parameters out of the per-block diagonal priors (the same number of
    prior rows, len(names)). Also stored as priors["joint"]; priors["used"] lists the names.
    The labels are the assembler's (keys.block_label; one camera: they show no owner)."""
    rec = priors["record"]
    est = dict(zip(rec["parameters"], zip(rec["values"], np.diag(np.asarray(rec["covariance"], dtype=float)))))
    labels = [block_label(INTERIOR, None, False), *(block_label(CCD, None, False, i) for i in range(len(ccds))),
              block_label(MOUNTING, None, False)]
    blocks = dict(zip(labels, [interior, *ccds, mounting]))
    wanted = priors["parameters"]
    used: list[str] = []
    for label, b in blocks.items():
        for n, m in zip(b.names, b.modes):
            key = parameter_label(label, n)
            if key in est and (key in wanted if wanted is not None else m != FIXED):
                value, var = est[key]
                if not (np.isfinite(value) and np.isfinite(var) and var > 0):      # a damaged record
                    raise doc.err("priors.from_history", f"history {priors['database']} run {rec['id']}: {key} has "
                                  f"{f'the value {value:g}' if not np.isfinite(value) else f'the variance {var:g}'}"
                                  f"; a prior needs a finite value and a positive variance")
                b = b.with_mode(n, WEIGHTED, value, float(np.sqrt(var)))
                used.append(key)
        blocks[label] = b
    if not used:
        raise doc.err("priors", f"run {rec['id']} estimated none of the job's camera parameters")
    idx = [rec["parameters"].index(n) for n in used]
    cov = np.asarray(rec["covariance"], dtype=float)[np.ix_(idx, idx)]
    cov = 0.5 * (cov + cov.T)
    scale = 1.0 / np.sqrt(np.diag(cov))                 # positive: each variance was checked above
    # judged on the correlation matrix: the raw covariance mixes rad^2, m^2 and ppm^2 (its
    # eigenvalues span 1e-20 .. 1e-6), where a positive definite matrix can show a negative
    # eigenvalue of rounding size
    if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov * scale[:, None] * scale[None, :]).min() <= 0:
        raise doc.err("priors", f"run {rec['id']}'s covariance of the selected parameters is not positive "
                      f"definite; select fewer parameters (priors.parameters)")
    joint = {"names": used, "mean": [float(est[n][0]) for n in used], "covariance": cov.tolist()}
    priors["used"], priors["joint"] = used, joint
    out = list(blocks.values())
    return out[0], out[1:-1], out[-1], joint


