"""Writing job files: TOML text of a job document, and complete jobs (job.toml, CSV files,
truth.json) of simulated orientation, calibration, strip, product and jitter scenes (the
built-in scenarios of ``pbcal simulate`` are graphs.experiments.simulate).

truth.json: a JSON object from the parameter names used in results.json ("label.name") to
their true values in the simulation, so that anyone can check the recovery; a strip's also
holds the true ECEF position of every point (point_truth: "point[ID].ecef_x_m", ...).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from pbcal.factors.band_alignment import band_block
from pbcal.factors.focal_plane import Camera
from pbcal.factors.interior import ccd_blocks, interior_block
from pbcal.factors.parameters import WEIGHTED, ParameterBlock
from pbcal.scenarios.atomic import atomic_write_text

from ..adjustment.keys import block_label, labelled
from pbcal.factors.interior import CCD, CCD_NAMES, INTERIOR, NAMES as IOP_NAMES
from pbcal.factors.mounting import MOUNTING, NAMES as MOUNTING_NAMES
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.sensor_model import ATTITUDE
from pbcal.scenarios.files import write_ground, write_observations
from pbcal.scenarios.geodesy import from_ecef
from pbcal.scenarios.readers.metadata import MetadataImage
from pbcal.scenarios.truth import OrbitalTruthPlatform
from ..builders.strip import triplet_job

if TYPE_CHECKING:
    from pbcal.scenarios.jitter import JitterScene
    from pbcal.scenarios.product_control import ProductControl
    from pbcal.scenarios.triplet import TripletStrip

    from ..adjustment.ground import GroundPoints, ImageMeasurements
    from ..builders.calibration import CalibrationJob
    from ..builders.orientation import OrientationJob

Folder = str | os.PathLike[str]

# ---------------------------------------------------------------------------- writing jobs

def _toml_value(v: object) -> str:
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


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def toml_text(d: Mapping[str, Any]) -> str:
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


def _table_lines(prefix: str, t: Mapping[str, Any]) -> list[str]:
    simple = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in t.items() if not (isinstance(v, dict) and len(v) > 3)]
    for k, v in t.items():
        if isinstance(v, dict) and len(v) > 3:
            simple += ["", f"[{prefix}.{k}]"] + [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()]
    return simple


def block_specs(block: ParameterBlock, only_changed_from: ParameterBlock | None = None) -> dict[str, dict[str, Any]]:
    """{name: spec} of a ParameterBlock (every parameter, or those differing from a base)."""
    out = {}
    for i, (n, v, m, s) in enumerate(zip(block.names, block.values, block.modes, block.sigmas)):
        if only_changed_from is not None and m == only_changed_from.modes[i] and v == only_changed_from.values[i]:
            continue
        spec: dict[str, Any] = {"mode": m, "value": float(v)}
        if m == WEIGHTED:
            spec["sigma"] = float(s)
        out[n] = spec
    return out


# ---------------------------------------------------------------------------- jobs from built-in scenarios

SIMULATED_GROUND_CRS = {"orientation": "EPSG:31982",                     # SIRGAS 2000 / UTM 22S
                        "calibration": "+proj=geocent +ellps=GRS80 +units=m +no_defs"}


def _write_ground(path: str, ground: GroundPoints, gcp_ids: Sequence[str], check_ids: Sequence[str], crs: str) -> None:
    keep = set(gcp_ids) | set(check_ids)
    idx = [i for i, p in enumerate(ground.ids) if p in keep]
    x, y, z = from_ecef(crs, ground.X[idx])
    roles = ["GCP" if ground.ids[i] in set(gcp_ids) else "checkpoint" for i in idx]
    write_ground(path, [ground.ids[i] for i in idx], np.stack([x, y, z], -1), ground.sigma[idx], roles)


def _write_observations(path: str, images: Sequence[tuple[str, ImageMeasurements]],
                        band_names: Sequence[str] | None = None) -> None:
    """The observations of [(image id, ImageMeasurements)]; `band_names` (a multi-band
    camera's, index order): the band column too."""
    pid: list[str] = []
    iid: list[str] = []
    ccd: list[int] = []
    C: list[float] = []
    L: list[float] = []
    s: list[float] = []
    band: list[str] = []
    for name, m in images:
        pid += list(m.point_ids)
        iid += [name] * len(m.point_ids)
        ccd += list(m.ccd)
        C += list(m.C)
        L += list(m.L)
        s += list(m.sigma_px)
        if band_names is not None:
            band += [band_names[b] for b in (np.zeros(len(m.point_ids), dtype=int) if m.band is None else m.band)]
    write_observations(path, pid, iid, ccd, C, L, s, band if band_names is not None else None)


def write_orientation_job(folder: Folder, job: OrientationJob, view: str, name: str) -> str:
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


def write_calibration_job(folder: Folder, job: CalibrationJob, name: str, sensor: str | dict[str, Any] = "prism-nadir",
                          comment: str = "the simulated PRISM calibration field", measured: str | None = None) -> str:
    """Job file + CSV files of a CalibrationJob (e.g. calibration_runs.field_job) (job.toml).
    Every image and camera parameter is written with its mode, value and sigma. `sensor`: a
    built-in sensor name or a [sensor] definition table (a multi-band camera's, with the band
    column in the observations and the band-alignment specs in [camera]). With `measured` (a
    file name) the job reads its observations from that file, which `pbcal measure` writes
    from image chips, and observations.csv is not written."""
    os.makedirs(folder, exist_ok=True)
    bands = job.camera.band_names if job.camera.bands else None
    if measured is None:
        _write_observations(os.path.join(folder, "observations.csv"),
                            [(im.name, im.measurements) for im in job.images], bands)
    crs = SIMULATED_GROUND_CRS["calibration"]
    _write_ground(os.path.join(folder, "ground.csv"), job.ground, job.gcp_ids, job.check_ids, crs)
    base_ccd = ccd_blocks(job.camera.layout)
    camera = {"interior": block_specs(job.interior, interior_block()),
              **{f"ccd{i}": block_specs(b, base_ccd[i]) for i, b in enumerate(job.ccds)},
              "mounting": block_specs(job.mounting)}
    if bands:
        band_specs = cast(list[ParameterBlock], job.bands)       # a job of a camera with bands has their blocks
        camera.update({f"band_{n}": block_specs(b, band_block()) for n, b in zip(bands, band_specs)})
    doc = {"kind": "calibration", "name": name, "sensor": {"builtin": sensor} if isinstance(sensor, str) else sensor,
           "images": [{"id": im.name, "platform": im.platform,
                       "parameters": {**block_specs(im.trajectory), **block_specs(im.attitude)}}
                      for im in job.images],
           "observations": [{"file": measured or "observations.csv"}],
           "ground_control": [{"file": "ground.csv", "crs": crs}],
           "camera": {k: v for k, v in camera.items() if v},
           "solver": {"max_iterations": 100},
           "output": {"folder": "result", "correlation_threshold": job.correlation_threshold}}
    path = os.path.join(folder, "job.toml")
    with open(path, "w", encoding="utf-8") as f:
        f.write(f"# pbcal job: calibration run on {comment}\n" + toml_text(doc))
    return path


def write_truth(folder: Folder, truth: Mapping[str, float]) -> None:
    """truth.json: {results.json parameter name: true value} (module docstring)."""
    atomic_write_text(os.path.join(folder, "truth.json"),
                      json.dumps({k: float(v) for k, v in truth.items()}, indent=1) + "\n")


POINT_TRUTH = ("ecef_x_m", "ecef_y_m", "ecef_z_m")


def point_truth(ids: Sequence[str], X: np.ndarray) -> dict[str, float]:
    """truth.json entries of ground points: "point[ID].ecef_x_m", ".ecef_y_m", ".ecef_z_m",
    the true ECEF position [m] of every simulated point (tie points, GCPs, checkpoints)."""
    return {f"point[{p}].{a}": float(v) for p, x in zip(ids, np.asarray(X, dtype=float)) for a, v in zip(POINT_TRUTH, x)}


def _write_job(folder: Folder, doc: Mapping[str, Any], comment: str, filename: str = "job.toml") -> str:
    path = os.path.join(folder, filename)
    atomic_write_text(path, f"# pbcal job: {comment}\n" + toml_text(doc))
    return path


def write_strip_job(folder: Folder, strip: TripletStrip, name: str) -> str:
    """Job of the simulated PRISM triplet strip (scenarios.triplet): one orbit arc shared by
    every image (orbit data as weighted priors), the star tracker attitudes as weighted priors,
    the interior x0, y0, df, K1 of each camera weighted with laboratory sigmas, the rich GCP
    set in the survey CRS. truth.json: the simulation's orbit, attitudes and interiors, and the
    true position of every point (point_truth)."""
    job = triplet_job(strip, "rich", "shared")
    os.makedirs(folder, exist_ok=True)
    _write_observations(os.path.join(folder, "observations.csv"), [(im.name, im.measurements) for im in job.images])
    _write_ground(os.path.join(folder, "ground.csv"), job.ground, job.gcp_ids, job.check_ids, strip.survey_crs)
    prop = strip.propagator
    doc = {"kind": "strip", "name": name,
           "cameras": [{"name": c.name, "sensor": {"builtin": f"prism-{c.name}"},
                        "interior": block_specs(cast(ParameterBlock, c.interior), interior_block())}
                       for c in job.cameras],                  # a StripCamera's blocks are set by __post_init__
           "arcs": [{"name": a.name, "epoch_state": list(a.state.values), "span_s": [prop.t_start, prop.t_end],
                     "j2": bool(prop.j2), "parameters": block_specs(a.state)} for a in job.arcs],
           "images": [{"id": im.name, "camera": im.camera, "arc": im.arc, "t_first_s": float(cast(float, im.t_first)),
                       "parameters": block_specs(im.attitude)} for im in job.images],
           "observations": [{"file": "observations.csv"}],
           "ground_control": [{"file": "ground.csv", "crs": strip.survey_crs}],
           "solver": {"max_iterations": 100}, "output": {"folder": "result"}}
    truth: dict[str, float] = {}
    for a in job.arcs:
        truth.update(labelled(block_label("orbit", a.name, True), OrbitArcPropagator.names, strip.p_true))
    for im in strip.images:
        truth.update(labelled(block_label(ATTITUDE, im.name, len(strip.images) > 1), job.images[0].attitude.names,
                              im.truth_state[ATTITUDE]))
    many = len(job.cameras) > 1
    for c in job.cameras:
        truth.update(labelled(block_label(INTERIOR, c.name, many), IOP_NAMES, strip.interior_truth[c.name]))
        for i, b in enumerate(cast(list[ParameterBlock], c.ccds)):
            truth.update(labelled(block_label(CCD, c.name, many, i), CCD_NAMES, b.values))
        truth.update(labelled(block_label(MOUNTING, c.name, many), MOUNTING_NAMES, [0.0] * len(MOUNTING_NAMES)))
    truth.update(point_truth(strip.point_ids, strip.X_true))
    write_truth(folder, truth)
    return _write_job(folder, doc, "strip triangulation of the simulated PRISM triplet (one orbit arc, "
                      f"{len(job.images)} images, {len(job.cameras)} cameras)")


def write_product_job(folder: Folder, control: ProductControl, name: str, product_name: str = "product.XML") -> str:
    """Job on a real vendor product with simulated control (scenarios.product_control): the
    product file is copied into the folder; observations in the product's own pixel
    convention (pixel_origin = its first pixel centre); ground control in geographic 3D
    coordinates (EPSG:4979: longitude, latitude, ellipsoidal height); the attitude bias and
    drift and the across-track focal-plane scale free, the line-time offset weighted
    (0 +- 100 us: along track it moves the image as the pitch bias does), the across-track
    offset fixed (it moves the image as the roll bias does)."""
    import shutil
    im = cast(MetadataImage, control.image)
    os.makedirs(folder, exist_ok=True)
    shutil.copyfile(im.path, os.path.join(folder, product_name))
    col, row = im.to_vendor(control.C, control.L)
    origin = int(round(im.pixel_origin))
    write_observations(os.path.join(folder, "observations.csv"), control.ids, ["product"] * len(control.ids),
                       np.zeros(len(control.ids), dtype=int), col, row, np.full(len(control.ids), control.sigma_px))
    crs = "EPSG:4979"
    x, y, z = from_ecef(crs, control.X)
    write_ground(os.path.join(folder, "ground.csv"), control.ids, np.stack([x, y, z], -1),
                 np.full((len(control.ids), 3), control.sigma_ground), control.roles)
    free = "free"
    doc = {"kind": "orientation", "name": name,
           "images": [{"id": "product", "product": product_name,
                       "corrections": {"attitude": {n: free for n in ("roll", "pitch", "yaw", "roll_rate",
                                                                      "pitch_rate", "yaw_rate")},
                                       "time_offset": {"dt": {"mode": WEIGHTED, "value": 0.0, "sigma": 1e-4}},
                                       "focal_plane": {"across_scale": free},
                                       "tau_ref_s": control.tau_ref}}],
           "observations": [{"file": "observations.csv", "pixel_origin": origin}],
           "ground_control": [{"file": "ground.csv", "crs": crs}],
           "solver": {"max_iterations": 100}, "output": {"folder": "result"}}
    write_truth(folder, control.truth)
    return _write_job(folder, doc, f"real product {os.path.basename(im.path)} with simulated control: "
                      "attitude bias, drift and focal-plane scale to recover")


def write_jitter_job(folder: Folder, scene: JitterScene, jitter_table: Mapping[str, Any], name: str = "jitter",
                     kind: str = "strip") -> str:
    """Job of a jitter scene (scenarios.jitter: the staggered PRISM-like focal plane, one image
    "nadir"): the sensor defined as the PRISM nadir mosaic with the CCD stagger, the K1
    platform initialised from the metadata (the smooth attitude without the jitter), the
    image's [images.jitter] table `jitter_table`, the GCPs, DEM-tied tie points and
    checkpoints in ECEF (EPSG:4978); up to 400 LM iterations (the K1 position and attitude,
    nearly collinear over the narrow field, take 150-210 small steps on this scene, with or
    without the jitter). `kind`: the job kind (jitter is estimated in strip jobs; another kind is refused)."""
    os.makedirs(folder, exist_ok=True)
    o = scene.obs
    write_observations(os.path.join(folder, "observations.csv"), o["ids"], ["nadir"] * len(o["ids"]), o["ccd"],
                       o["C"], o["L"], o["sigma"])
    gcps = set(scene.gcp_ids)
    write_ground(os.path.join(folder, "ground.csv"), scene.ids, scene.X_survey, scene.sigma,
                 ["GCP" if p in gcps else "checkpoint" for p in scene.ids])
    ref, cam = cast(OrbitalTruthPlatform, scene.reference), cast(Camera, scene.camera)
    s = ref.arc.state(np.array([ref.t_first]))[0]
    stagger = [float(dx / cam.pixel_size) for dx in cam.layout.dx]
    doc = {"kind": kind, "name": name,
           "sensor": {"name": "STAGGERED", "focal_length_m": cam.focal_length, "pixel_size_m": cam.pixel_size,
                      "line_period_s": cam.line_period, "lines": cam.n_lines,
                      "mosaic": {"ccds": 4, "detectors": 4992, "overlap": 32, "image_columns": 14496,
                                 "stagger_px": stagger}},
           "images": [{"id": "nadir", "platform": "K1",
                       "metadata": {"position_m": list(s[:3]), "velocity_m_s": list(s[3:]),
                                    "rotation": [list(r) for r in ref.rotation(np.zeros(1))[0]]},
                       "jitter": jitter_table}],
           "observations": [{"file": "observations.csv"}],
           "ground_control": [{"file": "ground.csv", "crs": "EPSG:4978"}],
           "solver": {"max_iterations": 400}, "output": {"folder": "result"}}
    return _write_job(folder, doc, f"strip job of the simulated staggered PRISM-like focal plane with jitter "
                      f"({cam.n_lines} lines)")


VENTOUX_SIGMA_M = 10.0       # SRTM's 16 m LE90 (absolute, 90 %) as a 1-sigma: 16 / 1.645


def write_ventoux_job(folder: Folder, right_rpc: str = "right_image_bias.geom", sigma_m: float | None = VENTOUX_SIGMA_M,
                      window_px: float = 100.0, filename: str = "job.toml", right_free: bool = True,
                      ground: str | None = None) -> str:
    """The strip job of the real Ventoux pair (scenarios.ventoux), its files copied into
    `folder`: two RPC images with their pixels (`image`), the left image's bias fixed (the
    datum), the right one's offsets (a0, b0) free (`right_free` False: fixed too, a plain
    intersection of the RPCs as given); [dem] the SRTM tile above the EGM96 geoid
    with height priors of `sigma_m` [m] on the tie points (None: no prior); [matching] with a
    search half-window of `window_px` [px] (the 60-line bias of right_image_bias.geom, about 90 m of
    height, lies inside 100 px); observations.csv is what `pbcal match` writes; the job is
    `filename` in `folder` (the files are copied once per folder); `ground`: a ground-control
    CSV in `folder` (EPSG:4979: lon, lat, ellipsoidal height), e.g. with reference chips."""
    import shutil
    from pbcal.scenarios.ventoux import VENTOUX_FILES, ventoux_file
    os.makedirs(folder, exist_ok=True)
    for name in VENTOUX_FILES:
        if not os.path.exists(os.path.join(folder, name)):
            shutil.copyfile(ventoux_file(name), os.path.join(folder, name))
    fixed = {n: "fixed" for n in ("a0", "b0")}
    dem: dict[str, Any] = {"file": "N44E005.hgt", "geoid": "egm96_15.gtx"}
    if sigma_m is not None:
        dem["sigma_m"] = sigma_m
    doc = {"kind": "strip", "name": "ventoux",
           "images": [{"id": "left", "rpc": "left_image.geom", "image": "left_image.tif", "bias": fixed},
                      {"id": "right", "rpc": right_rpc, "image": "right_image.tif",
                       "bias": {"model": "offset"} if right_free else fixed}],
           "observations": [{"file": "observations.csv"}],
           "dem": dem,
           "matching": {"window_px": window_px},
           "output": {"folder": "result"}}
    if ground is not None:
        doc["ground_control"] = [{"file": ground, "crs": "EPSG:4979"}]
    return _write_job(folder, doc, f"the real Pleiades pair over Mont Ventoux, right RPC {right_rpc}; first "
                      f"pbcal match {filename} -o observations.csv", filename)
