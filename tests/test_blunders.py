"""Blunders in a run (graphs.analysis.reliability, graphs.output.blunders): the redundancy
numbers, Baarda w and MDB of every observation from the structured solver
(schur.SchurSystem.observation_cofactors) against the Bayes tree's (factor_redundancies), their
sum with the priors' share against the redundancy; residuals.csv and its earlier names; the
suspect observations, data snooping on an Adjustment (`[solver] snooping = true`) and the
robust weights. Baarda, "A testing procedure for use in geodetic networks" (1968).

The must-show case: the simulated strip with 30 px added to one GCP observation: the w-test
names it (largest |w| in residuals.csv and in the report's verdict), chi-square fails; with
snooping it is removed first and chi-square passes."""

import csv
import dataclasses
import json

import gtsam
import numpy as np
import pytest
from scipy import stats

from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.adjustment.optimizer import GraphSystem
from pbcal.graphs.adjustment.result import solve_adjustment
from pbcal.graphs.adjustment.variables import Solution
from pbcal.graphs.analysis import reliability as R
from pbcal.graphs.builders.calibration import calibration_adjustment
from pbcal.graphs.builders.strip import strip_adjustment, triplet_job
from pbcal.graphs.cli import main
from pbcal.graphs.adjustment.ground import GroundPoints
from pbcal.graphs.experiments.band_runs import BandConfig, band_job
from pbcal.graphs.experiments.jitter_runs import PRIOR_SIGMA_PX, jitter_adjustment, jitter_series
from pbcal.graphs.experiments.simulate import SIMULATED_JOBS
from pbcal.graphs.output.blunders import CRITICAL_W, blunder_entries, residual_rows
from pbcal.graphs.output.result_folder import REQUIRED_COLUMNS, read_csv
from pbcal.scenarios.manifest import refresh_manifest
from pbcal.scenarios.jitter import IFOV, simulate_jitter_scene, sinusoid
from pbcal.scenarios.multispectral import simulate_band_field
from pbcal.scenarios.triplet import simulate_triplet_strip

BLUNDER_PX = 30.0


def _strip(robust=None):
    adj = strip_adjustment(triplet_job(simulate_triplet_strip(0, n_points=60), "rich", "shared", interior="free"))
    return dataclasses.replace(adj, robust=robust)


def _jitter():
    """A staggered scene with jitter knots whose loose-survey parallax points are made tie
    points (as tests/test_schur.py): observations read the 4 knots of their support."""
    scene = simulate_jitter_scene(sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0)), 1, n_lines=1200, tie_every=10)
    adj = jitter_adjustment(scene, jitter_series(scene, 8.0, PRIOR_SIGMA_PX * IFOV))
    g = adj.ground
    keep = [i for i, p in enumerate(g.ids) if np.max(g.sigma[i]) < 1.0 or p in adj.check_ids]
    ground = GroundPoints([g.ids[i] for i in keep], np.asarray(g.X)[keep], np.asarray(g.sigma)[keep])
    return dataclasses.replace(adj, ground=ground, gcp_ids=[p for p in adj.gcp_ids if p in ground.ids])


CASES = {"strip": lambda: _strip(),
         "jitter knots": _jitter,
         "robust strip": lambda: _strip(gtsam.noiseModel.mEstimator.Huber.Create(0.5)),
         "band-to-band": lambda: calibration_adjustment(band_job(simulate_band_field(0), BandConfig(camera="joint")))}


@pytest.mark.parametrize("name", list(CASES))
def test_structured_reliability_equals_bayes_tree(name):
    """r per coordinate, w and MDB from the Schur system equal those of GTSAM's QR Bayes tree
    (one joint marginal per point) to 1e-8; sum r_i + the priors' share = the redundancy."""
    asm = assemble(CASES[name]())
    res = solve_adjustment(asm)
    sol = res.solution
    assert type(sol.system).__name__ == "SchurSystem"
    t = R.observation_tests(sol)
    if name == "jitter knots":
        _dense_check(asm, sol, t)
        return
    graph_sol = Solution(asm.graph, sol.values, GraphSystem(sol.system.graph, sol.ordering, True, {},
                                                            sol.values.zeroVectors()),
                         sol.ordering, sol.variables, asm.point_keys, asm.batches)
    ref = R.observation_tests(graph_sol, factors=R.factor_redundancies(graph_sol))
    print(f"{name}: {len(t.rows)} observations, sum r {t.r.sum():.6f} + priors {t.prior_redundancy:.6f} = "
          f"{t.r.sum() + t.prior_redundancy:.6f}, redundancy {res.redundancy}; "
          f"max |r - r_BT| {np.abs(t.r_xy - ref.r_xy).max():.1e}")
    np.testing.assert_allclose(t.r_xy, ref.r_xy, atol=1e-8)
    np.testing.assert_allclose(t.w, ref.w, atol=1e-8 * max(1.0, np.abs(ref.w).max()))
    np.testing.assert_allclose(t.mdb_px, ref.mdb_px, rtol=1e-8)
    assert t.prior_redundancy == pytest.approx(ref.prior_redundancy, abs=1e-8)
    assert t.r.sum() + t.prior_redundancy == pytest.approx(res.redundancy, abs=1e-6)
    assert t.vtpv == pytest.approx(res.chi2.vtpv, rel=1e-9)
    assert np.all((t.r_xy > 0) & (t.r_xy < 1))


def _dense_check(asm, sol, t):
    """(The jitter job, where the QR Bayes tree of the bulk linearization reports an
    indeterminate system.) The observations' 2x2 blocks of I - A (A'A)^-1 A' of the whole whitened system (GTSAM's
    linearization of the factor graph, observation factors first in batch order) against
    the structured ones, and sum r_i + the priors' share against rows - unknowns."""
    A, _ = asm.graph.linearize(sol.values).jacobian()
    U, _ = np.linalg.qr(A)                      # A (A'A)^-1 A' = U U', without squaring the condition
    Q = np.eye(A.shape[0]) - U @ U.T
    n = len(t.rows)
    blocks = np.array([Q[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(n)])
    # the structured path works on the normal equations (condition squared): r agrees to 2.3e-7
    # absolute, where r is ~1e-7 (coordinates the knots absorb almost entirely)
    np.testing.assert_allclose(t.r_xy, np.diagonal(blocks, axis1=1, axis2=2), atol=1e-6)
    assert t.prior_redundancy == pytest.approx(np.trace(Q[2 * n:, 2 * n:]), abs=1e-5)
    assert t.r.sum() + t.prior_redundancy == pytest.approx(A.shape[0] - A.shape[1], abs=1e-5)


def test_robust_weights_column_and_list():
    """With a Huber kernel (c = 0.5 sigma) the weight column is min(1, c / u), u the norm of
    the observation's whitened residual; the down-weighted list holds those below 1, lowest first."""
    adj = _strip(gtsam.noiseModel.mEstimator.Huber.Create(0.5))
    res = solve_adjustment(assemble(adj))
    rows = residual_rows(res, kernel=adj.robust)
    sigma = np.concatenate([b.sigma / b.pixel_size for _, b, _ in res.solution.batches])
    u = np.hypot([r["v_line_px"] for r in rows], [r["v_column_px"] for r in rows]) / sigma
    np.testing.assert_allclose([r["weight"] for r in rows], np.minimum(1.0, 0.5 / u), rtol=1e-9)
    down = blunder_entries(rows, "Huber", None)["downweighted_observations"]
    assert len(down) == int(np.sum(u > 0.5)) > 0
    assert [d["weight"] for d in down] == sorted(d["weight"] for d in down)
    assert all(r["weight"] == 1.0 for r in residual_rows(solve_adjustment(assemble(_strip()))))


def test_tie_point_left_in_one_image_is_dropped_with_a_note():
    """A tie point whose observations are removed from every image but one cannot be
    intersected: its last observation is dropped too, with a note, and the adjustment assembles."""
    adj = _strip()
    img = adj.images[0]
    tie = next(p for p in img.measurements.point_ids if p not in adj.gcp_ids)
    removals = {o.name: {i for i, p in enumerate(o.measurements.point_ids) if p == tie} for o in adj.images[1:]}
    assert any(removals.values())
    out, notes, kept = R.without_measurements(adj, removals)
    assert notes == [f"tie point {tie} is left in one image ({img.name}): its remaining observations are dropped, "
                     f"a tie point needs two or more images"]
    assert all(tie not in i.measurements.point_ids for i in out.images)
    assert [img.measurements.point_ids[r] for r in kept[img.name]] == out.images[0].measurements.point_ids
    assert tie not in assemble(out).point_keys          # assembled without it, no error


@pytest.fixture(scope="module")
def blunder_runs(tmp_path_factory):
    """The simulated strip (pbcal simulate strip, seed 0) with BLUNDER_PX added to the column
    of one GCP observation, run without and with [solver] snooping = true."""
    base = tmp_path_factory.mktemp("blunder")
    job = SIMULATED_JOBS["strip"](str(base / "job"), 0)
    path = base / "job" / "observations.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    k = next(i for i, r in enumerate(rows) if r["point_id"].startswith("G"))
    rows[k]["column"] = repr(float(rows[k]["column"]) + BLUNDER_PX)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    text = open(job).read()
    assert "[solver]" in text
    snoop = base / "job" / "snooping.toml"
    snoop.write_text(text.replace("[solver]", "[solver]\nsnooping = true"))
    out = {}
    for name, j in (("plain", job), ("snooping", str(snoop))):
        assert main(["run", j, "--out", str(base / name), "--no-history", "-q"]) == 0
        out[name] = base / name
    return rows[k], out


def test_blunder_named_in_residuals_and_report(blunder_runs):
    bad, out = blunder_runs
    doc = json.loads((out["plain"] / "results.json").read_text())
    res = read_csv(str(out["plain"] / "residuals.csv"))
    top = max(res, key=lambda r: abs(r["w"]))
    print(f"blunder {BLUNDER_PX} px on {bad['point_id']} in {bad['image_id']}: largest |w| {abs(top['w']):.2f} "
          f"({top['point_id']} in {top['image_id']}), chi2 {doc['statistics']['vtpv']:.1f} in "
          f"{doc['statistics']['chi2_band_95']}: pass {doc['statistics']['chi2_pass']}; "
          f"{len(doc['suspect_observations'])} suspect(s)")
    assert (top["image_id"], top["point_id"], top["column"]) == (bad["image_id"], bad["point_id"],
                                                                  float(bad["column"]))
    assert doc["statistics"]["chi2_pass"] is False and abs(top["w"]) > CRITICAL_W
    sus = doc["suspect_observations"][0]
    assert (sus["image_id"], sus["point_id"], sus["w"]) == (bad["image_id"], bad["point_id"], top["w"])
    report = (out["plain"] / "report.md").read_text()
    assert f"FAIL; suspect observation: point {bad['point_id']} in image {bad['image_id']}" in report
    assert "## Suspect observations (w-test)" in report
    assert abs(top["redundancy"] - (top["r_line"] + top["r_column"])) < 1e-12
    assert top["camera"] == bad["image_id"].rstrip("0123456789") and top["band"] == ""     # forward0: forward


def test_snooping_removes_the_blunder_and_chi_square_passes(blunder_runs):
    bad, out = blunder_runs
    doc = json.loads((out["snooping"] / "results.json").read_text())
    s = doc["snooping"]
    first = s["removed"][0]
    print(f"snooping: {s['solves']} solves, removed " + ", ".join(f"{r['point_id']}/{r['image_id']} w {r['w']:.2f}"
                                                                  for r in s["removed"])
          + f"; chi2 per solve {s['chi2_pass_per_solve']}, sigma0^2 per solve "
          + ", ".join(f"{v:.4f}" for v in s["sigma0_sq_per_solve"]))
    assert (first["image_id"], first["point_id"], first["column"]) == (bad["image_id"], bad["point_id"],
                                                                        float(bad["column"]))
    assert s["chi2_pass_per_solve"][0] is False and s["chi2_pass_per_solve"][1] is True
    assert doc["statistics"]["chi2_pass"] is True and s["solves"] == len(s["removed"]) + 1
    res = read_csv(str(out["snooping"] / "residuals.csv"))
    assert not any((r["image_id"], r["point_id"], r["column"]) == (bad["image_id"], bad["point_id"],
                                                                   float(bad["column"])) for r in res)
    assert len(s["removed"]) == 1 and s["familywise_alpha"] == 0.05       # the blunder, and no good observation
    n = doc["blunder_test"]["n_observations"]
    assert s["critical"] == pytest.approx(stats.norm.isf(-np.expm1(np.log1p(-0.05) / (2 * n)) / 2))
    assert 4.5 < s["critical"] < 4.7 and all(abs(r["w"]) <= s["critical"] for r in res)
    over = [r for r in res if abs(r["w"]) > CRITICAL_W]      # good observations over 3.29 by chance, not suspects
    report = (out["snooping"] / "report.md").read_text()
    assert over and "pass; no suspect observation: the largest w, " in report
    assert f"{len(over)} beyond ±{CRITICAL_W:.2f}, about {doc['blunder_test']['expected_over_critical']:.0f} expected" \
        in report
    rejected = read_csv(str(out["snooping"] / "rejected.csv"))
    assert [r["point_id"] for r in rejected] == [r["point_id"] for r in s["removed"]]
    assert "## Data snooping" in report and f"| 1 | {bad['image_id']} | {bad['point_id']} |" in report


def test_residuals_of_earlier_versions_are_read_under_the_new_names(blunder_runs, tmp_path):
    """A residuals.csv with vx_px, vy_px (earlier versions) reads as v_line_px, v_column_px,
    and `pbcal report` renders the folder."""
    import shutil
    _, out = blunder_runs
    folder = tmp_path / "old"
    shutil.copytree(out["plain"], folder)
    new = read_csv(str(folder / "residuals.csv"))
    with open(folder / "residuals.csv", "w", newline="") as f:
        f.write("image_id,point_id,ccd,column,line,vx_px,vy_px\n")
        for r in new:
            f.write(f"{r['image_id']},{r['point_id']},{r['ccd']},{r['column']!r},{r['line']!r},"
                    f"{r['v_line_px']!r},{r['v_column_px']!r}\n")
    doc = json.loads((folder / "results.json").read_text())
    for k in ("blunder_test", "suspect_observations"):
        del doc[k]
    (folder / "results.json").write_text(json.dumps(doc))
    refresh_manifest(str(folder), ["results.json", "residuals.csv"])     # as the earlier version wrote them
    old = read_csv(str(folder / "residuals.csv"), REQUIRED_COLUMNS)
    assert [(r["v_line_px"], r["v_column_px"]) for r in old] == [(r["v_line_px"], r["v_column_px"]) for r in new]
    assert main(["report", str(folder), "-q"]) == 0
    assert "suspect observation" not in (folder / "report.md").read_text()


def test_snooping_key(tmp_path, capsys):
    job = SIMULATED_JOBS["prism"](str(tmp_path / "j"), 0)
    text = open(job).read()
    for extra, message in (('snooping = "yes"', "solver.snooping"),
                           ('snooping = true\nrobust = "huber"', "does not go with [solver] robust")):
        bad = tmp_path / "j" / "bad.toml"
        bad.write_text(text.replace("[solver]", "[solver]\n" + extra))
        assert main(["run", str(bad), "--out", str(tmp_path / "o"), "--no-history", "-q"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("pbcal: error:") and message in err and len(err.strip().splitlines()) == 1
