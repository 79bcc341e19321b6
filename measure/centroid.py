"""Weighted centroid of a point-symmetric target (circle, cross): Eqs. (C1), (C2) of
measure.common over a square window around the target, the window recentred on the estimate
until the estimate lies within RECENTRE_PX of its centre (a hysteresis: an estimate near a
half-integer does not make the window flip between two positions). Unbiased for any point-symmetric target whose blurred image lies
inside the window, whatever the PSF, the line and column sampling or the sub-pixel phase;
its noise grows with the window, so it is the robust but least precise of the methods.
"""

from __future__ import annotations

import numpy as np

from .common import Measurement, MeasureFailure, background, check_contrast, check_saturation, grid, \
    inside_chip, weighted_centroid

MAX_MOVES = 6
RECENTRE_PX = 0.75         # the window moves when the estimate is farther than this from its centre


def half_window(size_px: float) -> int:
    """Half side [px] of the centroid window of a target `size_px` across: the target with a
    line sampling up to 1.5 times the column sampling, plus the PSF and a pixel."""
    return int(np.ceil(0.75 * size_px + 3))


def measure(chip: np.ndarray, approx: tuple[float, float], size_px: float, saturation: float | None = None,
            **_unused: object) -> Measurement:
    """Measurement of the target near `approx` (chip column, line)."""
    h = half_window(size_px)
    C, L = grid(chip)
    c, l = map(float, approx)
    i0, j0 = int(round(l)), int(round(c))
    for _ in range(MAX_MOVES):
        inside_chip(chip, j0, i0, h)
        win = (np.abs(L - i0) <= h) & (np.abs(C - j0) <= h)
        bg = background(chip, ~win, (j0, i0))
        check_saturation(chip, win, saturation)
        w = chip[win] - bg.at(C[win], L[win])
        check_contrast(float(np.max(w)), bg)
        X = np.stack([C[win], L[win]], -1)
        res = weighted_centroid(X, w, bg, bg.design(C[win], L[win]))
        if res is None:
            raise MeasureFailure("no target", "the background-subtracted window holds no positive flux")
        (c, l), cov = res
        if max(abs(c - j0), abs(l - i0)) <= RECENTRE_PX:
            return Measurement(float(c), float(l), cov, "centroid", int(w.size), 1.0)
        i0, j0 = int(round(l)), int(round(c))
    raise MeasureFailure("fit did not converge", f"the centroid window kept moving ({MAX_MOVES} moves)")
