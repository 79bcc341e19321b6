"""Result-folder reports in the field's language (graphs.adjustment.units, graphs.output.job_report, graphs.output.plots):
display units and glossary, counts and sigma0 interval, correlations explained, checkpoint
t-tests, valid HTML, vector plots that hold every arrow; report.html of a calibration job
loaded in headless Chromium (tests/browser.py; skipped only when no Chromium is installed)."""

import base64
import csv
import json
import math
from html.parser import HTMLParser

import matplotlib
import numpy as np
import pytest
from scipy import stats

from pbcal.factors import interior, mounting
from pbcal.factors.ephemeris import ATTITUDE_CORRECTION_NAMES
from pbcal.factors.interior_correction import FOCAL_PLANE_CORRECTION_NAMES
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.platforms import PLATFORMS, platform
from pbcal.graphs.cli import main
from pbcal.graphs.history.store import History, history_displays
from pbcal.graphs.output.job_report import _md_to_html, report_markdown
from pbcal.graphs.output.summaries import markdown_table
from pbcal.graphs.output.plots import _vectors, nice_length
from pbcal.graphs.adjustment.units import ARCSEC_PER_RAD, GLOSSARY, display_unit, glossary

from browser import chromium, load_page

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


class Camera:
    def __init__(self, focal_length, pixel_size):
        self.focal_length, self.pixel_size = focal_length, pixel_size


@pytest.fixture(scope="module")
def jobs(simulated_job, tmp_path_factory):
    """{kind: result folder} of a simulated calibration job run into history.sqlite and a K1
    orientation job (the session's solved copy: an orientation records no history, so a run
    of its own here would write the same folder but for its timings)."""
    base = tmp_path_factory.mktemp("reports")
    simulated_job.copy("prism-calibration", base / "prism-calibration")
    assert main(["run", str(base / "prism-calibration" / "job.toml"), "-q", "--history",
                 str(base / "history.sqlite")]) == 0
    simulated_job.copy("prism", base / "prism", solved=True)
    return {"prism-calibration": base / "prism-calibration" / "result", "prism": base / "prism" / "result",
            "history": base / "history.sqlite"}


def doc_of(folder):
    return json.loads((folder / "results.json").read_text())


def test_display_units():
    prism = Camera(1.939, 7e-6)
    assert display_unit("ccd", "theta", "rad", prism) == {"unit": "arcsec", "factor": ARCSEC_PER_RAD,
                                                          "sigma_unit": "arcsec", "sigma_factor": ARCSEC_PER_RAD}
    assert ARCSEC_PER_RAD == pytest.approx(206264.8062, rel=1e-9)
    om = display_unit("attitude", "omega", "rad", None)
    assert (om["unit"], om["sigma_unit"]) == ("deg", "arcsec") and om["factor"] == pytest.approx(180 / np.pi)
    assert display_unit("attitude", "roll1", "rad/s")["unit"] == "arcsec/s"
    assert display_unit("interior", "df", "m", prism)["unit"] == "µm"
    assert display_unit("interior", "df", "m", Camera(1.0, 1e-6))["unit"] == "µrad"      # look-angle camera
    py = display_unit("ccd", "py", "m", prism)
    assert py["unit"] == "ppm" and 1.5e-9 * py["factor"] == pytest.approx(1.5e-9 / 7e-6 * 1e6)
    assert display_unit("interior", "K1", "m-2", prism) == {"unit": "mm^-2", "factor": 1e-6, "sigma_unit": "mm^-2",
                                                            "sigma_factor": 1e-6}
    assert display_unit("interior", "sx", "-", prism)["unit"] == "ppm"
    assert display_unit("trajectory", "X0", "m")["factor"] == 1.0
    assert display_unit("mounting", "dX", "m", prism)["unit"] == "m"                     # a lever arm, not focal plane


def test_every_parameter_has_a_glossary_row():
    names = [("interior", n) for n in interior.NAMES] + [("ccd", n) for n in interior.CCD_NAMES]
    names += [("mounting", n) for n in mounting.NAMES] + [("orbit", n) for n in OrbitArcPropagator.names]
    names += [("attitude_correction", n) for n in ATTITUDE_CORRECTION_NAMES] + [("time_offset", "dt")]
    names += [("focal_plane_correction", n) for n in FOCAL_PLANE_CORRECTION_NAMES]
    for model in PLATFORMS:
        names += [(role, n) for role, ns in platform(model).blocks.items() for n in ns]
    missing = [f"{k}.{n}" for k, n in names if (k, n) not in GLOSSARY]
    assert not missing
    assert "Eq. 13" in glossary("ccd", "py") and "Eq. 10-12" in glossary("interior", "K1")


def test_results_keep_si_and_display(jobs):
    d = doc_of(jobs["prism-calibration"])
    e = d["estimates"]["ccd2.theta"]
    assert e["unit"] == "rad" and e["display"]["unit"] == "arcsec" and "rotation of the CCD" in e["meaning"]
    b0 = d["estimates"]["ccd2.b0"]
    assert b0["display"]["unit"] == "µm" and abs(b0["value"] - 2.6 * 7.1e-6) < 4 * b0["sigma"]   # SI kept
    assert d["estimates"]["ccd2.py"]["display"]["factor"] == pytest.approx(1e6 / 7.1e-6)
    cols = d["images"]["pass0"]["ccd_columns"]                     # the CCD boundaries of the residual plot
    assert sum(n for _, n in cols) == 14496 and all(a + n == b for (a, n), (b, _) in zip(cols, cols[1:]))
    md = (jobs["prism-calibration"] / "report.md").read_text()
    shown = b0["value"] * 1e6
    assert f"| ccd2.b0 | free | {shown:.2f} µm |" in md
    assert "| ccd.py | change of the pixel size" in md and "### Glossary" in md


def test_counts_sigma0_interval_and_verdict(jobs):
    for folder in (jobs["prism"], jobs["prism-calibration"]):
        st = doc_of(folder)["statistics"]
        r = st["redundancy"]
        assert st["n_observations"] == 2 * st["n_image_points"]
        assert r == st["n_observations"] + st["n_prior_rows"] - st["n_unknowns"]
        lo, hi = stats.chi2.ppf([0.025, 0.975], r)
        assert st["sigma0_band_95"] == pytest.approx([math.sqrt(lo / r), math.sqrt(hi / r)])
        assert st["sigma0"] == pytest.approx(math.sqrt(st["vtpv"] / r))
        assert st["chi2_pass"] == (st["sigma0_band_95"][0] <= st["sigma0"] <= st["sigma0_band_95"][1])
    st = doc_of(jobs["prism"])["statistics"]
    assert (st["n_image_points"], st["n_gcp"], st["n_checkpoints"], st["redundancy"]) == (14, 14, 9, 18)
    md = (jobs["prism"] / "report.md").read_text()
    assert "| observations | 28 | 14 image points x 2 (x and y) |" in md
    assert "| chi-square test | pass | pass: sigma0" in md and "95 % interval of sigma0" in md


def test_verdict_words(jobs):
    d = doc_of(jobs["prism"])
    st = d["statistics"]
    st["sigma0"] = st["sigma0_band_95"][1] * 1.1
    st["chi2_pass"] = False
    assert "| chi-square test | FAIL | FAIL: sigma0" in report_markdown(d) and "larger than the a-priori" in \
        report_markdown(d)
    st["chi2_pass"], d["checkpoints"], d["checkpoints_initial"] = None, {}, {}
    md = report_markdown(d)
    assert "| chi-square test | n/a (robust kernel) | not tested" in md and "No checkpoints." in md


def test_k1_position_sigmas_explained(jobs):
    d = doc_of(jobs["prism"])
    cov, names = np.array(d["covariance_unscaled"]), d["parameters"]
    corr = cov / np.outer(np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov)))
    i = names.index("trajectory.Z0")
    e = d["estimates"]["trajectory.Z0"]
    assert e["sigma"] > 1000                                        # km-level sigmas of K1's position
    assert e["sigma_inflation"] == pytest.approx(math.sqrt(np.linalg.inv(corr)[i, i]), rel=1e-6)
    top = e["most_correlated_with"][0]
    j = int(np.argmax(np.abs(corr[i] - np.eye(len(names))[i])))
    assert top == {"parameter": names[j], "rho": pytest.approx(corr[i, j])}
    md = (jobs["prism"] / "report.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("- trajectory.Z0: sigma"))
    assert "Why: with attitude.phi: position and attitude (below)" in line and "times its sigma with every other" in line
    assert "- position and attitude: a shift of the sensor position" in md and "near-collinearity" in md


def test_checkpoint_t_test(jobs):
    folder = jobs["prism"]
    c = doc_of(folder)["checkpoints"]["nadir"]
    with open(folder / "checkpoints.csv") as f:
        de = np.array([float(r["de_m"]) for r in csv.DictReader(f)])
    assert c["mean_e_m"] == pytest.approx(de.mean()) and c["std_e_m"] == pytest.approx(de.std(ddof=1))
    assert c["t_e"] == pytest.approx(abs(de.mean()) / de.std(ddof=1) * math.sqrt(len(de)), rel=1e-6)
    assert c["t_critical"] == pytest.approx(stats.t.ppf(0.975, len(de) - 1))
    md = (folder / "report.md").read_text()
    verdict = "no bias" if max(c["t_e"], c["t_n"]) <= c["t_critical"] else "biased in"
    assert f"- nadir: mean error E {c['mean_e_m']:+.3f} m (t {c['t_e']:.3f})" in md and verdict in md


class _Structure(HTMLParser):
    def __init__(self):
        super().__init__()
        self.stack, self.orphan_li, self.images = [], 0, []

    def handle_starttag(self, tag, attrs):
        if tag == "li" and (not self.stack or self.stack[-1] not in ("ul", "ol")):
            self.orphan_li += 1
        if tag == "img":
            self.images.append(dict(attrs)["src"])
        elif tag not in ("meta", "br"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes <{self.stack[-1] if self.stack else None}>"
        self.stack.pop()


def test_html_structure(jobs):
    for folder in (jobs["prism"], jobs["prism-calibration"]):
        p = _Structure()
        p.feed((folder / "report.html").read_text())
        assert p.stack == [] and p.orphan_li == 0 and len(p.images) == 5
        for src in p.images:
            assert base64.b64decode(src.split(",", 1)[1])[:8] == PNG


def test_vector_plot_holds_every_arrow_with_a_reference():
    fig, ax = plt.subplots()
    x, y = np.array([0.0, 10.0, 10.0]), np.array([0.0, 0.0, 10.0])
    v = np.array([[0.3, 0.1], [-0.2, 0.4], [0.05, -0.33]])
    k, handles = _vectors(ax, x, y, v, ["a", "b", "b"], 10.0, "px", y_down=True)
    (x0, x1), (y1, y0) = ax.get_xlim(), ax.get_ylim()              # y axis inverted
    tips = np.c_[x + k * v[:, 0], y + k * v[:, 1]]
    assert x0 < min(x.min(), tips[:, 0].min()) and x1 > max(x.max(), tips[:, 0].max())
    assert y0 < min(y.min(), tips[:, 1].min()) and y1 > max(y.max(), tips[:, 1].max())
    assert [h.get_label() for h in handles] == ["a", "b"]
    key = [c for c in ax.get_children() if type(c).__name__ == "QuiverKey"]
    assert len(key) == 1 and key[0].text.get_text() == "0.2 px"
    plt.close(fig)
    assert [nice_length(x) for x in (0.37, 1.0, 7.3, 4200.0)] == [0.2, 1.0, 5.0, 2000.0]


def test_history_plot_says_what_it_wrote(jobs, tmp_path, capsys):
    png = tmp_path / "history.png"
    assert main(["history", "prism-nadir", "--history", str(jobs["history"]), "--plot", str(png)]) == 0
    runs = History(str(jobs["history"])).runs("prism-nadir")
    n = len(runs[-1]["parameters"])
    assert f"wrote {png}: {n} parameter panel(s) of prism-nadir" in capsys.readouterr().err and n > 0
    assert png.read_bytes()[:8] == PNG
    # the panels use the units of the run's report (py in ppm of its camera's pixel size) ...
    assert history_displays(runs, ["ccd2.py", "ccd2.b0"]) == {
        k: doc_of(jobs["prism-calibration"])["estimates"][k]["display"] for k in ("ccd2.py", "ccd2.b0")}
    # ... and the label's own when the result folder is gone
    gone = [dict(runs[-1], result_dir=str(tmp_path / "gone"))]
    assert history_displays(gone, ["ccd2.py"])["ccd2.py"]["unit"] == "µm"


needs_chromium = pytest.mark.skipif(chromium() is None, reason="Chromium is not installed (.ci/run installs it)")


@needs_chromium
def test_report_in_chromium(jobs, tmp_path):
    page = load_page(jobs["prism-calibration"] / "report.html")
    assert page["errors"] == []
    assert len(page["images"]) == 5 and all(i["complete"] and i["width"] > 0 for i in page["images"])
    assert page["orphan_li"] == 0 and page["title"] == "pbcal report: prism-calibration-seed0"
    shot = tmp_path / "report.png"
    shot.write_bytes(page["screenshot"])
    assert shot.read_bytes()[:8] == PNG and int.from_bytes(page["screenshot"][16:20], "big") == 1200


@needs_chromium
def test_strip_report_in_chromium(simulated_job, tmp_path):
    """The strip's report (a panel per image, the triangulated points, the suspect observations)
    loads in Chromium with every plot and no error."""
    folder = simulated_job.copy("strip", tmp_path / "strip", solved=True) / "result"
    page = load_page(folder / "report.html")
    assert page["errors"] == [] and page["orphan_li"] == 0
    assert len(page["images"]) == 5 and all(i["complete"] and i["width"] > 0 for i in page["images"])
    md = (folder / "report.md").read_text(encoding="utf-8")
    assert "## Triangulated points" in md and "## Suspect observations (w-test)" in md


@needs_chromium
def test_browser_check_sees_broken_pages(tmp_path):
    """The check fails on a real error: a missing image, a console error, a <li> outside a list."""
    (tmp_path / "bad.html").write_text("<!DOCTYPE html><html><head><title>bad</title></head><body>"
                                       "<li>loose</li><img alt='gone' src='missing.png'>"
                                       "<script>console.error('boom')</script></body></html>")
    page = load_page(tmp_path / "bad.html")
    assert page["orphan_li"] == 1
    assert page["images"] == [{"alt": "gone", "complete": True, "width": 0}]
    assert any("boom" in e for e in page["errors"]) and any("missing.png" in e for e in page["errors"])


def test_a_pipe_in_a_table_cell_stays_in_its_cell():
    """|w| or |rho| in a cell is escaped in report.md and one cell in report.html."""
    md = markdown_table([{"test": "pass; largest |w| 4.2", "n": 3}], ("test", "n"))
    assert md.splitlines()[2] == "| pass; largest \\|w\\| 4.2 | 3 |"
    html = _md_to_html(md)
    assert html.count("<td") == 2 and "largest |w| 4.2</td>" in html
