"""``pbcal match``: tie points between the images of a job, matched on their pixels and
written as the observation file the job reads.

    pbcal match JOB -o OBSERVATIONS.csv

The job names each image's pixels (``image = "FILE"``, a TIFF / GeoTIFF, its crop origin read
by scenarios.images), its geometry (any source: RPC, product, rigorous) and a ``[dem]``;
``[matching]`` holds the options (graphs.jobs.terrain.MatchingOptions). Steps:

1. every image is read (its pixels must all be finite) and placed in its product (crop
   origin; a file smaller than the product's image must record its origin) and its footprint
   (a grid of its pixels) is put on the DEM (graphs.adjustment.ground.on_surface): for an RPC
   image the DEM's heights under it must lie in the RPC's height range (checked first, the
   error naming the RPC file), and the DEM must cover it; every reference chip is read and
   checked (step 6) before any detection, so that a bad input is refused before the SIFT pass;
2. pairs: image b is paired with image a when some of a's footprint projects into b's pixels
   (model a -> DEM -> model b); no such pair is an error;
3. SIFT features of every image (measure.matching.detect, `max_features`);
4. per pair: each feature of a is predicted in b through model a -> DEM -> model b and matched
   among b's features in the window of half-size `window_px` (clamped to b's larger side)
   around the prediction (ratio test `ratio`, mutual best; measure.matching.match), refined
   by least-squares matching (template half-size `refine_half_px`, measure.matching.refine:
   the position in b and its 2 x 2 covariance; a match without a sigma, as an exact match of
   identical pixels, is not refined and counted as such), and rejected by its epipolar residual: the distance of the refined
   position in b from the epipolar curve of the feature of a, the line through its
   projections at the DEM height -+ EPIPOLAR_SPAN_M (the y-parallax of the two models), beyond
   `outlier_threshold` robust sigmas of the median (measure.matching.reject_outliers; the
   median absorbs a common bias of the models). A pair with fewer than `min_matches` inliers
   is an error naming the pair and the counts of each stage;
5. the inliers of all pairs are chained into tracks (measure.matching.chain_tracks), one
   tie point T00001, T00002, ... per track (a ground point of the job with such an id is an
   error);
6. reference chips: every ground point with a chip (the ground-control column ``chip``,
   docs/job-file.md) is measured in each image its point projects into, at the position
   the model predicts over the DEM (measure_chips); its rows carry the point's id. A chip
   that falls in no image or fails to measure is named in its summary line and left out.

Output: the observation file (scenarios.files; pixel_origin 0): point_id, image_id, ccd,
column, line in the product's pixels in pbcal's convention (0-based, integers at pixel
centres: crop pixel + crop origin), sigma_px, then sigma_column_px, sigma_line_px,
correlation (of the column and line errors) and ncc (the least-squares match's normalised
cross-correlation), which the job ignores. Least-squares matching measures the position in
b of the point that a's template defines, so its covariance Sigma is that of the pair's
relative position; each of the two observations gets Sigma / 2 (their difference then has
Sigma), sigma_px = sqrt((s_C^2 + s_L^2) / 2) of it. In a track over more images, an image's
observation is its refined position from the first pair in which it is the matched image (b)
and the feature's own position otherwise. Written atomically, never over an existing file.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from pbcal.factors.frames import ecef_to_geodetic, geodetic_to_ecef
from pbcal.measure import MeasureFailure
from pbcal.measure.matching import (Features, chain_tracks, detect, match, measure_reference_chip, refine,
                                    reject_outliers)
from pbcal.scenarios.atomic import atomic_create_text
from pbcal.scenarios.files import FileError, OBSERVATION_COLUMNS, csv_text
from pbcal.scenarios.images import Image, read_image
from pbcal.scenarios.ortho import OrthoChip, chip_in_image, read_chip
from pbcal.scenarios.outputs import OutputRefused

from ..adjustment.assembler import image_models, image_state
from ..adjustment.ground import Surface, on_surface

if TYPE_CHECKING:
    from pbcal.factors.sensor_model import ImageModel
    from pbcal.scenarios.dem import DEM

    from .load import LoadedJob
    from .terrain import MatchingOptions

EXTRA_COLUMNS = ("sigma_column_px", "sigma_line_px", "correlation", "ncc")
FOOTPRINT_GRID = 11              # footprint and overlap: FOOTPRINT_GRID^2 pixels of each image
EPIPOLAR_SPAN_M = 100.0          # the epipolar line of a feature: its projections at h_DEM -+ this


@dataclass
class PlacedImage:
    """An image of the job with its pixels, model and state (initial values)."""

    iid: str
    image: Image
    model: ImageModel
    state: dict[str, np.ndarray]

    def product(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Product pixels (C, L) of crop pixels xy (n, 2)."""
        return self.image.product_pixel(xy[:, 0], xy[:, 1])

    def to_ground(self, xy: np.ndarray, surface: Surface, offset_m: float = 0.0) -> np.ndarray:
        """Object-frame points (n, 3) of crop pixels xy on the surface (raised by offset_m [m])."""
        C, L = self.product(xy)
        ccd = self.model.camera.layout.ccd_of_column(C)
        X = on_surface(self.model, self.state, ccd, C, L, surface, self._mid_height())
        if offset_m == 0.0:
            return X
        _, _, h = ecef_to_geodetic(self.model.frame.to_ecef(X))
        return self.model.image_to_ground(self.state, ccd, C, L, height=np.asarray(h) + offset_m)

    def to_pixels(self, X: np.ndarray) -> np.ndarray:
        """Crop pixels (n, 2) of object-frame points X (n, 3)."""
        _, C, L = self.model.ground_to_image(self.state, X)
        return np.stack([np.asarray(C) - self.image.origin[0], np.asarray(L) - self.image.origin[1]], 1)

    def inside(self, xy: np.ndarray) -> np.ndarray:
        h, w = self.image.pixels.shape
        return np.all(np.isfinite(xy), axis=1) & (xy[:, 0] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] >= 0) \
            & (xy[:, 1] <= h - 1)

    def _mid_height(self) -> float:
        hr = getattr(getattr(self.model, "projection", None), "height_range", None)
        return 0.5 * (hr[0] + hr[1]) if hr is not None else 0.0


@dataclass
class PairSummary:
    """What one pair gave: features of each image, matches (ratio test and mutual best),
    refined matches, inliers, the median of the inliers' sigma_px, the median of their epipolar
    residuals (a bias of the models across the epipolar lines) and their RMS about it [px]."""

    a: str
    b: str
    features: tuple[int, int]
    matches: int
    refined: int
    inliers: int
    median_sigma_px: float
    epipolar_median_px: float
    epipolar_rms_px: float

    def line(self) -> str:
        return (f"pair {self.a} - {self.b}: {self.features[0]} / {self.features[1]} features, {self.matches} matches, "
                f"{self.refined} refined, {self.inliers} inliers, median sigma {self.median_sigma_px:.3f} px, "
                f"epipolar residual median {self.epipolar_median_px:.2f} px, RMS about it {self.epipolar_rms_px:.3f} px")


@dataclass
class MatchResult:
    """The observation rows (one dict per row, columns OBSERVATION_COLUMNS + EXTRA_COLUMNS),
    the pairs' summaries, the number of tracks and of contradictory tracks dropped, the
    reference chips' summaries."""

    rows: list[dict[str, object]]
    pairs: list[PairSummary]
    n_tracks: int
    n_dropped: int
    chips: list[ChipSummary] = field(default_factory=list)


def _grid(shape: tuple[int, ...], n: int = FOOTPRINT_GRID) -> np.ndarray:
    h, w = shape[:2]
    x, y = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.stack([x.ravel(), y.ravel()], 1)


def place_images(loaded: LoadedJob) -> list[PlacedImage]:
    """Every image of the job read and placed in its product (module docstring, step 1)."""
    adj = loaded.adjustment
    if loaded.dem is None or adj.surface is None:
        raise ValueError(f"{loaded.path}: pbcal match predicts the features through a DEM: give [dem]")
    missing = [i for i in loaded.image_ids if i not in loaded.image_files]
    if missing:
        raise ValueError(f"{loaded.path}: image(s) {', '.join(missing)} name no pixels (image = \"FILE\" in "
                         f"[[images]])")
    if len(loaded.image_ids) < 2:
        raise ValueError(f"{loaded.path}: matching needs two images or more, the job has one")
    models = image_models(adj, validate=False)
    placed = []
    for img in adj.images:
        path = loaded.image_files[img.name]
        model = models[img.name]
        image = read_image(path)
        if image.pixels.ndim != 2:
            raise FileError(path, None, f"has {image.pixels.shape[2]} bands; matching takes one band (crop the "
                            f"panchromatic band)")
        bad = np.count_nonzero(~np.isfinite(image.pixels))
        if bad:
            raise FileError(path, None, f"has {bad} non-finite pixels (NaN or inf); matching takes finite pixels "
                            f"only (fill or crop them out)")
        h, w = image.pixels.shape
        size = (model.camera.layout.n_image_columns, model.camera.n_lines)
        if image.origin == (0.0, 0.0) and (w, h) != size:
            image = read_image(path, crop=True)         # a crop must say where it lies: FileError if it does not
        if image.origin[0] < 0 or image.origin[1] < 0 or image.origin[0] + w > size[0] or image.origin[1] + h > size[1]:
            raise FileError(path, None, f"the {w} x {h} crop at origin ({image.origin[0]:g}, {image.origin[1]:g}) "
                            f"does not lie in image {img.name}'s {size[0]} x {size[1]} pixels")
        placed.append(PlacedImage(img.name, image, model, image_state(adj, img, {}, {}, {})))
    for p in placed:
        _footprint(p, adj.surface)
    return placed


def _footprint(p: PlacedImage, surface: Surface) -> None:
    """The DEM covers image p's footprint and, for an RPC image, lies in its height range
    (checked first, on the DEM's heights under the footprint's rays at the middle of the
    range: outside it the rays need not settle on the DEM)."""
    hr = getattr(getattr(p.model, "projection", None), "height_range", None)
    if hr is not None:
        grid = _grid(p.image.pixels.shape)
        C, L = p.product(grid)
        X0 = p.model.image_to_ground(p.state, p.model.camera.layout.ccd_of_column(C), C, L,
                                     height=np.full(C.shape, p._mid_height()))
        lon, lat, _ = ecef_to_geodetic(p.model.frame.to_ecef(X0))
        try:
            h0 = np.asarray(surface.height(lon, lat), dtype=float)
        except (FileError, ValueError):
            h0 = np.zeros(0)                            # the DEM does not cover it: said below
        h0 = h0[np.isfinite(h0)]
        if h0.size and (np.min(h0) < hr[0] or np.max(h0) > hr[1]):
            _outside_range(p, surface, h0, hr)
    try:
        X = p.to_ground(_grid(p.image.pixels.shape), surface)
    except FileError as exc:
        raise FileError(surface.name, None, f"does not cover image {p.iid} ({str(exc).removeprefix(surface.name + ': ')})") from None
    _, _, h = ecef_to_geodetic(p.model.frame.to_ecef(X))
    if hr is not None and (np.min(h) < hr[0] or np.max(h) > hr[1]):
        _outside_range(p, surface, h, hr)


def _outside_range(p: PlacedImage, surface: Surface, h: np.ndarray, hr: tuple[float, float]) -> None:
    """ValueError naming image p's RPC file: the DEM's heights h [m] under it lie outside its height range."""
    source = getattr(getattr(p.model, "projection", None), "source", "") or f"image {p.iid}"
    raise ValueError(f"{source}: heights {np.min(h):.0f} .. {np.max(h):.0f} m of {surface.name} under image {p.iid} "
                     f"lie outside its RPC's height range {hr[0]:.0f} .. {hr[1]:.0f} m (ellipsoidal; a DEM above "
                     f"the geoid needs its geoid grid)")


def overlapping_pairs(placed: Sequence[PlacedImage], surface: Surface) -> list[tuple[int, int, float]]:
    """(a, b, fraction of a's footprint grid seen in b) of every pair i < j that overlaps."""
    out = []
    for a in range(len(placed)):
        X = placed[a].to_ground(_grid(placed[a].image.pixels.shape), surface)
        for b in range(a + 1, len(placed)):
            frac = float(np.mean(placed[b].inside(placed[b].to_pixels(X))))
            if frac > 0:
                out.append((a, b, frac))
    if not out:
        raise ValueError(f"images {', '.join(p.iid for p in placed)} do not overlap: no footprint projects into "
                         f"another image through the models and the DEM")
    return out


def epipolar_residuals(pa: PlacedImage, pb: PlacedImage, surface: Surface, xy1: np.ndarray,
              xy2: np.ndarray) -> np.ndarray:
    """Signed distances [px] of xy2 (n, 2) in b from the epipolar lines of xy1 (n, 2) of a."""
    lo = pb.to_pixels(pa.to_ground(xy1, surface, -EPIPOLAR_SPAN_M))
    hi = pb.to_pixels(pa.to_ground(xy1, surface, EPIPOLAR_SPAN_M))
    e = hi - lo
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    d = xy2 - lo
    return np.asarray(e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0])


def match_pair(pa: PlacedImage, pb: PlacedImage, fa: Features, fb: Features, surface: Surface,
               loaded: LoadedJob) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, PairSummary]:
    """(feature indices (m, 2) in a and b, refined positions in b (m, 2), covariances (m, 2, 2),
    NCC (m,), summary) of the inliers of one pair (module docstring, step 4)."""
    o = loaded.matching
    name = f"pair {pa.iid} - {pb.iid}"

    def predict(xy: np.ndarray) -> np.ndarray:
        return pb.to_pixels(pa.to_ground(xy, surface))

    window = min(o.window_px, float(max(pb.image.pixels.shape)))     # a larger window holds no more of b
    try:
        m = match(fa, fb, predict, window, o.ratio, min_matches=o.min_matches)
    except MeasureFailure as exc:
        raise ValueError(f"{loaded.path}: {name}: {exc} (widen [matching] window_px or loosen ratio)") from None
    xy2, cov, ncc = refine(pa.image.pixels, pb.image.pixels, m.xy1, m.xy2, o.refine_half_px)
    ok = np.flatnonzero(np.all(np.isfinite(xy2), axis=1) & pb.inside(xy2))
    if ok.size < o.min_matches:
        raise ValueError(f"{loaded.path}: {name}: {ok.size} of {len(m)} matches refined by least-squares matching "
                         f"({len(fa)} / {len(fb)} features); need {o.min_matches}")
    r = epipolar_residuals(pa, pb, surface, m.xy1[ok], xy2[ok])
    keep = reject_outliers(m.xy1[ok], xy2[ok], lambda _a, _b: r, o.outlier_threshold)
    ok, r = ok[keep], r[keep]
    sig = np.sqrt(0.25 * (cov[ok, 0, 0] + cov[ok, 1, 1]))          # sigma_px of each observation (Sigma / 2)
    med = float(np.median(r)) if ok.size else float("nan")
    summary = PairSummary(pa.iid, pb.iid, (len(fa), len(fb)), len(m), int(np.count_nonzero(np.isfinite(xy2[:, 0]))),
                          int(ok.size), float(np.median(sig)) if ok.size else float("nan"), med,
                          float(np.sqrt(np.mean((r - med) ** 2))) if ok.size else float("nan"))
    if ok.size < o.min_matches:
        raise ValueError(f"{loaded.path}: {name}: {ok.size} inliers of {len(m)} matches ({len(fa)} / {len(fb)} "
                         f"features, {summary.refined} refined); need {o.min_matches} ([matching] min_matches)")
    return np.stack([m.index1[ok], m.index2[ok]], 1), xy2[ok], cov[ok], ncc[ok], summary


def match_job(loaded: LoadedJob, step: Callable[[str], None] | None = None) -> MatchResult:
    """Tie points of the job's images (module docstring, steps 1-5); `step(text)` after each
    image's detection and each pair (a progress bar)."""
    surface = loaded.adjustment.surface
    placed = place_images(loaded)
    assert surface is not None                      # place_images: the job has a DEM
    pairs = overlapping_pairs(placed, surface)
    chips = read_ground_chips(ground_chips(loaded), loaded.dem)      # cheap inputs before the SIFT pass
    features = []
    for p in placed:
        try:
            features.append(detect(p.image.pixels, max_features=loaded.matching.max_features, name=f"image {p.iid}"))
        except MeasureFailure as exc:
            raise FileError(p.image.path, None, str(exc)) from None
        if step is not None:
            step(f"image {p.iid}: {len(features[-1])} features")
    refined: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}   # (image, feature) -> (xy, cov)
    ncc_of: dict[tuple[int, int], float] = {}
    pair_matches: dict[tuple[Hashable, Hashable], np.ndarray] = {}
    summaries = []
    for a, b, _ in pairs:
        idx, xy2, cov, ncc, summary = match_pair(placed[a], placed[b], features[a], features[b], surface, loaded)
        pair_matches[(a, b)] = idx
        for (i, j), x, c, q in zip(idx.tolist(), xy2, cov, ncc.tolist()):
            refined.setdefault((b, j), (x, c / 2.0))
            refined.setdefault((a, i), (features[a].xy[i], c / 2.0))      # the template's point: half the covariance
            ncc_of.setdefault((b, j), q)
            ncc_of.setdefault((a, i), q)
        summaries.append(summary)
        if step is not None:
            step(f"pair {summary.a} - {summary.b}: {summary.inliers} inliers")
    tracks = chain_tracks(pair_matches)
    rows: list[dict[str, object]] = []
    for n, track in enumerate(tracks.tracks, 1):
        members = sorted((cast(int, k), f) for k, f in track.items())      # (image index, feature), job order
        for k, f in members:
            rows.append(observation_row(f"T{n:05d}", placed[k], *refined[(k, f)], ncc_of[(k, f)]))
    taken = {r["point_id"] for r in rows} & set(loaded.ground_ids)
    if taken:
        first = min(cast(str, t) for t in taken)
        raise ValueError(f"{loaded.path}: ground point {first} has the id of a tie point pbcal match writes (T00001, "
                         f"T00002, ...): rename it in its ground-control file")
    chip_rows, chip_summaries = measure_chips(placed, surface, loaded.dem, chips, loaded.matching)
    return MatchResult(rows + chip_rows, summaries, len(tracks.tracks), tracks.n_dropped, chip_summaries)


def observation_row(point_id: str, p: PlacedImage, xy: np.ndarray, cov: np.ndarray, ncc: float) -> dict[str, object]:
    """The observation row (OBSERVATION_COLUMNS + EXTRA_COLUMNS) of crop pixel xy (2,) of image
    p with covariance cov (2, 2) [px^2]: sigma_px = sqrt((s_C^2 + s_L^2) / 2)."""
    C, L = p.product(np.asarray(xy, dtype=float).reshape(1, 2))
    sc, sl = float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))
    return {"point_id": point_id, "image_id": p.iid, "ccd": int(p.model.camera.layout.ccd_of_column(C)[0]),
            "column": float(C[0]), "line": float(L[0]), "sigma_px": float(np.sqrt(0.5 * (sc ** 2 + sl ** 2))),
            "sigma_column_px": sc, "sigma_line_px": sl, "correlation": f"{cov[0, 1] / (sc * sl):.4f}",
            "ncc": f"{ncc:.4f}"}


@dataclass
class ModelProjection:
    """Image p's model at its state as a scenarios.ortho.Projection: ground (lon, lat [deg],
    ellipsoidal h [m]) to product pixels and back (the bias of an RPC image included)."""

    p: PlacedImage

    def ground_to_image(self, lon: np.ndarray, lat: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, L) [px] of the ground points."""
        X = self.p.model.frame.from_ecef(geodetic_to_ecef(*np.broadcast_arrays(*map(np.atleast_1d, (lon, lat, h)))))
        _, C, L = self.p.model.ground_to_image(self.p.state, X)
        return np.asarray(C, dtype=float), np.asarray(L, dtype=float)

    def image_to_ground(self, C: np.ndarray, L: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) [deg] of product pixels (C, L) at ellipsoidal heights h [m]."""
        C, L = np.atleast_1d(np.asarray(C, dtype=float)), np.atleast_1d(np.asarray(L, dtype=float))
        X = self.p.model.image_to_ground(self.p.state, self.p.model.camera.layout.ccd_of_column(C), C, L,
                                         height=np.broadcast_to(np.asarray(h, dtype=float), C.shape))
        lon, lat, _ = ecef_to_geodetic(self.p.model.frame.to_ecef(X))
        return np.asarray(lon), np.asarray(lat)


@dataclass
class GroundChip:
    """A ground point with its reference chip: id, ECEF position (3,) [m], chip file, and the
    (file, line) of its ground-control row."""

    point_id: str
    X: np.ndarray
    path: str
    origin: tuple[str, int]


@dataclass
class ChipSummary:
    """What one reference chip gave: per image measured (image, NCC, sigma_px [px]), and the
    images its point falls in where it failed to measure (image, reason)."""

    point_id: str
    path: str
    measured: list[tuple[str, float, float]]
    failed: list[tuple[str, str]]

    def line(self) -> str:
        head = f"chip {self.point_id} ({self.path})"
        done = ", ".join(f"{i} (NCC {q:.3f}, sigma {s:.3f} px)" for i, q, s in self.measured)
        fails = "; ".join(f"not measured in {i}: {why}" for i, why in self.failed)
        if not self.measured:
            return f"{head}: left out: {fails or 'its ground point falls in no image'}"
        return f"{head}: measured in {done}" + (f"; {fails}" if fails else "")


def ground_chips(loaded: LoadedJob) -> list[GroundChip]:
    """The ground points of the job with a chip (the chip column), in the files' order."""
    index = {p: k for k, p in enumerate(loaded.ground_ids)}
    return [GroundChip(p, loaded.ground_ecef[index[p]], path, origin) for p, (path, origin) in loaded.chips.items()]


@dataclass
class ReadChip:
    """A ground point's reference chip read and checked (read_ground_chips)."""

    ground: GroundChip
    chip: OrthoChip


def _need_dem(chips: Sequence[GroundChip | ReadChip], dem: DEM | None) -> DEM:
    if dem is None:
        first = chips[0] if isinstance(chips[0], GroundChip) else chips[0].ground
        raise ValueError(f"{first.origin[0]}: reference chips are measured over a DEM: give [dem]")
    return dem


def read_ground_chips(chips: Sequence[GroundChip], dem: DEM | None) -> list[ReadChip]:
    """Every chip read (scenarios.ortho.read_chip) and checked before any measurement: FileError
    naming the ground-control row for an unreadable chip or one whose centre lies more than
    one cell from its point; ValueError without a DEM."""
    if not chips:
        return []
    _need_dem(chips, dem)
    out = []
    for g in chips:
        try:
            chip = read_chip(g.path)
        except FileError as exc:
            raise FileError(*g.origin, f"point {g.point_id}: chip {exc}") from None
        lon, lat, _ = ecef_to_geodetic(np.asarray(g.X, dtype=float).reshape(1, 3))
        j, i = chip.cell(lon[0], lat[0])
        rows_, cols = chip.pixels.shape
        off = max(abs(float(j) - (cols - 1) / 2), abs(float(i) - (rows_ - 1) / 2))
        if off > 1.0:
            raise FileError(*g.origin, f"point {g.point_id} (lon {lon[0]:.7f}, lat {lat[0]:.7f}) lies {off:.1f} cells "
                            f"from the centre of its chip {g.path}: the chip's centre must be the point")
        out.append(ReadChip(g, chip))
    return out


def measure_chips(placed: Sequence[PlacedImage], surface: Surface, dem: DEM | None,
                  chips: Sequence[GroundChip | ReadChip],
                  options: MatchingOptions) -> tuple[list[dict[str, object]], list[ChipSummary]]:
    """(observation rows, one ChipSummary per chip) of the reference chips: each chip read
    (read_ground_chips; a ReadChip is read already) and measured in every image its ground point projects into
    (through the image's model at its state): resampled into the image's geometry over the
    DEM at the position the model predicts (scenarios.ortho.chip_in_image, template half-size
    options.chip_half_px), then measure.matching.measure_reference_chip (NCC search
    +-options.chip_search_px, least-squares matching). The row has the point's id, the
    measured position and sigma_px from the full covariance (the chip's geometry is the ground
    control's, not a second measurement's). A failure in an image (the template leaves the
    image or the chip, no texture, no convergence) goes into the summary, and the chip is left
    out there. FileError naming the ground-control row: an unreadable chip, or a chip whose
    centre lies more than one cell from its point."""
    rows: list[dict[str, object]] = []
    summaries: list[ChipSummary] = []
    if not chips:
        return rows, summaries
    dem = _need_dem(chips, dem)
    read = [c if isinstance(c, ReadChip) else read_ground_chips([c], dem)[0] for c in chips]
    for rg in read:
        g, chip = rg.ground, rg.chip
        summary = ChipSummary(g.point_id, g.path, [], [])
        for p in placed:
            if not p.inside(p.to_pixels(p.model.frame.from_ecef(np.asarray(g.X, dtype=float).reshape(1, 3))))[0]:
                continue
            try:
                template, predicted = chip_in_image(chip, p.image, ModelProjection(p), dem, options.chip_half_px)
                xy, cov, ncc = measure_reference_chip(p.image.pixels, template, predicted, options.chip_search_px)
            except (FileError, MeasureFailure) as exc:
                summary.failed.append((p.iid, str(exc)))
                continue
            row = observation_row(g.point_id, p, xy, cov, ncc)
            rows.append(row)
            summary.measured.append((p.iid, ncc, cast(float, row["sigma_px"])))
        summaries.append(summary)
    return rows, summaries


def check_output(out: str, protect: Sequence[str]) -> str:
    """The absolute path of the observation file to write: refused (OutputRefused) if it
    exists, its folder does not, or it is an input of the job."""
    path = os.path.abspath(out)
    if os.path.lexists(path):
        raise OutputRefused(path, "exists; pbcal match never replaces a file: choose a new name")
    if not os.path.isdir(os.path.dirname(path)):
        raise OutputRefused(path, f"its folder {os.path.dirname(path)} does not exist")
    if any(os.path.abspath(p) == path for p in protect):
        raise OutputRefused(path, "is an input of this command")
    return path


def write_observations(path: str, result: MatchResult) -> None:
    """The observation CSV of `result` at `path`, atomically and only if it does not exist;
    never with a sigma that is not finite and positive (refine and measure_chips drop such
    measurements: one here is a bug, refused before anything is written)."""
    for r in result.rows:
        sig = [float(cast(float, r[k])) for k in ("sigma_px", "sigma_column_px", "sigma_line_px")]
        if not all(np.isfinite(v) and v > 0 for v in sig) or not np.isfinite(float(cast(str, r["correlation"]))):
            raise OutputRefused(path, f"not written: observation {r['point_id']} in image {r['image_id']} has sigma "
                                f"{sig[0]!r} px (not finite and positive); no observation file is written with one")
    try:
        atomic_create_text(path, csv_text(result.rows, OBSERVATION_COLUMNS + EXTRA_COLUMNS))
    except FileExistsError:
        raise OutputRefused(path, "was created by another process meanwhile; not replaced") from None


def protected_inputs(loaded: LoadedJob) -> list[str]:
    """Every file the job reads (the output must be none of them)."""
    return [loaded.path, *loaded.files, *loaded.image_files.values(), *(f for f, _ in loaded.chips.values())]


def images_of(result: MatchResult) -> Mapping[str, int]:
    """{image id: observations} of a result."""
    out: dict[str, int] = {}
    for r in result.rows:
        out[str(r["image_id"])] = out.get(str(r["image_id"]), 0) + 1
    return out
