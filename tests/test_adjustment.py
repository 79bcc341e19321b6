"""The one assembler and the jobs it opens: strip and product jobs through `pbcal run`,
truth.json recovery, pre-analysis against the run, joint priors, the strip rank check, and
that no other module builds a factor graph."""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from pbcal.factors.parameters import FREE, WEIGHTED
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.builders.calibration import calibration_adjustment
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.cli import main
from pbcal.graphs.adjustment.estimability import SingularDesignError
from pbcal.graphs.builders.strip import build_strip, triplet_job
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.triplet import simulate_triplet_strip

GRAPHS = Path(__file__).resolve().parent.parent / "graphs"


def run(*argv):
    return main([*map(str, argv)])


def z_scores(folder):
    """(estimated parameter name, z = (estimate - truth) / sigma) against truth.json."""
    r = json.loads((folder / "result" / "results.json").read_text())
    t = json.loads((folder / "truth.json").read_text())
    est = {k: e for k, e in r["estimates"].items() if e["mode"] != "fixed"}
    assert set(est) <= set(t), f"parameters without truth: {sorted(set(est) - set(t))[:5]}"
    return r, {k: (e["value"] - t[k]) / e["sigma"] for k, e in est.items()}


def test_strip_job_recovers_truth(simulated_job, tmp_path):
    r, z = z_scores(simulated_job.copy("strip", tmp_path / "job", solved=True))
    assert r["run"]["kind"] == "strip" and len(r["run"]["images"]) == 6
    assert r["statistics"]["chi2_pass"]
    assert len(z) >= 50 and max(abs(v) for v in z.values()) < 4.0, sorted(z.items(), key=lambda kv: -abs(kv[1]))[:3]
    assert {"orbit[pass].X0", "interior[nadir].df", "attitude[backward1].pitch0"} <= set(z)
    multi = r["checkpoints_multi_image"]
    assert multi["n"] == 30 and multi["rmse_3d_m"] < 10.0


def test_pleiades_job_recovers_injected_corrections(simulated_job, tmp_path):
    r, z = z_scores(simulated_job.copy("pleiades", tmp_path / "pl", solved=True))
    wanted = [f"attitude_correction.{n}" for n in ("roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate")]
    wanted.append("focal_plane_correction.across_scale")
    assert set(wanted) <= set(z)
    assert all(abs(z[k]) < 3.0 for k in wanted), {k: round(z[k], 2) for k in wanted}
    before, after = r["checkpoints_initial"]["product"], r["checkpoints"]["product"]
    assert before["rmse_e_m"] > 5.0 and before["rmse_n_m"] > 5.0
    assert after["rmse_e_m"] < 0.5 and after["rmse_n_m"] < 0.5
    assert r["statistics"]["chi2_pass"]


def test_analyze_predicts_the_run_sigmas(simulated_job, tmp_path):
    d = simulated_job.copy("prism-calibration", tmp_path / "cal", solved=True)
    assert run("analyze", d / "job.toml", "-o", d / "analysis", "-q") == 0
    a = json.loads((d / "analysis" / "analysis.json").read_text())
    r = json.loads((d / "result" / "results.json").read_text())
    assert a["estimable"] and set(a["parameters"]) == set(r["parameters"])
    ratio = {k: v["sigma"] / r["estimates"][k]["sigma"] for k, v in a["parameters"].items()}
    assert all(abs(q - 1) < 0.10 for q in ratio.values()), {k: q for k, q in ratio.items() if abs(q - 1) >= 0.1}
    obs = a["observations_reliability"]
    assert len(obs) == r["statistics"]["n_obs"] and all(o["mdb_x_px"] > 0 and 0 < o["r_x"] < 1 for o in obs)
    assert all(len(s["sigma_enu_m"]) == 3 for s in a["points"].values())


def test_analyze_plans_a_job_without_observations(simulated_job, tmp_path):
    d = simulated_job.copy("prism", tmp_path / "pr")
    text = (d / "job.toml").read_text()
    plan = re.sub(r"\[\[observations\]\]\nfile = \"observations.csv\"\npixel_origin = 0\n", "", text)
    assert plan != text
    (d / "plan.toml").write_text(plan)
    assert run("analyze", d / "plan.toml", "-o", d / "a1", "-q") == 2 and not (d / "a1").exists()
    assert run("analyze", d / "plan.toml", "-o", d / "a1", "--sigma-px", "0.5", "-q") == 0
    a = json.loads((d / "a1" / "analysis.json").read_text())
    assert a["observations_from"].startswith("planned") and a["observations"] == 14
    assert set(a["checkpoints"]) and all(len(v["nadir"]) == 3 for v in a["checkpoints"].values())


def test_singular_strip_refused_by_name():
    strip = simulate_triplet_strip(0, n_points=300)
    job = triplet_job(strip, "rich", "shared")
    cams = [dataclasses.replace(c, mounting=c.mounting.with_mode("bX", FREE)) if c.name == "nadir" else c
            for c in job.cameras]
    imgs = [dataclasses.replace(i, attitude=i.attitude.with_mode("roll0", FREE)) if i.camera == "nadir" else i
            for i in job.images]
    from pbcal.graphs.builders.strip import solve_strip
    with pytest.raises(SingularDesignError, match=r"attitude\[nadir0\].roll0.*mounting\[nadir\].bX"):
        solve_strip(build_strip(dataclasses.replace(job, cameras=cams, images=imgs)))


def test_joint_prior_replaces_the_diagonal_priors():
    fld = simulate_calibration_field(0)
    job = field_job(fld)
    k = next(i for i, b in enumerate(job.ccds) if b.modes[b.names.index("b0")] != "fixed")   # not the datum CCD
    names = ["interior.df", f"ccd{k}.b0"]
    interior = job.interior.with_mode("df", WEIGHTED, 0.0, 1e-5)
    ccds = list(job.ccds)
    ccds[k] = ccds[k].with_mode("b0", WEIGHTED, 0.0, 1e-6)
    diag = assemble(calibration_adjustment(dataclasses.replace(job, interior=interior, ccds=ccds)))
    cov = np.array([[1e-10, 0.5e-11], [0.5e-11, 1e-12]])
    joint = assemble(calibration_adjustment(dataclasses.replace(job, interior=interior, ccds=ccds,
                                                                joint_priors=[(names, [0.0, 0.0], cov)])))
    assert joint.n_prior == diag.n_prior                      # the same prior rows, counted once
    from pbcal.graphs.adjustment.keys import ccd_key, interior_key
    two = [joint.priors.at(i) for i in range(joint.priors.size()) if joint.priors.at(i).dim() == 2]
    assert [sorted(f.keys()) for f in two] == [sorted([interior_key(0), ccd_key(k)])]   # one joint factor
    assert sum(joint.priors.at(i).dim() for i in range(joint.priors.size())) == joint.n_prior
    fixed = next(n for n, m in zip(job.interior.names, job.interior.modes) if m == "fixed")
    with pytest.raises(ValueError, match=f"interior.{fixed} is not a variable of the adjustment"):
        assemble(calibration_adjustment(dataclasses.replace(
            job, joint_priors=[([f"interior.{fixed}", names[1]], [0.0, 0.0], cov)])))


def test_one_place_builds_graphs():
    builders = [str(p.relative_to(GRAPHS)) for p in GRAPHS.rglob("*.py") if "NonlinearFactorGraph(" in p.read_text()]
    assert builders == ["adjustment/assembler.py"]



def test_priors_from_history_enter_with_their_full_covariance(simulated_job, tmp_path):
    from pbcal.graphs.history.store import History
    from pbcal.graphs.jobs import load_job
    d, db = simulated_job.copy("prism-calibration", tmp_path / "cal"), tmp_path / "h.sqlite"
    assert run("run", d / "job.toml", "-q", "--history", db) == 0
    (d / "again.toml").write_text((d / "job.toml").read_text().replace('folder = "result"', 'folder = "again"')
                                  + '\n[priors]\nfrom_history = "latest"\n')
    loaded = load_job(d / "again.toml", history=str(db))
    (names, mean, cov), = loaded.adjustment.joint_priors
    rec = History(str(db)).get_run(loaded.sensor)
    idx = [rec["parameters"].index(n) for n in names]
    np.testing.assert_allclose(cov, np.asarray(rec["covariance"])[np.ix_(idx, idx)], rtol=1e-12)
    assert abs(np.asarray(cov)[0, 1]) > 0                    # correlations kept, not only the diagonal
    asm = assemble(loaded.adjustment)
    assert sorted(asm.priors.at(i).dim() for i in range(asm.priors.size()))[-1] == len(names)
    assert run("run", d / "again.toml", "-q", "--history", db) == 0
    doc = json.loads((d / "again" / "results.json").read_text())
    assert doc["run"]["priors"]["run"] == rec["id"] and "full covariance" in (d / "again" / "report.md").read_text()
    # a record whose selected covariance is not positive definite (a correlation of 1.5) is refused
    import sqlite3
    from pbcal.graphs.jobs import JobError
    latest = History(str(db)).get_run(loaded.sensor)          # the run of again.toml, which "latest" now reads
    bad = np.asarray(latest["covariance"], dtype=float)
    i, j = (latest["parameters"].index(n) for n in names[:2])
    bad[i, j] = bad[j, i] = 1.5 * np.sqrt(bad[i, i] * bad[j, j])
    con = sqlite3.connect(db)
    with con:
        con.execute("UPDATE runs SET covariance = ? WHERE id = ?", (json.dumps(bad.tolist()), latest["id"]))
    con.close()
    with pytest.raises(JobError, match="covariance of the selected parameters is not positive definite"):
        load_job(d / "again.toml", history=str(db))


def test_convergence_angle_of_ray_groups():
    """The intersection angle reported beside the multi-image checkpoints: two rays 0.1 rad
    apart give 5.73 deg; a group's largest angle to its first ray counts."""
    from pbcal.graphs.adjustment.checkpoints import convergence_angles
    g = np.array([1, 0, 0, 1, 1])
    d = np.array([[1.0, 0, 0], [0, 0, 2.0], [0, np.sin(0.1), np.cos(0.1)], [1.0, 0, 0], [0, 1.0, 0]])
    np.testing.assert_allclose(convergence_angles(g, d, 2), [np.degrees(0.1), 90.0], rtol=1e-12)
