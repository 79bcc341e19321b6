"""Feature matching between two images and sub-pixel refinement of the matches: pure
functions on numpy arrays (no files), for tie points of a stereo pair or a strip.

Pixel convention (pbcal's, as everywhere): x = column, y = line, 0-based, integer values at
pixel centres, (0, 0) the centre of the first pixel. Positions are float arrays (n, 2) of (x, y).

Steps, one function each:

1. `detect(image)`: SIFT keypoints and descriptors (Lowe 2004, "Distinctive image features
   from scale-invariant keypoints", IJCV 60(2)) from OpenCV. SIFT because it is invariant
   to scale and rotation (the two views of a pair differ in scale and, off track, in
   orientation), free of patent since March 2020 (in OpenCV's main module since 4.4), and the
   detector that NASA Ames Stereo Pipeline's `ipfind` and MicMac's `Tapioca` use by default.
   SIFT works on 8 bits: an image is stretched linearly between its 0.5 and 99.5 percentiles
   (of the pixels in the mask), which maps a uint16 image of any dynamic range onto 0..255 and
   clips the few saturated or dark pixels (`to_8bit`). OpenCV's SIFT upsamples the image twice
   for its first octave; by default with half-pixel centres, which puts every keypoint 0.25 px
   right of and below its feature; `enable_precise_upscale` (OpenCV 4.8 and later, opencv
   pull request 23124) maps x to 2 x, and the keypoints are then in pbcal's convention
   (checked on Gaussian blobs of known position in tests/test_matching.py).
2. `match(f1, f2, predict, window_px)`: for each feature of image 1, the candidates are the
   features of image 2 inside the search window around `predict(xy1)` (the caller's
   prediction, e.g. from the sensor models over a DEM); Lowe's ratio test among these
   candidates only; a pair is kept only if it is also image 2's best among the features of
   image 1 whose windows hold it (mutual best).
3. `refine(image1, image2, xy1, xy2)`: least-squares matching (below) of a template of image
   1 in image 2; returns the refined position in image 2, its 2x2 covariance and the NCC.
4. `reject_outliers(xy1, xy2, model)`: residuals of a geometric model given by the caller
   (e.g. y-parallax per match), rejected beyond a multiple of their MAD; without a model, an
   affine epipolar geometry found by RANSAC gives the residuals.
5. `chain_tracks(pair_matches)`: union-find of pairwise matches into multi-image tracks.
6. `measure_reference_chip(image, template, predicted_xy)`: a reference chip resampled into
   the image's geometry (scenarios.ortho.chip_in_image) found in the image: normalised
   cross-correlation over integer shifts, then least-squares matching of the whole template.

Least-squares matching (Foerstner 1982, Gruen 1985 "Adaptive least squares correlation",
S. Afr. J. Photogramm. 14(3)). The template g1 is image 1 on the (2h+1)^2 pixels (u, v) =
(-h..h)^2 around the pixel centre (x1c, y1c) = round(xy1) (not resampled). Image 2 is
modelled by its cubic B-spline interpolant g2 (Unser 1999, "Splines: a perfect fit",
IEEE SPM 16(6)), whose value and gradient are exact. Observation equations, 8 unknowns
p = (a0, a1, a2, b0, b1, b2, r0, r1):

    g1(x1c + u, y1c + v) + e(u, v) = r0 + r1 g2(x2, y2)                               (M1)
    x2 = a0 + a1 u + a2 v,    y2 = b0 + b1 u + b2 v

(an affine map of the template into image 2 and a linear radiometric gain r1 and offset r0).
Gauss-Newton from a0, b0 = xy2 - (xy1 - round(xy1)), a1 = b2 = 1, a2 = b1 = 0 and r0, r1 from
the two patches' means and standard deviations; the design matrix row of a pixel is

    A = [r1 gx, r1 gx u, r1 gx v, r1 gy, r1 gy u, r1 gy v, 1, g2]                     (M2)

(gx, gy the gradient of g2 at (x2, y2)); the step is dp = (A'A)^-1 A' e, until the shift
changes by less than 1e-4 px. The point of image 2 is the affine map at xy1's offset from
the template centre (du, dv) = xy1 - round(xy1), with its covariance

    xy2 = (a0 + a1 du + a2 dv, b0 + b1 du + b2 dv),
    Cov(xy2) = J s0^2 (A'A)^-1 J',    s0^2 = e'e / (n - 8)                            (M3)

(J the Jacobian of xy2 with respect to p, n the template's pixels). (M3) assumes independent
pixel noise: a smoothed (correlated) noise makes the sigmas optimistic.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

from .common import MeasureFailure

STRETCH_PERCENTILES = (0.5, 99.5)   # the 8-bit stretch of `detect`
MIN_MATCHES = 8                     # fewest matches `match` returns and RANSAC works with
LSM_UNKNOWNS = 8                    # unknowns of (M1)
LSM_MAX_ITERATIONS = 30
LSM_TOLERANCE_PX = 1e-4             # convergence: the shift's last step [px]
LSM_EXACT_RELATIVE = 1e-9          # s0 below this times the template's sd: an exact match (rounding only), no sigma
LSM_MAX_DISTORTION = 0.5            # |a1 - 1|, |a2|, |b1|, |b2 - 1| beyond this: diverged
MAD_TO_SIGMA = 1.4826               # sigma of a normal distribution per unit of its MAD
MATCH_MAX_CANDIDATES = 4_000_000    # more candidate pairs in the windows: `match` computes them in blocks
MATCH_BLOCK_PAIRS = 2_000_000       # descriptor distances per block of the blockwise `match` [pairs]
CHIP_SEARCH_PX = 10                 # the NCC search of measure_reference_chip around its prediction [px]


@dataclass(frozen=True)
class Features:
    """Keypoints of one image: positions (n, 2) [px] (x = column, y = line, pbcal convention),
    SIFT descriptors (n, 128) float32, keypoint diameters (n,) [px] and the image's name."""

    xy: np.ndarray
    descriptors: np.ndarray
    size: np.ndarray
    name: str

    def __len__(self) -> int:
        return int(self.xy.shape[0])


@dataclass(frozen=True)
class Matches:
    """Pairs (index1[k] of image 1, index2[k] of image 2), their positions xy1, xy2 (m, 2) [px]
    and descriptor distances (m,), with the counts of each stage of `match`."""

    index1: np.ndarray
    index2: np.ndarray
    xy1: np.ndarray
    xy2: np.ndarray
    distance: np.ndarray
    n_with_candidates: int      # features of image 1 with a candidate in their window
    n_ratio: int                # of these, the ones that passed the ratio test

    def __len__(self) -> int:
        return int(self.index1.size)

    @property
    def pairs(self) -> np.ndarray:
        """(m, 2) feature indices (image 1, image 2), the input of `chain_tracks`."""
        return np.stack([self.index1, self.index2], axis=1)


@dataclass(frozen=True)
class Tracks:
    """Multi-image tracks: each a mapping image -> feature index; `n_dropped` counts the
    chained groups dropped because they hold two features of one image."""

    tracks: list[dict[Hashable, int]]
    n_dropped: int


def to_8bit(image: np.ndarray, valid: np.ndarray, name: str) -> np.ndarray:
    """`image` stretched linearly from its STRETCH_PERCENTILES (over the `valid` pixels; its
    minimum and maximum when these coincide, as on a dark image with a few bright features)
    onto 0..255, clipped, uint8; MeasureFailure ("no texture") when the valid pixels are constant."""
    values = image[valid]
    if values.size == 0:
        raise MeasureFailure("no texture", f"{name}: no valid pixel (all masked or not finite)")
    lo, hi = np.percentile(values, STRETCH_PERCENTILES)
    if not hi > lo:
        lo, hi = values.min(), values.max()
    if not hi > lo:
        raise MeasureFailure("no texture", f"{name}: the image is constant ({lo:g})")
    scaled = (np.where(valid, image, lo) - lo) * (255.0 / (hi - lo))
    return np.asarray(np.clip(np.rint(scaled), 0, 255), dtype=np.uint8)


def detect(image: npt.ArrayLike, mask: npt.ArrayLike | None = None, max_features: int = 8000,
           name: str = "image") -> Features:
    """SIFT features of a 2-D single-band image (any numeric type; non-finite pixels are
    ignored), at most `max_features` (the strongest), only where `mask` is true. The image is
    stretched to 8 bits by `to_8bit`; positions in pbcal's convention (module docstring).
    MeasureFailure ("no texture") naming `name` for a constant image or one without features."""
    img = np.asarray(image, dtype=float)
    if img.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D single-band image, got an array of shape {img.shape}")
    valid = np.isfinite(img)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != img.shape:
            raise ValueError(f"{name}: the mask's shape {m.shape} is not the image's {img.shape}")
        valid &= m
    u8 = to_8bit(img, valid, name)
    sift = cv2.SIFT.create(nfeatures=max_features, enable_precise_upscale=True)
    keypoints, descriptors = sift.detectAndCompute(u8, valid.astype(np.uint8))
    if not keypoints:
        raise MeasureFailure("no texture", f"{name}: SIFT found no feature in the {img.shape[1]} x "
                             f"{img.shape[0]} image")
    strongest = np.argsort([-k.response for k in keypoints], kind="stable")[:max_features]   # OpenCV keeps ties
    xy = np.array([keypoints[k].pt for k in strongest], dtype=float)
    size = np.array([keypoints[k].size for k in strongest], dtype=float)
    return Features(xy, np.asarray(descriptors, dtype=np.float32)[strongest], size, name)


def _windows(window_px: npt.ArrayLike, n: int) -> np.ndarray:
    """Half-sizes (n, 2) [px] (x, y) of the search windows from a scalar, an (x, y) pair or (n, 2)."""
    w = np.asarray(window_px, dtype=float)
    if w.ndim > 2 or (w.ndim >= 1 and w.shape[-1] != 2) or (w.ndim == 2 and w.shape[0] != n):
        raise ValueError(f"window_px must be a half-size, an (x, y) pair or ({n}, 2) half-sizes; "
                         f"got shape {w.shape}")
    if not np.all(w >= 0):
        raise ValueError("window_px: half-sizes must be zero or positive")
    return np.broadcast_to(w, (n, 2)) if w.ndim else np.full((n, 2), float(w))


def _pair_distances(d1: np.ndarray, d2: np.ndarray, i: np.ndarray, j: np.ndarray,
                    chunk: int = 65536) -> np.ndarray:
    """Euclidean distances between descriptors d1[i] and d2[j], in chunks of pairs."""
    out = np.empty(i.size)
    for s in range(0, i.size, chunk):
        a, b = d1[i[s:s + chunk]], d2[j[s:s + chunk]]
        out[s:s + chunk] = np.sqrt(np.einsum("ij,ij->i", a - b, a - b))
    return out


def match(f1: Features, f2: Features, predict: Callable[[np.ndarray], np.ndarray], window_px: npt.ArrayLike,
          ratio: float = 0.8, min_matches: int = MIN_MATCHES) -> Matches:
    """Matches of the features of image 1 in image 2 (module docstring, step 2).

    `predict(xy1)` maps (n, 2) positions of image 1 to their predicted (n, 2) positions in
    image 2 (NaN: no prediction, the feature is not matched). The window around the
    prediction is a rectangle of half-sizes `window_px` [px]: one value, an (x, y) pair (an
    epipolar band along the lines when x is small and y large) or (n, 2), one per feature.
    Ratio test: the best candidate's descriptor distance must be below `ratio` times the
    second best's; a lone candidate in its window passes. MeasureFailure ("too few
    matches") with the counts of each stage when fewer than `min_matches` remain."""
    n1 = len(f1)
    pred = np.asarray(predict(f1.xy), dtype=float)
    if pred.shape != (n1, 2):
        raise ValueError(f"predict returned shape {pred.shape} for {n1} positions; expected ({n1}, 2)")
    half = _windows(window_px, n1)
    ok = np.flatnonzero(np.all(np.isfinite(pred), axis=1))
    tree = cKDTree(f2.xy)
    radius = half[ok].max(axis=1)
    if ok.size and int(np.sum(tree.query_ball_point(pred[ok], radius, p=np.inf, return_length=True))) > \
            MATCH_MAX_CANDIDATES:
        return _match_dense(f1, f2, pred, half, ok, ratio, min_matches)
    near = tree.query_ball_point(pred[ok], radius, p=np.inf)
    counts = np.array([len(c) for c in near], dtype=int)
    i = np.repeat(ok, counts)
    j = np.fromiter((k for c in near for k in c), dtype=int, count=int(counts.sum()))
    inside = np.all(np.abs(f2.xy[j] - pred[i]) <= half[i], axis=1)
    i, j = i[inside], j[inside]
    d = _pair_distances(f1.descriptors, f2.descriptors, i, j)

    by_i = np.lexsort((d, i))                       # candidates of each feature of image 1, best first
    first = np.flatnonzero(np.r_[True, i[by_i][1:] != i[by_i][:-1]]) if i.size else np.zeros(0, int)
    best = by_i[first]
    has_second = np.r_[first[1:], i.size] - first > 1
    second_d = np.full(best.size, np.inf)
    second_d[has_second] = d[by_i[first[has_second] + 1]]
    passed = best[d[best] < ratio * second_d]

    by_j = np.lexsort((d, j))                       # the best feature of image 1 for each of image 2
    first_j = np.flatnonzero(np.r_[True, j[by_j][1:] != j[by_j][:-1]]) if j.size else np.zeros(0, int)
    best_of_j = np.full(len(f2), -1)
    best_of_j[j[by_j[first_j]]] = i[by_j[first_j]]
    kept = passed[best_of_j[j[passed]] == i[passed]]

    _enough(f1, f2, int(best.size), int(passed.size), int(kept.size), min_matches)
    order = kept[np.argsort(i[kept])]
    return Matches(i[order], j[order], f1.xy[i[order]], f2.xy[j[order]], d[order], int(best.size),
                   int(passed.size))


def _enough(f1: Features, f2: Features, n_best: int, n_passed: int, n_kept: int, min_matches: int) -> None:
    """MeasureFailure ("too few matches") with the counts of each stage of `match`."""
    if n_kept < min_matches:
        raise MeasureFailure("too few matches", f"{n_kept} matches between {f1.name} ({len(f1)} features) and "
                             f"{f2.name} ({len(f2)} features): {n_best} had a candidate in their window, "
                             f"{n_passed} passed the ratio test, {n_kept} were mutual best; need {min_matches}")


def _match_dense(f1: Features, f2: Features, pred: np.ndarray, half: np.ndarray, ok: np.ndarray, ratio: float,
                 min_matches: int) -> Matches:
    """`match` when the windows hold more than MATCH_MAX_CANDIDATES candidate pairs (a window
    as large as the image): the same ratio test and mutual best on the descriptor distances
    computed in blocks of the features of image 1 against all of image 2, so that memory stays
    bounded (MATCH_BLOCK_PAIRS distances at a time) instead of growing with the candidates."""
    d2 = np.asarray(f2.descriptors, dtype=float)
    nn2 = np.einsum("ij,ij->i", d2, d2)
    best_d_of_j, best_i_of_j = np.full(len(f2), np.inf), np.full(len(f2), -1)
    best_j, passed = np.full(len(f1), -1), np.zeros(len(f1), dtype=bool)
    step = max(1, MATCH_BLOCK_PAIRS // max(len(f2), 1))
    for s in range(0, ok.size, step):
        k = ok[s:s + step]
        a = np.asarray(f1.descriptors[k], dtype=float)
        D = np.sqrt(np.maximum(np.einsum("ij,ij->i", a, a)[:, None] + nn2[None] - 2.0 * (a @ d2.T), 0.0))
        inside = np.all(np.abs(f2.xy[None] - pred[k][:, None]) <= half[k][:, None], axis=2)
        D[~inside] = np.inf
        rows = np.arange(k.size)
        jb = np.argmin(D, axis=1)
        db = D[rows, jb]
        has = np.isfinite(db)
        D2 = D.copy()
        D2[rows, jb] = np.inf
        best_j[k[has]] = jb[has]
        passed[k] = has & (db < ratio * D2.min(axis=1))
        ib = np.argmin(D, axis=0)
        dcol = D[ib, np.arange(len(f2))]
        better = dcol < best_d_of_j                     # strict: the earlier (smaller) feature of image 1 on ties
        best_d_of_j[better], best_i_of_j[better] = dcol[better], k[ib[better]]
    n_best = int(np.count_nonzero(best_j >= 0))
    i = np.flatnonzero(passed)
    kept = i[best_i_of_j[best_j[i]] == i]
    _enough(f1, f2, n_best, int(i.size), int(kept.size), min_matches)
    j = best_j[kept]
    return Matches(kept, j, f1.xy[kept], f2.xy[j], _pair_distances(f1.descriptors, f2.descriptors, kept, j), n_best,
                   int(i.size))


class CubicSpline2D:
    """The cubic B-spline interpolant of an image (coefficients by scipy.ndimage.spline_filter,
    mirror boundary) with its exact gradient: `sample(x, y)` -> value, d/dx, d/dy (pbcal
    convention; NaN where the 4 x 4 support leaves the image)."""

    def __init__(self, image: np.ndarray) -> None:
        self.coef = ndimage.spline_filter(np.asarray(image, dtype=float), order=3, mode="mirror")

    @staticmethod
    def _weights(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cubic B-spline weights of the nodes floor - 1 .. floor + 2 at fraction t, and their
        derivatives with respect to the position; arrays (..., 4)."""
        s = 1.0 - t
        w = np.stack([s ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3], -1) / 6
        dw = np.stack([-s ** 2 / 2, 1.5 * t ** 2 - 2 * t, -1.5 * t ** 2 + t + 0.5, t ** 2 / 2], -1)
        return w, dw

    def sample(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, x- and y-derivative of the interpolant at positions (x, y) of any shape."""
        h, w = self.coef.shape
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        inside = (x >= 1) & (x < w - 2) & (y >= 1) & (y < h - 2)
        xs, ys = np.where(inside, x, 1.0), np.where(inside, y, 1.0)
        kx, ky = np.floor(xs).astype(int), np.floor(ys).astype(int)
        wx, dwx = self._weights(xs - kx)
        wy, dwy = self._weights(ys - ky)
        offsets = np.arange(-1, 3)
        c = self.coef[(ky[..., None] + offsets)[..., :, None], (kx[..., None] + offsets)[..., None, :]]
        value = np.einsum("...a,...ab,...b->...", wy, c, wx)
        gx = np.einsum("...a,...ab,...b->...", wy, c, dwx)
        gy = np.einsum("...a,...ab,...b->...", dwy, c, wx)
        nan = np.where(inside, 1.0, np.nan)
        return value * nan, gx * nan, gy * nan


def refine(image1: npt.ArrayLike, image2: npt.ArrayLike, xy1: npt.ArrayLike, xy2: npt.ArrayLike,
           half: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares matching (M1)-(M3) of the (2 half + 1)^2 template of image 1 around each
    xy1 (n, 2) in image 2, starting from xy2 (n, 2) [px].

    Returns the refined positions in image 2 (n, 2) [px], their covariances (n, 2, 2) [px^2]
    and the normalised cross-correlation of the template with the matched patch (n,). A
    point whose template or patch leaves its image, whose template has no texture, or whose
    iteration diverges (shift beyond `half` from the start, affine distortion beyond
    LSM_MAX_DISTORTION, gain not positive) or does not converge in LSM_MAX_ITERATIONS, and one
    without a sigma (s0 of (M3) below LSM_EXACT_RELATIVE times the template's standard
    deviation, as for an exact match of identical pixels that leaves rounding only, or
    no residual degree of freedom: a template of LSM_UNKNOWNS pixels or fewer) gets NaN in
    all three."""
    g1, g2i = np.asarray(image1, dtype=float), np.asarray(image2, dtype=float)
    if g1.ndim != 2 or g2i.ndim != 2:
        raise ValueError(f"refine: expected two 2-D single-band images, got shapes {g1.shape} and {g2i.shape}")
    p1 = np.atleast_2d(np.asarray(xy1, dtype=float))
    start = np.atleast_2d(np.asarray(xy2, dtype=float))
    if p1.shape != start.shape or p1.shape[1:] != (2,):
        raise ValueError(f"refine: xy1 {p1.shape} and xy2 {start.shape} must both be (n, 2)")
    n = p1.shape[0]
    spline = CubicSpline2D(g2i)
    v, u = (a.ravel().astype(float) for a in np.mgrid[-half:half + 1, -half:half + 1])
    centre = np.rint(p1).astype(int)
    off = p1 - centre                                    # (du, dv) of (M3)
    alive = np.all((centre >= half) & (centre < np.array(g1.shape[::-1]) - half), axis=1)
    cc = np.where(alive[:, None], centre, half)
    template = g1[cc[:, 1, None] + v.astype(int), cc[:, 0, None] + u.astype(int)]           # (n, P)

    p = np.zeros((n, LSM_UNKNOWNS))
    p[:, 0], p[:, 1], p[:, 3], p[:, 5] = start[:, 0] - off[:, 0], 1.0, start[:, 1] - off[:, 1], 1.0
    g2, _, _ = spline.sample(p[:, :1] + u, p[:, 3:4] + v)
    with np.errstate(invalid="ignore", divide="ignore"):
        p[:, 7] = template.std(axis=1) / g2.std(axis=1)
    p[:, 6] = template.mean(axis=1) - p[:, 7] * g2.mean(axis=1)
    alive &= np.isfinite(p[:, 7]) & (p[:, 7] > 0)
    active, converged = alive.copy(), np.zeros(n, dtype=bool)
    for _ in range(LSM_MAX_ITERATIONS):
        if not active.any():
            break
        k = np.flatnonzero(active)
        A, e = _lsm_design(spline, template[k], p[k], u, v)
        N = np.einsum("npi,npj->nij", A, A)
        good = np.isfinite(N).all(axis=(1, 2))
        good[good] = np.linalg.cond(N[good]) < 1e12
        dp = np.zeros((k.size, LSM_UNKNOWNS))
        dp[good] = np.linalg.solve(N[good], np.einsum("npi,np->ni", A[good], e[good])[..., None])[..., 0]
        p[k] += dp
        moved = np.hypot(p[k, 0] + off[k, 0] - start[k, 0], p[k, 3] + off[k, 1] - start[k, 1])
        distortion = np.abs(p[k][:, [1, 2, 4, 5]] - [1.0, 0.0, 0.0, 1.0]).max(axis=1)
        failed = ~good | (moved > half) | (distortion > LSM_MAX_DISTORTION) | ~(p[k, 7] > 0)
        done = ~failed & (np.hypot(dp[:, 0], dp[:, 3]) < LSM_TOLERANCE_PX)
        alive[k[failed]] = False
        converged[k[done]] = True
        active[k[failed | done]] = False
    ok = np.flatnonzero(alive & converged)

    out, cov, ncc = np.full((n, 2), np.nan), np.full((n, 2, 2), np.nan), np.full(n, np.nan)
    if u.size <= LSM_UNKNOWNS:                           # no residual degree of freedom: no s0^2, none refined
        return out, cov, ncc
    A, e = _lsm_design(spline, template[ok], p[ok], u, v)
    s02 = np.einsum("np,np->n", e, e) / (u.size - LSM_UNKNOWNS)
    floor = LSM_EXACT_RELATIVE ** 2 * template[ok].var(axis=1)
    measured = np.isfinite(s02) & (s02 > floor)          # an exact match (e'e = 0 to rounding) has no sigma: not refined
    ok, A, e, s02 = ok[measured], A[measured], e[measured], s02[measured]
    Q = np.linalg.inv(np.einsum("npi,npj->nij", A, A))
    J = np.zeros((ok.size, 2, LSM_UNKNOWNS))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = 1.0, off[ok, 0], off[ok, 1]
    J[:, 1, 3], J[:, 1, 4], J[:, 1, 5] = 1.0, off[ok, 0], off[ok, 1]
    out[ok] = np.einsum("nij,nj->ni", J, p[ok])
    cov[ok] = s02[:, None, None] * np.einsum("nai,nij,nbj->nab", J, Q, J)
    bad = ok[~(np.all(np.isfinite(cov[ok]), axis=(1, 2)) & (cov[ok, 0, 0] > 0) & (cov[ok, 1, 1] > 0))]
    out[bad], cov[bad] = np.nan, np.nan                  # no finite positive sigma: not refined
    t0 = template[ok] - template[ok].mean(axis=1, keepdims=True)
    m0 = t0 - e + e.mean(axis=1, keepdims=True)         # the matched patch r0 + r1 g2 = template - e, centred
    ncc[ok] = np.einsum("np,np->n", t0, m0) / np.sqrt(np.einsum("np,np->n", t0, t0) * np.einsum("np,np->n", m0, m0))
    ncc[bad] = np.nan
    return out, cov, ncc


def _lsm_design(spline: CubicSpline2D, template: np.ndarray, p: np.ndarray, u: np.ndarray,
                v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Design matrices (m, P, 8) (M2) and residuals e (m, P) of (M1) at parameters p (m, 8)."""
    x = p[:, 0:1] + p[:, 1:2] * u + p[:, 2:3] * v
    y = p[:, 3:4] + p[:, 4:5] * u + p[:, 5:6] * v
    g, gx, gy = spline.sample(x, y)
    r1 = p[:, 7:8]
    A = np.stack([r1 * gx, r1 * gx * u, r1 * gx * v, r1 * gy, r1 * gy * u, r1 * gy * v, np.ones_like(g), g], -1)
    return A, template - p[:, 6:7] - r1 * g


def affine_epipolar(xy1: npt.ArrayLike, xy2: npt.ArrayLike, tolerance_px: float = 1.0, iterations: int = 500,
                    seed: int = 0) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The affine epipolar geometry of matches found by RANSAC: the residual function of the
    hyperplane a x2 + b y2 + c x1 + d y1 + e = 0, (a, b, c, d) a unit vector, in the 4-D
    space of (x2, y2, x1, y1) (the affine fundamental matrix; Hartley and Zisserman,
    "Multiple View Geometry", 2nd ed., section 14.2, algorithm 14.1). A pushbroom pair over a
    crop is an affine camera pair to well below a pixel, for which the projective fundamental
    matrix is degenerate; the affine one is the right model.

    RANSAC: `iterations` minimal samples of 4 matches (random generator `seed`), the sample
    whose hyperplane holds most matches within `tolerance_px` wins; the hyperplane is refitted
    to those by the Gold Standard (the smallest principal direction of the centred 4-D points).
    The residual of a match is its signed distance to the hyperplane [px]: the smallest joint
    displacement of the two points that satisfies the constraint."""
    X = np.concatenate([np.asarray(xy2, dtype=float), np.asarray(xy1, dtype=float)], axis=1)
    if X.shape[0] < MIN_MATCHES:
        raise MeasureFailure("too few matches", f"{X.shape[0]} matches; the affine epipolar RANSAC needs at "
                             f"least {MIN_MATCHES}")
    rng = np.random.default_rng(seed)
    samples = np.array([rng.choice(X.shape[0], 4, replace=False) for _ in range(iterations)])
    S = X[samples]                                                   # (iterations, 4, 4)
    normals = np.linalg.svd(S[:, 1:] - S[:, :1])[2][:, -1]          # (iterations, 4): orthogonal to the sample
    dist = np.abs(np.einsum("kd,nd->kn", normals, X) - np.einsum("kd,kd->k", normals, S[:, 0])[:, None])
    inliers = dist[np.argmax((dist < tolerance_px).sum(axis=1))] < tolerance_px
    mean = X[inliers].mean(axis=0)
    normal = np.linalg.svd(X[inliers] - mean)[2][-1]

    def residual(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        return np.asarray((np.concatenate([p2, p1], axis=1) - mean) @ normal)

    return residual


def reject_outliers(xy1: npt.ArrayLike, xy2: npt.ArrayLike,
                    model: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                    threshold: float = 3.0, floor_px: float = 0.05) -> np.ndarray:
    """Inlier mask (n,) of matches xy1 -> xy2 (n, 2) [px].

    `model(xy1, xy2)` returns the residuals of the matches under the caller's geometry,
    (n,) or (n, k) [px] (e.g. the y-parallax of each match after the sensor models over the
    DEM); without one, `affine_epipolar` of the matches gives them. A match is an inlier when
    every residual component r lies within `threshold` robust sigmas of its median:
    |r - med r| <= threshold * max(MAD_TO_SIGMA * MAD(r), floor_px), the floor keeping exact
    data from rejecting its own rounding. MeasureFailure ("too few matches") below MIN_MATCHES."""
    p1, p2 = np.asarray(xy1, dtype=float), np.asarray(xy2, dtype=float)
    if p1.shape != p2.shape or p1.shape[1:] != (2,):
        raise ValueError(f"reject_outliers: xy1 {p1.shape} and xy2 {p2.shape} must both be (n, 2)")
    if p1.shape[0] < MIN_MATCHES:
        raise MeasureFailure("too few matches", f"{p1.shape[0]} matches; outlier rejection needs at least "
                             f"{MIN_MATCHES}")
    r = np.asarray((model or affine_epipolar(p1, p2))(p1, p2), dtype=float).reshape(p1.shape[0], -1)
    if not np.all(np.isfinite(r)):
        raise ValueError(f"reject_outliers: the model returned {np.count_nonzero(~np.isfinite(r))} non-finite "
                         "residual(s)")
    dev = np.abs(r - np.median(r, axis=0))
    scale = np.maximum(MAD_TO_SIGMA * np.median(dev, axis=0), floor_px)
    return np.asarray(np.all(dev <= threshold * scale, axis=1))


def chain_tracks(pair_matches: Mapping[tuple[Hashable, Hashable], npt.ArrayLike]) -> Tracks:
    """Multi-image tracks from pairwise matches: {(image_a, image_b): (m, 2) feature indices
    (in a, in b)} (e.g. `Matches.pairs`). Features linked by any chain of matches form one
    track (union-find with path halving); a track that holds two different features of one
    image is contradictory and dropped, and counted in `n_dropped`. Tracks in order of their
    first feature as met in `pair_matches`."""
    parent: dict[tuple[Hashable, int], tuple[Hashable, int]] = {}

    def root(node: tuple[Hashable, int]) -> tuple[Hashable, int]:
        parent.setdefault(node, node)
        while parent[node] != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    for (a, b), pairs in pair_matches.items():
        idx = np.asarray(pairs, dtype=int).reshape(-1, 2)
        for i, j in idx.tolist():
            ra, rb = root((a, i)), root((b, j))
            if ra != rb:
                parent[rb] = ra
    groups: dict[tuple[Hashable, int], list[tuple[Hashable, int]]] = {}
    for node in list(parent):
        groups.setdefault(root(node), []).append(node)
    tracks: list[dict[Hashable, int]] = []
    dropped = 0
    for members in groups.values():
        track = dict(members)
        if len(track) < len(members):
            dropped += 1
        else:
            tracks.append(track)
    return Tracks(tracks, dropped)


def texture_strength(image: npt.ArrayLike, window_px: int) -> np.ndarray:
    """The smaller eigenvalue of the structure tensor (Sobel gradients averaged over
    window_px x window_px pixels) at every pixel [DN^2]: large where a template is textured in
    both directions (Foerstner & Guelch 1987, the interest operator's roundness-weighted
    strength; Shi & Tomasi 1994, "Good features to track")."""
    g = np.asarray(image, dtype=float)
    gx, gy = ndimage.sobel(g, 1), ndimage.sobel(g, 0)
    sxx, syy, sxy = (ndimage.uniform_filter(a, window_px) for a in (gx * gx, gy * gy, gx * gy))
    return np.asarray((sxx + syy) / 2 - np.sqrt(((sxx - syy) / 2) ** 2 + sxy ** 2))


TEXTURE_RELATIVE = 1e-6             # a template whose range is below this times its magnitude is uniform


def _textured(template: np.ndarray) -> bool:
    """Whether a template has texture: finite, its range above TEXTURE_RELATIVE times its
    largest magnitude (a constant chip resampled into an image varies by rounding only) and
    its texture_strength (the structure tensor over the whole template) positive."""
    if not np.all(np.isfinite(template)):
        return False
    span = float(np.ptp(template))
    if not span > TEXTURE_RELATIVE * max(float(np.max(np.abs(template))), 1.0):
        return False
    return bool(np.max(texture_strength(template, min(template.shape))) > (TEXTURE_RELATIVE * span) ** 2)


def measure_reference_chip(image: npt.ArrayLike, template: npt.ArrayLike, predicted_xy: npt.ArrayLike,
                           search_px: int = CHIP_SEARCH_PX) -> tuple[np.ndarray, np.ndarray, float]:
    """Position in `image` of a reference chip resampled into its geometry
    (scenarios.ortho.chip_in_image): `template` (2h + 1, 2h + 1) sampled on the image pixels
    round(predicted_xy) + (-h..h)^2, `predicted_xy` (2,) [px] where the chip centre is
    predicted. The integer shift s in (-search_px..search_px)^2 of highest normalised
    cross-correlation, then least-squares matching (M1)-(M3) of the whole template from
    predicted_xy + s. Returns the chip centre's position in the image (2,) [px], its
    covariance (2, 2) [px^2] (M3) and the NCC. MeasureFailure: no texture, off the image
    (the search leaves it), or the refinement did not converge."""
    g, t = np.asarray(image, dtype=float), np.asarray(template, dtype=float)
    p = np.asarray(predicted_xy, dtype=float).reshape(2)
    h = (t.shape[0] - 1) // 2
    if g.ndim != 2 or t.ndim != 2 or t.shape != (2 * h + 1, 2 * h + 1):
        raise ValueError(f"measure_reference_chip: a 2-D image and an odd square template, got {g.shape} and {t.shape}")
    if not _textured(t):
        raise MeasureFailure("no texture", "the template is uniform")
    c = np.rint(p).astype(int)
    r = h + search_px
    if np.any(c - r < 0) or c[0] + r >= g.shape[1] or c[1] + r >= g.shape[0]:
        raise MeasureFailure("off the chip", f"the search of +-{search_px} px around ({p[0]:.1f}, {p[1]:.1f}) leaves "
                             f"the image ({g.shape[1]} x {g.shape[0]} px)")
    t0 = t - t.mean()
    windows = np.lib.stride_tricks.sliding_window_view(g[c[1] - r:c[1] + r + 1, c[0] - r:c[0] + r + 1], t.shape)
    w0 = windows - windows.mean(axis=(2, 3), keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        ncc = np.einsum("abij,ij->ab", w0, t0) / np.sqrt(np.einsum("abij,abij->ab", w0, w0) * np.sum(t0 * t0))
    if not np.isfinite(ncc).any():
        raise MeasureFailure("no texture", f"the image around ({p[0]:.1f}, {p[1]:.1f}) is uniform")
    sy, sx = np.unravel_index(np.nanargmax(ncc), ncc.shape)
    start = p + np.array([sx, sy]) - search_px
    xy, cov, score = refine(t, g, (h + p - c)[None], start[None], half=h)
    if not np.isfinite(xy[0, 0]):
        raise MeasureFailure("fit did not converge", f"least-squares matching of the template from "
                             f"({start[0]:.1f}, {start[1]:.1f}) did not converge (or left no residual to give "
                             f"a sigma: an exact copy of the image)")
    return xy[0], cov[0], float(score[0])
