"""Calibration history: three simulated calibration campaigns of the PRISM nadir camera, the
third with a known drift of CCD 2's across-track shift b0 (+1 pixel), run through the
command line in-process; the drift is reported significant, the unchanged parameters are
not; priors from the history; a failed run stores nothing."""

import json
import sqlite3

import numpy as np
import pytest

from pbcal.factors.interior import CCD, CCD_NAMES
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.cli import main
from pbcal.graphs.history.store import History, compare
from pbcal.graphs.jobs import load_job, write_calibration_job
from pbcal.scenarios.calibration_field import PX, observe, simulate_calibration_field

DRIFT_CCD, DRIFT = 2, 1.0 * PX          # CCD 2 b0 moves by one pixel before campaign 3
B0 = CCD_NAMES.index("b0")


def campaign(seed, drift=0.0):
    """A simulated field whose truth has CCD 2's b0 shifted by `drift`, re-observed."""
    fld = simulate_calibration_field(seed)
    if drift:
        fld.truth_ccds[DRIFT_CCD, B0] += drift
        rng = np.random.default_rng(777 + seed)
        for p in fld.passes:
            p.truth[CCD] = p.truth[CCD].copy()
            p.truth[CCD][DRIFT_CCD, B0] += drift
            observe(fld.camera, p, fld.X_true, fld.sigma_px, rng)
    return fld


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    base = tmp_path_factory.mktemp("history")
    db = base / "history.sqlite"
    jobs = []
    for k, (seed, drift) in enumerate(((11, 0.0), (12, 0.0), (13, DRIFT))):
        jobs.append(write_calibration_job(base / f"c{k}", field_job(campaign(seed, drift)), f"campaign{k + 1}"))
    return base, db, jobs


@pytest.fixture(scope="module")
def recorded(campaigns):
    base, db, jobs = campaigns
    for job in jobs:
        assert main(["run", job, "--history", str(db), "-q"]) == 0
    return base, db, jobs


def test_runs_are_recorded(recorded):
    _, db, _ = recorded
    runs = History(str(db)).runs("prism-nadir")
    assert [r["id"] for r in runs] == [1, 2, 3]
    assert [r["job_name"] for r in runs] == ["campaign1", "campaign2", "campaign3"]
    for r in runs:
        n = len(r["parameters"])
        assert n == 24 and r["covariance"].shape == (n, n)
        assert np.allclose(r["covariance"], r["covariance"].T)
        assert all(p.startswith(("interior.", "ccd", "mounting.")) for p in r["parameters"])
        assert r["fixed"]["ccd1.a0"] == 0.0                                  # the datum CCD


def test_drift_is_significant_and_nothing_else(recorded, capsys):
    _, db, _ = recorded
    code, out, err = run(["history", "prism-nadir", "--history", db, "--json"], capsys)
    assert code == 0, err
    d = json.loads(out)
    assert d["latest"] == 3 and d["against"] == 2 and len(d["runs"]) == 3
    rows = {r["name"]: r for r in d["comparison"]}
    drifted = f"ccd{DRIFT_CCD}.b0"
    assert rows[drifted]["significant"]
    assert rows[drifted]["difference"] == pytest.approx(DRIFT, abs=4 * rows[drifted]["sigma"])
    assert [n for n, r in rows.items() if r["significant"]] == [drifted]
    # the two campaigns without drift agree
    code, out, _ = run(["history", "prism-nadir", "--history", db, "--json", "--against", 1], capsys)
    code, out2, _ = run(["history", "prism-nadir", "--history", db, "--json"], capsys)
    db_ = History(str(db))
    none = compare(db_.get_run("prism-nadir", 1), db_.get_run("prism-nadir", 2))
    assert not any(r["significant"] for r in none)
    assert json.loads(out)["against"] == 1


def test_history_table_and_plot(recorded, capsys, tmp_path):
    _, db, _ = recorded
    png = tmp_path / "params.png"
    code, out, err = run(["history", "prism-nadir", "--history", db, "--plot", png], capsys)
    assert code == 0, err
    assert "Calibration history of prism-nadir: 3 run(s)" in out
    assert "Run 3 against run 2" in out and "Significant changes: ccd2.b0" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_history_bad_input(recorded, capsys, tmp_path):
    _, db, _ = recorded
    code, _, err = run(["history", "spot-9", "--history", db], capsys)
    assert code == 2 and "no calibration run of sensor 'spot-9'" in err and "prism-nadir" in err
    code, _, err = run(["history", "prism-nadir", "--history", db, "--against", 9], capsys)
    assert code == 2 and "has no run 9" in err
    code, _, err = run(["history", "prism-nadir", "--history", tmp_path / "none.sqlite"], capsys)
    assert code == 2 and "no calibration history at" in err
    assert not (tmp_path / "none.sqlite").exists()


def test_priors_from_history(recorded, capsys):
    base, db, jobs = recorded
    text = open(jobs[2]).read() + f'\n[priors]\nfrom_history = "latest"\ndatabase = "{db}"\n'
    job = base / "c2" / "with_priors.toml"
    job.write_text(text)
    loaded = load_job(job)
    assert loaded.priors["run"] == 3
    prev = History(str(db)).get_run("prism-nadir", 3)
    i = loaded.job.ccds[2].names.index("b0")
    b = loaded.job.ccds[2]
    assert b.modes[i] == "weighted"
    assert b.values[i] == pytest.approx(prev["estimate"]("ccd2.b0")[0])
    assert b.sigmas[i] == pytest.approx(prev["estimate"]("ccd2.b0")[1])
    assert len(loaded.priors["used"]) == 24
    code, _, err = run(["run", job, "-o", base / "prior-result", "--no-history", "-q"], capsys)
    assert code == 0, err
    res = json.loads((base / "prior-result" / "results.json").read_text())
    assert res["run"]["priors_from_history_run"] == 3
    assert res["estimates"]["ccd2.b0"]["sigma"] < prev["estimate"]("ccd2.b0")[1]
    assert len(History(str(db)).runs("prism-nadir")) == 3                    # --no-history
    assert res["run"]["priors"]["sigma0_sq"] == pytest.approx(prev["sigma0_sq"])
    report = (base / "prior-result" / "report.md").read_text()
    assert (f"priors (full covariance, unscaled) from history run 3" in report
            and f"(its sigma0^2 {prev['sigma0_sq']:.4f}, redundancy {prev['redundancy']})" in report)


def test_prior_run_outside_its_chi_square_band_is_said():
    from pbcal.graphs.output.job_report import _prior_fit
    assert _prior_fit(1.02, 800) == " (its sigma0^2 1.0200, redundancy 800)"
    too_big = _prior_fit(1.5, 800)
    assert "outside its 95 % band" in too_big and "1.22 times too small" in too_big
    assert "2 times too large" in _prior_fit(0.25, 800)
    assert _prior_fit(None, None) == "" and _prior_fit(1.0, 0) == ""       # results of earlier versions


def test_failed_run_stores_nothing(recorded, capsys):
    base, db, jobs = recorded
    text = open(jobs[0]).read().replace("max_iterations = 100", "max_iterations = 1")
    job = base / "c0" / "one_iteration.toml"
    job.write_text(text)
    code, _, err = run(["run", job, "-o", base / "failed", "--history", db, "-q"], capsys)
    assert code == 3, err
    assert err.startswith("pbcal: solve failed:") and err.count("\n") == 1
    assert not (base / "failed").exists()
    assert [p.name for p in base.iterdir() if p.name.startswith(".failed")] == []
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 3
