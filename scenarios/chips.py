"""Simulated image chips of signalised targets (for tests and the target experiments).

A target is defined on the ground, in units of one column's ground sampling distance, about
its reference point (the point a measurement must return): a circle of diameter `size_px`
(reference: its centre); a cross of two bars `width_px` wide and `size_px` long (its centre);
an L of two bars `width_px` wide whose outer extent is `size_px` (the intersection of the
bars' centrelines). Ground (u, v) [column GSD], turned by `tilt_deg`, maps to the chip as

    c = c_ref + u,          l = l_ref + v / k,          k = line GSD / column GSD          (S1)

(a pushbroom line covers k times the ground of a column along track), so a circle is an
ellipse of semi-axes size/2 and size/(2k) in the chip.

Rendering: the target's coverage of the cells of a grid `supersample` times finer than the
pixels (from the signed distance to its outline, a linear ramp over one cell: the edges are
anti-aliased, so the rendered target's centre is its nominal centre to ~1e-4 px), convolved with a Gaussian PSF of sigmas (sigma_C, sigma_L) [px] (optics and, along the
lines, the motion during one line's integration), then averaged over each pixel's square
footprint (pixel integration). Chip = background + gradient + contrast * that + Gaussian
noise of sigma contrast / SNR (the SNR of the target's peak signal above the background),
rounded and clipped to the range of `dtype` (an integer dtype saturates at its maximum).
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

TARGET_KINDS = ("circle", "cross", "L")
# The simulated imaging of the target experiments and of the calibration field's chips: PSF
# sigmas across and along track [px] (optics; along track also the motion during one line's
# integration) and a line covering 10 % more ground than a column.
PSF_PX = (0.5, 0.65)
LINE_GSD_RATIO = 1.1


@dataclass
class ChipTarget:
    kind: str                  # circle, cross or L
    column: float              # reference point in chip pixels (pbcal convention)
    line: float
    size_px: float
    width_px: float = 0.0      # bar width (cross, L)
    tilt_deg: float = 0.0
    line_gsd_ratio: float = 1.0


def _distance(t, C, L):
    """Signed distance [column GSD] of the points (C, L) from the target's outline (< 0 inside)."""
    u = C - t.column
    v = (L - t.line) * t.line_gsd_ratio
    a = np.radians(t.tilt_deg)
    u, v = np.cos(a) * u + np.sin(a) * v, -np.sin(a) * u + np.cos(a) * v
    s, w = t.size_px, t.width_px / 2
    if t.kind == "circle":
        return np.hypot(u, v) - s / 2
    if t.kind == "cross":
        return np.minimum(_box(u, v, s / 2, w), _box(u, v, w, s / 2))
    if t.kind == "L":
        m = (s - 2 * w) / 2                              # arms from -w to s - w about the reference point
        return np.minimum(_box(u - m, v, s / 2, w), _box(u, v - m, w, s / 2))
    raise ValueError(f"unknown target kind {t.kind!r}; kinds: {', '.join(TARGET_KINDS)}")


def _box(u, v, hu, hv):
    """Signed distance from the rectangle |u| <= hu, |v| <= hv."""
    du, dv = np.abs(u) - hu, np.abs(v) - hv
    return np.hypot(np.maximum(du, 0), np.maximum(dv, 0)) + np.minimum(np.maximum(du, dv), 0)


@lru_cache(maxsize=32)
def _pixel_psf(n, s, sigma):
    """(n, n s): a Gaussian PSF of `sigma` fine cells (weights exp(-x^2 / 2 sigma^2) on
    |x| <= round(4 sigma), normalised; zero beyond the chip) applied along one axis of a
    grid `s` times finer than the n pixels, then averaged over each pixel's s cells."""
    radius = int(4.0 * sigma + 0.5)
    x = np.arange(-radius, radius + 1)
    w = np.exp(-0.5 * (x / sigma) ** 2) if sigma > 0 else np.ones(1)     # sigma 0: no blur on that axis
    offset = np.arange(n * s)[None, :] - np.arange(n * s)[:, None]
    psf = np.where(np.abs(offset) <= radius, w[np.clip(offset + radius, 0, 2 * radius)], 0.0) / w.sum()
    op = psf.reshape(n, s, n * s).mean(axis=1)
    op.setflags(write=False)                                         # shared by the cache
    return op


def target_image(t, shape, psf_px=PSF_PX, supersample=8):
    """The noise-free target signal in [0, 1] on a chip of `shape` (lines, columns).

    Only the pixels the outline passes near are subdivided: the signed distance is
    1-Lipschitz on the ground and a cell centre lies within sqrt(2)/2 px of its pixel's
    centre, i.e. within max(1, k) sqrt(2)/2 column GSD (S1), so a pixel whose centre is
    farther than that plus half a cell from the outline is wholly inside (coverage 1) or
    outside (0). The PSF and the pixel average are separable, one operator per axis
    (`_pixel_psf`): signal = A_L cover A_C'."""
    s = int(supersample)
    rows, cols = shape
    L, C = np.indices(shape, dtype=float)
    d = _distance(t, C, L)
    reach = max(1.0, t.line_gsd_ratio) * np.sqrt(0.5) + 0.5 / s + 1e-9
    cover = np.repeat(np.repeat((d < 0).astype(float), s, axis=0), s, axis=1).reshape(rows, s, cols, s)
    li, ci = np.nonzero(np.abs(d) <= reach)
    sub = (np.arange(s) + 0.5) / s - 0.5
    cells = _distance(t, ci[:, None, None] + sub[None, None, :], li[:, None, None] + sub[None, :, None])
    cover[li, :, ci, :] = np.clip(0.5 - cells * s, 0.0, 1.0)          # area coverage of each fine cell
    along, across = _pixel_psf(rows, s, psf_px[1] * s), _pixel_psf(cols, s, psf_px[0] * s)
    return along @ cover.reshape(rows * s, cols * s) @ across.T


def render_chip(t, shape, snr, psf_px=PSF_PX, contrast=2000.0, background=500.0, gradient=(0.0, 0.0),
                rng=None, dtype=np.uint16, supersample=8):
    """A noisy chip (module docstring); `gradient` is the background slope per column, per line."""
    rng = np.random.default_rng() if rng is None else rng
    L, C = np.indices(shape, dtype=float)
    img = (background + gradient[0] * (C - shape[1] / 2) + gradient[1] * (L - shape[0] / 2)
           + contrast * target_image(t, shape, psf_px, supersample) + rng.normal(0.0, contrast / snr, shape))
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return np.clip(np.rint(img), info.min, info.max).astype(dtype)
    return img.astype(dtype)


def random_target(kind, size_px, shape, rng, width_px=0.0, line_gsd_ratio=1.0, max_tilt_deg=10.0):
    """A target of `kind` at a random sub-pixel position near the chip centre (an L is
    placed so that its arms lie inside the chip) with a random tilt."""
    centre = np.array([(shape[1] - 1) / 2, (shape[0] - 1) / 2]) + rng.uniform(-0.5, 0.5, 2)
    if kind == "L":
        centre -= np.array([1.0, 1.0 / line_gsd_ratio]) * (size_px - width_px) / 2
    tilt = rng.uniform(-max_tilt_deg, max_tilt_deg) if kind != "circle" else 0.0
    return ChipTarget(kind, float(centre[0]), float(centre[1]), size_px, width_px, tilt, line_gsd_ratio)
