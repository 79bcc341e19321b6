"""The command line as a user runs it: `python -m pbcal ...` in subprocesses (a few extra
bad-input cases in-process through cli.main)."""

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from pbcal.graphs.cli import main
from pbcal.scenarios.manifest import verify_manifest

REQUIRED = ("view", "distribution", "model", "seed", "n_gcp", "n_check", "chi2", "chi2_critical",
            "rmse_xs_px", "rmse_ys_px", "rmse_XL_m", "rmse_YL_m", "t_XL", "t_YL", "t_critical")
MODELS = {"K1", "K2", "J2-1", "J2-2", "ON1", "ON2", "P1", "P2"}


# run as subprocesses (each pays ~1 s of imports) ...
BAD_INPUT = {
    "scenario": (("orient", "spot"), "pbcal: error: unknown scenario 'spot'; built-in scenarios: prism"),
    "seeds-0": (("experiments", "prism", "--out", "{out}", "--seeds", "0"),
                "pbcal: error: --seeds must be at least 1"),
    "model": (("orient", "prism", "--model", "K3"), "argument --model: invalid choice: 'K3'"),
}
# ... and in-process through cli.main
BAD_INPUT_IN_PROCESS = {
    "scenario-experiments": (("experiments", "spot", "--out", "{out}"), "pbcal: error: unknown scenario 'spot'"),
    "first-seed": (("experiments", "prism", "--out", "{out}", "--first-seed", "-1"),
                   "pbcal: error: --first-seed must be non-negative"),
    "seed": (("orient", "prism", "--seed", "-3"), "pbcal: error: --seed must be non-negative"),
    "view": (("orient", "prism", "--view", "sideways"), "argument --view: invalid choice: 'sideways'"),
    "no-out": (("experiments", "prism"), "the following arguments are required: --out"),
    "conditions": (("experiments", "prism", "--out", "{out}", "--conditions", "real"), "invalid choice: 'real'"),
    "seeds-text": (("experiments", "prism", "--out", "{out}", "--seeds", "two"),
                   "argument --seeds: invalid int value"),
    "command": (("calibrate",), "argument command: invalid choice"),
    "unwritable": (("orient", "prism", "-q", "--out", "{blocker}/sub"), "pbcal: error: cannot write the output"),
}
HELP = {"help": (("--help",), "experiments"), "help-experiments": (("experiments", "--help"), "--seeds"),
        "help-orient": (("orient", "--help"), "--model")}


class Runs:
    """CLI runs started together (each `python -m pbcal` pays ~1 s of imports; running them
    side by side keeps the module fast); `get(name)` waits for one and returns
    (returncode, stdout, stderr, its folder)."""

    def __init__(self, base):
        self.base, self.procs = base, {}

    def start(self, name, *args):
        folder = self.base / name
        folder.mkdir()
        out, err = open(folder.parent / f"{name}.stdout", "w+"), open(folder.parent / f"{name}.stderr", "w+")
        argv = [a.format(out=folder / "out") for a in map(str, args)]
        self.procs[name] = (subprocess.Popen([sys.executable, "-m", "pbcal", *argv], stdout=out, stderr=err,
                                             text=True), out, err, folder)

    def get(self, name):
        proc, out, err, folder = self.procs[name]
        proc.wait(timeout=180)
        out.seek(0)
        err.seek(0)
        return proc.returncode, out.read(), err.read(), folder

    def close(self):
        for proc, out, err, _ in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            out.close()
            err.close()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    r = Runs(base)
    r.start("orient", "orient", "prism", "--model", "J2-1", "--view", "backward", "--out", "{out}")
    for name, (args, _) in {**BAD_INPUT, **HELP}.items():
        r.start(name, *args)
    yield r
    r.close()


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    """The experiment matrix over one seed and over two, run side by side (slow tests only)."""
    r = Runs(tmp_path_factory.mktemp("cli-experiments"))
    r.start("experiments1", "experiments", "prism", "--conditions", "ideal", "--out", "{out}", "-q")
    r.start("experiments2", "experiments", "prism", "--conditions", "ideal", "--out", "{out}", "--seeds", 2, "-q")
    yield r
    r.close()


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_experiments_writes_the_matrix(experiments):
    code, stdout, stderr, folder = experiments.get("experiments1")
    assert code == 0, stderr
    assert stdout == "" and stderr == ""                                  # -q: quiet
    out = folder / "out"
    assert sorted(p.name for p in out.iterdir()) == [".pbcal-manifest.json", "experiments.csv", "experiments.md"]  # no temp files

    rows = read_csv(out / "experiments.csv")
    assert len(rows) == 32
    assert set(REQUIRED) <= set(rows[0])
    assert {r["model"] for r in rows} == MODELS
    assert {r["view"] for r in rows} == {"backward", "nadir"}
    assert {r["seed"] for r in rows} == {"0"}
    assert sorted(int(r["experiment"]) for r in rows) == list(range(1, 33))
    combos = {(r["view"], r["distribution"], r["model"]) for r in rows}
    assert len(combos) == 32
    for r in rows:
        d = int(r["distribution"])
        assert (int(r["n_gcp"]), int(r["n_check"])) == {1: (14, 9), 2: (9, 14)}[d]
        red = int(r["redundancy"])
        assert red > 0
        # the CSV keeps every digit (the shortest text of the double)
        assert float(r["chi2_critical"]) == pytest.approx(stats.chi2.ppf(0.975, red), rel=1e-5)
        assert float(r["sigma0_sq"]) == pytest.approx(float(r["chi2"]) / red, rel=1e-4)
        for k in ("rmse_xs_px", "rmse_ys_px", "rmse_XL_m", "rmse_YL_m"):
            v = float(r[k])
            assert math.isfinite(v) and v > 0, (k, r)
        for k in ("chi2", "t_XL", "t_YL", "t_critical"):
            assert math.isfinite(float(r[k])), (k, r)
        assert float(r["t_critical"]) == pytest.approx(stats.t.ppf(0.975, int(r["n_check"]) - 1), rel=1e-5)

    md = (out / "experiments.md").read_text(encoding="utf-8")
    assert "## Adjustment" in md and "## Checkpoint accuracy" in md
    assert "| experiment | view | distribution | model |" in md
    assert md.count("\n| 1 | backward | 1 | K1 |") == 2           # one line in each table
    assert "Mean ± standard deviation" not in md                     # one seed: no summary


@pytest.mark.slow
def test_experiments_several_seeds(experiments):
    code, _, stderr, folder = experiments.get("experiments2")
    assert code == 0, stderr
    out = folder / "out"
    assert sorted(p.name for p in out.iterdir()) == [".pbcal-manifest.json", "experiments.csv", "experiments.md",
                                                     "experiments_summary.csv"]
    rows = read_csv(out / "experiments.csv")
    assert len(rows) == 64
    assert {r["seed"] for r in rows} == {"0", "1"}
    summary = read_csv(out / "experiments_summary.csv")
    assert len(summary) == 32
    for k in ("chi2", "rmse_XL_m", "rmse_YL_m", "t_XL"):
        assert f"{k}_mean" in summary[0] and f"{k}_std" in summary[0]
    by = {}
    for r in rows:
        by.setdefault(r["experiment"], []).append(float(r["rmse_XL_m"]))
    for s in summary:
        assert int(s["n_seeds"]) == 2
        vals = by[s["experiment"]]
        assert float(s["rmse_XL_m_mean"]) == pytest.approx(np.mean(vals), rel=1e-4)
        assert float(s["rmse_XL_m_std"]) == pytest.approx(np.std(vals, ddof=1), rel=1e-4, abs=1e-9)
    assert "Mean ± standard deviation" in (out / "experiments.md").read_text(encoding="utf-8")


def test_orient_is_a_job_run_with_the_result_folder_of_run(runs):
    """orient --out DIR keeps the job of `pbcal simulate prism` in DIR/job and the result folder
    of `pbcal run` in DIR/result (one result format), DIR a pbcal orient folder (its manifest
    lists both), and prints that folder's report.md."""
    code, stdout, stderr, folder = runs.get("orient")
    assert code == 0, stderr
    out = folder / "out"
    assert sorted(p.name for p in out.iterdir()) == [".pbcal-manifest.json", "job", "result"]
    assert verify_manifest(out) == [] and json.loads((out / ".pbcal-manifest.json").read_text())["kind"] == "orient"
    assert sorted(p.name for p in (out / "job").iterdir()) == [".pbcal-manifest.json", "ground.csv", "job.toml",
                                                               "observations.csv", "truth.json"]
    assert sorted(p.name for p in (out / "result").iterdir()) == [
        ".pbcal-manifest.json", "checkpoints.csv", "checkpoints.png", "checkpoints_multi_image.csv", "convergence.png",
        "correlation.png", "points.csv", "points.geojson", "report.html", "report.md", "residual_distribution.png",
        "residuals.csv", "residuals.png", "results.json"]
    assert stdout == (out / "result" / "report.md").read_text(encoding="utf-8")
    d = json.loads((out / "result" / "results.json").read_text(encoding="utf-8"))
    assert d["run"]["kind"] == "orientation" and d["run"]["job_file_from_result"] == "../job/job.toml"
    assert d["images"]["backward"]["platform"] == "J2-1"
    st = d["statistics"]
    assert st["n_gcp"] == 14 and st["n_checkpoints"] == 9 and st["redundancy"] == 18
    assert st["sigma0_sq"] == pytest.approx(st["vtpv"] / st["redundancy"], rel=1e-12)
    n = len(d["parameters"])
    assert n == 10                                                    # J2-1: 6 trajectory + 4 attitude
    cu, corr = np.array(d["covariance_unscaled"]), np.array(d["correlation"])
    for m in (cu, corr):
        assert m.shape == (n, n) and np.allclose(m, m.T, rtol=1e-9, atol=0)
    assert np.allclose(np.diag(corr), 1.0, rtol=0, atol=1e-12)
    assert np.all(np.abs(corr) <= 1.0 + 1e-12)
    assert np.all(np.diag(cu) > 0)
    for k, name in enumerate(d["parameters"]):
        e = d["estimates"][name]
        assert e["sigma"] == pytest.approx(np.sqrt(cu[k, k]), rel=1e-12)
        assert e["sigma_scaled"] == pytest.approx(e["sigma"] * np.sqrt(st["sigma0_sq"]), rel=1e-9)
    lo, hi = st["chi2_band_95"]
    assert hi == pytest.approx(stats.chi2.ppf(0.975, 18)) and lo == pytest.approx(stats.chi2.ppf(0.025, 18))
    assert st["chi2_pass"] == (lo <= st["vtpv"] <= hi)
    assert d["checkpoints"]["backward"]["n"] == 9


@pytest.mark.parametrize("name", list(BAD_INPUT))
def test_bad_input_exit_2(runs, name):
    code, _, stderr, folder = runs.get(name)
    assert code == 2, stderr
    assert "Traceback" not in stderr
    assert BAD_INPUT[name][1] in stderr
    assert stderr.startswith(("pbcal: error:", "usage: pbcal"))
    if stderr.startswith("pbcal: error:"):
        assert stderr.count("\n") == 1                                  # one line
    assert not (folder / "out").exists()                                # nothing written


@pytest.mark.parametrize("name", list(BAD_INPUT_IN_PROCESS))
def test_bad_input_exit_2_in_process(tmp_path, capsys, name):
    args, message = BAD_INPUT_IN_PROCESS[name]
    (tmp_path / "blocker").write_text("a file, not a folder")
    argv = [a.format(out=tmp_path / "out", blocker=tmp_path / "blocker") for a in args]
    try:
        code = main(argv)
    except SystemExit as exc:                                          # argparse
        code = exc.code
    stderr = capsys.readouterr().err
    assert code == 2, stderr
    assert message in stderr
    assert stderr.startswith(("pbcal: error:", "usage: pbcal"))
    if stderr.startswith("pbcal: error:"):
        assert stderr.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", list(HELP))
def test_help(runs, name):
    code, stdout, stderr, _ = runs.get(name)
    assert code == 0, stderr
    assert stdout.startswith("usage: pbcal") and HELP[name][1] in stdout


@pytest.mark.slow
def test_experiments_calibration_writes_per_parameter_table(tmp_path):
    out = tmp_path / "cal"
    r = subprocess.run([sys.executable, "-m", "pbcal", "experiments", "calibration", "--out", str(out),
                        "--seeds", "2", "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader((out / "calibration.csv").open()))
    cols = {"name", "block", "truth", "mean_estimate", "mean_sigma", "mean_normalised_error",
            "std_normalised_error", "seeds"}
    assert cols <= set(rows[0]) and len(rows) == 24
    df = next(r for r in rows if r["name"] == "interior.df")
    assert float(df["truth"]) == 3e-05 and int(df["seeds"]) == 2
    assert abs(float(df["mean_estimate"]) - 3e-05) < 4 * float(df["mean_sigma"])
    md = (out / "calibration.md").read_text()
    assert "Transfer to an independent scene" in md and "| calibrated |" in md
    assert (out / "calibration_report.json").exists() and (out / "calibration_report.md").exists()


@pytest.mark.parametrize("argv,word", [(("locate", "--help"), "--inverse"),
                                       (("experiments", "blunders", "--help"), "--seeds"),
                                       (("experiments", "consistency", "--help"), "--workers"),
                                       (("experiments", "--help"), "blunders")])
def test_wired_commands_help(capsys, argv, word):
    """Commands of other modules wired into the command line (locate, experiments
    blunders|consistency)."""
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: pbcal") and word in out


def test_locate_through_main(capsys):
    from realdata import PLEIADES
    assert main(["locate", str(PLEIADES[0]), "100", "200", "180", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    lon, lat = doc["lon_deg"], doc["lat_deg"]
    assert -180 <= lon <= 180 and -90 <= lat <= 90
    assert main(["locate", "/nonexistent.XML", "1", "1", "0"]) == 2
    assert "/nonexistent.XML: cannot read" in capsys.readouterr().err


@pytest.mark.slow
def test_experiments_preanalysis_writes_studies(tmp_path):
    import csv
    r = subprocess.run([sys.executable, "-m", "pbcal", "experiments", "preanalysis", "--out", str(tmp_path), "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    gcp = list(csv.DictReader((tmp_path / "preanalysis_gcp.csv").open()))
    spread = {int(g["n_gcp"]): float(g["mean_ground_sigma_m"]) for g in gcp if g["model"] == "ON1" and g["layout"] == "spread"}
    assert spread[6] > spread[9] > spread[23] > 0          # more, well spread GCPs: better
    inter = list(csv.DictReader((tmp_path / "preanalysis_interior.csv").open()))
    x0 = [i for i in inter if i["interior"].startswith("x0")]
    assert x0 and all(i["estimable"] == "False" for i in x0)   # principal point ~ boresight
    assert "## Interior parameter sets" in (tmp_path / "preanalysis.md").read_text()
