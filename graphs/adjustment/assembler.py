"""The one assembler: every job (single-image orientation, calibration run, strip, vendor
product adjustment) is an ``Adjustment`` made of cameras, images, orbit arcs, ground
points and observations, and ``assemble`` is the only place that builds its factor graph.

Parts:
- ``CameraBlocks``: a camera (focal plane, line period) with its interior, per-CCD and
  mounting blocks, shared by every image of that camera; optionally its own interior model
  (a vendor product's look angles, possibly with a focal-plane correction); for a
  multi-band camera one band-alignment block per band (factors.band_alignment; the
  reference band's stays fixed, default all fixed at zero).
- ``ImageBlocks``: an image with its platform (any model following factors.platforms'
  protocol: the position-rotation and orbit-attitude models, a view of a shared orbit arc,
  a vendor ephemeris/attitude with correction blocks; or an RPC product, factors.rpc_image.RpcSensor,
  whose model is an RpcImageModel with its rpc_bias block), its own blocks by role, the
  parameter-free part of its state (`fixed`: e.g. a product's own interior state) and its
  measurements (orientation.ImageMeasurements, pbcal pixel convention).
- ``OrbitArc``: the epoch-state block of a propagated orbit shared by the images on it.
- Ground points (orientation.GroundPoints, ECEF with E, N, U sigmas): GCPs enter as Point3
  variables with their survey prior (covariance rotated from the local E, N, U frame to the
  object frame), measured points without coordinates as tie points initialised by the
  least-squares multi-ray intersection of their metadata rays, argmin_X sum_k
  |(I - d_k d_k^T)(X - o_k)|^2; checkpoints stay out of the graph.

Factors: one collinearity factor per observation of a GCP or tie point (ImageObservations,
one vectorised evaluation per image and Values; a multi-band image's observations carry
their band, so a feature measured in several bands and no ground coordinates is a tie point
across bands, intersected from its rays of all bands and images), the GCP priors, the priors of weighted
parameters (variables.Variables) and optional joint Gaussian priors over several parameters
(`joint_priors`: labels, mean, covariance; e.g. a previous calibration run's estimates with
their full covariance). Keys and labels come from keys.BlockId (made here, once).
Ordering: ground points first, then the image blocks, the orbit arcs and the camera blocks
(mounting, interior, CCDs, bands), so that the non-point blocks sit in the root of the Bayes tree.
``Assembled.error`` is graph.error evaluated from the batches' vectorised residuals, and
``Assembled.linearize`` graph.linearize built from their vectorised Jacobians (bulk_linear).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, cast

import gtsam
import numpy as np
import numpy.typing as npt

from pbcal.factors.band_alignment import BAND
from pbcal.factors.collinearity_factor import ImageObservations, PointTable
from pbcal.factors.frames import EcefFrame, TopocentricFrame, ecef_to_geodetic
from pbcal.factors.height_prior import height_prior_factor
from pbcal.factors.interior import CCD, INTERIOR, InteriorModel
from pbcal.factors.jitter import JITTER, JitteredPlatform
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.parameters import FIXED, ParameterBlock
from pbcal.factors.rpc_image import RPC_BIAS, RpcImageModel, RpcSensor
from pbcal.factors.sensor_model import TRAJECTORY, ImageModel

from .variables import Variables
from .bulk_linear import BulkLinearization
from .optimizer import key_dimensions
from .schur import PointSchur
from .ground import add_gcp_priors, check_ground, check_in_scene, rows_by_point, validate_measurements
from .jitter_graph import check_image, knot_priors, knot_variables
from .problem import Adjustment, ImageBlocks
from .tie_points import initial_tie_points, surface_tie_points
from .joint_prior import joint_prior_entries, joint_prior_factor
from .keys import (BlockId, attitude_key, band_key, ccd_key, focal_plane_key, interior_key, mounting_key,
                   orbit_key, point_key, rpc_bias_key, time_offset_key, trajectory_key)

if TYPE_CHECKING:
    from pbcal.factors.collinearity_factor import BlockKey

    from .variables import Solution
    from .robust import MEstimator

# {role: key, or None for a block without variables; JITTER: the knot keys in time order}
ImageKeys = dict[str, Any]
# {INTERIOR: key or None, CCD: [key or None per CCD], MOUNTING: key or None, BAND: [key or None per band]}
CameraKeys = dict[str, Any]

# image-level role -> (key function of the image index, label kind)
IMAGE_KEYS = {TRAJECTORY: trajectory_key, "attitude": attitude_key, "attitude_correction": attitude_key,
              "time_offset": time_offset_key, "focal_plane_correction": focal_plane_key, RPC_BIAS: rpc_bias_key}


@dataclass
class Assembled:
    adjustment: Adjustment
    values: gtsam.Values
    priors: gtsam.NonlinearFactorGraph   # the prior factors alone (GCPs, parameters, joint priors)
    variables: Variables
    block_ids: list[tuple[BlockId, ParameterBlock]]   # every block, variable or not
    point_keys: dict[str, int]           # point id -> key (GCPs seen, tie points)
    tie_ids: list[str]
    batches: list[tuple[str, ImageObservations, np.ndarray]]   # (image name, observations, measurement rows)
    models: dict[str, ImageModel]        # image name -> model
    image_keys: dict[str, ImageKeys]     # image name -> {role: key or None; JITTER: the knot keys}
    # camera name -> {INTERIOR: key, CCD: [keys], MOUNTING: key, BAND: [keys]}
    camera_keys: dict[str, CameraKeys]
    nonpoint_keys: list[int]             # elimination (and covariance) order of the non-point blocks
    n_rows: int                          # observation rows
    n_prior: int                         # prior rows
    local: TopocentricFrame              # E, N, U of sigmas and checkpoint errors
    frame: EcefFrame | TopocentricFrame
    bulk: BulkLinearization | None = field(default=None, repr=False)   # made on first use
    _schur: PointSchur | Literal[False] | None = field(default=None, repr=False)   # False: does not apply
    _graph: gtsam.NonlinearFactorGraph | None = field(default=None, repr=False)

    @property
    def graph(self) -> gtsam.NonlinearFactorGraph:
        """The factor graph (the definition of the model): one CustomFactor per observation
        (ImageObservations.factors), then the prior factors; built on first use (the solve
        step itself works from the batches' vectorised evaluation and does not need it)."""
        if self._graph is None:
            graph = gtsam.NonlinearFactorGraph()
            for _, batch, _ in self.batches:
                for f in batch.factors(robust=self.adjustment.robust):
                    graph.add(f)
            for i in range(self.priors.size()):
                graph.add(self.priors.at(i))
            self._graph = graph
        return self._graph

    @property
    def schur(self) -> PointSchur | Literal[False]:
        """schur.PointSchur of this graph (points eliminated first as 3x3 blocks) when its
        structure applies (PointSchur.applies: tie points or many points, every prior on one
        point or on non-point keys only), else False: the LM loop then eliminates the bulk graph in GTSAM."""
        if self._schur is None:
            ok = PointSchur.applies(self.priors, self.point_keys.values(), [self.point_keys[p] for p in self.tie_ids])
            self._schur = PointSchur(self.batches, self.priors, list(self.point_keys.values()), self.nonpoint_keys,
                                     key_dimensions(self.values), self.adjustment.robust, self.linearize) if ok else False
        return self._schur

    def error(self, values: gtsam.Values) -> float:
        """graph.error(values) without a callback per observation: 0.5 sum |r / sigma|^2 from
        the batches' vectorised evaluation plus the prior factors' error: with the structured
        solve (schur), which holds its own whitened rows, the residuals alone
        (ImageObservations.residuals), else the evaluation with its Jacobians, cached per
        Values so that the bulk linearization at an accepted step reuses it; with a robust kernel rho,
        sum rho(|r / sigma|) (GTSAM's robust loss of the whitened residual's norm)."""
        kernel = cast("MEstimator | None", self.adjustment.robust)
        e = self.priors.error(values)
        for _, batch, _ in self.batches:
            if kernel is None:
                r = (batch.residuals(values) if self.schur else batch.evaluate(values)[0]) / batch.sigma[:, None]
                e += 0.5 * float(np.sum(r * r))
            else:
                e += sum(kernel.loss(x) for x in batch.whitened_norms(values).tolist())
        return e

    def linearize(self, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
        """graph.linearize(values) without a callback per observation (bulk_linear: one
        JacobianFactor per ground point with A = J / sigma, b = -r / sigma from the batches'
        vectorised evaluation, reweighted by sqrt(w(|r / sigma|)) under a robust kernel, then
        the priors linearised by GTSAM); same error, Jacobian (rows permuted) and normal
        equations."""
        if self.bulk is None:
            self.bulk = BulkLinearization(self.batches, self.priors, self.adjustment.robust)
        return self.bulk.linearize(values)

    def hessian_diagonal(self, linear: gtsam.GaussianFactorGraph) -> dict[int, np.ndarray] | None:
        """diag(J'J) per key of `linear` when it is the last graph self.linearize built (from the
        vectorised Jacobians), else None (optimizer.levenberg_marquardt's `diagonal`)."""
        return None if self.bulk is None else self.bulk.diagonal(linear)

    @property
    def ordering(self) -> gtsam.Ordering:
        """Elimination ordering: the ground points, then nonpoint_keys."""
        o = gtsam.Ordering()
        for k in list(self.point_keys.values()) + self.nonpoint_keys:
            o.push_back(k)
        return o

    def state(self, image: str, solved: Mapping[int, ParameterBlock] | None = None) -> dict[str, np.ndarray]:
        """Full model state of `image` (name) at the initial values, or at `solved`
        ({key: block}, Variables.estimated)."""
        img = next(i for i in self.adjustment.images if i.name == image)
        return image_state(self.adjustment, img, solved or {}, self.image_keys[image],
                           self.camera_keys[img.camera])


def image_state(adj: Adjustment, img: ImageBlocks, solved: Mapping[int, ParameterBlock], image_keys: Mapping[str, Any],
                camera_keys: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Full model state of `img`: its own blocks, its arc's epoch state, its camera's blocks
    and its fixed state; a block whose key is in `solved` ({key: block}) at its solved values."""
    cam = next(c for c in adj.cameras if c.name == img.camera)
    arcs = {a.name: a for a in adj.arcs}

    def pick(key: int | None, block: ParameterBlock) -> np.ndarray:
        return (solved[key] if key is not None and key in solved else block).values

    s = {role: np.asarray(v, dtype=float) for role, v in img.fixed.items()}
    for role, block in img.blocks.items():
        s[role] = pick(image_keys.get(role), block)
    if img.arc is not None:
        s[TRAJECTORY] = pick(image_keys.get(TRAJECTORY), arcs[img.arc].state)
    if img.jitter is not None:
        s[JITTER] = np.stack([pick(k, b) for k, b in zip(image_keys.get(JITTER) or [None] * len(img.jitter.knots),
                                                         img.jitter.knots)])
    if cam.interior is not None:
        s[INTERIOR] = pick(camera_keys.get(INTERIOR), cam.interior)
    if cam.ccds is not None:
        s[CCD] = np.stack([pick(k, b) for k, b in zip(camera_keys.get(CCD) or [None] * len(cam.ccds), cam.ccds)])
    if cam.mounting is not None:
        s[MOUNTING] = pick(camera_keys.get(MOUNTING), cam.mounting)
    bands = cam.band_blocks()
    if bands:
        s[BAND] = np.stack([pick(k, b) for k, b in zip(camera_keys.get(BAND) or [None] * len(bands), bands)])
    return s


def _unique(what: str, names: Iterable[str]) -> None:
    seen: set[str] = set()
    dup: set[str] = set()
    for n in names:
        (dup if n in seen else seen).add(n)
    if dup:
        raise ValueError(f"repeated {what} name(s) {', '.join(sorted(map(str, dup)))}")


def image_models(adj: Adjustment, validate: bool = True) -> dict[str, ImageModel]:
    """{image name: ImageModel} of an Adjustment; `validate`: check the measurements and
    the blocks against the models (assemble does)."""
    return _models(adj, adj.frame or EcefFrame(), validate)


def _models(adj: Adjustment, frame: EcefFrame | TopocentricFrame, validate: bool = True) -> dict[str, ImageModel]:
    cams = {c.name: c for c in adj.cameras}
    arcs = {a.name for a in adj.arcs}
    models: dict[str, ImageModel] = {}
    for img in adj.images:
        if img.camera not in cams:
            raise ValueError(f"image {img.name}: unknown camera {img.camera!r}; cameras: {', '.join(cams)}")
        if img.arc is not None and img.arc not in arcs:
            raise ValueError(f"image {img.name}: unknown arc {img.arc!r}; arcs: {', '.join(arcs) or 'none'}")
        cam = cams[img.camera]
        if validate:
            validate_measurements(cam.camera, img.measurements)
        own = dict(img.blocks)
        if img.arc is not None:
            own[TRAJECTORY] = next(a.state for a in adj.arcs if a.name == img.arc)
        for role, names in img.platform.blocks.items():
            if role == MOUNTING:
                if cam.mounting is None:
                    raise ValueError(f"image {img.name}: model {img.platform.name} needs the camera's mounting block")
                continue
            block = own.get(role)
            if block is None:
                raise ValueError(f"image {img.name}: model {img.platform.name} needs a {role} block "
                                 f"({', '.join(names)})")
            if tuple(block.names) != tuple(names):
                raise ValueError(f"image {img.name}: {role} block {block.names} does not match model "
                                 f"{img.platform.name} {tuple(names)}")
        if isinstance(img.platform, RpcSensor):
            if img.jitter is not None:
                raise ValueError(f"image {img.name}: an RPC image has no attitude to add jitter to")
            models[img.name] = RpcImageModel(cam.camera, img.platform, frame)
            continue
        platform = img.platform if img.jitter is None else JitteredPlatform(img.platform, img.jitter.spline)
        models[img.name] = ImageModel(cam.camera, platform, frame, cam.interior_model or InteriorModel(cam.camera))
    used = {img.arc for img in adj.images if img.arc is not None}
    unused = [a for a in arcs if a not in used]
    if unused:
        raise ValueError(f"arc(s) {', '.join(sorted(unused))} have no image")
    return models


def _variables(adj: Adjustment, models: Mapping[str, ImageModel]
               ) -> tuple[Variables, list[tuple[BlockId, ParameterBlock]], dict[str, ImageKeys], dict[str, CameraKeys],
                          dict[str, int | None]]:
    """Register every block under its BlockId (keys module docstring)."""
    var = Variables()
    block_ids: list[tuple[BlockId, ParameterBlock]] = []

    def add(bid: BlockId, block: ParameterBlock) -> int | None:
        block_ids.append((bid, block))
        return var.add(bid, block)

    many_images, many_cameras = len(adj.images) > 1, len(adj.cameras) > 1
    reads_mounting = {img.camera for img in adj.images if MOUNTING in models[img.name].platform.blocks}
    camera_keys: dict[str, CameraKeys] = {}
    for c, cam in enumerate(adj.cameras):
        def bid(kind: str, key: int, ccd: int | None = None, band: str | None = None) -> BlockId:
            return BlockId(kind, cam.name, key, many_cameras, ccd, band)
        camera_keys[cam.name] = {
            BAND: [add(bid(BAND, band_key(b, c), band=name), blk)
                   for b, (name, blk) in enumerate(zip(cam.camera.band_names, cam.band_blocks()))],
            INTERIOR: None if cam.interior is None else add(bid("interior", interior_key(c)), cam.interior),
            CCD: [add(bid("ccd", ccd_key(i, c), i), b) for i, b in enumerate(cam.ccds or [])],
            MOUNTING: (add(bid("mounting", mounting_key(c)), cam.mounting)
                       if cam.mounting is not None and cam.name in reads_mounting else None)}
    arc_keys = {a.name: add(BlockId("orbit", a.name, orbit_key(n), True), a.state)
                for n, a in enumerate(adj.arcs)}
    image_keys: dict[str, ImageKeys] = {}
    for j, img in enumerate(adj.images):
        keys: ImageKeys = {}
        for role, block in img.blocks.items():
            if role not in IMAGE_KEYS:
                raise ValueError(f"image {img.name}: unknown block role {role!r}")
            keys[role] = add(BlockId(role, img.name, IMAGE_KEYS[role](j), many_images), block)
        if img.arc is not None:
            keys[TRAJECTORY] = arc_keys[img.arc]
        if img.jitter is not None:
            keys[JITTER] = knot_variables(add, img, j, many_images)
        image_keys[img.name] = keys
    return var, block_ids, image_keys, camera_keys, arc_keys


def assemble(adj: Adjustment) -> Assembled:
    """Validate `adj` and build its factor graph (module docstring) -> Assembled."""
    if not adj.images:
        raise ValueError(f"{adj.what}: needs at least one image")
    for what, names in (("camera", [c.name for c in adj.cameras]), ("arc", [a.name for a in adj.arcs]),
                        ("image", [i.name for i in adj.images])):
        _unique(what, names)
    frame = adj.frame or EcefFrame()
    gcp_idx, chk_idx = check_ground(adj.ground, adj.gcp_ids, adj.check_ids)
    models = _models(adj, frame)
    var, block_ids, image_keys, camera_keys, arc_keys = _variables(adj, models)

    def state0(img: ImageBlocks) -> dict[str, np.ndarray]:
        return image_state(adj, img, {}, image_keys[img.name], camera_keys[img.camera])

    obs = {img.name: rows_by_point(img.measurements) for img in adj.images}
    # the surveyed points of each image, GCPs first, then checkpoints, each in the job's order
    # (one projection per image); a set intersection per image, not a look-up of every
    # surveyed point of the job in every image
    rank = {p: (0, i) for i, p in enumerate(adj.gcp_ids)} | {p: (1, i) for i, p in enumerate(adj.check_ids)}
    surveyed = {name: sorted(o.keys() & rank.keys(), key=rank.__getitem__) for name, o in obs.items()}
    in_images: set[str] = set().union(*surveyed.values())
    gcp_seen = [p for p in adj.gcp_ids if p in in_images]
    if adj.gcp_ids and not gcp_seen:
        raise ValueError("no GCP is measured in any image")
    gpos = {p: i for i, p in enumerate(adj.ground.ids)}
    for img in adj.images:
        seen = [(p, "GCP" if rank[p][0] == 0 else "checkpoint") for p in surveyed[img.name]]
        if seen:
            X = frame.from_ecef(adj.ground.X[[gpos[p] for p, _ in seen]])
            m, first = img.measurements, [obs[img.name][p][0] for p, _ in seen]
            measured = ((np.asarray(m.ccd)[first], np.asarray(m.C)[first], np.asarray(m.L)[first])
                        if m.band is None or not np.any(m.band) else None)     # a band's own lines: from the centre
            check_in_scene(models[img.name], state0(img), X, [p for p, _ in seen], [w for _, w in seen],
                           adj.scene_margin_px, measured)
    ties = initial_tie_points(adj, state0, models, obs)
    if adj.surface is not None and ties:
        ties = surface_tie_points(adj, state0, models, obs, ties, adj.surface)
    tie_ids = sorted(ties, key=str)
    pkey = {p: point_key(n) for n, p in enumerate(gcp_seen + tie_ids)}
    held = any(img.blocks and all(b.n_variables == 0 for b in img.blocks.values()) and img.arc is None
               for img in adj.images)                # an image held fixed is the datum (e.g. an RPC image's bias)
    if not gcp_seen and not any(b.weighted_index.size for b in var.blocks.values()) and not adj.joint_priors \
            and not held:
        raise ValueError(f"{adj.what}: no GCP and no weighted parameter, and no image held fixed: the "
                         f"adjustment has no datum")

    if adj.local_origin is not None:
        origin = np.asarray(adj.local_origin, dtype=float)
    elif len(gcp_idx):
        origin = np.mean(adj.ground.X[gcp_idx], axis=0)
    elif len(chk_idx):
        origin = np.mean(adj.ground.X[chk_idx], axis=0)
    else:
        origin = np.mean(frame.to_ecef(np.array(list(ties.values()))), axis=0)
    local = TopocentricFrame(origin)

    priors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    batches, n_rows = [], 0
    cams = {c.name: c for c in adj.cameras}
    table = PointTable(pkey.values())          # the points, read once per Values for all batches
    for img in adj.images:
        m, cam, keys, ck = img.measurements, cams[img.camera], image_keys[img.name], camera_keys[img.camera]
        sel = np.array([r for p, rr in obs[img.name].items() if p in pkey for r in rr], dtype=int)
        if sel.size == 0:
            continue
        blocks: dict[str, BlockKey | list[BlockKey]] = {role: (_fixed(role, v), None) for role, v in img.fixed.items()}
        blocks.update({role: (b, keys.get(role)) for role, b in img.blocks.items()})
        if img.arc is not None:
            blocks[TRAJECTORY] = (next(a.state for a in adj.arcs if a.name == img.arc), keys[TRAJECTORY])
        if cam.interior is not None:
            blocks[INTERIOR] = (cam.interior, ck[INTERIOR])
        if cam.ccds is not None:
            blocks[CCD] = list(zip(cam.ccds, ck[CCD]))
        if MOUNTING in img.platform.blocks:
            blocks[MOUNTING] = (cast(ParameterBlock, cam.mounting), ck[MOUNTING])     # _models: there is one
        if ck[BAND]:
            blocks[BAND] = list(zip(cam.band_blocks(), ck[BAND]))
        band = np.zeros(sel.size, dtype=int) if m.band is None else np.asarray(m.band, dtype=int)[sel]
        pixel = np.array([cam.camera.band_camera(b).pixel_size for b in range(len(cam.camera.band_names))])
        if img.jitter is not None:
            check_image(img, models[img.name], sel)
            blocks[JITTER] = list(zip(img.jitter.knots, keys[JITTER]))
        batch = ImageObservations(models[img.name], blocks, np.asarray(m.ccd)[sel], np.asarray(m.C)[sel],
                                  np.asarray(m.L)[sel], [pkey[m.point_ids[r]] for r in sel.tolist()],
                                  np.asarray(m.sigma_px, dtype=float)[sel] * pixel[band], table,
                                  band if cam.camera.bands else None)
        batches.append((img.name, batch, sel))
        n_rows += 2 * sel.size
    seen_idx = [gpos[p] for p in gcp_seen]
    n_prior = add_gcp_priors(priors, values, adj.ground, gcp_seen, seen_idx, pkey, frame)
    for p in tie_ids:
        values.insert(pkey[p], ties[p])
    if adj.surface is not None and adj.surface.sigma_m is not None and tie_ids:
        _, _, h_ref = ecef_to_geodetic(frame.to_ecef(np.array([ties[p] for p in tie_ids])))
        for p, h in zip(tie_ids, np.atleast_1d(h_ref).tolist()):
            priors.add(height_prior_factor(pkey[p], h, adj.surface.sigma_m, frame))
        n_prior += len(tie_ids)
    n_prior += var.insert(priors, values, joint={n for labels, _, _ in adj.joint_priors for n in labels})
    n_prior += _joint_priors(adj, var, priors)
    n_prior += sum(knot_priors(priors, img.jitter, image_keys[img.name][JITTER]) for img in adj.images
                   if img.jitter is not None)

    nonpoint = [k for img in adj.images for k in image_keys[img.name].get(JITTER, ())]     # knots in time order
    nonpoint += [k for img in adj.images for role, k in image_keys[img.name].items()
                 if k is not None and role != JITTER and not (role == TRAJECTORY and img.arc is not None)]
    nonpoint += [k for k in arc_keys.values() if k is not None]
    nonpoint += [k for c in adj.cameras for k in [camera_keys[c.name][MOUNTING], camera_keys[c.name][INTERIOR]]
                 + camera_keys[c.name][CCD] + camera_keys[c.name][BAND] if k is not None]
    return Assembled(adj, values, priors, var, block_ids, pkey, tie_ids, batches, models, image_keys, camera_keys,
                     nonpoint, n_rows, n_prior, local, frame)


def _fixed(role: str, v: npt.ArrayLike) -> ParameterBlock:
    """A parameter-free state entry (a product's own platform state) as a fixed block."""
    v = np.asarray(v, dtype=float).reshape(-1)
    return ParameterBlock([f"{role}.{k}" for k in range(v.size)], v, [FIXED] * v.size)


def _joint_priors(adj: Adjustment, var: Variables, graph: gtsam.NonlinearFactorGraph) -> int:
    """Joint Gaussian priors over named parameters (joint_prior); returns their rows."""
    rows = 0
    for labels, mean, cov in adj.joint_priors:
        graph.add(joint_prior_factor(joint_prior_entries(labels, var.labels, var.blocks), mean, cov))
        rows += len(labels)
    return rows


def robust_graph(solution: Solution, kernel: gtsam.noiseModel.mEstimator.Base, n_obs: int) -> gtsam.NonlinearFactorGraph:
    """The graph of a solved job (variables.Solution) with its `n_obs` observation factors
    (the first ones) replaced by robust ones (batch.factors(robust=kernel)) and its priors kept."""
    graph = gtsam.NonlinearFactorGraph()
    for _, batch, _ in solution.batches:
        for f in batch.factors(robust=kernel):
            graph.add(f)
    for i in range(n_obs, solution.graph.size()):
        if solution.graph.at(i) is not None:
            graph.add(solution.graph.at(i))
    return graph
