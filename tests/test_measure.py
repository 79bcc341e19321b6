"""Target measurement on chips (pbcal.measure) and the chip simulator (scenarios.chips): the
simulator renders the nominal target; every method finds a noise-free target to a few
thousandths of a pixel and a noisy one without bias, with sigmas that match its scatter; every
kind of chip failure is a MeasureFailure naming its reason; the target experiments' table."""

import pbcal  # noqa: F401

import numpy as np
import pytest

from pbcal.measure import MeasureFailure, check_method, measure_chip, min_chip_side
from pbcal.measure.common import Measurement
from pbcal.scenarios.chips import ChipTarget, random_target, render_chip, target_image

CASES = [("centroid", "circle", 14, 0.0), ("ellipse", "circle", 14, 0.0), ("centroid", "cross", 28, 3.5),
         ("lines", "cross", 28, 3.5), ("lines", "L", 28, 3.5)]


def chip_of(kind, size, width, rng, snr, k=1.1):
    side = min_chip_side(kind, size, width)
    t = random_target(kind, size, (side, side), rng, width, k)
    return t, render_chip(t, (side, side), snr, rng=rng)


def test_simulator_renders_the_nominal_target():
    t = ChipTarget("circle", 20.3, 19.6, 16.0, line_gsd_ratio=1.25)
    f = target_image(t, (41, 41), psf_px=(0.6, 0.6))
    L, C = np.indices(f.shape)
    W = f.sum()
    assert np.hypot((f * C).sum() / W - 20.3, (f * L).sum() / W - 19.6) < 1e-3
    assert W == pytest.approx(np.pi * 8.0 * 8.0 / 1.25, rel=2e-3)          # area: a circle of 16 px, lines 1.25x longer
    var_c = (f * (C - 20.3) ** 2).sum() / W - 0.36
    var_l = (f * (L - 19.6) ** 2).sum() / W - 0.36
    assert var_c / var_l == pytest.approx(1.25 ** 2, rel=0.02)               # an ellipse of axis ratio 1.25 (S1)
    for kind, ref in (("cross", (20.0, 20.0)), ("L", (14.0, 14.0))):
        g = target_image(ChipTarget(kind, *ref, 20.0, 4.0), (41, 41))
        assert g.max() == pytest.approx(1.0, abs=0.01) and g[0].max() < 1e-6    # whole target, background border
    img = render_chip(t, (41, 41), snr=20, contrast=1000, background=300, rng=np.random.default_rng(0))
    assert img.dtype == np.uint16 and np.std(img[:4, :4].astype(float)) == pytest.approx(50, rel=0.35)


@pytest.mark.parametrize("kind,size,width,k", [("circle", 10, 0.0, 1.1), ("circle", 3, 0.0, 0.8), ("cross", 28, 3.5, 1.1),
                                               ("L", 36, 4.5, 1.3)])
def test_renderer_equals_the_whole_fine_grid(kind, size, width, k):
    """The renderer subdivides only the pixels near the outline and applies the PSF as one
    operator per axis: the same image as the coverage of every fine cell filtered by
    scipy's Gaussian and averaged over each pixel (the definition in scenarios.chips)."""
    from scipy.ndimage import gaussian_filter
    from pbcal.scenarios.chips import _distance

    rng, s, psf = np.random.default_rng(5), 8, (0.5, 0.65)
    shape = (min_chip_side(kind, size, width) + 3, min_chip_side(kind, size, width))
    for _ in range(5):
        t = random_target(kind, size, shape, rng, width, k)
        fine = [(np.arange(n * s) + 0.5) / s - 0.5 for n in shape]
        L, C = np.meshgrid(*fine, indexing="ij")
        cover = np.clip(0.5 - _distance(t, C, L) * s, 0.0, 1.0)
        f = gaussian_filter(cover, (psf[1] * s, psf[0] * s), mode="constant")
        whole = f.reshape(shape[0], s, shape[1], s).mean(axis=(1, 3))
        np.testing.assert_allclose(target_image(t, shape, psf, s), whole, rtol=0, atol=1e-13)
    sharp = gaussian_filter(cover, (psf[1] * s, 0.0), mode="constant").reshape(shape[0], s, shape[1], s).mean(axis=(1, 3))
    np.testing.assert_allclose(target_image(t, shape, (0.0, psf[1]), s), sharp, rtol=0, atol=1e-13)   # no blur across


@pytest.mark.parametrize("method,kind,size,width", CASES)
def test_noise_free_targets_are_found(method, kind, size, width):
    rng = np.random.default_rng(1)
    for _ in range(4):
        t, chip = chip_of(kind, size, width, rng, snr=1e7)
        approx = (t.column + rng.uniform(-1.5, 1.5), t.line + rng.uniform(-1.5, 1.5))
        m = measure_chip(chip, approx, kind, size, width, method, saturation=65535)
        assert np.hypot(m.column - t.column, m.line - t.line) < 0.01, (t, m.column, m.line)


@pytest.mark.parametrize("method,kind,size,width", CASES)
def test_noisy_targets_unbiased_with_honest_sigmas(method, kind, size, width):
    rng = np.random.default_rng(2)
    E, S = [], []
    for _ in range(60):
        t, chip = chip_of(kind, size, width, rng, snr=30)
        m = measure_chip(chip, (t.column + 1.0, t.line - 0.8), kind, size, width, method, saturation=65535)
        E.append((m.column - t.column, m.line - t.line))
        S.append(m.cov)
    E, S = np.array(E), np.array(S)
    se = np.sqrt(S[:, [0, 1], [0, 1]].mean(axis=0) / len(E))
    assert np.all(np.abs(E.mean(axis=0)) < 4 * se + 0.005)
    nees = np.mean(np.einsum("ki,kij,kj->k", E, np.linalg.inv(S), E)) / 2
    assert 0.6 < nees < 1.6, nees                              # 60 chips: E[nees] = 1, sd ~0.13
    assert np.all(np.linalg.eigvalsh(S) > 0)


def test_sigma_px_folds_the_line_sampling_in():
    m = Measurement(0.0, 0.0, np.diag([0.03 ** 2, 0.04 ** 2]), "lines", 10, 1.0)
    assert m.sigma_px() == pytest.approx(np.sqrt((0.03 ** 2 + 0.04 ** 2) / 2))
    assert m.sigma_px(1.5) == pytest.approx(np.sqrt((0.03 ** 2 + 0.06 ** 2) / 2))


def _reason(chip, approx, kind="circle", size=14, width=0.0, method=None):
    with pytest.raises(MeasureFailure) as info:
        measure_chip(chip, approx, kind, size, width, method, saturation=65535)
    return info.value.reason, str(info.value)


def test_failures_name_their_reason():
    rng = np.random.default_rng(3)
    side = min_chip_side("circle", 14)
    c = (side - 1) / 2
    noise = 500 + rng.normal(0, 20, (side, side))
    assert _reason(noise, (c, c))[0] == "no target"
    bright = render_chip(ChipTarget("circle", c, c, 14), (side, side), 50, contrast=80000, rng=rng)
    reason, text = _reason(bright, (c, c))
    assert reason == "saturated" and "65535" in text
    ok = render_chip(ChipTarget("circle", c, c, 14), (side, side), 50, rng=rng)
    assert _reason(ok, (2.0, c))[0] == "off the chip"
    tiny = render_chip(ChipTarget("circle", c, c, 3), (side, side), 50, rng=rng)
    assert _reason(tiny, (c, c), method="ellipse")[0] == "fit did not converge"
    s2 = min_chip_side("cross", 28, 3.5)
    disc = render_chip(ChipTarget("circle", (s2 - 1) / 2, (s2 - 1) / 2, 14), (s2, s2), 50, rng=rng)
    assert _reason(disc, ((s2 - 1) / 2,) * 2, "cross", 28, 3.5)[0] == "no target"


def test_methods_must_fit_their_targets():
    assert check_method("circle", None) == "ellipse" and check_method("L", None) == "lines"
    with pytest.raises(ValueError, match="does not measure L targets"):
        check_method("L", "centroid")
    with pytest.raises(ValueError, match="unknown target kind"):
        check_method("star", None)
    assert min_chip_side("L", 28, 3.5) > min_chip_side("cross", 28, 3.5)



def test_target_experiment_rows():
    from pbcal.graphs.experiments.targets import run_case, summary_row
    E, S, failed = run_case("lines", "cross", 28, 50, 12, np.random.default_rng(4))
    row = summary_row("lines", "cross", 28, 50, E, S, failed)
    assert row["n"] + row["failed"] == 12 and row["width_px"] == 3.5
    assert row["bias_px"] == pytest.approx(np.hypot(*E.mean(axis=0)))
    assert row["rms_px"] == pytest.approx(np.sqrt(np.mean(E ** 2)))
    assert row["mean_sigma_px"] == pytest.approx(np.sqrt(np.mean(S[:, [0, 1], [0, 1]])))
    assert row["ratio"] == pytest.approx(row["rms_px"] / row["mean_sigma_px"])
    assert row["meets"] == ("yes" if 0.8 <= row["ratio"] <= 1.25 and row["bias_px"] <= 0.05 else "no")


def _numeric_jacobian(f, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for k in range(len(x)):
        d = np.zeros_like(x)
        d[k] = h
        cols.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * h))
    return np.stack(cols, -1)


def test_propagation_jacobians_match_finite_differences():
    from pbcal.measure.common import Background, weighted_centroid
    from pbcal.measure.ellipse import _edge
    from pbcal.measure.lines import intersection
    p = np.array([0.3, 0.12, -0.4, -0.08])                       # (L3)
    num = _numeric_jacobian(lambda q: intersection(*q)[:2], p)
    np.testing.assert_allclose(intersection(*p)[2], num, rtol=1e-7, atol=1e-9)
    v = np.array([2.0, 30.0, 400.0, 1500.0, 1900.0, 2010.0])      # (E2): sigma = |grad| sigma_n
    grad = _numeric_jacobian(lambda q: [_edge(q, 7, 1, 1.0)[0]], v)[0]
    assert _edge(v, 7, 1, 1.0)[1] == pytest.approx(np.sqrt(grad @ grad), rel=1e-6)
    rng = np.random.default_rng(5)                               # (C2), pixel term
    X, w = rng.uniform(0, 9, (30, 2)), rng.uniform(1, 5, 30)
    bg = Background(np.zeros(3), (0.0, 0.0), np.zeros((3, 3)), 1.0)
    J = _numeric_jacobian(lambda q: weighted_centroid(X, q, bg, np.zeros((30, 3)))[0], w)
    np.testing.assert_allclose(weighted_centroid(X, w, bg, np.zeros((30, 3)))[1], J @ J.T, rtol=1e-6)
    A = np.stack([np.ones(30), X[:, 0], X[:, 1]], -1)            # (C2), plane term: dx/db = -dx/dI A
    Qb = np.diag([0.3, 0.01, 0.02])
    full = weighted_centroid(X, w, Background(np.zeros(3), (0.0, 0.0), Qb, 1.0), A)[1]
    Jb = -J @ A
    np.testing.assert_allclose(full, J @ J.T + Jb @ Qb @ Jb.T, rtol=1e-6)
