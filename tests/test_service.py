"""The service end to end, as a user runs it (subprocesses): simulate -> run -> report, for
an orientation and a calibration job; the result files' content; exit codes."""

import csv
import datetime
import hashlib
import json
import subprocess
import sys

import shutil

import numpy as np
import pytest

from pbcal.graphs.cli import main

from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.builders.orientation import orient_image
from pbcal.scenarios.prism import simulate_prism_scene


class Proc:
    """A `python -m pbcal` subprocess started now; .result() waits for it."""

    def __init__(self, *args, env=None):
        self.p = subprocess.Popen([sys.executable, "-m", "pbcal", *map(str, args)], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env)
        self._r = None

    def result(self, check=None):
        if self._r is None:
            out, err = self.p.communicate(timeout=300)
            self._r = subprocess.CompletedProcess(self.p.args, self.p.returncode, out, err)
        if check is not None:
            assert self._r.returncode == check, self._r.stderr
        return self._r


def pbcal(*args, env=None, check=None):
    return Proc(*args, env=env).result(check)


def rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


HELP = [(("run",), "--history"), (("simulate",), "prism-calibration"), (("report",), "result_dir"),
        (("history",), "--against"), ((), "simulate")]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """All subprocesses of the module, started in three waves (each pays ~1 s of imports;
    side by side they keep the module fast)."""
    import os
    base = tmp_path_factory.mktemp("service")
    e = dict(os.environ, PBCAL_HISTORY=str(base / "history.sqlite"))
    p = {"bad-scenario": Proc("simulate", "spot", "-o", base / "x", env=e),
         "sim": Proc("simulate", "prism", "-o", base / "prism", "--model", "J2-1", env=e),
         "sim-cal": Proc("simulate", "prism-calibration", "-o", base / "cal", "-q", env=e)}
    p["sim"].result(0)
    p["sim-cal"].result(0)
    p.update(run=Proc("run", base / "prism" / "job.toml", env=e),
             run_cal=Proc("run", base / "cal" / "job.toml", "-o", base / "cal-result", env=e))
    p["run"].result(0)
    p["run_cal"].result(0)
    shutil.copytree(base / "prism" / "result", base / "copy")
    (base / "copy" / "report.md").unlink()
    (base / "copy" / "report.html").unlink()
    p.update(history=Proc("history", "prism-nadir", env=e), report=Proc("report", base / "copy", "-q", env=e),
             report_bad=Proc("report", base / "cal", env=e))
    yield base, e, p
    for v in p.values():
        for q in (v if isinstance(v, list) else [v]):
            if q.p.poll() is None:
                q.p.kill()
                q.p.wait()


@pytest.fixture(scope="module")
def orientation(env):
    base, _, p = env
    return base / "prism", p["sim"].result(0), p["run"].result(0)


@pytest.fixture(scope="module")
def calibration(env):
    base, _, p = env
    return base / "cal", base / "cal-result", p["run_cal"].result(0)


def test_simulate_writes_a_complete_job(orientation):
    job, sim, _ = orientation
    assert sorted(p.name for p in job.iterdir()) == [".pbcal-manifest.json", "ground.csv", "job.toml", "observations.csv", "result", "truth.json"]
    assert "pbcal run" in sim.stderr
    assert len(rows(job / "observations.csv")) == 23
    g = rows(job / "ground.csv")
    assert len(g) == 23 and sum(r["role"] == "GCP" for r in g) == 14


def test_run_orientation_results(orientation):
    job, _, run = orientation
    out = job / "result"
    assert sorted(p.name for p in out.iterdir()) == sorted([
        ".pbcal-manifest.json", "checkpoints.csv", "checkpoints_multi_image.csv", "points.csv", "points.geojson",
        "report.html", "report.md", "residuals.csv", "results.json", "checkpoints.png", "convergence.png",
        "correlation.png", "residual_distribution.png", "residuals.png"])
    assert 0 <= run.stderr.find("initial cost") < run.stderr.find("iteration   1  cost")     # before iteration 1
    assert "iteration   1  cost" in run.stderr and "solved in" in run.stderr and run.stdout == ""
    d = json.loads((out / "results.json").read_text())
    r = d["run"]
    assert r["kind"] == "orientation" and r["sensor"] == "prism-nadir" and r["pbcal_version"] == "0.1.0"
    h = hashlib.sha256()
    for name in ("job.toml", "observations.csv", "ground.csv"):
        h.update((job / name).read_bytes())
    assert r["job_hash_sha256"] == h.hexdigest()
    utc_offset = datetime.datetime.fromisoformat(r["utc"]).utcoffset()
    assert utc_offset is not None and utc_offset.total_seconds() == 0
    # the same figures as the in-process solve of the built-in scenario (the CSV round trip
    # through UTM 22S is exact to well below a millimetre)
    ref = orient_image(scene_job(simulate_prism_scene(0), "nadir", "J2-1", 1))
    st = d["statistics"]
    assert st["redundancy"] == ref.redundancy == 18 and st["n_obs"] == 14
    assert st["vtpv"] == pytest.approx(ref.chi2.vtpv, rel=1e-5)
    assert d["parameters"] == ref.parameter_names
    cov = np.array(d["covariance_unscaled"])
    assert cov.shape == (10, 10) and np.allclose(cov, cov.T)
    assert np.allclose(cov, ref.covariance, rtol=1e-4)
    corr = np.array(d["correlation"])
    assert np.allclose(np.diag(corr), 1)
    for name in ref.parameter_names:
        e = d["estimates"][name]
        assert e["sigma"] == pytest.approx(ref.sigmas()[name], rel=1e-4)
        assert e["sigma_scaled"] == pytest.approx(e["sigma"] * np.sqrt(st["sigma0_sq"]), rel=1e-9)
    res = rows(out / "residuals.csv")
    assert len(res) == 14 and {x["image_id"] for x in res} == {"nadir"}
    v = np.array([[float(x["v_line_px"]), float(x["v_column_px"])] for x in res])
    assert np.sqrt(np.mean(v[:, 0] ** 2)) == pytest.approx(ref.rmse_x / ref.pixel_size, rel=1e-4)
    cps = rows(out / "checkpoints.csv")
    assert len(cps) == 9
    de = np.array([float(x["de_m"]) for x in cps])
    assert np.sqrt(np.mean(de ** 2)) == pytest.approx(ref.checkpoints.rmse_e, rel=1e-4)
    assert d["checkpoints"]["nadir"]["rmse_e_m"] == pytest.approx(ref.checkpoints.rmse_e, rel=1e-4)
    assert len(d["iterations"]) == len(ref.iterations)


def test_report_html_has_images_and_tables(orientation, calibration):
    for out in (orientation[0] / "result", calibration[1]):
        html = (out / "report.html").read_text()
        assert html.count("src='data:image/png;base64,") == 5
        for title in ("Residual vectors over the image, one panel per image", "Checkpoint error vectors over the scene",
                      "Residual histograms", "Correlation matrix", "Convergence"):
            assert title in html
        assert html.count("<table>") >= 3 and "<th>parameter</th>" in html
        assert "http" not in html.replace("http-equiv", "")                       # self-contained
        md = (out / "report.md").read_text()
        assert "## Parameters" in md and "## Checkpoints" in md and "| parameter | mode |" in md


def test_report_re_renders(env, orientation):
    base, _, p = env
    p["report"].result(0)
    md = (orientation[0] / "result" / "report.md").read_text()
    assert (base / "copy" / "report.md").read_text() == md and (base / "copy" / "report.html").exists()
    r = p["report_bad"].result(2)
    assert "no results.json (not a pbcal result folder)" in r.stderr


def test_run_calibration_and_history(calibration, env):
    job, out, run = calibration
    d = json.loads((out / "results.json").read_text())
    assert d["run"]["kind"] == "calibration" and d["run"]["images"] == ["pass0", "pass1"]
    assert d["statistics"]["chi2_pass"] and "flags" in d
    assert d["estimates"]["interior.df"]["mode"] == "free"
    b0 = d["estimates"]["ccd2.b0"]
    assert abs(b0["value"] - 2.6 * 7.1e-6) < 4 * b0["sigma"]                    # the field's truth
    n = len(d["parameters"])
    assert np.array(d["covariance_unscaled"]).shape == (n, n)
    assert len(rows(out / "residuals.csv")) == d["statistics"]["n_obs"]
    assert {r["image_id"] for r in rows(out / "checkpoints.csv")} == {"pass0", "pass1"}
    assert "recorded as run 1 of prism-nadir" in run.stderr
    h = env[2]["history"].result(0)
    assert "Calibration history of prism-nadir: 1 run(s)" in h.stdout


def test_existing_result_folder_needs_force(env, orientation, tmp_path, capsys):
    job = tmp_path / "prism"
    shutil.copytree(orientation[0], job)
    assert main(["run", str(job / "job.toml"), "-q"]) == 2
    assert "exists (use --force to replace it)" in capsys.readouterr().err
    (job / "result" / "results.json").write_text("{}")                 # edited since pbcal wrote it
    assert main(["run", str(job / "job.toml"), "-q", "--force", "--no-history"]) == 2
    assert "results.json changed since pbcal wrote it" in capsys.readouterr().err
    assert main(["run", str(job / "job.toml"), "-q", "--force", "--force", "--no-history"]) == 0
    assert json.loads((job / "result" / "results.json").read_text())["statistics"]["redundancy"] == 18
    assert [q.name for q in job.iterdir() if q.name.startswith(".")] == [".pbcal-manifest.json"]


def test_solve_failure_exit_3(orientation, tmp_path, capsys):
    job = orientation[0]
    text = (job / "job.toml").read_text().replace("max_iterations = 100", "max_iterations = 2")
    (tmp_path / "job.toml").write_text(text.replace('"observations.csv"', f'"{job}/observations.csv"')
                                       .replace('"ground.csv"', f'"{job}/ground.csv"'))
    assert main(["run", str(tmp_path / "job.toml"), "-q"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("pbcal: solve failed:") and "did not converge" in err and err.count("\n") == 1
    assert sorted(q.name for q in tmp_path.iterdir()) == ["job.toml"]


def test_bad_input_subprocess(env):
    base, _, p = env
    r = p["bad-scenario"].result(2)
    assert r.stderr == "pbcal: error: unknown scenario 'spot'; scenarios: prism, prism-calibration, strip, pleiades, jitter, ventoux\n"
    assert not (base / "x").exists()


@pytest.mark.parametrize("i", range(len(HELP)))
def test_help(i, capsys):
    cmd, word = HELP[i]
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: pbcal") and word in out
