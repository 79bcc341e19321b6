"""The figures of pbcal's reports: matplotlib on its Agg backend (no display), and a figure
encoded as the base64 PNG that report.html embeds (graphs.output.plots, graphs.output.jitter_plots)
or saved as a PNG file (graphs.history.plot)."""

from __future__ import annotations

import base64
import io
import warnings

import matplotlib
import matplotlib.figure

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def png_base64(fig: matplotlib.figure.Figure) -> str:
    """The figure as a base64 PNG (90 dpi, tight), closed afterwards."""
    buf = io.BytesIO()
    with warnings.catch_warnings():               # ids in scripts the font lacks are drawn as boxes
        warnings.filterwarnings("ignore", message="Glyph .* missing from font")
        fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")
