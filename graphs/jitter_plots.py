"""The jitter plot: estimated against injected attitude correction over time, with the
95 % band of the estimate (matplotlib, Agg; a base64 PNG like graphs.plots).

The estimate at tau is delta(tau) = sum_s B_s(u) c_{i+s} (factors.jitter), so its
variance per axis is b' P b with b the 4 support weights and P the unscaled covariance of
those knots' values of that axis (from the solve); the band is +- 1.96 sigma.
"""

import numpy as np

from pbcal.factors.jitter import ANGLES, JITTER

from .plots import _png, plt


def knot_index(result, image, series):
    """(n_knots, 3) indices into result.parameter_ids of the knots' (roll, pitch, yaw) of
    `image` (-1 for a fixed axis)."""
    idx = np.full((series.spline.n_knots, 3), -1)
    for i, p in enumerate(result.parameter_ids):
        if p.block.kind == JITTER and p.block.owner == image:
            idx[p.block.ccd, ANGLES.index(p.name)] = i
    return idx


def jitter_curve(result, image, series, tau):
    """Estimated correction (n, 3) [rad] and its sigma (n, 3) [rad, NaN for fixed axes] at
    tau, from an AdjustmentResult with the image's knots."""
    spline = series.spline
    est = spline.angles({JITTER: result.states[image][JITTER]}, tau)[0]
    first, B, _ = spline.support(tau)
    idx = knot_index(result, image, series)
    sigma = np.full(est.shape, np.nan)
    for a in series.index:
        rows = idx[:, a][first[:, None] + np.arange(4)]                 # (n, 4) covariance rows
        P = result.covariance[rows[:, :, None], rows[:, None, :]]        # (n, 4, 4)
        sigma[:, a] = np.sqrt(np.einsum("ns,nst,nt->n", B, P, B))
    return est, sigma


def jitter_figure(tau, injected, estimated, sigma, ifov, title="jitter"):
    """Injected and estimated roll, pitch, yaw corrections [px = angle / ifov] over tau [s]
    with the estimate's 95 % band; axes without a sigma (not estimated) are left out."""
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
    return _png(fig)
