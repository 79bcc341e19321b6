"""Plots of a result folder (matplotlib, Agg backend), each returned as a base64 PNG.

- residual vectors over the image, one colour per CCD (column across, line down);
- checkpoint error vectors over the scene (local E, N);
- residual histograms (x along track, y across track, pixels);
- the correlation matrix of the non-point parameters as a heatmap;
- convergence (error per LM iteration, log scale).
Plots of a calibration history: parameters over time with 2-sigma bars (history_figure).
"""

import base64
import io
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _png(fig):
    buf = io.BytesIO()
    with warnings.catch_warnings():               # ids in scripts the font lacks are drawn as boxes
        warnings.filterwarnings("ignore", message="Glyph .* missing from font")
        fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _scale(v, extent):
    """Arrow scale so that the largest vector is ~8 % of the extent."""
    m = float(np.max(np.hypot(v[:, 0], v[:, 1]))) if len(v) else 0.0
    return extent * 0.08 / m if m > 0 else 1.0


def residual_vectors(residuals):
    fig, ax = plt.subplots(figsize=(9, 6))
    C = np.array([r["column"] for r in residuals])
    L = np.array([r["line"] for r in residuals])
    v = np.array([(r["vy_px"], r["vx_px"]) for r in residuals])      # across = along columns, along = lines
    k = _scale(v, max(np.ptp(C), np.ptp(L), 1.0))
    ccd = np.array([r["ccd"] for r in residuals])
    for c in sorted(set(ccd)):
        s = ccd == c
        ax.quiver(C[s], L[s], k * v[s, 0], k * v[s, 1], angles="xy", scale_units="xy", scale=1,
                  color=f"C{c % 10}", label=f"CCD {c}", width=0.003)
    ax.invert_yaxis()
    ax.set_xlabel("column (px)")
    ax.set_ylabel("line (px)")
    ax.set_title(f"residuals (predicted - measured), arrows x{k:.3g}")
    ax.legend(fontsize=8, loc="upper right")      # a fixed place: "best" searches every point
    return _png(fig)


def checkpoint_vectors(checkpoints):
    fig, ax = plt.subplots(figsize=(7, 6))
    E = np.array([r["e_m"] for r in checkpoints])
    N = np.array([r["n_m"] for r in checkpoints])
    v = np.array([(r["de_m"], r["dn_m"]) for r in checkpoints])
    k = _scale(v, max(np.ptp(E), np.ptp(N), 1.0))
    ax.quiver(E, N, k * v[:, 0], k * v[:, 1], angles="xy", scale_units="xy", scale=1, color="C3", width=0.004)
    ax.plot(E, N, "k.", ms=3)
    ax.set_aspect("equal")
    ax.set_xlabel("E (m)")
    ax.set_ylabel("N (m)")
    ax.set_title(f"checkpoint errors (estimated - surveyed), arrows x{k:.3g}")
    return _png(fig)


def residual_histograms(residuals):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key, label in zip(axes, ("vx_px", "vy_px"), ("x (along track)", "y (across track)")):
        ax.hist([r[key] for r in residuals], bins=30, color="C0")
        ax.set_xlabel(f"residual {label} (px)")
        ax.set_ylabel("count")
    return _png(fig)


def correlation_heatmap(names, corr):
    corr = np.asarray(corr, dtype=float)
    n = len(names)
    fig, ax = plt.subplots(figsize=(min(3 + 0.25 * n, 14), min(2.5 + 0.25 * n, 13)))
    im = ax.imshow(corr, vmin=-1, vmax=1, cmap="RdBu_r")
    if n <= 60:
        ax.set_xticks(range(n), names, rotation=90, fontsize=6)
        ax.set_yticks(range(n), names, fontsize=6)
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation")
    ax.set_title("correlation of the non-point parameters")
    return _png(fig)


def convergence(iterations):
    fig, ax = plt.subplots(figsize=(6, 3.5))
    it = [0] + [i["iteration"] for i in iterations]
    err = [np.nan] + [i["error"] for i in iterations]
    ax.semilogy(it, err, "o-")
    ax.set_xlabel("iteration")
    ax.set_ylabel("error 0.5 v'Pv")
    ax.set_title("convergence")
    return _png(fig)


def figures(doc, residuals, checkpoints):
    """[(title, base64 PNG)] of a result folder's report."""
    out = [("Residual vectors over the image per CCD", residual_vectors(residuals))]
    if checkpoints:
        out.append(("Checkpoint error vectors over the scene", checkpoint_vectors(checkpoints)))
    out.append(("Residual histograms", residual_histograms(residuals)))
    if doc["parameters"]:
        out.append(("Correlation matrix", correlation_heatmap(doc["parameters"], doc["correlation"])))
    if doc["iterations"]:
        out.append(("Convergence", convergence(doc["iterations"])))
    return out


def history_figure(runs, names, path):
    """Parameters over the runs (estimate with 2-sigma bars), one panel per parameter, to a PNG file."""
    n = len(names)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        pts = [(r["utc"], r["id"], *r["estimate"](name)) for r in runs if r["estimate"](name) is not None]
        x = list(range(len(pts)))
        ax.errorbar(x, [p[2] for p in pts], yerr=[2 * p[3] for p in pts], fmt="o-", capsize=3)
        ax.set_xticks(x, [f"#{p[1]}\n{p[0][:10]}" for p in pts], fontsize=7)
        ax.set_title(name, fontsize=9)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("calibration history: estimate ± 2 sigma (unscaled) per run")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)
