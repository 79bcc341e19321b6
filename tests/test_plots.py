"""The plots of a result folder (graphs.output.plots) as a photogrammetrist reads them: one
residual panel per image at one arrow scale, a correlation heatmap whose labels can be read
(the HEATMAP_MAX most correlated parameters of a large matrix), a convergence plot that starts
at the initial cost with integer iteration ticks and distinct cost labels, and the plots
written into the result folder as PNG files listed in its manifest, the same images that
report.html embeds, re-rendered by `pbcal report`."""

import base64
import shutil
import json
import re

import numpy as np
import pytest

from pbcal.graphs.cli import main
from pbcal.graphs.output.figures import plt
from pbcal.graphs.output.plots import HEATMAP_MAX, convergence, correlation_heatmap, residual_vectors
from pbcal.graphs.output.result_folder import load_result_folder
from pbcal.scenarios.manifest import read_manifest, refresh_manifest, verify_manifest

PLOT_FILES = ["checkpoints.png", "convergence.png", "correlation.png", "residual_distribution.png", "residuals.png"]


@pytest.fixture(scope="module")
def strip(simulated_job, tmp_path_factory):
    """The result folder of the simulated strip (six images, three cameras)."""
    return simulated_job.copy("strip", tmp_path_factory.mktemp("plots") / "strip", solved=True) / "result"


def _quivers(ax):
    return [c for c in ax.get_children() if type(c).__name__ == "Quiver"]


def test_one_residual_panel_per_image_at_one_scale(strip):
    doc, res, _ = load_result_folder(strip)
    fig = residual_vectors(doc, res)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    images = list(dict.fromkeys(r["image_id"] for r in res))
    assert len(images) == 6 and [ax.get_title().split(" (")[0] for ax in panels] == [f"image {i}" for i in images]
    scales, keys = set(), set()
    for ax, image in zip(panels, images):
        (q,) = _quivers(ax)                      # one arrow set: this image's observations only
        rows = [r for r in res if r["image_id"] == image]
        assert len(q.U) == len(rows) and f"({len(rows)} points)" in ax.get_title()
        big = int(np.argmax([abs(r["v_column_px"]) for r in rows]))
        scales.add(round(float(q.U[big]) / rows[big]["v_column_px"], 9))     # arrow length per pixel of residual
        keys |= {c.text.get_text() for c in ax.get_children() if type(c).__name__ == "QuiverKey"}
    assert len(scales) == 1 and len(keys) == 1 and re.fullmatch(r"[\d.]+ px", keys.pop())
    plt.close(fig)


def _labels(axis):
    return [t.get_text() for t in axis.get_ticklabels()]


def test_correlation_heatmap_labels_every_cell_it_shows():
    rng = np.random.default_rng(3)
    n = HEATMAP_MAX + 12
    names = [f"attitude[image{i}].roll{i % 3}" for i in range(n)]
    corr = np.eye(n)
    for i, j, rho in [(2, n - 1, 0.995), (5, 17, -0.9)] + [(int(a), int(b), 0.3 * rng.random()) for a, b in
                                                            rng.integers(0, n, (30, 2)) if a != b]:
        corr[i, j] = corr[j, i] = rho
    fig = correlation_heatmap(names, corr)
    ax = fig.axes[0]
    shown = _labels(ax.xaxis)
    assert len(shown) == HEATMAP_MAX and _labels(ax.yaxis) == shown and len(set(shown)) == HEATMAP_MAX
    assert {names[2], names[n - 1], names[5], names[17]} <= set(shown)
    assert f"the {HEATMAP_MAX} of {n} non-point parameters" in ax.get_title()
    assert all(t.get_fontsize() >= 8 for t in ax.get_xticklabels())
    plt.close(fig)
    fig = correlation_heatmap(names[:6], corr[:6, :6])                   # small: every parameter, values written
    assert _labels(fig.axes[0].xaxis) == names[:6] and len(fig.axes[0].texts) == 36
    plt.close(fig)


@pytest.mark.parametrize("initial, costs", [(20546.2, [3503.79, 3503.7868, 3503.78681, 3503.786807]),
                                           (None, [3503.79, 3503.7868, 3503.78681, 3503.786807]),
                                           (1.0e6, [812.0, 3.2, 2.9]), (None, [12.5])])
def test_convergence_starts_at_the_initial_cost_with_readable_ticks(initial, costs):
    its = [{"iteration": i, "error": e} for i, e in enumerate(costs, start=1)]
    fig = convergence(its, initial)
    ax = fig.axes[0]
    fig.canvas.draw()
    x, y = ax.lines[0].get_data()
    assert list(x) == ([0] if initial else []) + [1, 2, 3, 4][:len(costs)]
    assert list(y) == ([initial] if initial else []) + costs
    xt = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    assert all(float(t).is_integer() for t in xt) and len(xt) >= min(len(x), 2)
    lo, hi = ax.get_ylim()
    labels = [t.get_text() for t in ax.yaxis.get_majorticklabels() if lo <= t.get_position()[1] <= hi]
    labels = [t for t in labels if t]
    assert len(labels) >= min(len(set(y)), 2) and len(set(labels)) == len(labels)
    assert not any(t.get_text() for t in ax.yaxis.get_minorticklabels())
    plt.close(fig)


def _embedded(html):
    return re.findall(r"src='data:image/png;base64,([^']+)'", html)


def test_plots_are_files_of_the_result_folder(strip, tmp_path, capsys):
    folder = tmp_path / "result"

    shutil.copytree(strip, folder)
    files = sorted(p.name for p in folder.glob("*.png"))
    assert files == PLOT_FILES
    assert set(PLOT_FILES) <= set(read_manifest(folder)["files"]) and verify_manifest(folder) == []
    embedded = {base64.b64decode(s) for s in _embedded((folder / "report.html").read_text())}
    assert embedded == {(folder / f).read_bytes() for f in PLOT_FILES}
    before = (folder / "residuals.png").read_bytes()
    (folder / "residuals.png").unlink()
    (folder / "convergence.png").write_bytes(b"edited")
    assert main(["report", str(folder)]) == 0
    assert "the plots' PNG files" in capsys.readouterr().err
    assert (folder / "residuals.png").read_bytes() == before and verify_manifest(folder) == []
    assert (folder / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_initial_cost_in_results_and_report_and_old_folders_render(strip, tmp_path):
    doc = json.loads((strip / "results.json").read_text())
    assert doc["initial_error"] > doc["iterations"][-1]["error"] > 0
    md = (strip / "report.md").read_text()
    assert f"| cost 0.5 v'Pv | {doc['initial_error']:.6g} -> {doc['iterations'][-1]['error']:.6g} |" in md

    old = tmp_path / "old"
    shutil.copytree(strip, old)
    del doc["initial_error"]                                   # a folder of an earlier version
    (old / "results.json").write_text(json.dumps(doc))
    refresh_manifest(str(old), ["results.json"])               # as the earlier version wrote it
    assert main(["report", str(old), "-q"]) == 0
    assert "cost 0.5 v'Pv" not in (old / "report.md").read_text() and (old / "convergence.png").exists()
