"""Every human-readable output quotes a parameter in the one unit table
(graphs.adjustment.units): analysis.md, the `pbcal history` table, bands.md, the flags and a
line-time offset in microseconds; the JSON keeps SI with the unit named."""

import json
import re

import numpy as np
import pytest

from pbcal.graphs.adjustment.units import ARCSEC_PER_RAD, display_unit, shown, sigma_text
from pbcal.graphs.cli import main
from pbcal.graphs.experiments.band_runs import BANDS_COLUMNS, BandConfig, band_markdown
from pbcal.graphs.history.store import compare, history_text


def test_time_offset_in_microseconds_and_band_shifts_in_micrometres():
    assert display_unit("time_offset", "dt", "s") == {"unit": "µs", "factor": 1e6, "sigma_unit": "µs",
                                                      "sigma_factor": 1e6}
    assert display_unit("band", "shift_y", "m")["unit"] == "µm" and display_unit("band", "rotation", "rad")["unit"] \
        == "arcsec"
    e = {"value": -1.1e-07, "sigma": 1.0e-4, "sigma_scaled": 1.07e-4, "display": display_unit("time_offset", "dt", "s")}
    assert shown(e) == ("0 µs", "100 µs", "107 µs")          # the Pleiades product's dt, not "-1.1e-07 s"


def test_analysis_markdown_in_display_units(simulated_job, tmp_path):
    job = simulated_job.copy("prism-calibration", tmp_path / "cal") / "job.toml"
    assert main(["analyze", str(job), "--out", str(tmp_path / "an"), "-q"]) == 0
    doc = json.loads((tmp_path / "an" / "analysis.json").read_text())
    md = (tmp_path / "an" / "analysis.md").read_text()
    theta = doc["parameters"]["ccd0.theta"]
    assert theta["unit"] == "rad" and theta["display"]["sigma_unit"] == "arcsec"          # JSON: SI, unit named
    assert f"| ccd0.theta | {sigma_text(theta['sigma'] * ARCSEC_PER_RAD)} | arcsec |" in md
    py = doc["parameters"]["ccd0.py"]
    assert f"| ccd0.py | {sigma_text(py['sigma'] * py['display']['sigma_factor'])} | ppm |" in md
    assert not re.search(r"\| (rad|m-2) \|", md)
    n = len(doc["correlations_above_threshold"])
    assert f"{n} pair(s) of parameters with |rho| > {doc['correlation_threshold']:g}:" in md


def _run(i, values, sigma):
    return {"id": i, "utc": f"2026-01-0{i}T00:00:00+00:00", "job_name": f"cal{i}", "sigma0_sq": 1.0, "n_obs": 100,
            "parameters": list(values), "result_dir": None,
            "identity": {"ccd2.b0": {"kind": "ccd"}, "mounting.bX": {"kind": "mounting"}},
            "estimate": lambda n: (values[n], sigma[n])}


def test_history_table_in_display_units():
    sig = {"ccd2.b0": 1e-6, "mounting.bX": 1e-5}
    old = _run(1, {"ccd2.b0": 1.0e-5, "mounting.bX": 1.5e-4}, sig)
    new = _run(2, {"ccd2.b0": 1.2e-5, "mounting.bX": 1.6e-4}, sig)
    text = history_text("prism-nadir", [old, new], compare(old, new), old, new, 0.05)
    b0 = next(x for x in text.splitlines() if x.startswith("ccd2.b0"))
    assert b0.split()[1:6] == ["µm", "10.0", "12.0", "2", "1.41"]
    bx = next(x for x in text.splitlines() if x.startswith("mounting.bX")).split()
    assert bx[1] == "arcsec" and float(bx[2]) == pytest.approx(1.5e-4 * ARCSEC_PER_RAD, abs=0.05)
    assert "0.00015" not in text and "1e-05" not in text


def test_bands_markdown_has_a_unit_column():
    row = dict(zip(BANDS_COLUMNS, ("B", "shift_y", 2.0e-6, 2.1e-6, 1.0e-7, 0.5, 1.0, 2.0, 0, 20)))
    rot = dict(row, parameter="rotation", truth=1e-5, mean_estimate=1.1e-5, mean_sigma=1e-6)
    md = band_markdown([row, rot], [], BandConfig())
    assert "| band | parameter | unit | truth | mean_estimate | mean_sigma |" in md
    assert "| B | shift_y | µm | 2.00 | 2.10 | 0.1 |" in md
    assert f"| B | rotation | arcsec | {1e-5 * ARCSEC_PER_RAD:.2f} | {1.1e-5 * ARCSEC_PER_RAD:.2f} |" in md


def test_weak_prior_flag_in_display_units(simulated_job, tmp_path):
    folder = simulated_job.copy("prism-calibration", tmp_path / "cal", solved=True)
    doc = json.loads((folder / "result" / "results.json").read_text())
    flag = next(f for f in doc["flags"] if f.startswith("mounting.dX is not determined beyond its prior"))
    e = doc["estimates"]["mounting.dX"]
    assert flag.endswith(f"(sigma {sigma_text(e['sigma'])} m vs prior {sigma_text(e['prior_sigma'])} m)")
    assert np.isfinite(e["sigma"]) and e["display"]["unit"] == "m"
