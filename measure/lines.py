"""Intersection of fitted lines for cross and L targets (the calibration paper's Figure 12b).

A cross or an L is two bars. The target point is the intersection of their centrelines
(the centre of a cross; for an L, the centre of the square where its arms meet). A bar's
blurred image is point-symmetric about every point of its centreline whatever the PSF and
the line and column sampling, so the intensity-weighted centre of any straight cut across
the bar lies on the centreline. Cuts run along pixel columns for the bar closer to the
column axis ("horizontal") and along pixel lines for the other, through pixel centres, one
cut per pixel column (line): each uses its own pixels, no interpolation. A cut's centre is
Eq. (C1) of measure.common in one dimension and its sigma the pixel-noise term of (C2) (the
background plane's term vanishes to first order for a window centred on the bar).

Each centreline is a weighted least-squares line through its cut centres, relative to the
current target point (c0, l0):

    horizontal:  l - l0 = a_H + b_H (c - c0)          vertical:  c - c0 = a_V + b_V (l - l0)   (L1)

with covariance s0^2 (A' P A)^-1, s0^2 = v'Pv / (n - 2) (P: the inverse cut variances).
Their intersection, x = c - c0, y = l - l0,

    x = (a_V + b_V a_H) / D,   y = a_H + b_H x,   D = 1 - b_H b_V                             (L2)

has the covariance J diag(Cov_H, Cov_V) J' with the Jacobian of (L2) in (a_H, b_H, a_V, b_V):

    dx = (b_V, x b_V, 1, y) / D,      dy = (1, x, 0, 0) + b_H dx                             (L3)

(the two bars' cuts share no pixels, so their fits are independent). Cuts near the other
bar (within its half width plus 1.5 px), within 1 px of the arm's nominal end and cuts
through the blurred end itself (less than FULL_FLUX of the arm's median flux: the arm's
extent along the lines is its ground length over the line sampling) are left out; a half
arm (left, right, up, down of the target point) is used when its cuts stand out of the noise
(median flux / flux sigma above 5), so a cross uses four half arms and an L two. Arms within
about 20 deg of the image axes are found; three passes refine the lines and the point.
"""

from __future__ import annotations

import numpy as np

from .common import Background, Measurement, MeasureFailure, MIN_CONTRAST_SNR, background, check_saturation, grid, inside_chip

PASSES = 3
MAX_SLOPE = np.tan(np.radians(20.0))
MIN_CUTS = 4
FULL_FLUX = 0.85           # a cut with less than this share of its arm's median flux is an end cut


def reach(target: str, size_px: float) -> float:
    """How far [px] a target's arms reach from its point: half the span of a cross, the
    length of an L's arm (size_px is the L's outer extent)."""
    return float(size_px) / 2 if target == "cross" else float(size_px)


def _cuts(sub: np.ndarray, bg: Background, along: int, centre: tuple[float, float], slope: float,
          other_slope: float, r: float, width: float) -> list[np.ndarray]:
    """Cut centres of one bar: along = 1, the horizontal bar (cuts along columns, measuring
    l); along = 0, the vertical bar. Returns per half arm an array (k, 4): position on the arm
    axis, measured centre offset, its variance, flux / flux sigma."""
    c0, l0 = centre
    u0, w0 = (c0, l0) if along == 1 else (l0, c0)          # u: along the bar, w: across it
    hw = int(np.ceil(width / 2 + 3))
    excl = width / 2 + 1.5 + abs(other_slope) * hw
    end = 1.0 + 2 * abs(slope) * width
    n_u, n_w = (sub.shape[1], sub.shape[0]) if along == 1 else (sub.shape[0], sub.shape[1])
    halves: tuple[list[tuple[float, float, float, float]], list[tuple[float, float, float, float]]] = ([], [])
    for u in range(int(np.ceil(u0 - r + end)), int(np.floor(u0 + r - end)) + 1):
        x = u - u0
        w_pred = w0 + slope * x
        if abs(x - other_slope * (w_pred - w0)) <= excl or not 0 <= u < n_u:
            continue
        k = int(round(w_pred))
        lo, hi = k - hw, k + hw
        if lo < 0 or hi >= n_w:
            continue
        v = sub[lo:hi + 1, u] if along == 1 else sub[u, lo:hi + 1]
        W = float(np.sum(v))
        s_W = bg.sigma * np.sqrt(v.size)
        if not W > 3 * s_W:
            halves[int(x > 0)].append((x, np.nan, np.nan, W / s_W))
            continue
        pos = np.arange(lo, hi + 1, dtype=float)
        m = float(v @ pos / W)
        var = bg.sigma ** 2 * float(np.sum((pos - m) ** 2)) / W ** 2
        halves[int(x > 0)].append((x, m - w0, var, W / s_W))
    return [np.array(h).reshape(-1, 4) for h in halves]


def _fit_line(cuts: list[np.ndarray]) -> tuple[float, float, np.ndarray, float, int] | None:
    """(a, b, cov 2x2, s0^2, n) of (L1) through the usable cuts of the present half arms:
    finite cuts carrying at least FULL_FLUX of their half arm's median flux (a cut through
    the blurred end of an arm is left out; so are cuts beyond it)."""
    use = [h[np.isfinite(h[:, 1]) & (h[:, 3] >= FULL_FLUX * np.median(h[:, 3]))]
           for h in cuts if len(h) and np.median(h[:, 3]) > MIN_CONTRAST_SNR]
    if not use:
        return None
    pts = np.concatenate(use)
    if len(pts) < MIN_CUTS:
        return None
    A = np.stack([np.ones(len(pts)), pts[:, 0]], -1)
    P = 1.0 / pts[:, 2]
    N = A.T @ (A * P[:, None])
    Ni = np.linalg.inv(N)
    x = Ni @ (A.T @ (P * pts[:, 1]))
    v = pts[:, 1] - A @ x
    s0_sq = float(v @ (P * v)) / (len(pts) - 2)
    return x[0], x[1], s0_sq * Ni, s0_sq, len(pts)


def intersection(aH: float, bH: float, aV: float, bV: float) -> tuple[float, float, np.ndarray]:
    """(x, y) of (L2) and its Jacobian (L3) in (a_H, b_H, a_V, b_V), 2 x 4."""
    D = 1.0 - bH * bV
    x = (aV + bV * aH) / D
    y = aH + bH * x
    dx = np.array([bV, x * bV, 1.0, y]) / D
    dy = np.array([1.0, x, 0.0, 0.0]) + bH * dx
    return x, y, np.stack([dx, dy])


def measure(chip: np.ndarray, approx: tuple[float, float], size_px: float, width_px: float | None = None,
            saturation: float | None = None, target: str = "cross", **_unused: object) -> Measurement:
    """Measurement of the cross or L target near `approx` (chip column, line)."""
    if not width_px or not width_px > 0:
        raise ValueError("the lines method needs the bar width of the target (width_px)")
    r = reach(target, size_px)
    C, L = grid(chip)
    c0, l0 = map(float, approx)
    bH = bV = 0.0
    for _ in range(PASSES):
        inside_chip(chip, c0, l0, 0.0)
        band = width_px / 2 + 3 + MAX_SLOPE * r
        dH = np.abs(L - l0 - bH * (C - c0))
        dV = np.abs(C - c0 - bV * (L - l0))
        near = (np.abs(C - c0) <= r + band) & (np.abs(L - l0) <= r + band)
        bars = near & ((dH <= band) | (dV <= band))
        bg = background(chip, near & ~bars, (c0, l0))
        check_saturation(chip, bars, saturation)
        sub = chip - bg.at(C, L)
        H = _fit_line(_cuts(sub, bg, 1, (c0, l0), bH, bV, r, width_px))
        V = _fit_line(_cuts(sub, bg, 0, (c0, l0), bV, bH, r, width_px))
        if H is None or V is None:
            which = " and ".join(n for n, f in (("horizontal", H), ("vertical", V)) if f is None)
            raise MeasureFailure("no target", f"no {which} bar with at least {MIN_CUTS} cuts above the noise "
                                 f"near column {c0:.1f}, line {l0:.1f}")
        aH, bH, covH, s0H, nH = H
        aV, bV, covV, s0V, nV = V
        if abs(bH) > 2 * MAX_SLOPE or abs(bV) > 2 * MAX_SLOPE:
            raise MeasureFailure("fit did not converge", f"bar slopes {bH:.2f}, {bV:.2f}: arms more than "
                                 f"~20 deg from the image axes")
        x, y, J = intersection(aH, bH, aV, bV)
        cov = J @ np.block([[covH, np.zeros((2, 2))], [np.zeros((2, 2)), covV]]) @ J.T
        c0, l0 = c0 + x, l0 + y
        if np.hypot(x, y) > r:
            raise MeasureFailure("fit did not converge", "the line intersection left the target")
    s0 = np.sqrt((s0H * (nH - 2) + s0V * (nV - 2)) / (nH + nV - 4))
    return Measurement(float(c0), float(l0), cov, "lines", nH + nV, float(s0))
