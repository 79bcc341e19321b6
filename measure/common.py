"""What every measurement method shares: the result (`Measurement`), the per-chip failure
(`MeasureFailure`), the background plane and noise of a chip, and the weighted centroid of a
set of pixels with its propagated covariance.

Background (`background`): a plane b(c, l) = b0 + b1 (c - c_ref) + b2 (l - l_ref) fitted by
least squares to the pixels outside the target's region; the noise sigma of one pixel is the
residual RMS of that fit (v'v / (n - 3)), the estimate every method propagates.

Weighted centroid of pixels i with background-subtracted values w_i = I_i - b(c_i, l_i):

    x = sum w_i x_i / W,          W = sum w_i                                         (C1)

first-order propagation of independent pixel noise sigma_n and of the plane's covariance
Q_b = sigma_n^2 (A'A)^-1 (A: the plane's design matrix on the background pixels):

    dx/dI_i = (x_i - x) / W,      dx/db = -sum_i (x_i - x) a_i' / W                   (C2)
    Cov(x) = sigma_n^2 sum_i (x_i - x)(x_i - x)' / W^2 + (dx/db) Q_b (dx/db)'
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_CONTRAST_SNR = 5.0          # a target's peak must stand this many noise sigmas above the background


class MeasureFailure(ValueError):
    """A chip whose target could not be measured, or an image pair that could not be matched
    (measure.matching); `reason` is one of REASONS."""

    REASONS = ("no target", "saturated", "off the chip", "fit did not converge", "no texture", "too few matches")

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in self.REASONS, reason
        self.reason, self.detail = reason, detail
        super().__init__(f"{reason}: {detail}")


@dataclass
class Measurement:
    """Position of a target in chip pixels and its covariance [px^2] in (column, line)."""

    column: float
    line: float
    cov: np.ndarray            # (2, 2)
    method: str
    n_used: int                # pixels (centroid), edge points (ellipse) or bar centres (lines) used
    sigma0: float              # a-posteriori factor of the fit (sqrt of its variance factor); 1 for the centroid

    @property
    def sigma_column(self) -> float:
        return float(np.sqrt(self.cov[0, 0]))

    @property
    def sigma_line(self) -> float:
        return float(np.sqrt(self.cov[1, 1]))

    def sigma_px(self, line_gsd_ratio: float = 1.0) -> float:
        """One isotropic sigma for a job's observation: the RMS of the column sigma and the
        line sigma expressed in focal-plane pixels (a line covers `line_gsd_ratio` times the
        ground of a column), sqrt((s_C^2 + (k s_L)^2) / 2)."""
        return float(np.sqrt((self.cov[0, 0] + line_gsd_ratio ** 2 * self.cov[1, 1]) / 2.0))


@dataclass
class Background:
    coef: np.ndarray           # b0, b1, b2 of the plane
    ref: tuple[float, float]   # (c_ref, l_ref)
    cov: np.ndarray            # (3, 3) covariance of coef [DN^2]
    sigma: float               # noise sigma of one pixel [DN]

    def at(self, C: np.ndarray, L: np.ndarray) -> np.ndarray:
        """The background plane's value at (C, L)."""
        return self.coef[0] + self.coef[1] * (C - self.ref[0]) + self.coef[2] * (L - self.ref[1])

    def design(self, C: np.ndarray, L: np.ndarray) -> np.ndarray:
        """Design matrix (..., 3) of the background plane at (C, L)."""
        return np.stack([np.ones_like(C, dtype=float), C - self.ref[0], L - self.ref[1]], -1)


def grid(chip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C, L) of every pixel of `chip` (pixel centres)."""
    L, C = np.indices(chip.shape, dtype=float)
    return C, L


def background(chip: np.ndarray, outside: np.ndarray, ref: tuple[float, float]) -> Background:
    """Background plane fitted to the pixels where `outside` is true (module docstring)."""
    C, L = grid(chip)
    c, l, v = C[outside], L[outside], chip[outside].astype(float)
    if v.size < 12:
        raise MeasureFailure("off the chip", f"only {v.size} background pixels around the target; "
                             "the chip must show background on all sides")
    A = np.stack([np.ones_like(c), c - ref[0], l - ref[1]], -1)
    coef, *_ = np.linalg.lstsq(A, v, rcond=None)
    r = v - A @ coef
    s2 = float(r @ r) / (v.size - 3)
    sigma = np.sqrt(s2)
    if not sigma > 0:
        sigma = 1e-6 * max(1.0, float(np.max(np.abs(v))))       # noise-free chip (simulator): a floor
    return Background(coef, ref, sigma ** 2 * np.linalg.inv(A.T @ A), float(sigma))


def check_saturation(chip: np.ndarray, region: np.ndarray, saturation: float | None) -> None:
    """MeasureFailure when a pixel of the target region reaches the saturation level."""
    if saturation is None:
        return
    n = int(np.count_nonzero(chip[region] >= saturation))
    if n:
        raise MeasureFailure("saturated", f"{n} pixel(s) of the target at or above the saturation level "
                             f"{saturation:g}")


def check_contrast(peak: float, bg: Background) -> None:
    """MeasureFailure unless the target's `peak` stands MIN_CONTRAST_SNR noise sigmas above the background."""
    if not peak > MIN_CONTRAST_SNR * bg.sigma:
        raise MeasureFailure("no target", f"the brightest part of the target region stands {peak / bg.sigma:.1f} "
                             f"noise sigmas above the background (needs {MIN_CONTRAST_SNR:g})")


def weighted_centroid(X: np.ndarray, w: np.ndarray, bg: Background,
                      A: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centroid (C1) of points X (n, d) with background-subtracted weights w and its covariance
    (C2); A is the background design matrix at the points. None when the weights do not sum
    to a positive flux."""
    W = float(np.sum(w))
    if not W > 0:
        return None
    x = w @ X / W
    d = X - x
    cov = bg.sigma ** 2 * (d.T @ d) / W ** 2
    J = -(d.T @ A) / W                              # dx/db
    return x, cov + J @ bg.cov @ J.T


def inside_chip(chip: np.ndarray, c: float, l: float, margin: float) -> None:
    """MeasureFailure unless (c, l) lies at least `margin` pixels inside the chip."""
    h, w = chip.shape
    if not (margin - 0.5 <= c <= w - 0.5 - margin and margin - 0.5 <= l <= h - 0.5 - margin):
        raise MeasureFailure("off the chip", f"target at column {c:.7g}, line {l:.7g} is not at least {margin:.1f} px "
                             f"inside the {w} x {h} chip")
