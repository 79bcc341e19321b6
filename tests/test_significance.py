"""Parameter significance and the datum (graphs.adjustment.significance,
graphs.builders.calibration_design.datum_parameters, graphs.output.significance_report) and the
correlation wording of the report (graphs.output.job_report): the t-value of each parameter
(Student, "The probable error of a mean"; Koch, "Parameter Estimation and Hypothesis Testing in
Linear Models" chapter 4) has the size it claims when sigma0 is far from 1; the simulated calibration
flags ccd0 theta and delta and names the datum CCD; the report explains a pair by the blocks the
job has."""

import json

import numpy as np
import pytest
from scipy import stats

from pbcal.factors.parameters import FIXED, FREE, WEIGHTED, ParameterBlock
from pbcal.graphs.adjustment.keys import BlockId, band_key, ccd_key
from pbcal.graphs.adjustment.significance import parameter_tests
from pbcal.graphs.builders.calibration_design import DATUM_CCD, datum_parameters
from pbcal.graphs.cli import main
from pbcal.graphs.output.job_report import _why, report_markdown


def test_t_value_of_free_and_weighted_parameters():
    block = ParameterBlock(("a", "b", "c"), [1.0, 5.0, 2.0], [FREE, WEIGHTED, FIXED], [np.nan, 0.5, np.nan])
    tests = parameter_tests({"blk": block}, {"blk.a": 0.3, "blk.b": 6.2, "blk.c": 2.0},
                            {"blk.a": 0.1, "blk.b": 0.4}, redundancy=12)
    crit = stats.t.ppf(0.975, 12)
    assert tests.critical == pytest.approx(crit) and tests.dof == 12 and set(tests.tests) == {"blk.a", "blk.b"}
    a, b = tests.tests["blk.a"], tests.tests["blk.b"]
    assert (a.prior_value, a.prior_sigma, a.t, a.significant) == (None, None, pytest.approx(3.0), True)
    assert (b.prior_value, b.prior_sigma, b.t, b.significant) == (5.0, 0.5, pytest.approx(3.0), True)
    weak = parameter_tests({"blk": block}, {"blk.a": 0.1, "blk.b": 5.2, "blk.c": 2.0},
                           {"blk.a": 0.1, "blk.b": 0.4}, redundancy=12)
    assert weak.not_significant() == ["blk.a", "blk.b"]                      # |t| 1.0 and 0.5 < 2.18
    none = parameter_tests({"blk": block}, {"blk.a": 0.3, "blk.b": 6.2, "blk.c": 2.0},
                           {"blk.a": float("nan"), "blk.b": 0.4}, redundancy=0)
    assert none.critical is None and none.tests["blk.a"].t is None and none.tests["blk.b"].significant is None


def test_t_test_has_its_size_with_sigma0_far_from_one():
    """A straight line y = p0 + p1 x with true p1 = 0, observations of sigma 3 given with the
    a-priori sigma 1 (sigma0 ~ 3): with the scaled sigma and t(r) the test rejects 5 % of the
    trials (binomial 99.9 % band); the unscaled sigma would reject about 41 % of them."""
    rng = np.random.default_rng(23)
    x = np.linspace(-1, 1, 8)
    A = np.column_stack([np.ones_like(x), x])
    r = len(x) - 2
    q = np.linalg.inv(A.T @ A)                      # unscaled covariance, a-priori sigma 1
    block = ParameterBlock(("p0", "p1"), [0.0, 0.0])
    n, rejected = 4000, 0
    for _ in range(n):
        y = 10.0 + rng.normal(0.0, 3.0, len(x))
        p = q @ A.T @ y
        s0 = np.sqrt(np.sum((y - A @ p) ** 2) / r)
        tests = parameter_tests({"line": block}, {"line.p0": p[0], "line.p1": p[1]},
                                {"line.p0": s0 * np.sqrt(q[0, 0]), "line.p1": s0 * np.sqrt(q[1, 1])}, r)
        rejected += tests.tests["line.p1"].significant
    lo, hi = stats.binom.ppf([0.0005, 0.9995], n, 0.05)
    assert lo <= rejected <= hi


def _ccd(modes, i):
    names = ("a0", "b0", "py", "theta", "delta")
    return BlockId("ccd", "cam", ccd_key(i), False, i), ParameterBlock(names, np.zeros(5), modes)


def test_datum_ccd_and_reference_band():
    free, fixed = [FREE] * 5, [FIXED] * 4 + [FREE]
    blocks = [_ccd(free, 0), _ccd(fixed, 1), _ccd(free, 2)]
    datum = datum_parameters(blocks)
    assert sorted(datum) == sorted(f"ccd1.{n}" for n in DATUM_CCD) and "datum CCD 1 of camera cam" in datum["ccd1.a0"]
    assert datum_parameters([_ccd([FIXED] * 5, 0), _ccd([FIXED] * 5, 1)]) == {}     # nothing estimated: no datum
    names = ("shift_x", "shift_y", "rotation", "scale")
    bands = [(BlockId("band", "cam", band_key(b), False, band=nm), ParameterBlock(names, np.zeros(4), modes))
             for b, (nm, modes) in enumerate((("PAN", [FIXED] * 4), ("B", [FREE] * 4)))]
    assert sorted(datum_parameters(bands)) == sorted(f"band_PAN.{n}" for n in names)


@pytest.fixture(scope="module")
def calibration(simulated_job, tmp_path_factory):
    folder = simulated_job.copy("prism-calibration", tmp_path_factory.mktemp("significance") / "cal", solved=True)
    return folder, json.loads((folder / "result" / "results.json").read_text())


def test_calibration_flags_theta_and_delta_and_names_the_datum(calibration):
    folder, doc = calibration
    est, sig = doc["estimates"], doc["significance"]
    r = doc["statistics"]["redundancy"]
    assert sig["dof"] == r and sig["t_critical"] == pytest.approx(stats.t.ppf(0.975, r))
    for k, e in est.items():
        if e["mode"] == "fixed":
            assert e["t"] is None and e["fixed_by"] in ("datum", "job")
            continue
        ref = e["prior_value"] if e["mode"] == "weighted" else 0.0
        assert e["t"] == pytest.approx((e["value"] - ref) / e["sigma_scaled"])
        assert e["significant"] == (abs(e["t"]) > sig["t_critical"]) and (k in sig["not_significant"]) == \
            (not e["significant"])
    job = (folder / "job.toml").read_text()
    bx = est["mounting.bX"]                         # the prior as the sensor's calibration block gives it
    assert bx["mode"] == "weighted" and bx["prior_sigma"] > 0 and bx["prior_value"] != bx["value"]
    x0 = est["trajectory[pass0].X0"]
    assert f"value = {x0['prior_value']!r}, sigma = {x0['prior_sigma']!r}" in job
    # the near-singular pair of issue 23: not significant, highly correlated, and said so
    assert {"ccd0.theta", "ccd0.delta"} <= set(sig["not_significant"])
    assert any({c["a"], c["b"]} == {"ccd0.a0", "ccd0.theta"} for c in doc["correlations_above_threshold"])
    assert any(f.startswith(f"{sum(est[k]['mode'] == 'free' for k in sig['not_significant'])} free parameter(s) "
                            "not significant") and "ccd0.theta" in f and "drop them from the model" in f
               for f in doc["flags"])
    assert sorted(doc["datum"]["parameters"]) == sorted(f"ccd1.{n}" for n in DATUM_CCD)
    assert est["ccd1.theta"]["fixed_by"] == "datum" and est["ccd1.dx"]["fixed_by"] == "job"
    assert "ccd1.delta" not in doc["datum"]["parameters"] and est["ccd1.delta"]["mode"] == "free"
    md = (folder / "result" / "report.md").read_text()
    assert "## Parameter significance and datum" in md
    assert "- ccd0.theta (free): t " in md and "drop it from the model" in md
    assert "ccd1.a0, ccd1.b0, ccd1.py, ccd1.theta fixed as the datum CCD 1 of camera" in md
    line = next(x for x in md.splitlines() if x.startswith("| ccd0.theta | free |"))
    assert line.endswith(f"| {est['ccd0.theta']['t']:.2f} | NO |")
    bx_row = next(x for x in md.splitlines() if x.startswith("| mounting.bX | weighted |"))
    assert f"| {bx['prior_sigma'] * 206264.80624709636:.3g} arcsec |" in bx_row and bx_row.endswith("| yes |")


def test_folder_of_an_earlier_version_still_renders(calibration):
    """A results.json written before the significance entries: the report says they are absent."""
    _, doc = calibration
    old = {k: v for k, v in doc.items() if k not in ("significance", "datum", "correlation_threshold")}
    old["estimates"] = {k: {n: x for n, x in e.items() if n not in ("prior_value", "prior_sigma", "t", "significant",
                                                                  "fixed_by")} for k, e in doc["estimates"].items()}
    md = report_markdown(old)
    assert "## Parameter significance and datum\n\nNot in this result folder (written by an earlier pbcal version)" in md
    assert "pair(s) of parameters with |rho| above the job's correlation threshold, all shown;" in md


def test_correlation_count_and_limit_apart(calibration):
    _, doc = calibration
    n = len(doc["correlations_above_threshold"])
    assert doc["correlation_threshold"] == 0.9 and n > 0
    md = report_markdown(doc)
    assert f"{n} pair(s) of parameters with |rho| > 0.9, all shown; such a pair is not separable" in md
    many = dict(doc, correlations_above_threshold=doc["correlations_above_threshold"] * 3)
    assert f"{3 * n} pair(s) of parameters with |rho| > 0.9, the 20 largest shown;" in report_markdown(many)
    assert any(f.startswith(f"{n} pair(s) of parameters with |rho| > 0.9; highest") for f in doc["flags"])


def test_attitude_pairs_explained_by_the_blocks_the_job_has():
    att = {"kind": "attitude", "unit": "rad", "mode": "weighted"}
    est = {"attitude[a].roll0": {**att, "owner": "a"}, "attitude[b].roll0": {**att, "owner": "b"},
           "interior.x0": {"kind": "interior", "owner": "cam", "unit": "m", "mode": "weighted"}}
    assert _why("attitude[a].roll0", "attitude[b].roll0", est) == "attitudes of two images"
    assert _why("attitude[a].roll0", "interior.x0", est) == "principal point and attitude"
    est["mounting.bX"] = {"kind": "mounting", "owner": "cam", "unit": "rad", "mode": "free"}
    assert _why("attitude[a].roll0", "attitude[b].roll0", est) == "boresight and attitude"
    est["mounting.bX"]["mode"] = "fixed"
    assert _why("attitude[a].roll0", "attitude[b].roll0", est) == "attitudes of two images"


def test_strip_report_without_mounting_says_no_boresight(simulated_job, tmp_path):
    folder = simulated_job.copy("strip", tmp_path / "strip", solved=True)
    doc = json.loads((folder / "result" / "results.json").read_text())
    assert not any(e["kind"] == "mounting" and e["mode"] != "fixed" for e in doc["estimates"].values())
    md = (folder / "result" / "report.md").read_text()
    assert "boresight and attitude" not in md and "- attitudes of two images: the attitudes" in md
    assert "Datum: no camera parameter is fixed by a datum rule; the object-space datum is given by the " \
           f"{doc['datum']['n_gcp']} GCP(s)" in md
