"""Feature matching and least-squares refinement (pbcal.measure.matching): SIFT keypoints in
pbcal's pixel convention; matching only inside the windows, with the ratio test and the mutual
best check; the refined positions of known sub-pixel shifts and affine warps agree with their
own sigmas (normalised errors of RMS near 1); outliers rejected by a caller's model and by the
affine epipolar RANSAC; tracks chained with a conflict dropped; a constant image and too few
matches refused with one line; and the real Pleiades stereo pair of Mont Ventoux matched."""

import pbcal  # noqa: F401

from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
from scipy import ndimage

from pbcal.measure import MeasureFailure
from pbcal.measure.matching import (CubicSpline2D, Features, affine_epipolar, chain_tracks, detect, match, refine,
                                    reject_outliers)

VENTOUX = Path(__file__).resolve().parent.parent / "scenarios" / "data" / "ventoux"   # package data (its PROVENANCE.md)


def texture(shape, rng, smooth=1.5, mean=1000.0, sd=300.0):
    """Random texture: white noise smoothed by a Gaussian of `smooth` px, scaled to mean and sd."""
    t = ndimage.gaussian_filter(rng.normal(size=shape), smooth)
    return mean + sd * t / t.std()


def normalised_errors(xy, cov, truth):
    """Errors whitened by their covariances, (n, 2): N(0, 1) components if the covariances are right."""
    L = np.linalg.cholesky(cov)
    return np.linalg.solve(L, (xy - truth)[..., None])[..., 0]


def grid_points(shape, step, margin, rng):
    """Points on a grid `step` px apart, `margin` px inside `shape`, moved by up to 0.5 px."""
    g = np.arange(margin, min(shape) - margin, step)
    X, Y = np.meshgrid(g, g)
    return np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.5, 0.5, (X.size, 2))


# ---- detect ----

@pytest.mark.parametrize("blob_sigma", [1.5, 3.0, 8.0])
def test_keypoints_are_in_pbcal_pixel_convention(blob_sigma):
    """A Gaussian blob centred at a known sub-pixel (x, y) is found there, at every octave
    (OpenCV's default upsampling puts them 0.25 px off)."""
    rng = np.random.default_rng(3)
    L, C = np.indices((240, 260), dtype=float)
    errors = []
    for _ in range(8):
        x0, y0 = rng.uniform(100, 140, 2)
        blob = np.exp(-((C - x0) ** 2 + (L - y0) ** 2) / (2 * blob_sigma ** 2))
        f = detect((4000 * blob).astype(np.uint16))
        errors.append(f.xy[np.argmin(np.hypot(*(f.xy - [x0, y0]).T))] - [x0, y0])
    assert np.all(np.abs(np.mean(errors, axis=0)) < 0.05) and np.max(np.abs(errors)) < 0.2


def test_detect_is_independent_of_the_dynamic_range():
    """The percentile stretch maps a 12-bit image and the same image x4 + 3000 (16-bit) onto the
    same 8 bits: the same keypoints."""
    img = np.clip(texture((200, 200), np.random.default_rng(1), mean=2000, sd=500), 0, 4095).astype(np.uint16)
    a, b = detect(img), detect(img.astype(np.uint32) * 4 + 3000)
    assert len(a) > 50 and np.array_equal(a.xy, b.xy) and np.array_equal(a.descriptors, b.descriptors)


def test_detect_honours_the_mask_and_the_limit():
    img = texture((200, 200), np.random.default_rng(2))
    mask = np.zeros(img.shape, bool)
    mask[:, :100] = True
    f = detect(img, mask=mask, max_features=40)
    assert 0 < len(f) <= 40 and f.xy[:, 0].max() < 100
    assert f.descriptors.shape == (len(f), 128) and f.descriptors.dtype == np.float32


@pytest.mark.parametrize("image,says", [(np.full((100, 120), 537, np.uint16), "the image is constant (537)"),
                                        (np.full((100, 120), np.nan), "no valid pixel"),
                                        (np.add.outer(np.arange(100.0), np.arange(120.0)), "SIFT found no feature")])
def test_an_image_without_texture_is_refused_by_name(image, says):
    with pytest.raises(MeasureFailure) as info:
        detect(image, name="left_image.tif")
    assert info.value.reason == "no texture" and str(info.value).startswith("no texture: left_image.tif: ")
    assert says in str(info.value) and "\n" not in str(info.value)


def test_a_multiband_image_is_refused():
    with pytest.raises(ValueError, match=r"^b\.tif: expected a 2-D single-band image, got an array of shape \(4, 5, 3\)$"):
        detect(np.zeros((4, 5, 3)), name="b.tif")


# ---- match ----

def synthetic_features(rng, n=60, shift=(3.0, -2.0)):
    """Features of image 1 at random positions with random descriptors and their true partners
    in image 2 at xy1 + shift with slightly perturbed descriptors (distance about 5, while two
    random descriptors lie about 160 apart)."""
    xy1 = rng.uniform(0, 1000, (n, 2))
    d1 = rng.uniform(0, 50, (n, 128)).astype(np.float32)
    d2 = d1 + rng.normal(0, 0.4, d1.shape).astype(np.float32)
    return Features(xy1, d1, np.ones(n), "one"), Features(xy1 + shift, d2, np.ones(n), "two")


def with_decoys(f2, xy, descriptors):
    """`f2` with more features appended (their indices follow those of f2)."""
    return Features(np.r_[f2.xy, xy], np.r_[f2.descriptors, descriptors], np.ones(len(f2) + len(xy)), f2.name)


def test_matches_are_the_true_partners_inside_the_windows():
    rng = np.random.default_rng(4)
    f1, f2 = synthetic_features(rng)
    m = match(f1, f2, lambda xy: xy + [3.2, -1.9], window_px=(0.5, 0.5))
    assert len(m) == len(f1) and np.array_equal(m.index1, m.index2) and m.n_ratio == len(f1)
    assert np.all(np.abs(m.xy2 - (m.xy1 + [3.2, -1.9])) <= 0.5)
    assert np.array_equal(m.pairs, np.c_[np.arange(len(f1)), np.arange(len(f1))])


def test_the_window_excludes_a_true_match_outside_it():
    """A prediction 20 px off with a 5 px window misses the true partner and takes the
    look-alike that is inside the window; per-point windows of 0.1 px miss it too."""
    rng = np.random.default_rng(5)
    f1, f2 = synthetic_features(rng)
    look_alike = 2 * f1.descriptors[:10] - f2.descriptors[:10]        # as far from image 1's as the partner
    f2 = with_decoys(f2, f1.xy[:10] + [20.5, 0.0], look_alike)
    m = match(f1, f2, lambda xy: xy + [20.0, 0.0], window_px=5.0)
    assert not np.any(m.index1 == m.index2)
    assert np.array_equal(m.index1[m.index1 < 10], np.arange(10))
    assert np.array_equal(m.index2[m.index1 < 10], len(f1) + np.arange(10))
    half = np.full((len(f1), 2), 5.0)
    half[:4] = 0.1
    m = match(f1, f2, lambda xy: xy + [20.0, 0.0], window_px=half, min_matches=1)
    assert np.array_equal(m.index1[m.index1 < 10], np.arange(4, 10))


def test_the_ratio_test_rejects_a_look_alike_in_the_window():
    """A look-alike as close in descriptor as the true partner, in the same window: the pair is
    ambiguous and dropped; the same look-alike outside the window does no harm."""
    rng = np.random.default_rng(6)
    f1, f2 = synthetic_features(rng)
    look_alike = 2 * f1.descriptors[:10] - f2.descriptors[:10]        # as far from image 1's as the partner
    inside = with_decoys(f2, f2.xy[:10] + [2.0, 2.0], look_alike)
    m = match(f1, inside, lambda xy: xy + [3.0, -2.0], window_px=4.0)
    assert set(m.index1) == set(range(10, len(f1))) and np.array_equal(m.index1, m.index2)
    assert m.n_with_candidates == len(f1) and m.n_ratio == len(f1) - 10
    outside = with_decoys(f2, f2.xy[:10] + [9.0, 9.0], look_alike)
    assert len(match(f1, outside, lambda xy: xy + [3.0, -2.0], window_px=4.0)) == len(f1)


def test_only_mutual_best_matches_are_kept():
    """Two features of image 1 alike in descriptor whose windows hold the same lone feature of
    image 2: each passes the ratio test (one candidate), only the closer one is its best."""
    rng = np.random.default_rng(7)
    f1, f2 = synthetic_features(rng)
    twin = f1.descriptors[:1] + rng.normal(0, 1.5, (1, 128)).astype(np.float32)
    f1 = Features(np.r_[f1.xy, f1.xy[:1] + [1.0, 0.0]], np.r_[f1.descriptors, twin], np.ones(len(f1) + 1), "one")
    m = match(f1, f2, lambda xy: xy + [3.0, -2.0], window_px=2.0)
    assert m.n_ratio == len(f1) and len(m) == len(f1) - 1 and 0 in m.index1 and len(f1) - 1 not in m.index1


def test_too_few_matches_says_the_counts():
    rng = np.random.default_rng(8)
    f1, f2 = synthetic_features(rng, n=20)
    with pytest.raises(MeasureFailure) as info:
        match(f1, f2, lambda xy: xy + [50.0, 50.0], window_px=5.0)
    assert info.value.reason == "too few matches"
    assert str(info.value) == ("too few matches: 0 matches between one (20 features) and two (20 features): 0 had a "
                               "candidate in their window, 0 passed the ratio test, 0 were mutual best; need 8")


@pytest.mark.parametrize("window,says", [(-1.0, "zero or positive"), ((1.0, 2.0, 3.0), "got shape (3,)"),
                                         (np.ones((5, 2)), "got shape (5, 2)")])
def test_a_bad_window_is_refused(window, says):
    f1, f2 = synthetic_features(np.random.default_rng(9), n=20)
    with pytest.raises(ValueError, match=r"^window_px") as info:
        match(f1, f2, lambda xy: xy, window)
    assert says in str(info.value)


def test_a_prediction_of_the_wrong_shape_is_refused():
    f1, f2 = synthetic_features(np.random.default_rng(9), n=20)
    with pytest.raises(ValueError, match=r"^predict returned shape \(20,\) for 20 positions; expected \(20, 2\)$"):
        match(f1, f2, lambda xy: xy[:, 0], 5.0)


# ---- refine ----

def test_the_spline_gradient_is_the_derivative_of_its_value():
    """CubicSpline2D: the values equal scipy's map_coordinates (the independent reference),
    the analytic gradient equals central differences of the value."""
    rng = np.random.default_rng(10)
    img = texture((60, 70), rng)
    s = CubicSpline2D(img)
    x, y = rng.uniform(5, 60, 200), rng.uniform(5, 50, 200)
    value, gx, gy = s.sample(x, y)
    ref = ndimage.map_coordinates(img, [y, x], order=3, mode="mirror")
    assert np.max(np.abs(value - ref)) < 1e-9 * np.abs(ref).max()
    h = 1e-5
    assert np.allclose(gx, (s.sample(x + h, y)[0] - s.sample(x - h, y)[0]) / (2 * h), rtol=1e-6, atol=1e-5)
    assert np.allclose(gy, (s.sample(x, y + h)[0] - s.sample(x, y - h)[0]) / (2 * h), rtol=1e-6, atol=1e-5)
    assert np.all(np.isnan(s.sample(np.array([0.5, 68.0]), np.array([20.0, 20.0]))[0]))


def test_refinement_is_exact_on_noise_free_shifts():
    rng = np.random.default_rng(11)
    img = texture((160, 160), rng)
    shift = np.array([0.37, -1.62])
    img2 = ndimage.shift(img, shift[::-1], order=3, mode="mirror")
    xy1 = grid_points(img.shape, 18, 25, rng)
    xy2, cov, ncc = refine(img, img2, xy1, xy1 + shift + rng.uniform(-1, 1, xy1.shape))
    assert np.max(np.abs(xy2 - xy1 - shift)) < 2e-3 and np.all(ncc > 0.9999) and np.all(np.isfinite(cov))


@pytest.mark.parametrize("affine", [False, True])
def test_refined_errors_agree_with_their_sigmas(affine):
    """Sub-pixel shifts (and affine warps with a radiometric gain and offset), white noise in
    both images, 4 pairs of 169 points each: the errors whitened by the reported covariances
    have RMS near 1. Image 2 is interpolated, which smooths its noise, and (M3) reads that
    residual as white: the RMS comes out about 1.1 (1.03 for whole-pixel shifts)."""
    rng = np.random.default_rng(12 + affine)
    z = []
    for _ in range(4):
        img = texture((300, 300), rng)
        shift = rng.uniform(-2, 2, 2)
        M = np.eye(2) + (rng.uniform(-0.04, 0.04, (2, 2)) if affine else 0)   # x2 = M (x1 - c) + c + shift
        c = np.array([150.0, 150.0])
        Minv = np.linalg.inv(M)
        offset = (c - Minv @ (c + shift))[::-1]
        img2 = ndimage.affine_transform(img, Minv[::-1, ::-1], offset=offset, order=3, mode="mirror")
        gain, bias = (1.3, -200.0) if affine else (1.0, 0.0)
        img1 = img + rng.normal(0, 10, img.shape)
        img2 = gain * img2 + bias + rng.normal(0, 10, img.shape)
        xy1 = grid_points(img.shape, 20, 20, rng)
        truth = (xy1 - c) @ M.T + c + shift
        xy2, cov, _ = refine(img1, img2, xy1, truth + rng.uniform(-1, 1, truth.shape))
        assert np.all(np.isfinite(xy2))
        z.append(normalised_errors(xy2, cov, truth))
    rms = np.sqrt(np.mean(np.concatenate(z) ** 2))
    assert 0.9 < rms < 1.25


def test_points_that_cannot_be_refined_are_nan():
    """A template off image 1, a patch off image 2 and a template without texture: NaN."""
    rng = np.random.default_rng(13)
    img = texture((100, 100), rng)
    img[60:80, 60:80] = 1000.0
    xy1 = np.array([[3.0, 50.0], [50.0, 50.0], [70.0, 70.0], [40.0, 40.0]])
    xy2 = xy1 + [[0.0, 0.0], [47.0, 0.0], [0.0, 0.0], [0.3, 0.2]]
    out, cov, ncc = refine(img, img + rng.normal(0, 1, img.shape), xy1, xy2)     # noise: an exact match has no sigma
    assert np.all(np.isnan(out[:3])) and np.all(np.isnan(cov[:3])) and np.all(np.isnan(ncc[:3]))
    assert np.allclose(out[3], xy1[3], atol=0.02)


def test_refine_refuses_a_multiband_image():
    with pytest.raises(ValueError, match=r"^refine: expected two 2-D single-band images, got shapes \(9, 9\) and \(9, 9, 3\)$"):
        refine(np.zeros((9, 9)), np.zeros((9, 9, 3)), [[4.0, 4.0]], [[4.0, 4.0]])


# ---- outliers and tracks ----

def affine_pair(rng, n):
    """Matches of an affine camera pair: ground points (x, y, h) seen by two affine cameras."""
    X = np.c_[rng.uniform(0, 500, (n, 2)), rng.uniform(0, 100, n), np.ones(n)]
    P1 = np.array([[1.0, 0.02, 0.01, 5.0], [0.01, 1.0, 0.3, 3.0]])
    P2 = np.array([[1.02, 0.0, 0.02, 80.0], [-0.1, 0.91, -0.35, -330.0]])
    return X @ P1.T, X @ P2.T


def test_outliers_of_a_model_are_rejected():
    """The caller's model (here the y-parallax against a known linear relation) gives the
    residuals; matches moved by 2 px along the lines are exactly the rejected ones."""
    rng = np.random.default_rng(14)
    xy1 = rng.uniform(0, 500, (200, 2))
    xy2 = xy1 + [83.0, -334.0] + rng.normal(0, 0.1, xy1.shape)
    bad = rng.choice(200, 15, replace=False)
    xy2[bad, 1] += rng.choice([-2.0, 2.0], 15)
    inliers = reject_outliers(xy1, xy2, lambda a, b: b[:, 1] - a[:, 1] + 334.0)
    assert np.array_equal(np.flatnonzero(~inliers), np.sort(bad))


def test_outliers_without_a_model_by_affine_epipolar_ransac():
    rng = np.random.default_rng(15)
    xy1, xy2 = affine_pair(rng, 300)
    xy2 += rng.normal(0, 0.05, xy2.shape)
    bad = rng.choice(300, 60, replace=False)
    xy2[bad] += rng.uniform(3, 10, (60, 2)) * rng.choice([-1, 1], (60, 2))
    inliers = reject_outliers(xy1, xy2)
    assert np.array_equal(np.flatnonzero(~inliers), np.sort(bad))
    r = affine_epipolar(xy1, xy2)(xy1[inliers], xy2[inliers])
    assert np.sqrt(np.mean(r ** 2)) < 0.1


def test_outlier_rejection_needs_eight_matches():
    with pytest.raises(MeasureFailure, match=r"^too few matches: 7 matches; outlier rejection needs at least 8$"):
        reject_outliers(np.zeros((7, 2)), np.zeros((7, 2)), lambda a, b: a[:, 0])


def test_tracks_chain_pairs_and_drop_a_conflict():
    """a0-b0-c0 and a2-b1 chain into two tracks; a1-b2, b2-c1 and a3-c1 put a1 and a3 (two
    features of image a) in one group, which is dropped and counted."""
    tracks = chain_tracks({("a", "b"): [[0, 0], [2, 1], [1, 2]], ("b", "c"): [[0, 0], [2, 1]],
                           ("a", "c"): np.array([[3, 1]])})
    assert tracks.tracks == [{"a": 0, "b": 0, "c": 0}, {"a": 2, "b": 1}] and tracks.n_dropped == 1


def test_tracks_from_matches():
    f1, f2 = synthetic_features(np.random.default_rng(16), n=20)
    m = match(f1, f2, lambda xy: xy + [3.0, -2.0], 1.0)
    tracks = chain_tracks({(f1.name, f2.name): m.pairs})
    assert tracks.tracks == [{"one": i, "two": i} for i in range(20)] and tracks.n_dropped == 0


# ---- the real stereo pair ----

def coarse_offset(image1, image2):
    """Translation of image 2's content relative to image 1 [px] by phase correlation of the
    two images zero-padded to twice their size (the crops overlap by a third: the offset is
    beyond the half-size that an unpadded, cyclic correlation can tell)."""
    n = 2 * max(image1.shape + image2.shape)
    pads = []
    for img in (image1, image2):
        p = np.zeros((n, n), np.float32)
        p[:img.shape[0], :img.shape[1]] = img - img.mean()
        pads.append(p)
    (dx, dy), _ = cv2.phaseCorrelate(*pads)
    return np.array([dx, dy])


def test_the_ventoux_stereo_pair_is_matched():
    """SIFT with a translation-only window of 40 px around the phase-correlation offset: more
    than 200 matches, refined with a median sigma below 0.2 px; the refined matches fit an
    affine epipolar geometry to about a tenth of a pixel."""
    left = tifffile.imread(VENTOUX / "left_image.tif")
    right = tifffile.imread(VENTOUX / "right_image.tif")
    offset = coarse_offset(left.astype(float), right.astype(float))
    assert np.allclose(offset, [83.4, -333.8], atol=1.0)
    f1, f2 = detect(left, name="left_image.tif"), detect(right, name="right_image.tif")
    m = match(f1, f2, lambda xy: xy + offset, window_px=40.0)
    assert len(m) > 200
    xy2, cov, ncc = refine(left, right, m.xy1, m.xy2)
    ok = np.isfinite(xy2[:, 0])
    assert ok.sum() > 200 and np.median(ncc[ok]) > 0.9
    assert np.median(np.sqrt(np.trace(cov[ok], axis1=1, axis2=2))) < 0.2
    inliers = reject_outliers(m.xy1[ok], xy2[ok])
    assert inliers.sum() > 0.85 * ok.sum()
    r = affine_epipolar(m.xy1[ok], xy2[ok])(m.xy1[ok][inliers], xy2[ok][inliers])
    assert np.sqrt(np.mean(r ** 2)) < 0.15


def test_a_nearly_constant_reference_chip_is_no_texture():
    """A constant chip resampled into an image varies by rounding only: 'no texture', not a
    refinement that 'did not converge'."""
    from pbcal.measure.matching import measure_reference_chip
    rng = np.random.default_rng(21)
    image = texture((80, 80), rng)
    template = 700.0 + 1e-12 * rng.standard_normal((25, 25))
    with pytest.raises(MeasureFailure, match="no texture"):
        measure_reference_chip(image, template, [40.0, 40.0], search_px=5)


def test_a_window_over_the_whole_image_matches_blockwise_as_the_windows_do():
    """More candidates than MATCH_MAX_CANDIDATES (every feature a candidate of every other):
    the blockwise path gives the matches of the window search."""
    import pbcal.measure.matching as mm
    rng = np.random.default_rng(22)
    f1, f2 = synthetic_features(rng, n=300)
    f2 = with_decoys(f2, rng.uniform(0, 1000, (200, 2)), rng.uniform(0, 50, (200, 128)).astype(np.float32))
    windowed = match(f1, f2, lambda xy: xy + [3.0, -2.0], window_px=2000.0)
    limit = mm.MATCH_MAX_CANDIDATES
    try:
        mm.MATCH_MAX_CANDIDATES = 1000
        blockwise = match(f1, f2, lambda xy: xy + [3.0, -2.0], window_px=2000.0)
    finally:
        mm.MATCH_MAX_CANDIDATES = limit
    assert np.array_equal(blockwise.pairs, windowed.pairs) and len(blockwise) == 300
    assert (blockwise.n_with_candidates, blockwise.n_ratio) == (windowed.n_with_candidates, windowed.n_ratio)
    np.testing.assert_allclose(blockwise.distance, windowed.distance)
