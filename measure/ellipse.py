"""Ellipse fit to sub-pixel edge points of a circular target (the calibration paper's
Figure 12a). A ground circle is an ellipse in a pushbroom image whose line sampling differs
from its column sampling, so the model is a general conic about the centre (c0, l0):

    F(c, l) = d' Q d - 1 = 0,    d = (c - c0, l - l0),    Q = [[A, B], [B, C]] > 0       (E1)

Edge points: along each pixel column where the edge runs closer to the column axis than to
the line axis, the profile of pixel values v_a .. v_b across the edge (up to SEARCH_PX from
the predicted edge, not beyond the chord's middle) gives a measured line l* at that column;
elsewhere a pixel line gives a measured column c*. The edge is the centroid of the
profile's differences g_k = v_(k+1) - v_k (placed at k + 1/2):

    l* = sum g_k (k + 1/2) / (v_b - v_a)                                                    (E2)

For a blurred step sampled by pixels that integrate over their footprint this is the step's
position whatever its sub-pixel phase (the pixel's box response vanishes at the sampling
frequency), where the 50 % crossing of a linear or cubic interpolation has errors of a few
thousandths of a pixel that are the same along a flat part of the edge, which no residual
sees. Points of adjacent columns use different pixels; the sigma of l* is the first-order
propagation of the pixel noise sigma_n of the background fit (l* is a ratio of two linear
forms in the v_j). No level or plateau is needed.

Fit: the residual of a point measured along the lines is the line distance to the conic to
first order, F / (dF/dl) (along the columns: F / (dF/dc)), divided by its sigma; the five
parameters (c0, l0, A, B, C) minimise the sum of squares (scipy.optimize.least_squares,
Levenberg-Marquardt). Covariance of the centre: the (c0, l0) block of

    s0^2 (J'J)^-1,        s0^2 = r'r / (n - 5)                                            (E3)

i.e. the propagated noise scaled by the a-posteriori variance factor of the fit, which
absorbs what (E2) leaves out (profiles cut short at the middle of a short chord, the curvature
of the edge across a profile, a non-Gaussian PSF).
Because line and column sampling (and the PSF) differ, points measured along the lines and
along the columns get a variance factor each, estimated from their share of the
redundancy (variance components; r_i = 1 - h_ii, h_ii the diagonal of J (J'J)^-1 J'):

    s_g^2 = sum_{i in g} v_i^2 / sum_{i in g} r_i                                          (E4)

and the fit is repeated with the sigmas scaled by s_g (twice), so that the covariance is
(J'J)^-1 of the rescaled fit; points then farther than REJECT_SIGMA from the fit (a profile
spoilt by noise) are left out. Edge points are found again around each fitted ellipse (three
passes); the variance components and the rejection are done on the last.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import least_squares

from . import centroid
from .common import Background, Measurement, MeasureFailure, background, grid

PASSES = 3
SEARCH_PX = 3              # an edge's profile reaches this far from the predicted ellipse
MIN_POINTS = 10
MIN_GROUP_REDUNDANCY = 3   # a group with less redundancy takes the pooled variance factor
REJECT_SIGMA = 4.0         # edge points farther than this (standardised) from the fit are left out


def _initial(chip: np.ndarray, m: Measurement, size_px: float) -> tuple[np.ndarray, Background]:
    """Centre from the centroid, Q from the window's second moments (uniform ellipse:
    d' M^-1 d = 4 on its boundary)."""
    h = centroid.half_window(size_px)
    C, L = grid(chip)
    win = (np.abs(L - round(m.line)) <= h) & (np.abs(C - round(m.column)) <= h)
    bg = background(chip, ~win, (round(m.column), round(m.line)))
    w = np.clip(chip[win] - bg.at(C[win], L[win]), 0.0, None)
    d = np.stack([C[win] - m.column, L[win] - m.line], -1)
    M = (w[:, None] * d).T @ d / np.sum(w)
    Q = np.linalg.inv(M) / 4.0
    return np.array([m.column, m.line, Q[0, 0], Q[0, 1], Q[1, 1]]), bg


def _roots(p: np.ndarray, along: int, at: float) -> list[float]:
    """Both solutions of (E1) on the pixel line `at` (along = 1: a column c = at, solving for
    l; along = 0: a line l = at, solving for c)."""
    c0, l0, A, B, C = p
    if along == 1:
        a, b, k, u0 = C, B * (at - c0), A * (at - c0) ** 2 - 1.0, l0
    else:
        a, b, k, u0 = A, B * (at - l0), C * (at - l0) ** 2 - 1.0, c0
    disc = b * b - a * k
    if disc <= 0:
        return []
    s = np.sqrt(disc)
    return [u0 + (-b - s) / a, u0 + (-b + s) / a]


def _edge(v: np.ndarray, lo: float, inward: int, sigma: float) -> tuple[float, float] | None:
    """Gradient centroid (E2) of the profile v sampled at lo, lo + 1, ...: (edge, sigma) or
    None when the profile does not rise by 3 of its noise sigmas towards `inward`."""
    k = lo + np.arange(len(v), dtype=float)
    D = inward * (v[-1] - v[0])
    if not D > 3 * sigma * np.sqrt(2):
        return None
    e = inward * float(np.diff(v) @ (k[:-1] + 0.5)) / D
    dN = -np.ones(len(v))                                  # d(sum g_k (k + 1/2)) / dv_j, interior samples
    dN[0], dN[-1] = -(k[0] + 0.5), k[-1] - 0.5
    dD = np.zeros(len(v))
    dD[0], dD[-1] = -1.0, 1.0
    grad = (dN - e * dD) / D
    if not k[0] <= e <= k[-1]:
        return None
    return e, sigma * float(np.sqrt(grad @ grad))


def _edge_points(chip: np.ndarray, sub: np.ndarray, p: np.ndarray, sigma: float) -> np.ndarray:
    """Edge points (E2) around the ellipse p: rows (c, l, along (1: l measured), sigma)."""
    c0, l0, A, B, C = p
    Q = np.array([[A, B], [B, C]])
    ext = np.sqrt(np.diag(np.linalg.inv(Q)))               # half extents in c and l
    out = []
    for along, centre, e in ((1, c0, ext[0]), (0, l0, ext[1])):
        n = chip.shape[1 - along]                          # pixels along the cut direction
        first, last = max(int(np.ceil(centre - e)), 0), min(int(np.floor(centre + e)), chip.shape[along] - 1)
        for at in range(first, last + 1):
            roots = _roots(p, along, at)
            if not roots:
                continue
            middle = (roots[0] + roots[1]) / 2
            for inward, u_e in zip((1, -1), roots):
                d = np.array([at - c0, u_e - l0]) if along == 1 else np.array([u_e - c0, at - l0])
                g = Q @ d
                if (abs(g[1]) >= abs(g[0])) != (along == 1):
                    continue
                if inward == 1:
                    lo, hi = int(np.floor(u_e - SEARCH_PX)), min(int(np.ceil(u_e + SEARCH_PX)), int(np.floor(middle)))
                else:
                    lo, hi = max(int(np.floor(u_e - SEARCH_PX)), int(np.ceil(middle))), int(np.ceil(u_e + SEARCH_PX))
                if lo < 0 or hi >= n or hi - lo < 3:
                    continue
                v = sub[lo:hi + 1, at] if along == 1 else sub[at, lo:hi + 1]
                edge = _edge(v, lo, inward, sigma)
                if edge is not None:
                    out.append((at, edge[0], 1, edge[1]) if along == 1 else (edge[0], at, 0, edge[1]))
    return np.array(out).reshape(-1, 4)


def _residuals(p: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distances (n,) of the edge points from the conic p, along their measuring direction, in sigmas."""
    c0, l0, A, B, C = p
    dc, dl = pts[:, 0] - c0, pts[:, 1] - l0
    F = A * dc ** 2 + 2 * B * dc * dl + C * dl ** 2 - 1.0
    grad = np.where(pts[:, 2] == 1, 2 * (B * dc + C * dl), 2 * (A * dc + B * dl))
    return F / grad / pts[:, 3]


def _lsq(p: np.ndarray, pts: np.ndarray) -> Any:
    """scipy's Levenberg-Marquardt fit of the conic to the edge points (its OptimizeResult)."""
    fit = least_squares(_residuals, p, args=(pts,), method="lm", x_scale="jac")
    if not fit.success or not np.all(np.isfinite(fit.x)):
        raise MeasureFailure("fit did not converge", f"ellipse fit: {fit.message}")
    return fit


def _fit(p: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Fit (E3) with a variance factor per group of points (E4) and REJECT_SIGMA rejection:
    (parameters, covariance, sigma0 of the unit-weight fit, points kept)."""
    fit = _lsq(p, pts)
    s0 = float(np.sqrt(fit.fun @ fit.fun / (len(pts) - 5)))
    pts = pts.copy()
    for _ in range(2):
        J, r = fit.jac, fit.fun
        red = 1.0 - np.einsum("ij,jk,ik->i", J, np.linalg.inv(J.T @ J), J)       # redundancy numbers
        pooled = float(r @ r) / float(np.sum(red))
        for g in (0, 1):
            m = pts[:, 2] == g
            f = float(r[m] @ r[m]) / float(np.sum(red[m])) if np.sum(red[m]) >= MIN_GROUP_REDUNDANCY else pooled
            pts[m, 3] *= np.sqrt(f)
        fit = _lsq(fit.x, pts)
        keep = np.abs(fit.fun) < REJECT_SIGMA
        if not keep.all() and keep.sum() >= MIN_POINTS:
            pts = pts[keep]
            fit = _lsq(fit.x, pts)
    return fit.x, np.linalg.inv(fit.jac.T @ fit.jac), s0, len(pts)


def measure(chip: np.ndarray, approx: tuple[float, float], size_px: float, saturation: float | None = None,
            **_unused: object) -> Measurement:
    """Measurement of the circular target near `approx` (chip column, line)."""
    m0 = centroid.measure(chip, approx, size_px, saturation)
    p, bg = _initial(chip, m0, size_px)
    C, L = grid(chip)
    sub = chip - bg.at(C, L)
    for k in range(PASSES):
        Q = np.array([[p[2], p[3]], [p[3], p[4]]])
        if not (p[2] > 0 and np.linalg.det(Q) > 0):
            raise MeasureFailure("fit did not converge", "the fitted conic is not an ellipse")
        pts = _edge_points(chip, sub, p, bg.sigma)
        if len(pts) < MIN_POINTS:
            raise MeasureFailure("fit did not converge", f"only {len(pts)} edge points found (needs {MIN_POINTS})")
        if k < PASSES - 1:
            p = _lsq(p, pts).x
        else:
            p, cov, s0, n = _fit(p, pts)
    if np.hypot(p[0] - m0.column, p[1] - m0.line) > size_px / 2:
        raise MeasureFailure("fit did not converge", "the ellipse centre left the target")
    return Measurement(float(p[0]), float(p[1]), cov[:2, :2], "ellipse", n, s0)
