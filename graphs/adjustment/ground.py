"""Ground points and image measurements of a job: their checks and the GCP priors.

- ``validate_measurements``: shapes, finite values, pixels inside the image, CCD indices
  consistent with the columns, positive sigmas.
- ``check_ground``: the ground points indexed by role (GCP / checkpoint): no repeated or
  unknown ids, no point in both roles, finite coordinates, positive GCP sigmas.
- ``check_in_scene``: surveyed points projected with the metadata geometry fall in (or near)
  the image.
- ``add_gcp_priors``: one Point3 variable and one survey prior per GCP; the sigmas are E, N,
  U at the GCP, the prior's covariance is R diag(sigma^2) R^T with R the rotation from the
  GCP's E, N, U axes to the object frame.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gtsam
import numpy as np
import numpy.typing as npt

from pbcal.factors.domain import ModelDomainError
from pbcal.factors.focal_plane import in_image
from pbcal.factors.frames import ecef_to_geodetic, enu_axes
from pbcal.scenarios.files import SIGMA_GROUND_RANGE, SIGMA_PX_RANGE, paused_gc

if TYPE_CHECKING:
    from pbcal.factors.focal_plane import Camera
    from pbcal.factors.frames import EcefFrame, TopocentricFrame
    from pbcal.factors.sensor_model import ImageModel


OUTSIDE_MARGIN_PX = 500.0   # how far outside the image the initial geometry may put a GCP
SCENE_CHECK_TOL_PX = 1e-3    # Newton's last step in the scene check (quadratic: the projection then holds to ~1e-9 px)


@dataclass
class GroundPoints:
    """Surveyed ground points: ids, ECEF coordinates (N, 3), sigmas (N, 3) as E, N, U [m]."""

    ids: list[str]
    X: np.ndarray
    sigma: np.ndarray


@dataclass
class ImageMeasurements:
    """Image observations: point id, CCD, column, line (pbcal pixel convention), sigma [px]
    and, for a multi-band camera, the band index of each row (None: all in the reference
    band; CCD, column, line and sigma are then those of the row's band image)."""

    point_ids: list[str]
    ccd: np.ndarray
    C: np.ndarray
    L: np.ndarray
    sigma_px: np.ndarray
    band: np.ndarray | None = None

    def rows(self, keep: npt.ArrayLike) -> ImageMeasurements:
        """The measurements of rows `keep` (indices)."""
        keep = np.asarray(keep, dtype=int)
        return ImageMeasurements([self.point_ids[k] for k in keep], np.asarray(self.ccd)[keep],
                                 np.asarray(self.C)[keep], np.asarray(self.L)[keep],
                                 np.asarray(self.sigma_px)[keep],
                                 None if self.band is None else np.asarray(self.band)[keep])


def _index(pos: Mapping[str, int], wanted: Sequence[str], what: str) -> np.ndarray:
    """Rows of the ids `wanted` in the ground points (`pos`: id -> row)."""
    if not pos.keys() >= set(wanted):
        missing = [w for w in wanted if w not in pos]
        raise ValueError(f"{what}: unknown point id(s) {ids_text(missing)} (not among the ground points)")
    return np.fromiter(map(pos.__getitem__, wanted), dtype=int, count=len(wanted))


def ids_text(ids: Iterable[str]) -> str:
    """At most ten ids, comma-separated, with the count of the rest."""
    ids = list(ids)
    return ", ".join(map(str, ids[:10])) + (f" (and {len(ids) - 10} more)" if len(ids) > 10 else "")


def _first_bad(m: ImageMeasurements, bad: np.ndarray, what: str) -> str:
    rows = np.flatnonzero(bad)
    r = rows[0]
    return (f"measurements: {len(rows)} row(s) {what}, first row {r} (point {m.point_ids[r]}: "
            f"CCD {m.ccd[r]}, column {m.C[r]:.2f}, line {m.L[r]:.2f}, sigma {m.sigma_px[r]})")


def validate_measurements(camera: Camera, m: ImageMeasurements) -> None:
    """Refuse bad measurements (module docstring); the rows of each band are checked
    against that band's image (factors.focal_plane.Camera.band_camera)."""
    if m.band is None:
        return _validate_band(camera, m)
    band = np.asarray(m.band)
    if band.shape != (len(m.point_ids),):
        raise ValueError(f"measurements: band has shape {band.shape}, expected ({len(m.point_ids)},) like point_ids")
    band = camera.check_band(band, len(m.point_ids))
    for b in np.unique(band):
        _validate_band(camera.band_camera(b), m.rows(np.flatnonzero(band == b)))


def _validate_band(camera: Camera, m: ImageMeasurements) -> None:
    n = len(m.point_ids)
    for name in ("ccd", "C", "L", "sigma_px"):
        a = np.asarray(getattr(m, name))
        if a.shape != (n,):
            raise ValueError(f"measurements: {name} has shape {a.shape}, expected ({n},) like point_ids")
        bad = ~np.isfinite(a.astype(float))
        if np.any(bad):
            raise ValueError(_first_bad(m, bad, f"with {name} NaN or infinite"))
    ncol, nlin = camera.layout.n_image_columns, camera.n_lines
    C, L, ccd = np.asarray(m.C, dtype=float), np.asarray(m.L, dtype=float), np.asarray(m.ccd, dtype=float)
    out = ~in_image(camera, C, L)
    if np.any(out):
        raise ValueError(_first_bad(m, out, f"outside the image ({ncol} columns x {nlin} lines)"))
    n_ccd = camera.layout.n_ccd
    unknown = (ccd < 0) | (ccd >= n_ccd) | (ccd != np.round(ccd))
    if np.any(unknown):
        raise ValueError(_first_bad(m, unknown, f"with an unknown CCD index (the camera has CCDs 0..{n_ccd - 1})"))
    expected = camera.layout.ccd_of_column(C)
    wrong = (expected != ccd) & ~camera.layout.on_detectors(ccd.astype(int), C)    # overlap detectors allowed
    if np.any(wrong):
        r = np.flatnonzero(wrong)[0]
        raise ValueError(f"measurements: row {r} (point {m.point_ids[r]}) gives CCD {m.ccd[r]} "
                         f"but column {C[r]:.2f} lies on CCD {expected[r]}")
    sig = np.asarray(m.sigma_px, dtype=float)
    not_positive = sig <= 0
    if np.any(not_positive):
        raise ValueError(_first_bad(m, not_positive, "with a sigma that is not positive"))
    lo, hi = SIGMA_PX_RANGE
    implausible = (sig < lo) | (sig > hi)
    if np.any(implausible):
        raise ValueError(_first_bad(m, implausible, f"with a sigma outside the physical sanity range [{lo:g}, {hi:g}] px"))


def project_points(model: ImageModel, state: Mapping[str, np.ndarray], X: np.ndarray,
                   start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, tol: float = 1e-8
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ccd, C, L) of object-frame points X (n, 3) with `model` at `state`; NaN columns and
    lines (CCD 0) for points the model refuses (ModelDomainError: behind the camera, no
    convergence); any other exception of the model propagates. `start` (ccd, C, L) (n,):
    Newton from there on those CCDs (ImageModel.ground_to_ccd: from measured positions a
    few steps, where ground_to_image starts at the scene centre and then re-chooses the CCD);
    default ground_to_image; `tol` [px]: the Newton steps stop below it."""
    def project(rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if start is None:
            return model.ground_to_image(state, X[rows], tol)
        ccd = np.asarray(start[0], dtype=int)[rows]
        return (ccd, *model.ground_to_ccd(state, X[rows], ccd, np.asarray(start[1], dtype=float)[rows],
                                          np.asarray(start[2], dtype=float)[rows], tol))
    try:
        return project(slice(None))
    except ModelDomainError:
        ccd, C, L = np.zeros(len(X), dtype=int), np.full(len(X), np.nan), np.full(len(X), np.nan)
        for i in range(len(X)):
            try:
                ccd[i:i + 1], C[i:i + 1], L[i:i + 1] = project(slice(i, i + 1))
            except ModelDomainError:
                pass
        return ccd, C, L


def check_in_scene(model: ImageModel, state: Mapping[str, np.ndarray], X: np.ndarray, ids: Sequence[str],
                   what: str | Sequence[str] = "GCP", margin: float = OUTSIDE_MARGIN_PX,
                   measured: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
    """Points projected with the metadata geometry must fall in (or near) the image; a point
    that cannot be projected at all (the model refuses it with ModelDomainError: behind the
    camera, no convergence) is outside too. `what`: the kind of every point ("GCP") or one
    kind per point (one projection for several kinds); `measured` (ccd, C, L): the points'
    measurements in the image, where the projection starts (project_points' `start`; the
    same projection to 1e-9 px, in fewer Newton steps); the Newton steps stop below
    SCENE_CHECK_TOL_PX. ValueError naming the points outside,
    of the kind of the first point outside (in the order of `ids`); any other exception of the model
    propagates."""
    camera = model.camera
    _, C, L = project_points(model, state, X, measured, SCENE_CHECK_TOL_PX)
    m = margin
    inside = (C >= -m) & (C <= camera.layout.n_image_columns + m) & (L >= -m) & (L <= camera.n_lines + m)
    if not np.all(inside):
        kinds = [what] * len(ids) if isinstance(what, str) else list(what)
        outside = np.flatnonzero(~inside)
        first = kinds[int(outside[0])]
        bad = [ids[i] for i in outside.tolist() if kinds[i] == first]
        raise ValueError(f"{first}(s) {ids_text(bad)} lie outside the scene (projected with the metadata "
                         f"geometry, margin {m:g} px); check their coordinates")


def check_ground(g: GroundPoints, gcp_ids: Sequence[str],
                 check_ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Index the ground points of a job: refuse bad shapes, repeated or unknown ids, points
    that are both GCP and checkpoint, NaN coordinates and missing GCP sigmas."""
    n = len(g.ids)
    for name in ("X", "sigma"):
        shape = np.shape(getattr(g, name))
        if shape != (n, 3):
            raise ValueError(f"ground points: {name} has shape {shape}, expected ({n}, 3) for {n} ids")
    pos = dict(zip(g.ids, range(n)))
    for what, ids, unique in (("ground points", g.ids, len(pos)), ("GCPs", gcp_ids, None),
                              ("checkpoints", check_ids, None)):
        if (len(set(ids)) if unique is None else unique) != len(ids):
            dup = sorted((p for p, k in Counter(ids).items() if k > 1), key=str)
            raise ValueError(f"{what}: repeated id(s) {ids_text(dup)}")
    check_set = set(check_ids)
    both = [p for p in gcp_ids if p in check_set]
    if both:
        raise ValueError(f"point(s) {ids_text(both)} are both GCP and checkpoint; a checkpoint must stay "
                         f"out of the adjustment")
    gcp_idx = _index(pos, gcp_ids, "GCPs")
    chk_idx = _index(pos, check_ids, "checkpoints")
    X, sigma = np.asarray(g.X, dtype=float), np.asarray(g.sigma, dtype=float)
    for what, ids, idx in (("GCP", gcp_ids, gcp_idx), ("checkpoint", check_ids, chk_idx)):
        bad: list[int] = np.flatnonzero(~np.all(np.isfinite(X[idx]), axis=1)).tolist() if len(idx) else []
        if len(bad):
            raise ValueError(f"{what}(s) {ids_text(ids[i] for i in bad)} have NaN or infinite coordinates")
    s = sigma[gcp_idx] if len(gcp_idx) else np.ones((0, 3))
    bad = np.flatnonzero(~np.all(np.isfinite(s) & (s > 0), axis=1)).tolist()
    if len(bad):
        raise ValueError(f"GCP(s) {ids_text(gcp_ids[i] for i in bad)} need finite positive sigmas (E, N, U)")
    lo, hi = SIGMA_GROUND_RANGE
    bad = np.flatnonzero(np.any((s < lo) | (s > hi), axis=1)).tolist()
    if len(bad):
        raise ValueError(f"GCP(s) {ids_text(gcp_ids[i] for i in bad)} have sigmas outside the physical sanity "
                         f"range [{lo:g}, {hi:g}] m")
    return gcp_idx, chk_idx


def rows_by_point(m: ImageMeasurements) -> dict[str, list[int]]:
    """{point id: [rows of the measurements]} (linear; the garbage collector paused while the
    lists are built, see scenarios.files.paused_gc)."""
    out: dict[str, list[int]] = {}
    with paused_gc():
        for row, pid in enumerate(m.point_ids):
            out.setdefault(pid, []).append(row)
    return out


def add_gcp_priors(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ground: GroundPoints,
                   gcp_ids: Sequence[str], gcp_idx: Sequence[int] | np.ndarray, gcp_key: Mapping[str, int],
                   frame: EcefFrame | TopocentricFrame) -> int:
    """Point3 variable and survey prior per GCP; sigmas are E, N, U at the GCP (geodetic axes,
    factors.frames.enu_axes), rotated into the object frame. Returns the number of prior rows."""
    g = ground
    X = frame.from_ecef(g.X[gcp_idx])
    Rfe = frame.rotation.T @ enu_axes(g.X[gcp_idx])          # (n, 3, 3): E, N, U -> model frame
    for i, p in enumerate(gcp_ids):
        s2 = g.sigma[gcp_idx[i]] ** 2
        cov = np.diag(s2) if np.all(s2 == s2[0]) else Rfe[i] @ np.diag(s2) @ Rfe[i].T     # isotropic: exact
        graph.add(gtsam.PriorFactorPoint3(gcp_key[p], X[i], gtsam.noiseModel.Gaussian.Covariance(cov)))
        values.insert(gcp_key[p], X[i])
    return 3 * len(gcp_ids)


SURFACE_ITERATIONS = 30          # fixed-point steps of on_surface
SURFACE_TOLERANCE_M = 0.01       # ... until the height changes by less than this


@dataclass
class Surface:
    """The terrain under the images: `height(lon, lat)` [deg] -> ellipsoidal heights [m] (a
    DEM with its geoid undulation added, scenarios.dem.DEM.height), `sigma_m` the sigma [m] of
    a height prior on every tie point (None: the surface gives initial heights only) and the
    `name` of its file for messages."""

    height: Callable[[np.ndarray, np.ndarray], np.ndarray]
    sigma_m: float | None
    name: str


def on_surface(model: ImageModel, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike,
               L: npt.ArrayLike, surface: Surface, h0: npt.ArrayLike) -> np.ndarray:
    """Object-frame points (N, 3) where the rays of pixels (ccd, C, L) meet the surface: the
    fixed point h = surface(lon, lat of the ray at height h) from heights h0 [m], which
    converges where the terrain's slope times the ray's tangent of incidence is below 1 (every
    spaceborne view of a DEM); ValueError naming the surface if it has not converged after
    SURFACE_ITERATIONS steps or meets a void."""
    h = np.array(np.broadcast_to(np.asarray(h0, dtype=float), np.shape(np.atleast_1d(C))))
    X = model.image_to_ground(state, ccd, C, L, height=h)
    for _ in range(SURFACE_ITERATIONS):
        lon, lat, _ = ecef_to_geodetic(model.frame.to_ecef(X))
        h_new = np.asarray(surface.height(lon, lat), dtype=float).reshape(h.shape)
        if not np.all(np.isfinite(h_new)):
            raise ValueError(f"{surface.name}: a void (no height) under {np.count_nonzero(~np.isfinite(h_new))} "
                             f"image point(s)")
        step, h = np.abs(h_new - h), h_new
        X = model.image_to_ground(state, ccd, C, L, height=h)
        if np.all(step < SURFACE_TOLERANCE_M):
            return X
    raise ValueError(f"{surface.name}: the rays did not settle on the surface in {SURFACE_ITERATIONS} steps "
                     f"(terrain steeper than the view?)")


def check_points(ground: GroundPoints, gcp_ids: Sequence[str], check_ids: Sequence[str],
                 measurements: ImageMeasurements) -> tuple[np.ndarray, np.ndarray, dict[str, list[int]]]:
    """Index the points of a single-image job (check_ground); refuse unmeasured GCPs and stray
    points (orientation and product jobs)."""
    gcp_idx, chk_idx = check_ground(ground, gcp_ids, check_ids)
    obs_of = rows_by_point(measurements)
    not_seen = [p for p in gcp_ids if p not in obs_of]
    if not_seen:
        raise ValueError(f"GCP(s) {ids_text(not_seen)} have no image measurement")
    known = set(gcp_ids) | set(check_ids)
    stray = [p for p in obs_of if p not in known]
    if stray:
        raise ValueError(f"measured point(s) {ids_text(stray)} are neither GCP nor checkpoint; "
                         f"a single image cannot determine a point without coordinates")
    return gcp_idx, chk_idx, obs_of


def reference_band_rows(m: ImageMeasurements) -> ImageMeasurements:
    """The measurements of the reference band (all of them for a single-band camera): the
    rows checkpoints are intersected from (result._checkpoints, analysis.uncertainty)."""
    return m if m.band is None else m.rows(np.flatnonzero(np.asarray(m.band) == 0))
