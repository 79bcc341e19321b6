"""The plot of a calibration history (pbcal history SENSOR --plot FILE): the parameters over
the runs, estimate with 2-sigma bars (unscaled) in their display units (graphs.adjustment.units),
in the format FILE's suffix names (PLOT_FORMATS: .png, .pdf or .svg; any other is refused).
FILE is written like every single output file (scenarios.outputs.write_file_output): an
existing one only with --force and only when it is a plot file of that format, never the
history database being read; atomically."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from typing import Any

from ..output.figures import plt
from .store import history_displays


PLOT_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}       # suffix -> matplotlib format
_MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-", "svg": b"<?xml"}   # how each file of the format begins


def plot_format(path: str) -> str:
    """The format (matplotlib's name) that the suffix of `path` names; ValueError for another suffix."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in PLOT_FORMATS:
        raise ValueError(f"--plot {path}: the suffix names the format; give a .png, .pdf or .svg file")
    return PLOT_FORMATS[suffix]


def is_plot_file(path: str, fmt: str) -> bool:
    """`path` begins as a `fmt` file (and an SVG holds an svg element): a plot pbcal may replace."""
    try:
        with open(path, "rb") as f:
            head = f.read(1024)
    except OSError:
        return False
    return head.startswith(_MAGIC[fmt]) and (fmt != "svg" or b"<svg" in head)


def history_figure(runs: Sequence[dict[str, Any]], names: Sequence[str], fmt: str) -> bytes:
    """Parameters over the runs (estimate with 2-sigma bars, display units of graphs.adjustment.units), one
    panel per parameter: the bytes of a `fmt` file (PLOT_FORMATS)."""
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
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=90)
    plt.close(fig)
    return buf.getvalue()
