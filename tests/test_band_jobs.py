"""Multi-band cameras in job files and on the command line: [[sensor.bands]], the
observations' band column, band-alignment specs in [camera], the job of the simulated
multispectral field run end to end, the refusals of bad band input, and `pbcal experiments
bands`."""

import csv
import json

import numpy as np
import pytest

from pbcal.graphs.adjustment.result import solve_adjustment
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.cli import main
from pbcal.graphs.jobs.load import load_job
from pbcal.graphs.jobs.schema import Doc, sensor_of
from pbcal.graphs.experiments.simulate import write_multispectral_job
from pbcal.scenarios.multispectral import multispectral_camera, sensor_definition


@pytest.fixture(scope="module")
def job_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("msjob")
    write_multispectral_job(str(d), seed=3)
    return d


def test_sensor_definition_is_the_simulated_camera():
    _, cam = sensor_of(Doc("job.toml"), sensor_definition())
    ref = multispectral_camera()
    assert cam.band_names == ref.band_names
    for b in range(len(ref.band_names)):
        a, r = cam.band_camera(b), ref.band_camera(b)
        assert a.layout == r.layout and a.n_lines == r.n_lines
        assert a.line_period == pytest.approx(r.line_period) and a.line_delay == pytest.approx(r.line_delay)


def test_multispectral_job_recovers_the_band_alignment(job_dir):
    loaded = load_job(str(job_dir / "job.toml"))
    res = solve_adjustment(assemble(loaded.adjustment))
    truth = json.loads((job_dir / "truth.json").read_text())
    est, sig = res.estimates(), res.sigmas()
    z = [(est[k][0] - v) / sig[k] for k, v in truth.items() if k.startswith("band_")]
    assert len(z) == 16 and max(map(abs, z)) < 3.5, z
    rows = [r for r in res.ccd_residuals if "band" in r]
    assert {r["band"] for r in rows} == {"PAN", "B", "G", "R", "NIR"}


def _edited(job_dir, tmp_path, edit_job=None, edit_obs=None):
    d = tmp_path / "job"
    d.mkdir()
    for name in ("ground.csv", "truth.json"):
        (d / name).write_bytes((job_dir / name).read_bytes())
    text = (job_dir / "job.toml").read_text()
    (d / "job.toml").write_text(edit_job(text) if edit_job else text)
    obs = (job_dir / "observations.csv").read_text()
    (d / "observations.csv").write_text(edit_obs(obs) if edit_obs else obs)
    return d / "job.toml"


def _run_error(job, tmp_path, capsys):
    code = main(["run", str(job), "-q", "--no-history", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("pbcal: error: ") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()
    return err


def _first_row_band(obs, band):
    lines = obs.splitlines()
    parts = lines[1].split(",")
    parts[-1] = band
    return "\n".join([lines[0], ",".join(parts)] + lines[2:]) + "\n"


BAD = {
    "unknown band": (None, lambda o: _first_row_band(o, "SWIR"), ["observations.csv", "line 2", "unknown band 'SWIR'",
                                                                 "PAN, B, G, R, NIR"]),
    "band key typo": (lambda t: t.replace('line_delay_s = ', 'line_delay = ', 1), None,
                      ["sensor.bands[0]", "line_delay"]),
    "comma in band name": (lambda t: t.replace('name = "G"', 'name = "G,1"', 1), None, ["sensor.bands[1].name",
                                                                                     "not a band name"]),
    "repeated band": (lambda t: t.replace('name = "G"', 'name = "B"', 1), None, ["repeated band names"]),
    "unknown band spec": (lambda t: t.replace("[camera]", "[camera]\nband_SWIR = {shift_x = \"free\"}", 1), None,
                          ["camera.band_SWIR", "unknown key"]),
    "reference band free": (lambda t: t.replace("[camera]", "[camera]\nband_PAN = {shift_y = \"free\"}", 1), None,
                            ["datum of the band alignment"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_band_input(job_dir, tmp_path, capsys, case):
    edit_job, edit_obs, pieces = BAD[case]
    err = _run_error(_edited(job_dir, tmp_path, edit_job, edit_obs), tmp_path, capsys)
    for p in pieces:
        assert p in err, err


def test_band_delay_sanity_bound(job_dir, tmp_path, capsys):
    job = _edited(job_dir, tmp_path, lambda t: t.replace("line_delay_s = 0.1", "line_delay_s = 100.1", 1))
    err = _run_error(job, tmp_path, capsys)
    assert "sensor.bands[0].line_delay_s" in err and "sanity range" in err


def test_band_column_on_a_single_band_camera(simulated_job, tmp_path, capsys):
    obs = simulated_job.copy("prism-calibration", tmp_path / "cal") / "observations.csv"
    lines = obs.read_text().splitlines()
    obs.write_text("\n".join([lines[0] + ",band", lines[1] + ",NIR"] + [x + "," for x in lines[2:]]) + "\n")
    err = _run_error(tmp_path / "cal" / "job.toml", tmp_path, capsys)
    assert "unknown band 'NIR'" in err and "single-band camera" in err


def test_empty_band_is_the_reference_band(job_dir, tmp_path):
    job = _edited(job_dir, tmp_path, edit_obs=lambda o: o.replace(",PAN\n", ",\n"))
    loaded = load_job(str(job))
    m = next(iter(loaded.adjustment.images)).measurements
    assert np.sum(m.band == 0) > 0 and set(np.unique(m.band)) == {0, 1, 2, 3, 4}


def test_point_measured_twice_in_one_band(job_dir, tmp_path, capsys):
    def dup(o):
        lines = o.splitlines()
        return "\n".join(lines + [lines[1]]) + "\n"
    err = _run_error(_edited(job_dir, tmp_path, edit_obs=dup), tmp_path, capsys)
    assert "measured twice in image pass0 band PAN" in err


def test_experiments_bands_writes_its_tables(tmp_path, capsys):
    out = tmp_path / "bands"
    assert main(["experiments", "bands", "-o", str(out), "--seeds", "2", "-q"]) == 0
    with open(out / "bands.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:8] == ["band", "parameter", "truth", "mean_estimate", "mean_sigma", "mean_norm_err",
                                 "std_norm_err", "max_abs_norm_err"] and "seeds" in rows[0]
    assert len(rows) == 16 and {r["seeds"] for r in rows} == {"2"}
    with open(out / "registration.csv") as f:
        reg = list(csv.DictReader(f))
    assert [r["band"] for r in reg] == ["B", "G", "R", "NIR"]
    for r in reg:
        assert float(r["misreg_before_px"]) > 0.5 and float(r["misreg_after_px"]) < 0.12
    assert "ZY-3" in (out / "bands.md").read_text()
    assert main(["experiments", "bands", "-o", str(out), "--seeds", "2", "-q"]) == 2       # no --force
    assert main(["experiments", "bands", "-o", str(tmp_path / "b1"), "--seeds", "1", "-q"]) == 2
    capsys.readouterr()


JITTER_TABLE = """
[images.jitter]
knot_spacing_s = 0.25
psd_rad2_per_hz = 2.4e-12
corner_hz = 2.0
"""


def test_calibration_job_with_jitter(job_dir, tmp_path):
    """[images.jitter] in a calibration job: knots on every orbit-attitude image, seen
    through the band-to-band features, estimated with the band alignment; the truth has no
    jitter, so the knots are zero within their covariance and the alignment is recovered as
    without them."""
    from pbcal.factors.jitter import JITTER

    def add_jitter(text):                 # after each image's [images.parameters] table
        return text.replace("\n[[images]]", JITTER_TABLE + "\n[[images]]").replace(
            "\n[[observations]]", JITTER_TABLE + "\n[[observations]]").replace(JITTER_TABLE, "", 1)
    job = _edited(job_dir, tmp_path, add_jitter)
    assert job.read_text().count("[images.jitter]") == 2
    loaded = load_job(str(job))
    assert all(img.jitter is not None for img in loaded.adjustment.images)
    res = solve_adjustment(assemble(loaded.adjustment))
    assert res.converged
    # no jitter in the truth: the knot priors add far less than their rows to v'Pv, which
    # lowers sigma0^2 below the chi-square interval, and the report says so
    notes = [f for f in res.flags if "knot prior rows" in f]
    assert len(notes) == 2 and all("weaker than stated" in f for f in notes)
    for img in loaded.adjustment.images:
        idx = [i for i, p in enumerate(res.parameter_ids) if p.block.kind == JITTER and p.block.owner == img.name]
        assert len(idx) == 2 * img.jitter.spline.n_knots
        e = np.array([res.estimates()[res.parameter_ids[i].label][0] for i in idx])
        nees = e @ np.linalg.solve(res.covariance[np.ix_(idx, idx)], e) / len(idx)
        assert 0.2 < nees < 2.0, nees
    truth = json.loads((job_dir / "truth.json").read_text())
    est, sig = res.estimates(), res.sigmas()
    z = [(est[k][0] - v) / sig[k] for k, v in truth.items() if k.startswith("band_")]
    assert len(z) == 16 and max(map(abs, z)) < 3.5, z


def test_orientation_job_refuses_jitter(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism", tmp_path / "p") / "job.toml"
    job.write_text(job.read_text() + JITTER_TABLE)
    err = _run_error(job, tmp_path, capsys)
    assert "images[0].jitter" in err and "one-image strip job" in err
