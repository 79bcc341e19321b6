"""Reliability: redundancy numbers, w/tau tests, data snooping, MDB, robust kernels."""

import numpy as np
import pytest

from pbcal.graphs.adjustment.robust import kernel
from pbcal.graphs.analysis import reliability as R
from pbcal.graphs.builders.calibration import calibrate, calibration_adjustment
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.builders.orientation import orient_image, orientation_adjustment
from pbcal.graphs.experiments.uncertainty_runs import blunder_config, inject_blunders
from pbcal.scenarios.calibration_field import simulate_calibration_field


@pytest.fixture(scope="module")
def field():
    return simulate_calibration_field(3)


@pytest.fixture(scope="module")
def field_solved(field):
    job = field_job(field, blunder_config())
    return job, calibrate(job)


@pytest.fixture(scope="module")
def prism_solved(scene):
    return orient_image(scene_job(scene, "nadir", "K1", 1))


def test_redundancy_numbers_sum_to_redundancy(prism_solved, field_solved):
    for res in (prism_solved, field_solved[1]):
        fr = R.factor_redundancies(res.solution)
        total = sum(f.r for f in fr)
        print(f"sum r_i = {total:.6f}, redundancy {res.redundancy}, {len(fr)} factors")
        assert abs(total - res.redundancy) < 1e-5
        assert all(-1e-9 <= f.r <= f.dim + 1e-9 for f in fr)


def test_redundancy_blocks_match_dense_projector(prism_solved):
    """M_i = I - A_i Sigma_i A_i' equals the diagonal block of I - A (A'A)^-1 A' of the
    whole whitened system (invariant to the column order of A)."""
    sol = prism_solved.solution
    A, _ = sol.linear.jacobian()
    Q = np.eye(A.shape[0]) - A @ np.linalg.solve(A.T @ A, A.T)
    row = 0
    for f in R.factor_redundancies(sol):
        np.testing.assert_allclose(f.M, Q[row:row + f.dim, row:row + f.dim], atol=1e-6)
        row += f.dim


def test_tests_and_reliability_are_consistent(field_solved):
    job, res = field_solved
    t = R.observation_tests(res.solution)
    assert len(t.rows) == res.n_obs
    np.testing.assert_allclose(t.r, t.r_xy.sum(axis=1))
    assert abs(t.vtpv - res.chi2.vtpv) < 1e-6 * res.chi2.vtpv
    rel = R.reliability(res.solution, tests=t)
    np.testing.assert_allclose(rel.mdb_px, rel.delta0 / np.sqrt(t.r_xy) * 0.3)
    print(f"field: median MDB {np.median(rel.mdb_px):.2f} px (sigma 0.3 px), largest parameter effect "
          f"{rel.max_effect_sigma.max():.2f} sigma, ground-point shift <= {rel.point_shift_m.max():.3f} m; "
          f"flagged on clean data {len(t.flagged())} of {len(t.rows)} at alpha {t.alpha}")
    assert 3.5 < rel.delta0 < 4.5 and len(t.flagged()) <= 3


def test_snooping_finds_injected_blunders(field, field_solved):
    """data_snooping on the job's Adjustment (the function of `pbcal run` [solver] snooping and of
    `experiments blunders`) finds every injected blunder with at most one false alarm."""
    job, clean = field_solved
    bad_job, chosen = inject_blunders(job, 15.0, fraction=0.01, rng=np.random.default_rng(2))
    truth = {(n, r) for n, rows in chosen.items() for r in rows}
    for test in ("w", "tau"):
        s = R.data_snooping(calibration_adjustment(bad_job), alpha=0.001, test=test)
        found = {(r.image_id, r.row) for r in s.rejected}
        rm = (R.planimetric_rmse(clean.checkpoints), R.planimetric_rmse(calibrate(bad_job).checkpoints),
              R.planimetric_rmse(s.result.image_checkpoints))
        print(f"{test}-test: injected {len(truth)}, rejected {len(found)}, found {len(truth & found)}; "
              f"checkpoint RMSE clean {rm[0]:.3f} with blunders {rm[1]:.3f} after {rm[2]:.3f} m")
        assert truth <= found and len(found - truth) <= 1
        assert abs(rm[2] - rm[0]) < 0.02 * rm[0]


def test_without_measurements_drops_rows(scene):
    adj = orientation_adjustment(scene_job(scene, "nadir", "K1", 1))
    m = adj.images[0].measurements
    g = adj.gcp_ids[0]
    rows = {i for i, p in enumerate(m.point_ids) if p == g}
    out, notes, kept = R.without_measurements(adj, {adj.images[0].name: rows})
    assert g not in out.images[0].measurements.point_ids and notes == [f"GCP {g} has no observation left: it is no "
                                                                        f"longer in the adjustment"]
    assert kept[adj.images[0].name] == [i for i in range(len(m.point_ids)) if i not in rows]


def test_robust_kernels_resist_blunders(field_solved):
    """Huber, Cauchy, Tukey through ImageObservations.factors(robust=...) in the LM loop:
    checkpoint RMSE with 5 % blunders of 20 px back near the clean least-squares value;
    covariance from the converged reweighted system."""
    job, clean = field_solved
    bad_job, _ = inject_blunders(job, 20.0, rng=np.random.default_rng(5))
    bad = calibrate(bad_job)
    ls = (R.planimetric_rmse(clean.checkpoints), R.planimetric_rmse(bad.checkpoints))
    print(f"least squares: checkpoint RMSE clean {ls[0]:.3f} m, with blunders {ls[1]:.3f} m")
    s_ls = clean.sigmas()
    for name in ("huber", "cauchy", "tukey"):
        out = []
        for j, res in ((job, clean), (bad_job, bad)):
            rob = R.robust_resolve(res.solution, name)
            out.append((R.planimetric_rmse(R.checkpoints_at(j, rob.solution, rob.values)), rob))
        s_c, s_b = out[0][1].sigmas(), out[1][1].sigmas()
        ratio = np.median([s_b[k] / s_ls[k] for k in s_ls])
        print(f"{name:6s}: RMSE clean {out[0][0]:.3f} m, with blunders {out[1][0]:.3f} m; "
              f"sigma(interior.K1) LS {s_ls['interior.K1']:.3g} robust clean {s_c['interior.K1']:.3g} "
              f"blunders {s_b['interior.K1']:.3g}; median sigma ratio robust/LS {ratio:.3f} "
              f"(weights < 0.1: {int((out[1][1].weights < 0.1).sum())}); {out[1][1].note}")
        assert out[1][0] < ls[0] * 1.1 < ls[1]
        assert out[0][1].covariance.shape == clean.covariance.shape


def test_kernel_names():
    with pytest.raises(ValueError, match="unknown robust kernel"):
        kernel("l1")
    assert kernel("tukey").weight(10.0) == 0.0


def test_blunder_table_and_cli_registration(tmp_path, capsys):
    from pbcal.graphs.cli import experiments_parser, main
    from pbcal.graphs.experiments import uncertainty_runs as UR
    trials = [dict(size_px=10.0, seed=s, injected=20, detected=20, false_alarms=s, rmse_clean_m=1.0,
                   rmse_blunders_m=2.0, rmse_after_m=1.0) for s in range(2)]
    path = UR.write_blunders(str(tmp_path), trials)
    lines = open(path).read().splitlines()
    assert lines[0] == ",".join(UR.BLUNDER_COLUMNS) and lines[1].startswith("10.0,40,40,1,")
    a = experiments_parser().parse_args(["consistency", "--out", "x", "--seeds", "5", "--scheduler", "tcp://h:8786"])
    assert a.handler == "experiments.cmd_consistency" and a.seeds == 5 and a.scheduler == "tcp://h:8786"
    assert main(["experiments", "blunders", "--out", str(tmp_path / "b"), "--seeds", "0"]) == 2
    assert "--seeds" in capsys.readouterr().err
