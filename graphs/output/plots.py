"""Plots of a result folder (matplotlib, Agg backend), each returned as a base64 PNG; one
colour per image (pass) throughout, with a legend:

- residual vectors over the image (column across, line down), the CCD boundaries, GCP and
  tie-point observations marked, a reference arrow labelled with its length in pixels;
- checkpoint error vectors over the scene (local E, N) with the GCPs and tie points, a
  reference arrow labelled with its length in metres;
- residual histograms (x along track, y across track) and the residuals along the line per CCD;
- the correlation matrix of the non-point parameters as a heatmap;
- convergence (cost per Levenberg-Marquardt iteration, log scale);
- the estimated jitter of each jittered image with its 95 % band (graphs.output.jitter_report).
Every vector plot sets its limits to hold every arrow (no arrow is clipped at the axes).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from .figures import plt, png_base64
from .jitter_report import jitter_figures

MARKERS = {"gcp": ("^", "GCP"), "checkpoint": ("o", "checkpoint"), "tie": (".", "tie point")}


def nice_length(x: float) -> float:
    """1, 2 or 5 times a power of ten, the largest not above `x` (> 0)."""
    p = 10.0 ** math.floor(math.log10(x))
    return max(m * p for m in (1, 2, 5) if m * p <= x * (1 + 1e-12))


def _vectors(ax: Axes, x: np.ndarray, y: np.ndarray, v: np.ndarray, groups: Sequence[str], extent: float, unit: str,
             y_down: bool = False) -> tuple[float, list[Line2D]]:
    """Draw vectors v (n, 2) at (x, y), one colour per group (legend), scaled so that the largest
    is ~8 % of `extent`; a reference arrow of a round length labelled in `unit` above the data;
    limits that hold every arrow (`y_down`: the y axis points down). Returns the scale and the
    legend handles (an arrow per group)."""
    mag = np.hypot(v[:, 0], v[:, 1]) if len(v) else np.zeros(0)
    top = float(np.max(mag)) if len(mag) else 0.0
    k = extent * 0.08 / top if top > 0 else 1.0
    q, handles = None, []
    for n, g in enumerate(dict.fromkeys(groups)):
        s = np.array([h == g for h in groups])
        q = ax.quiver(x[s], y[s], k * v[s, 0], k * v[s, 1], angles="xy", scale_units="xy", scale=1,
                      color=f"C{n % 10}", width=0.0035, zorder=3)
        handles.append(Line2D([], [], color=f"C{n % 10}", marker=r"$\rightarrow$", ms=14, ls="none", label=f"{g}"))
    tips_x, tips_y = np.concatenate([x, x + k * v[:, 0]]), np.concatenate([y, y + k * v[:, 1]])
    pad = 0.05 * extent
    ax.set_xlim(tips_x.min() - pad, tips_x.max() + pad)
    lo, hi = tips_y.min() - pad, tips_y.max() + pad
    ax.set_ylim((hi + pad, lo - 3 * pad) if y_down else (lo - pad, hi + 3 * pad))   # room for the reference arrow
    if q is not None and top > 0:
        ref = nice_length(float(np.percentile(mag, 90)) or top)
        ax.quiverkey(q, 0.80, 0.96, k * ref, f"{ref:g} {unit}", labelpos="E", coordinates="axes", color="k",
                     fontproperties={"size": 9})
    return k, handles


def _kinds(doc: Mapping[str, Any]) -> dict[str, str]:
    return {p["id"]: p["kind"] for p in doc.get("ground_points", [])}


def residual_vectors(doc: Mapping[str, Any], residuals: Sequence[Mapping[str, Any]]) -> str:
    fig, ax = plt.subplots(figsize=(10, 6.5))
    C = np.array([r["column"] for r in residuals])
    L = np.array([r["line"] for r in residuals])
    v = np.array([(r["v_column_px"], r["v_line_px"]) for r in residuals])      # across = along columns, along = lines
    images = [r["image_id"] for r in residuals]
    k, arrows = _vectors(ax, C, L, v, images, max(np.ptp(C), np.ptp(L), 1.0), "px", y_down=True)
    kinds = _kinds(doc)
    for kind in ("gcp", "tie"):
        s = np.array([kinds.get(r["point_id"]) == kind for r in residuals])
        if s.any():
            m, label = MARKERS[kind]
            ax.plot(C[s], L[s], m, ms=5 if kind == "gcp" else 3, mfc="none", mec="k", mew=0.7, ls="none",
                    label=f"{label} observation", zorder=2)
    layouts = [v.get("ccd_columns") for v in (doc.get("images") or {}).values()]
    if layouts and layouts[0] and all(c == layouts[0] for c in layouts):        # one CCD layout for all images
        x0, x1 = ax.get_xlim()
        ax.set_xlim(min(x0, layouts[0][0][0] - 0.5), max(x1, sum(layouts[0][-1]) - 0.5))   # the whole image width
        for i, (first, n) in enumerate(layouts[0]):
            if i:
                ax.axvline(first - 0.5, color="0.6", ls="--", lw=0.8, zorder=1)
            ax.text(first + n / 2, 0.01, f"CCD {i}", transform=ax.get_xaxis_transform(), ha="center",
                    va="bottom", fontsize=8, color="0.35")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("line (px)")
    ax.set_title(f"image residuals (predicted - measured), arrows x{k:.3g}; dashed: CCD boundaries")
    ax.legend(handles=arrows + ax.get_legend_handles_labels()[0], fontsize=8, loc="upper left",
              bbox_to_anchor=(1.01, 1.0))
    return png_base64(fig)


def checkpoint_vectors(doc: Mapping[str, Any], checkpoints: Sequence[Mapping[str, Any]]) -> str:
    fig, ax = plt.subplots(figsize=(8, 7))
    E = np.array([r["e_m"] for r in checkpoints])
    N = np.array([r["n_m"] for r in checkpoints])
    v = np.array([(r["de_m"], r["dn_m"]) for r in checkpoints])
    pts = doc.get("ground_points", [])
    allE = np.array([p["e_m"] for p in pts] + E.tolist())
    allN = np.array([p["n_m"] for p in pts] + N.tolist())
    k, arrows = _vectors(ax, E, N, v, [r["image_id"] for r in checkpoints], max(np.ptp(allE), np.ptp(allN), 1.0),
                         "m")
    for kind in ("gcp", "tie"):
        sel = [p for p in pts if p["kind"] == kind]
        if sel:
            m, label = MARKERS[kind]
            ax.plot([p["e_m"] for p in sel], [p["n_m"] for p in sel], m, ls="none", label=label,
                    ms=6 if kind == "gcp" else 3, color="k" if kind == "gcp" else "0.5", mfc="none", zorder=2)
    ax.plot(E, N, "o", ms=4, mfc="none", mec="k", mew=0.6, ls="none", label="checkpoint", zorder=2)
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    ax.set_xlim(min(x0, allE.min() - 0.03 * np.ptp(allE)), max(x1, allE.max() + 0.03 * np.ptp(allE)))
    ax.set_ylim(min(y0, allN.min() - 0.03 * np.ptp(allN)), max(y1, allN.max() + 0.03 * np.ptp(allN)))
    ax.set_aspect("equal", adjustable="box")
    ax.xaxis.set_major_locator(plt.MaxNLocator(6))     # scene-wide metre labels must not overlap
    ax.set_xlabel("E (m), local geodetic frame")
    ax.set_ylabel("N (m), local geodetic frame")
    ax.set_title(f"checkpoint errors (estimated - surveyed), arrows x{k:.3g}")
    ax.legend(handles=arrows + ax.get_legend_handles_labels()[0], fontsize=8, loc="upper left",
              bbox_to_anchor=(1.01, 1.0))
    return png_base64(fig)


def residual_distribution(residuals: Sequence[Mapping[str, Any]]) -> str:
    """Histograms of x and y per image, and the residuals along the line, one column per CCD."""
    ccds = sorted({r["ccd"] for r in residuals})
    images = list(dict.fromkeys(r["image_id"] for r in residuals))
    n = len(ccds)
    fig = plt.figure(figsize=(max(9, 2.6 * n), 8.5), layout="constrained")
    grid = fig.add_gridspec(3, max(n, 2), height_ratios=(1.1, 1, 1))
    top = [fig.add_subplot(grid[0, : max(n, 2) // 2]), fig.add_subplot(grid[0, max(n, 2) // 2:])]
    for ax, key, label in zip(top, ("v_line_px", "v_column_px"), ("x (along track)", "y (across track)")):
        data = [[r[key] for r in residuals if r["image_id"] == i] for i in images]
        ax.hist(data, bins=30, stacked=True, color=[f"C{j % 10}" for j in range(len(images))], label=images)
        ax.set_xlabel(f"residual {label} (px)")
        ax.set_ylabel("image points")
    top[1].legend(fontsize=8, title="image", title_fontsize=8)
    for c, ccd in enumerate(ccds):
        for row, (key, label) in enumerate((("v_line_px", "x"), ("v_column_px", "y")), start=1):
            ax = fig.add_subplot(grid[row, c])
            for j, i in enumerate(images):
                sel = [r for r in residuals if r["ccd"] == ccd and r["image_id"] == i]
                ax.plot([r["line"] for r in sel], [r[key] for r in sel], ".", ms=3, color=f"C{j % 10}")
            ax.axhline(0, color="0.5", lw=0.7)
            if row == 1:
                ax.set_title(f"CCD {ccd}", fontsize=9)
            ax.set_xlabel("line (px)", fontsize=8)
            if c == 0:
                ax.set_ylabel(f"residual {label} (px)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.xaxis.set_major_locator(MaxNLocator(4))
    return png_base64(fig)


def correlation_heatmap(names: Sequence[str], corr: npt.ArrayLike) -> str:
    corr = np.asarray(corr, dtype=float)
    n = len(names)
    fig, ax = plt.subplots(figsize=(min(3 + 0.25 * n, 14), min(2.5 + 0.25 * n, 13)))
    im = ax.imshow(corr, vmin=-1, vmax=1, cmap="RdBu_r")
    if n <= 60:
        ax.set_xticks(range(n), names, rotation=90, fontsize=6)
        ax.set_yticks(range(n), names, fontsize=6)
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation coefficient (-1 to 1)")
    ax.set_title("correlation of the non-point parameters")
    return png_base64(fig)


def convergence(iterations: Sequence[Mapping[str, Any]]) -> str:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    it = [i["iteration"] for i in iterations]
    ax.semilogy(it, [i["error"] for i in iterations], "o-", label="cost")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost 0.5 v'Pv (dimensionless)")
    ax.set_title("convergence (Levenberg-Marquardt)")
    return png_base64(fig)


def figures(doc: Mapping[str, Any], residuals: Sequence[Mapping[str, Any]],
            checkpoints: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """[(title, base64 PNG)] of a result folder's report."""
    out = [("Residual vectors over the image per CCD", residual_vectors(doc, residuals))]
    if checkpoints:
        out.append(("Checkpoint error vectors over the scene", checkpoint_vectors(doc, checkpoints)))
    out.append(("Residual histograms and residuals along the line per CCD", residual_distribution(residuals)))
    if doc["parameters"]:
        out.append(("Correlation matrix", correlation_heatmap(doc["parameters"], doc["correlation"])))
    if doc["iterations"]:
        out.append(("Convergence", convergence(doc["iterations"])))
    return out + jitter_figures(doc)
