"""The plot of a calibration history (pbcal history SENSOR --plot FILE): the parameters over
the runs, estimate with 2-sigma bars (unscaled) in their display units (graphs.adjustment.units)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..output.figures import plt
from .store import history_displays


def history_figure(runs: Sequence[dict[str, Any]], names: Sequence[str], path: str) -> None:
    """Parameters over the runs (estimate with 2-sigma bars, display units of graphs.adjustment.units), one
    panel per parameter, to a PNG file."""
    displays = history_displays(runs, names)
    n = len(names)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.9 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        d = displays[name]
        pts = [(r["utc"], r["id"], *r["estimate"](name)) for r in runs if r["estimate"](name) is not None]
        x = list(range(len(pts)))
        ax.errorbar(x, [p[2] * d["factor"] for p in pts], yerr=[2 * p[3] * d["factor"] for p in pts], fmt="o-",
                    capsize=3)
        ax.set_xticks(x, [f"#{p[1]}\n{p[0][:10]}" for p in pts], fontsize=7)
        ax.set_xlabel("run (id, UTC date)", fontsize=8)
        ax.set_ylabel(d["unit"], fontsize=8)
        ax.set_title(name, fontsize=9)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("calibration history: estimate ± 2 sigma (unscaled) per run")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)
