"""The jitter plot: estimated against injected attitude correction over time, with the
95 % band of the estimate (matplotlib, Agg; a base64 PNG like graphs.output.plots).

The estimate at tau is delta(tau) = sum_s B_s(u) c_{i+s} (factors.jitter), linear in the
knots, so its variance per axis follows from the knots' unscaled covariance (spline_curve);
the band is +- 1.96 sigma. The curves are shown without their bias and drift over the
span: those trade against the platform's own attitude bias and rate (a vendor product's
corrections), so their split is fixed by the priors, not by the parallax.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from pbcal.factors.jitter import ANGLES, JITTER, AttitudeSpline, JitterSeries

from ..adjustment.result import AdjustmentResult
from ..adjustment.jitter_graph import knot_index
from .figures import plt, png_base64


def _trend_basis(tau: npt.ArrayLike, degree: int) -> np.ndarray:
    t = np.asarray(tau, dtype=float)
    return np.stack([(t - t.mean()) ** k for k in range(degree + 1)], 1)


def detrended(tau: npt.ArrayLike, y: npt.ArrayLike, degree: int = 1) -> np.ndarray:
    """y (n, ...) less its least-squares polynomial in tau of `degree` along axis 0 (1: bias
    and drift), M y with M = I - A (A'A)^-1 A', A = [1, tau - mean, ...], without forming M."""
    A = _trend_basis(tau, degree)
    y = np.asarray(y, dtype=float)
    flat = y.reshape(y.shape[0], -1)
    return (flat - A @ np.linalg.solve(A.T @ A, A.T @ flat)).reshape(y.shape)


def knot_covariances(result: AdjustmentResult, image: str, series: JitterSeries) -> dict[int, np.ndarray]:
    """{axis index: (n_knots, n_knots) unscaled covariance of that axis's knots} of the
    estimated axes of `image`'s jitter, from an AdjustmentResult."""
    idx = knot_index(result.parameter_ids, image, series.spline.n_knots)
    return {int(a): result.covariance[np.ix_(idx[:, a], idx[:, a])] for a in series.index}


def spline_curve(spline: AttitudeSpline, knots: np.ndarray, covariances: Mapping[int, np.ndarray], tau: np.ndarray,
                 detrend: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Correction (n, 3) [rad] and its sigma (n, 3) [rad, NaN for axes without a covariance]
    at tau of a spline with `knots` (n_knots, 3) [rad] and per-axis knot `covariances`
    (knot_covariances). With `detrend` both are of the correction less its least-squares
    bias and drift over tau (detrended, M): the part the platform's own attitude (bias,
    rate) cannot take, whose variance is diag(M B P B' M') per axis, B the spline's
    (n, n_knots) weights (4 per row) and P the knots' unscaled covariance of that axis;
    with C = (A'A)^-1 A' B (2, n_knots) it is, row by row,
        diag(B P B') - 2 diag(B P C' A') + diag(A C P C' A'),
    so that neither M nor B is formed (work ~ 16 n, memory ~ n + n_knots^2)."""
    est = spline.angles({JITTER: knots}, tau)[0]
    first, w, _ = spline.support(tau)
    idx = first[:, None] + np.arange(4)                       # (n, 4) support knots
    if detrend:
        A = _trend_basis(tau, 1)
        AtB = np.zeros((spline.n_knots, 2))
        for s in range(4):
            np.add.at(AtB, idx[:, s], A * w[:, s:s + 1])
        C = np.linalg.solve(A.T @ A, AtB.T)                   # (2, n_knots)
        est = detrended(tau, est)
    sigma = np.full(est.shape, np.nan)
    for a, P in covariances.items():
        var = np.einsum("ns,nt,nst->n", w, w, P[idx[:, :, None], idx[:, None, :]])
        if detrend:
            cross = np.einsum("ns,nsj->nj", w, (P @ C.T)[idx])
            var = var - 2.0 * np.sum(cross * A, 1) + np.einsum("nj,jk,nk->n", A, C @ P @ C.T, A)
        sigma[:, a] = np.sqrt(np.maximum(var, 0.0))
    return est, sigma


def jitter_curve(result: AdjustmentResult, image: str, series: JitterSeries, tau: np.ndarray,
                 detrend: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """spline_curve of `image`'s jitter from an AdjustmentResult with its knots."""
    return spline_curve(series.spline, result.states[image][JITTER], knot_covariances(result, image, series), tau,
                        detrend)


def jitter_figure(tau: np.ndarray, injected: np.ndarray | None, estimated: np.ndarray, sigma: np.ndarray, ifov: float,
                  title: str = "jitter") -> str:
    """Injected and estimated roll, pitch, yaw corrections [px = angle / ifov] over tau [s]
    with the estimate's 95 % band (as jitter_curve gives them; the injected curve detrended
    the same way by the caller); axes without a sigma (not estimated) are left out."""
    axes = [a for a in range(3) if np.all(np.isfinite(sigma[:, a]))]
    fig, ax = plt.subplots(len(axes), 1, figsize=(9, 2.6 * len(axes)), sharex=True, squeeze=False)
    for row, a in zip(ax[:, 0], axes):
        e, s = estimated[:, a] / ifov, 1.96 * sigma[:, a] / ifov
        row.fill_between(tau, e - s, e + s, color="C0", alpha=0.25, label="95 % band")
        row.plot(tau, e, color="C0", lw=1.0, label="estimated")
        if injected is not None:
            row.plot(tau, injected[:, a] / ifov, color="C3", lw=0.8, ls="--", label="injected")
        row.set_ylabel(f"{ANGLES[a]} (px)")
        row.legend(fontsize=7, loc="upper right")
    ax[-1, 0].set_xlabel("time from the first line (s)")
    ax[0, 0].set_title(title)
    return png_base64(fig)
