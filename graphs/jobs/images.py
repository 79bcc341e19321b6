"""Cameras, orbit arcs and images of a job file, by source, as parts of an Adjustment.

Cameras: one ``[sensor]`` with its ``[camera]`` blocks (the camera is named after the
sensor), or ``[[cameras]]`` tables {name, sensor = {...}, interior, ccd, ccd<i>, mounting}.
A vendor product brings its own camera, named after the image; its ``[images.camera]``
table sets the blocks of a focal-plane product (WorldView: interior, ccd, ccd<i>).

Orbit arcs (``[[arcs]]``): name, epoch_state = [X, Y, Z, VX, VY, VZ] (ECEF state at arc
time 0, m and m/s), span_s = [t_start, t_end] (arc times the propagation covers, s),
j2 (default true), parameters = {X0 = spec, ...} (modes of the epoch state, default fixed).

An image's source is exactly one of:
- ``platform`` + ``metadata`` (position_m, velocity_m_s, rotation at line 0): a
  position-rotation model (K1 K2 J2-1 J2-2; in an orientation job also ON1 ON2 P1 P2) with
  initial values from the metadata and optional ``parameters`` overriding modes;
- ``platform`` + ``parameters``: any registered model with every trajectory and attitude
  parameter given with its value (orbit data and star tracker values as weighted priors);
- ``arc`` + ``t_first_s`` (arc time of line 0) + ``parameters`` (the roll/pitch/yaw
  polynomial of the orbit-attitude composition, every value given): a view of a shared arc;
- ``product`` (a vendor metadata file: Pleiades or SPOT6 DIMAP, SPOT5 DIMAP, DigitalGlobe ISD
  XML) + optional ``[images.corrections]``: attitude = {roll, pitch, yaw, roll_rate,
  pitch_rate, yaw_rate specs} (default weighted 0 +- 10 arcsec, 0 +- 1 arcsec/s),
  time_offset = {dt = spec} (default weighted 0 +- 1e-4 s), focal_plane = {across_scale,
  across_offset specs} (default: no focal-plane correction), tau_ref_s (epoch of the
  attitude biases, default the centre line). Angles in rad, rates in rad/s;
- ``rpc`` (an RPC file in any form of scenarios.rpc.read_rpc, scenarios.rpc_source.read_rpc_file)
  + optional ``[images.bias]``: model = "offset" | "drift" | "affine" (default "offset";
  factors.rpc_image.BIAS_MODELS, Grodecki & Dial 2003) and a0 .. b2 = spec (the model's
  parameters free by default, the others fixed at 0). An RPC image brings its own camera
  (one CCD, the RPC's normalisation domain as the image size), named after the image.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.orbit_attitude import OrbitAttitudePlatform
from pbcal.factors.parameters import FIXED, ParameterBlock
from pbcal.factors.platform_models import PlatformModel
from pbcal.factors.platforms import platform as platform_of, PLATFORMS
from pbcal.factors.rpc_image import BIAS_MODELS, bias_block
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY, ImageModel

from ..adjustment.problem import CameraBlocks, ImageBlocks, OrbitArc
from .schema import (CAMERA_KEYS, TABLES, apply_camera_specs, apply_specs, band_blocks_of, camera_blocks,
                         name_of, sensor_of, spec_value,
                         state_bounds)
from ..builders.product import correction_blocks, focal_plane_block, product_image
from ..builders.rpc_product import rpc_image
from pbcal.scenarios.readers import read_product
from pbcal.scenarios.rpc_source import read_rpc_file
from pbcal.scenarios.triplet import arc_platform

if TYPE_CHECKING:
    from pbcal.scenarios.readers.metadata import MetadataImage
    from pbcal.scenarios.rpc import RPC

    from ..adjustment.ground import ImageMeasurements
    from .schema import Doc

SOURCES = ("metadata", "parameters", "arc", "product", "rpc")
MAX_PRODUCT_BYTES = 64_000_000


def cameras_of(doc: Doc, d: Mapping[str, Any], mounting_allowed: bool = True) -> dict[str, tuple[str, CameraBlocks]]:
    """{camera name: (sensor name, CameraBlocks)} of the job (module docstring); {} when the
    job has neither (every image then must be a product)."""
    if "cameras" in d:
        if "sensor" in d or "camera" in d:
            raise doc.err("cameras", "give either [sensor] with [camera], or [[cameras]], not both")
        out: dict[str, tuple[str, CameraBlocks]] = {}
        for i, t in enumerate(doc.get(d, "cameras", "", list)):
            w = f"cameras[{i}]"
            t = doc.table(t, w)
            name = name_of(doc, doc.get(t, "name", w, str), f"{w}.name")
            if name in out:
                raise doc.err(f"{w}.name", f"duplicate camera name {name!r}")
            sensor, cam = sensor_of(doc, doc.get(t, "sensor", w, dict), f"{w}.sensor")
            blocks = {k: v for k, v in t.items() if k not in TABLES["[[cameras]]"] - CAMERA_KEYS}
            interior, ccds, mount = camera_blocks(doc, blocks, cam, w, mounting_allowed)
            out[name] = (sensor, CameraBlocks(name, cam, interior, ccds, mount,
                                              bands=band_blocks_of(doc, blocks, cam, w)))
        if not out:
            raise doc.err("cameras", "needs at least one camera")
        return out
    if "sensor" not in d:
        if "camera" in d:
            raise doc.err("camera", "camera blocks need a [sensor]")
        return {}
    sensor, cam = sensor_of(doc, doc.get(d, "sensor", "", dict))
    interior, ccds, mount = camera_blocks(doc, d.get("camera", {}), cam, "camera", mounting_allowed)
    return {sensor: (sensor, CameraBlocks(sensor, cam, interior, ccds, mount,
                                          bands=band_blocks_of(doc, d.get("camera", {}), cam)))}


def arcs_of(doc: Doc, d: Mapping[str, Any]) -> dict[str, tuple[OrbitArcPropagator, OrbitArc]]:
    """{arc name: (OrbitArcPropagator, OrbitArc)} of the [[arcs]] tables."""
    out: dict[str, tuple[OrbitArcPropagator, OrbitArc]] = {}
    for i, t in enumerate(doc.get(d, "arcs", "", list, required=False, default=[])):
        w = f"arcs[{i}]"
        doc.table(t, w, TABLES["[[arcs]]"])
        name = name_of(doc, doc.get(t, "name", w, str), f"{w}.name")
        if name in out:
            raise doc.err(f"{w}.name", f"duplicate arc name {name!r}")
        state = doc.vector(t, "epoch_state", w, 6)
        state_bounds(doc, f"{w}.epoch_state", state[:3], state[3:])
        span = doc.vector(t, "span_s", w, 2)
        if not span[0] < 0 < span[1] or span[1] - span[0] > 86400.0:
            raise doc.err(f"{w}.span_s", f"must contain the epoch (t = 0) and last at most a day, got "
                          f"{span.tolist()}")
        j2 = doc.get(t, "j2", w, bool, required=False, default=True)
        prop = OrbitArcPropagator(span[0], span[1], j2=j2)
        n = len(OrbitArcPropagator.names)
        block = ParameterBlock(OrbitArcPropagator.names, state, [FIXED] * n, units=OrbitArcPropagator.units)
        block = apply_specs(doc, block, t.get("parameters", {}), f"{w}.parameters")
        state_bounds(doc, f"{w}.parameters", block.values[:3], block.values[3:])   # values the specs set
        out[name] = (prop, OrbitArc(name, block))
    return out


# sources that give an image's whole geometry: (keys they exclude, why, their own correction
# table, why it needs the source), in the order they are tried
_WHOLE_GEOMETRY = {
    "rpc": (("product", "platform", "metadata", "arc", "parameters", "corrections", "camera", "jitter"),
            "an RPC image takes its geometry from the RPC; give its bias compensation in [images.bias]",
            "bias", "a bias compensation applies to RPC images (rpc = FILE) only"),
    "product": (("platform", "metadata", "arc", "parameters"),
                "a product image takes its geometry from the product; give corrections in [images.corrections]",
                "corrections", "corrections apply to product images only"),
}


def source_of(doc: Doc, im: Mapping[str, Any], w: str) -> str:
    """Which source an image table gives (module docstring)."""
    for source, (excluded, why, own, why_own) in _WHOLE_GEOMETRY.items():
        if source in im:
            given = [k for k in excluded if k in im]
            if given:
                raise doc.err(f"{w}.{given[0]}", why)
            return source
        if own in im:
            raise doc.err(f"{w}.{own}", why_own)
    if "arc" in im:
        for k in ("platform", "metadata"):
            if k in im:
                raise doc.err(f"{w}.{k}", "an image on an orbit arc takes its trajectory from the arc")
        return "arc"
    if "platform" not in im:
        raise doc.err(w, "needs a source: platform (with metadata or parameters), arc or product")
    return "metadata" if "metadata" in im else "parameters"


def _blocks_with_values(doc: Doc, im: Mapping[str, Any], w: str,
                        names_units: Sequence[tuple[tuple[str, ...], tuple[str, ...]]],
                        model: str) -> list[ParameterBlock]:
    """Blocks of the given parameter layouts, every parameter's value given in `parameters`."""
    specs = doc.table(doc.get(im, "parameters", w, dict), f"{w}.parameters")
    blocks = []
    for names, units in names_units:
        missing = [n for n in names if n not in specs or spec_value(specs[n]) is None]
        if missing:
            raise doc.err(f"{w}.parameters", f"needs a value for every {model} parameter; missing "
                          f"{', '.join(missing)}")
        b = ParameterBlock(names, np.zeros(len(names)), [FIXED] * len(names), units=units)
        blocks.append(apply_specs(doc, b, {n: specs[n] for n in names}, f"{w}.parameters"))
    known = {n for names, _ in names_units for n in names}
    extra = sorted(set(specs) - known)
    if extra:
        raise doc.err(f"{w}.parameters.{extra[0]}", f"model {model} has no such parameter")
    return blocks


def parameter_image(doc: Doc, im: Mapping[str, Any], w: str, iid: str, camera: str,
                    measurements: ImageMeasurements) -> ImageBlocks:
    """ImageBlocks of a `platform` + `parameters` image (any registered model)."""
    model = doc.get(im, "platform", w, str)
    if model not in PLATFORMS:
        raise doc.err(f"{w}.platform", f"unknown platform model {model!r}; models: {', '.join(PLATFORMS)}")
    platform = cast(PlatformModel | OrbitAttitudePlatform, platform_of(model))   # registered: these two kinds
    if platform.frame != "ecef":
        raise doc.err(f"{w}.platform", f"model {model} works in a local frame; with several images use an ECEF "
                      f"model (K1 K2 J2-1 J2-2 OA-P OA-K OA-J2)")
    traj, att = _blocks_with_values(doc, im, w, [(platform.trajectory.names, platform.trajectory.units),
                                                 (platform.attitude.names, platform.attitude.units)], model)
    return ImageBlocks(iid, camera, platform, {TRAJECTORY: traj, ATTITUDE: att}, measurements)


def arc_image(doc: Doc, im: Mapping[str, Any], w: str, iid: str, camera: str, cam_blocks: CameraBlocks,
              arcs: Mapping[str, tuple[OrbitArcPropagator, OrbitArc]], measurements: ImageMeasurements) -> ImageBlocks:
    """ImageBlocks of an image on a shared orbit arc."""
    name = doc.get(im, "arc", w, str)
    if name not in arcs:
        raise doc.err(f"{w}.arc", f"unknown arc {name!r}; arcs: {', '.join(arcs) or 'none ([[arcs]])'}")
    t_first = doc.get(im, "t_first_s", w, float)
    if not arcs[name][0].t_start <= t_first <= arcs[name][0].t_end:
        raise doc.err(f"{w}.t_first_s", f"{t_first:g} s lies outside arc {name}'s span [{arcs[name][0].t_start:g}, "
                      f"{arcs[name][0].t_end:g}] s")
    prop = arcs[name][0]
    try:
        platform = arc_platform(prop, t_first, cam_blocks.camera, name=f"arc-{name}")
    except ValueError as exc:
        raise doc.err(f"{w}.t_first_s", f"{exc} (arcs[{name}].span_s must cover the image)") from None
    (att,) = _blocks_with_values(doc, im, w, [(platform.attitude.names, platform.attitude.units)], "orbit-attitude")
    return ImageBlocks(iid, camera, platform, {ATTITUDE: att}, measurements, arc=name)


def _correction_specs(doc: Doc, corr: Any, w: str, image: MetadataImage
                      ) -> tuple[ParameterBlock, ParameterBlock, ParameterBlock | None, float | None]:
    corr = doc.table(corr, w, TABLES["[images.corrections]"])
    att, dt = correction_blocks()
    att = apply_specs(doc, att, corr.get("attitude", {}), f"{w}.attitude")
    dt = apply_specs(doc, dt, corr.get("time_offset", {}), f"{w}.time_offset")
    fp = None
    if "focal_plane" in corr:
        fp = apply_specs(doc, focal_plane_block(), corr["focal_plane"], f"{w}.focal_plane")
    tau_ref = doc.get(corr, "tau_ref_s", w, float, required=False)
    if tau_ref is not None:
        camera = cast(ImageModel, image.model).camera      # a reader's model is an ImageModel
        span = abs(camera.n_lines * camera.line_period)
        if not -span <= tau_ref <= 2 * span:
            raise doc.err(f"{w}.tau_ref_s", f"{tau_ref} s lies far outside the image's {span:.3f} s")
    return att, dt, fp, tau_ref


def read_product_of(doc: Doc, im: Mapping[str, Any], w: str, base: str) -> MetadataImage:
    """The MetadataImage of a product image (errors name the key)."""
    path = os.path.join(base, os.path.expanduser(doc.get(im, "product", w, str)))
    if not os.path.exists(path):
        raise doc.err(f"{w}.product", f"file not found: {path}")
    if not os.path.isfile(path):
        raise doc.err(f"{w}.product", f"{path} is not a regular file (a folder or a device?)")
    if os.path.getsize(path) > MAX_PRODUCT_BYTES:
        raise doc.err(f"{w}.product", f"{path} is {os.path.getsize(path) / 1e6:.0f} MB; vendor metadata files are "
                      f"far smaller (at most {MAX_PRODUCT_BYTES / 1e6:.0f} MB accepted)")
    try:
        return read_product(path)
    except (ValueError, OSError) as exc:
        raise doc.err(f"{w}.product", f"cannot read the product: {exc}") from None


def product_of(doc: Doc, im: Mapping[str, Any], w: str, iid: str, image: MetadataImage,
               measurements: ImageMeasurements) -> tuple[CameraBlocks, ImageBlocks]:
    """(CameraBlocks, ImageBlocks) of a product image with its corrections and camera specs."""
    att, dt, fp, tau_ref = _correction_specs(doc, im.get("corrections", {}), f"{w}.corrections", image)
    cam, img = product_image(iid, image, measurements, att, dt, fp, tau_ref)
    if "camera" in im:
        if cam.interior is None:
            raise doc.err(f"{w}.camera", "this product's interior is given as look angles: calibrate it with "
                          "[images.corrections] focal_plane")
        interior, ccds, _ = apply_camera_specs(doc, im["camera"], cam.interior, list(cam.ccds or ()), None,
                                               f"{w}.camera")
        cam = CameraBlocks(cam.name, cam.camera, interior, ccds, interior_model=cam.interior_model)
    return cam, img


def read_rpc_of(doc: Doc, im: Mapping[str, Any], w: str, base: str) -> RPC:
    """The RPC of an RPC image (errors name the key and the file)."""
    path = os.path.join(base, os.path.expanduser(doc.get(im, "rpc", w, str)))
    try:
        return read_rpc_file(path)
    except ValueError as exc:
        raise doc.err(f"{w}.rpc", str(exc)) from None


def rpc_of(doc: Doc, im: Mapping[str, Any], w: str, iid: str, rpc: RPC,
           measurements: ImageMeasurements) -> tuple[CameraBlocks, ImageBlocks]:
    """(CameraBlocks, ImageBlocks) of an RPC image with its [images.bias] (module docstring)."""
    specs = dict(doc.table(im.get("bias", {}), f"{w}.bias", TABLES["[images.bias]"]))
    model = doc.get(specs, "model", f"{w}.bias", str, required=False, default="offset")
    if model not in BIAS_MODELS:
        raise doc.err(f"{w}.bias.model", f"unknown bias model {model!r}; models: {', '.join(BIAS_MODELS)}")
    specs.pop("model", None)
    return rpc_image(iid, rpc, measurements, apply_specs(doc, bias_block(model), specs, f"{w}.bias"))
