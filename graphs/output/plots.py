"""Plots of a result folder (matplotlib, Agg backend), each returned as a matplotlib Figure
(`figures`: all of a folder's as base64 PNG with their file names); one
colour per image (pass) throughout, with a legend:

- residual vectors over the image (column across, line down), one panel per image at one
  arrow scale, the CCD boundaries, GCP and tie-point observations marked, a reference arrow
  labelled with its length in pixels;
- checkpoint error vectors over the scene (local E, N) with the GCPs and tie points, a
  reference arrow labelled with its length in metres;
- residual histograms (x along track, y across track) and the residuals along the line per CCD;
- the correlation matrix of the non-point parameters as a labelled heatmap (of the
  HEATMAP_MAX most correlated when there are more);
- convergence (cost per Levenberg-Marquardt iteration, log scale, the initial cost as iteration 0);
- the estimated jitter of each jittered image with its 95 % band (graphs.output.jitter_report).
Every vector plot sets its limits to hold every arrow (no arrow is clipped at the axes).
Each figure has its PNG file name in the result folder (`figures`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import (FixedLocator, FuncFormatter, LogFormatterSciNotation, LogLocator, MaxNLocator,
                               NullFormatter, NullLocator)

from .figures import plt, png_base64
from .jitter_report import jitter_figures

# the residual columns of residuals.csv the plots read: the line (x, along track) and the column
# (y, across track) residual in pixels
LINE_RESIDUAL, COLUMN_RESIDUAL = "v_line_px", "v_column_px"
MARKERS = {"gcp": ("^", "GCP"), "checkpoint": ("o", "checkpoint"), "tie": (".", "tie point")}


def nice_length(x: float) -> float:
    """1, 2 or 5 times a power of ten, the largest not above `x` (> 0)."""
    p = 10.0 ** math.floor(math.log10(x))
    return max(m * p for m in (1, 2, 5) if m * p <= x * (1 + 1e-12))


def _vectors(ax: Axes, x: np.ndarray, y: np.ndarray, v: np.ndarray, groups: Sequence[str], extent: float, unit: str,
             y_down: bool = False, scale: float | None = None, reference: float | None = None,
             colour: str | None = None) -> tuple[float, list[Line2D]]:
    """Draw vectors v (n, 2) at (x, y), one colour per group (legend; `colour`: that one for
    all), scaled by `scale` (default: the largest is ~8 % of `extent`); a reference arrow of
    `reference` (default: a round length near the 90th percentile) labelled in `unit` above
    the data; limits that hold every arrow (`y_down`: the y axis points down). Returns the
    scale and the legend handles (an arrow per group)."""
    mag = np.hypot(v[:, 0], v[:, 1]) if len(v) else np.zeros(0)
    top = float(np.max(mag)) if len(mag) else 0.0
    k = scale if scale is not None else extent * 0.08 / top if top > 0 else 1.0
    q, handles = None, []
    for n, g in enumerate(dict.fromkeys(groups)):
        s = np.array([h == g for h in groups])
        c = colour or f"C{n % 10}"
        q = ax.quiver(x[s], y[s], k * v[s, 0], k * v[s, 1], angles="xy", scale_units="xy", scale=1,
                      color=c, width=0.0035, zorder=3)
        handles.append(Line2D([], [], color=c, marker=r"$\rightarrow$", ms=14, ls="none", label=f"{g}"))
    tips_x, tips_y = np.concatenate([x, x + k * v[:, 0]]), np.concatenate([y, y + k * v[:, 1]])
    pad = 0.05 * extent
    ax.set_xlim(tips_x.min() - pad, tips_x.max() + pad)
    lo, hi = tips_y.min() - pad, tips_y.max() + pad
    ax.set_ylim((hi + pad, lo - 3 * pad) if y_down else (lo - pad, hi + 3 * pad))   # room for the reference arrow
    if q is not None and top > 0:
        ref = reference or nice_length(float(np.percentile(mag, 90)) or top)
        ax.quiverkey(q, 0.80, 0.96, k * ref, f"{ref:g} {unit}", labelpos="E", coordinates="axes", color="k",
                     fontproperties={"size": 9})
    return k, handles


def _kinds(doc: Mapping[str, Any]) -> dict[str, str]:
    return {p["id"]: p["kind"] for p in doc.get("ground_points", [])}


PANEL_COLUMNS = 3          # residual panels per row (one panel per image)


def residual_vectors(doc: Mapping[str, Any], residuals: Sequence[Mapping[str, Any]]) -> Figure:
    """One panel per image (PANEL_COLUMNS per row, titled by the image id, in its colour of
    the other plots): its residual vectors over the image (column across, line down), its GCP
    and tie-point observations, its CCD boundaries; the same arrow scale and the same
    reference arrow in every panel, so that the panels compare."""
    images = list(dict.fromkeys(r["image_id"] for r in residuals))
    v_all = np.array([(r[COLUMN_RESIDUAL], r[LINE_RESIDUAL]) for r in residuals])    # arrows in (column, line)
    C_all = np.array([r["column"] for r in residuals])
    L_all = np.array([r["line"] for r in residuals])
    mag = np.hypot(v_all[:, 0], v_all[:, 1])
    top = float(mag.max()) if len(mag) else 0.0
    k = max(np.ptp(C_all), np.ptp(L_all), 1.0) * 0.08 / top if top > 0 else 1.0    # one scale: _vectors' rule
    ref = nice_length(float(np.percentile(mag, 90)) or top) if top > 0 else None
    ncols = min(PANEL_COLUMNS, len(images))
    nrows = math.ceil(len(images) / ncols)
    width = {1: 9.0, 2: 6.0}.get(ncols, 4.4)                     # a panel's width [in]: the figure ~13 in at most
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, 0.85 * width * nrows), squeeze=False,
                             layout="constrained")
    kinds = _kinds(doc)
    layouts = doc.get("images") or {}
    for n, (ax, image) in enumerate(zip(axes.flat, images)):
        sel = [r for r in residuals if r["image_id"] == image]
        C = np.array([r["column"] for r in sel])
        L = np.array([r["line"] for r in sel])
        v = np.array([(r[COLUMN_RESIDUAL], r[LINE_RESIDUAL]) for r in sel])
        _vectors(ax, C, L, v, [image] * len(sel), max(np.ptp(C), np.ptp(L), 1.0), "px", y_down=True,
                 scale=k, reference=ref, colour=f"C{n % 10}")
        for kind in ("gcp", "tie"):
            s = np.array([kinds.get(r["point_id"]) == kind for r in sel])
            if s.any():
                m, label = MARKERS[kind]
                ax.plot(C[s], L[s], m, ms=5 if kind == "gcp" else 3, mfc="none", mec="k", mew=0.7, ls="none",
                        label=f"{label} observation", zorder=2)
        ccds = (layouts.get(image) or {}).get("ccd_columns")
        if ccds:
            x0, x1 = ax.get_xlim()
            ax.set_xlim(min(x0, ccds[0][0] - 0.5), max(x1, sum(ccds[-1]) - 0.5))   # the whole image width
            for i, (first, count) in enumerate(ccds):
                if i:
                    ax.axvline(first - 0.5, color="0.6", ls="--", lw=0.8, zorder=1)
                if len(ccds) <= 8:
                    ax.text(first + count / 2, 0.01, f"CCD {i}", transform=ax.get_xaxis_transform(), ha="center",
                            va="bottom", fontsize=7, color="0.35")
        ax.set_title(f"image {image} ({len(sel)} points)", fontsize=9, color=f"C{n % 10}")
        ax.tick_params(labelsize=7)
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.set_xlabel("column (px)", fontsize=8)
        ax.set_ylabel("line (px)", fontsize=8)
    for ax in axes.flat[len(images):]:
        ax.set_visible(False)
    handles = {h.get_label(): h for ax in axes.flat for h in ax.get_legend_handles_labels()[0]}
    if handles:
        fig.legend(handles=list(handles.values()), fontsize=8, loc="outside lower center", ncols=len(handles))
    fig.suptitle(f"image residuals (predicted - measured), one panel per image, arrows x{k:.3g} in every panel; "
                 f"dashed: CCD boundaries", fontsize=10)
    return fig


def checkpoint_vectors(doc: Mapping[str, Any], checkpoints: Sequence[Mapping[str, Any]]) -> Figure:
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
    return fig


def residual_distribution(residuals: Sequence[Mapping[str, Any]]) -> Figure:
    """Histograms of x and y per image, and the residuals along the line, one column per CCD."""
    ccds = sorted({r["ccd"] for r in residuals})
    images = list(dict.fromkeys(r["image_id"] for r in residuals))
    n = len(ccds)
    fig = plt.figure(figsize=(max(9, 2.6 * n), 8.5), layout="constrained")
    grid = fig.add_gridspec(3, max(n, 2), height_ratios=(1.1, 1, 1))
    top = [fig.add_subplot(grid[0, : max(n, 2) // 2]), fig.add_subplot(grid[0, max(n, 2) // 2:])]
    for ax, key, label in zip(top, (LINE_RESIDUAL, COLUMN_RESIDUAL), ("x (along track)", "y (across track)")):
        data = [[r[key] for r in residuals if r["image_id"] == i] for i in images]
        ax.hist(data, bins=30, stacked=True, color=[f"C{j % 10}" for j in range(len(images))], label=images)
        ax.set_xlabel(f"residual {label} (px)")
        ax.set_ylabel("image points")
    top[1].legend(fontsize=8, title="image", title_fontsize=8)
    for c, ccd in enumerate(ccds):
        for row, (key, label) in enumerate(((LINE_RESIDUAL, "x"), (COLUMN_RESIDUAL, "y")), start=1):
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
    return fig


HEATMAP_MAX = 30            # parameters a correlation heatmap shows with legible labels


def most_correlated(corr: np.ndarray, n: int) -> list[int]:
    """The indices (in their order in `corr`) of the `n` parameters whose largest |rho| with
    any other parameter is largest."""
    off = np.abs(corr - np.diag(np.diag(corr)))
    return sorted(np.argsort(-off.max(axis=1), kind="stable")[:n].tolist())


def correlation_heatmap(names: Sequence[str], corr: npt.ArrayLike) -> Figure:
    """The correlation matrix as a heatmap with every parameter labelled: all parameters up to
    HEATMAP_MAX, else the HEATMAP_MAX most correlated (most_correlated), the title saying so;
    |rho| written in the cells when they are large enough to read."""
    corr = np.asarray(corr, dtype=float)
    keep = list(range(len(names))) if len(names) <= HEATMAP_MAX else most_correlated(corr, HEATMAP_MAX)
    sub, labels = corr[np.ix_(keep, keep)], [names[i] for i in keep]
    n = len(keep)
    fig, ax = plt.subplots(figsize=(3.5 + 0.32 * n, 2.5 + 0.3 * n))
    im = ax.imshow(sub, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(n), labels, rotation=90, fontsize=8)
    ax.set_yticks(range(n), labels, fontsize=8)
    if n <= 16:
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{sub[i, j]:.2f}", ha="center", va="center", fontsize=6,
                        color="w" if abs(sub[i, j]) > 0.6 else "k")
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation coefficient (-1 to 1)")
    ax.set_title("correlation of the non-point parameters" if n == len(names) else
                 f"correlation of the {n} of {len(names)} non-point parameters with the largest |rho| "
                 f"(results.json holds the full matrix)", fontsize=9)
    return fig


def _cost_axis(ax: Axes, costs: Sequence[float]) -> None:
    """A log cost axis whose labels are distinct: decades when the costs span two or more, else
    about five ticks labelled with the fewest significant digits that tell them apart."""
    lo, hi = min(costs), max(costs)
    if hi >= 100 * lo:                         # two decades or more: a label per decade
        ax.yaxis.set_major_locator(LogLocator(base=10))
        ax.yaxis.set_major_formatter(LogFormatterSciNotation(base=10))
        ax.yaxis.set_minor_formatter(NullFormatter())
        return
    ticks = np.unique(MaxNLocator(5).tick_values(lo, hi)) if hi > lo else np.array([lo])
    ticks = ticks[ticks > 0]
    def text(t: float, d: int) -> str:             # d significant digits, no exponent below 1e7
        return f"{t:.{d}g}" if t >= 1e7 or t < 1e-3 else np.format_float_positional(t, d, fractional=False, trim="-")
    digits = next((d for d in range(2, 16) if len({text(t, d) for t in ticks}) == len(ticks)), 16)
    ax.yaxis.set_major_locator(FixedLocator(ticks.tolist()))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda t, _: text(t, digits)))
    ax.yaxis.set_minor_locator(NullLocator())
    pad = (hi / lo) ** 0.05 if hi > lo else 1.01          # 5 % of the axis on each side, in log space
    ax.set_ylim(lo / pad, hi * pad)


def convergence(iterations: Sequence[Mapping[str, Any]], initial_error: float | None = None) -> Figure:
    """The cost per Levenberg-Marquardt iteration on a log axis, the initial cost as
    iteration 0 (when results.json has it), integer iteration ticks (_cost_axis: distinct labels)."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    it = ([0] if initial_error is not None else []) + [i["iteration"] for i in iterations]
    cost = ([initial_error] if initial_error is not None else []) + [i["error"] for i in iterations]
    ax.semilogy(it, cost, "o-", label="cost")
    if initial_error is not None:
        ax.annotate(f"initial {initial_error:.6g}", (0, initial_error), textcoords="offset points", xytext=(10, -4),
                    va="top", fontsize=8)
    ax.annotate(f"final {cost[-1]:.6g}", (it[-1], cost[-1]), textcoords="offset points", xytext=(-8, 6),
                ha="right", fontsize=8)
    _cost_axis(ax, cost)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    ax.set_xlabel("iteration (0: the initial values)" if initial_error is not None else "iteration")
    ax.set_ylabel("cost 0.5 v'Pv (dimensionless)")
    ax.set_title("convergence (Levenberg-Marquardt)")
    return fig


def figures(doc: Mapping[str, Any], residuals: Sequence[Mapping[str, Any]],
            checkpoints: Sequence[Mapping[str, Any]]) -> list[tuple[str, str, str]]:
    """[(title, PNG file name in the result folder, base64 PNG)] of a result folder's report."""
    out = [("Residual vectors over the image, one panel per image", "residuals.png", residual_vectors(doc, residuals))]
    if checkpoints:
        out.append(("Checkpoint error vectors over the scene", "checkpoints.png", checkpoint_vectors(doc, checkpoints)))
    out.append(("Residual histograms and residuals along the line per CCD", "residual_distribution.png",
                residual_distribution(residuals)))
    if doc["parameters"]:
        out.append(("Correlation matrix", "correlation.png", correlation_heatmap(doc["parameters"], doc["correlation"])))
    if doc["iterations"]:
        out.append(("Convergence", "convergence.png", convergence(doc["iterations"], doc.get("initial_error"))))
    return [(title, name, png_base64(fig)) for title, name, fig in out] + jitter_figures(doc)
