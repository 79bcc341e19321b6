"""The jitter of a job run, as a user runs it (subprocesses): `pbcal simulate jitter` ->
`pbcal run` -> `pbcal report`; results.json's jitter entry against truth.json, the report's
Jitter section and figure, re-rendering, a damaged jitter entry refused by name."""

import base64
import json
import os
import shutil
import warnings

import numpy as np
import pytest

from pbcal.factors.jitter import ANGLES
from pbcal.graphs.cli import main
from pbcal.graphs.output.jitter_plots import detrended
from pbcal.graphs.output.jitter_report import curve, spline_of
from pbcal.graphs.experiments.jitter_runs import CASES

from test_service import pbcal

pytestmark = pytest.mark.slow                   # the jitter job simulated, solved and reported by subprocesses

FIGURE = "Jitter of image nadir: estimated correction (bias and drift removed), 95 % band"


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """(job folder, results document, truth) of the simulated jitter job, run; its result
    folder copied without reports and re-rendered by `pbcal report` into copy/."""
    base = tmp_path_factory.mktemp("jitter-job")
    env = dict(os.environ, PBCAL_HISTORY=str(base / "history.sqlite"))
    pbcal("simulate", "jitter", "-o", base / "job", "-q", env=env, check=0)
    run = pbcal("run", base / "job" / "job.toml", env=env, check=0)
    assert "solved in" in run.stderr
    shutil.copytree(base / "job" / "result", base / "copy")
    for name in ("report.md", "report.html"):
        (base / "copy" / name).unlink()
    pbcal("report", base / "copy", "-q", env=env, check=0)
    doc = json.loads((base / "job" / "result" / "results.json").read_text())
    return base, doc, json.loads((base / "job" / "truth.json").read_text())


def test_results_hold_the_jitter_entry(job):
    _, doc, truth = job
    e = doc["jitter"]["nadir"]
    assert e["axes"] == ["roll", "pitch"] and e["corner_hz"] == 8.0
    assert e["ifov_rad"] == pytest.approx(7.1e-6 / 1.939)
    assert e["sigma_rad"] == pytest.approx(1.5 * e["ifov_rad"])                # PRIOR_SIGMA_PX
    n = e["n_knots"]
    assert np.shape(e["knots_rad"]) == (n, 3) and sorted(e["knot_covariance_unscaled"]) == ["pitch", "roll"]
    assert sum(k.startswith("jitter") for k in truth) == 3 * n                  # every knot, every axis
    for k in range(n):
        for a, name in enumerate(ANGLES):
            assert doc["estimates"][f"jitter{k}.{name}"]["value"] == e["knots_rad"][k][a]
    assert truth["interior.x0"] == 0.0 and "ccd1.dx" in truth


def test_report_has_the_jitter_section_and_figure(job):
    base, _, _ = job
    md = (base / "job" / "result" / "report.md").read_text()
    section = md[md.index("## Jitter"):md.index("## Flags")]
    assert "### Image nadir" in section and "| stationary sigma | 1.500 px (1.133 arcsec) |" in section
    assert "| roll |" in section and "| pitch |" in section and "| yaw |" not in section
    html = (base / "job" / "result" / "report.html").read_text()
    assert html.count("src='data:image/png;base64,") == 6
    png = (base / "job" / "result" / "jitter_nadir.png").read_bytes()         # the figure as a file too
    assert base64.b64encode(png).decode() in html
    assert f"<figcaption>{FIGURE}</figcaption>\n<img alt='{FIGURE}' src='data:image/png;base64," in html


def test_report_re_renders_identically(job):
    base, _, _ = job
    for name in ("report.md", "report.html"):
        assert (base / "copy" / name).read_text() == (base / "job" / "result" / name).read_text()


def test_knots_agree_with_the_truth_within_their_covariance(job):
    """Per knot, the detrended error's normalised square ((M e)_k^2 / (M P M')_kk, M the
    bias-and-drift removal over the knot times), averaged over knots and axes: about 1."""
    _, doc, truth = job
    e = doc["jitter"]["nadir"]
    sp = spline_of(e)
    t = sp.knot_times()
    nse = []
    for axis, P in e["knot_covariance_unscaled"].items():
        a = ANGLES.index(axis)
        err = detrended(t, np.array(e["knots_rad"])[:, a] - [truth[f"jitter{k}.{axis}"] for k in range(sp.n_knots)])
        nse.append(err ** 2 / np.diag(detrended(t, detrended(t, np.array(P)).T)))
    assert 0.3 < np.mean(nse) < 3.0                     # one seed: loose


def test_detrended_rms_matches_the_injected(job):
    _, doc, _ = job
    e = doc["jitter"]["nadir"]
    tau, est, _ = curve(e)
    injected = detrended(tau, CASES["prism-6.5hz"].jitter.value(tau)[0])
    for axis, d in e["detrended"].items():
        a = ANGLES.index(axis)
        rms = np.sqrt(np.mean(injected[:, a] ** 2))
        assert d["rms_rad"] == pytest.approx(np.sqrt(np.mean(est[:, a] ** 2)))
        assert abs(d["rms_rad"] / rms - 1) < 0.2


def _not_psd(e):
    """A symmetric covariance with a positive diagonal whose knots 0, 1 correlate beyond 1."""
    P = e["knot_covariance_unscaled"]["roll"]
    P[0][1] = P[1][0] = 10 * np.sqrt(P[0][0] * P[1][1])


@pytest.mark.parametrize("damage, key", [
    (lambda e: e.pop("knots_rad"), "'jitter.nadir.knots_rad' is missing"),
    (lambda e: e["knots_rad"].pop(), "'jitter.nadir.knots_rad' is not a 50 x 3 array of numbers"),
    (lambda e: e.update(n_knots="50"), "'jitter.nadir.n_knots' is not a finite number ('50')"),
    (lambda e: e.update(knot_spacing_s=-0.03), "'jitter.nadir.knot_spacing_s' must be positive"),
    (lambda e: e.update(axes=["roll", "heading"]), "'jitter.nadir.axes' must name some of roll, pitch, yaw"),
    (lambda e: e["knot_covariance_unscaled"].pop("pitch"), "'jitter.nadir.knot_covariance_unscaled' must hold one "
     "entry per estimated axis (roll, pitch)"),
    (lambda e: e["knot_covariance_unscaled"]["roll"][3].__setitem__(3, "x"),
     "'jitter.nadir.knot_covariance_unscaled.roll' is not a 50 x 50 array of numbers"),
    (lambda e: e["detrended"]["roll"].update(rms_rad=None), "'jitter.nadir.detrended.roll.rms_rad' is not a finite "
     "number (None)"),
    # numbers as strings or booleans once passed as numbers; huge values once rendered (an overflow
    # RuntimeWarning, a 'Number of rows' error from the figure after report.md was rewritten)
    (lambda e: e["knots_rad"][3].__setitem__(0, "1e-6"), "'jitter.nadir.knots_rad' is not a 50 x 3 array of numbers"),
    (lambda e: e["knots_rad"][3].__setitem__(0, True), "'jitter.nadir.knots_rad' is not a 50 x 3 array of numbers"),
    (lambda e: e["knot_covariance_unscaled"]["roll"][0].__setitem__(0, "1e-12"),
     "'jitter.nadir.knot_covariance_unscaled.roll' is not a 50 x 50 array of numbers"),
    (lambda e: e["knots_rad"][3].__setitem__(0, 1e308), "'jitter.nadir.knots_rad' holds an angle beyond pi rad"),
    (_not_psd, "'jitter.nadir.knot_covariance_unscaled.roll' is not a covariance (symmetric, positive semi-definite"),
    (lambda e: e.update(knot_spacing_s=1e300), "'jitter.nadir.knot_spacing_s' makes a span that is not a finite "
     "positive time within the longest image"),
    (lambda e: e.update(tau_first_s=1e20), "'jitter.nadir.tau_first_s' is beyond +-1e+07 s"),
    (lambda e: e.update(ifov_rad=1e-300), "'jitter.nadir.ifov_rad' is outside [1e-09, 1] rad"),
    (lambda e: e.update(sigma_rad=1.0), "'jitter.nadir.sigma_rad' is not the stationary sigma"),
    (lambda e: e["detrended"]["pitch"].update(mean_sigma_rad=1e308), "'jitter.nadir.detrended.pitch.mean_sigma_rad' "
     "is outside [0, 1e+15] rad"),
])
def test_damaged_jitter_entry_is_refused_by_name(job, tmp_path, capsys, damage, key):
    base, doc, _ = job
    doc = json.loads(json.dumps(doc))
    assert doc["jitter"]["nadir"]["n_knots"] == 50
    damage(doc["jitter"]["nadir"])
    shutil.copytree(base / "job" / "result", tmp_path / "r")
    (tmp_path / "r" / "results.json").write_text(json.dumps(doc))
    reports = {n: (tmp_path / "r" / n).read_bytes() for n in ("report.md", "report.html")}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["report", str(tmp_path / "r"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pbcal: error: ") and "results.json: damaged: " + key in err and err.count("\n") == 1
    assert {n: (tmp_path / "r" / n).read_bytes() for n in reports} == reports


def test_report_replaces_neither_report_when_one_fails(job, tmp_path, monkeypatch):
    """report.md is rendered with report.html before either is written: an html that
    cannot be rendered leaves both as they were."""
    import pbcal.graphs.output.result_folder as results
    base, _, _ = job
    shutil.copytree(base / "job" / "result", tmp_path / "r")
    (tmp_path / "r" / "report.md").write_text("old")

    def fail(*_):
        raise ValueError("no html")
    monkeypatch.setattr(results, "report_html", fail)
    with pytest.raises(ValueError, match="no html"):
        results.render_reports(tmp_path / "r")
    assert (tmp_path / "r" / "report.md").read_text() == "old"
