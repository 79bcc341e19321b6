"""Calibration runs on the simulated field: design rules, recovery of the injected
interior / per-CCD / mounting errors within the reported covariance, transfer to an
independent scene, reports."""

import json

import numpy as np
import pytest

from pbcal.graphs.builders.calibration import calibrate
from pbcal.graphs.experiments.calibration_runs import (CalibrationConfig, field_job, run_calibration_seeds,
                                           transfer_test, truth_of)
from pbcal.graphs.adjustment.estimability import SingularDesignError
from pbcal.graphs.output.summaries import calibration_dict, write_calibration
from pbcal.scenarios.calibration_field import simulate_calibration_field


@pytest.fixture(scope="module")
def field():
    return simulate_calibration_field(0)


@pytest.fixture(scope="module")
def run(field):
    return calibrate(field_job(field))


def test_recovers_truth_within_4_sigma(field, run):
    truth = truth_of(field)
    est, sig = run.estimates(), run.sigmas()
    z = {n: (est[n][0] - truth[n]) / sig[n] for n in run.parameter_names if n in truth}
    assert len(z) == 24                      # 6 mounting, df, K1, 3 x 5 + 1 per-CCD
    worst = max(z, key=lambda n: abs(z[n]))
    assert abs(z[worst]) < 4.0, f"{worst}: {z[worst]:.2f} sigma"
    assert run.chi2.passed and 0.8 < run.sigma0_sq < 1.2
    assert {r["ccd"] for r in run.ccd_residuals} == {0, 1, 2, 3}
    assert all(0.2 < r["rmse_x_px"] < 0.4 for r in run.ccd_residuals)


def test_flags_and_correlations(run):
    assert any("mounting.dX is not determined beyond its prior" in f for f in run.flags)
    assert run.correlations and all(abs(r) > 0.9 for _, _, r in run.correlations)
    assert ("ccd0.a0", "ccd0.theta") in {(a, b) for a, b, _ in run.correlations}
    assert run.condition > 1.0


def test_normalised_errors_over_seeds():
    rows = run_calibration_seeds(range(1, 11))
    for r in rows:
        assert abs(r["mean_normalised_error"]) < 1.3, r
        assert 0.4 < r["std_normalised_error"] < 1.7, r
        assert r["max_abs_normalised_error"] < 4.0, r


def test_calibration_transfers_to_an_independent_scene(field, run):
    b = run.blocks
    calibrated = (b["interior"].values, [b[f"ccd{i}"].values for i in range(4)], b["mounting"].values)
    t = transfer_test(field, calibrated)
    print(f"checkpoint RMSE (E, N) calibrated {t['calibrated']}, nominal {t['nominal']}")
    assert max(t["calibrated"]) < 1.5
    assert max(t["calibrated"]) < 0.5 * min(t["nominal"])


def _with(field, **config):
    return field_job(field, CalibrationConfig(**config))


def test_no_datum_ccd_refused(field):
    with pytest.raises(SingularDesignError, match="no datum CCD"):
        calibrate(_with(field, datum_ccd=99))


def test_df_with_scale_refused(field):
    with pytest.raises(SingularDesignError, match="df is free together with sx"):
        calibrate(_with(field, interior={"df": "free", "sx": "free"}))


def test_principal_point_with_ccd_shifts_refused(field):
    with pytest.raises(SingularDesignError, match="x0 is free together with a0"):
        calibrate(_with(field, interior={"df": "free", "x0": "free"}))


def test_ccd_offset_with_shift_refused(field):
    with pytest.raises(SingularDesignError, match="dx and a0 are both estimated"):
        calibrate(_with(field, ccd={"a0": "free", "dx": "weighted"}, ccd_sigma={"dx": 1e-5}))


def test_rank_check_names_boresight_against_free_attitude(field):
    job = field_job(field)
    for img in job.images:
        img.attitude = img.attitude.with_mode("roll0", "free")
    job.mounting = job.mounting.with_mode("bX", "free")
    with pytest.raises(SingularDesignError, match="mounting.bX"):
        calibrate(job)


def test_decentering_is_flagged_not_a_crash(field):
    """The calibration paper's remark: P1, P2 need images rotated about the optical axis. The run is
    solved and flagged, and the figures show why: P1 is collinear with CCD rotations."""
    res = calibrate(_with(field, interior={"df": "free", "K1": "free", "P1": "free", "P2": "free"}))
    assert any("decentring is not estimable from a single view direction" in f for f in res.flags)
    p1 = [abs(r) for a, b, r in res.correlations if "interior.P1" in (a, b)]
    assert p1 and max(p1) > 0.999


def test_report_files(tmp_path, field, run):
    write_calibration(tmp_path, run, truth_of(field))
    d = json.loads((tmp_path / "calibration_report.json").read_text())
    assert d["estimates"]["interior.df"]["truth"] == pytest.approx(30e-6)
    n = len(d["parameters"])
    assert np.array(d["covariance_unscaled"]).shape == (n, n)
    np.testing.assert_allclose(np.array(d["covariance_scaled_by_sigma0_sq"]),
                               np.array(d["covariance_unscaled"]) * d["sigma0_sq"])
    md = (tmp_path / "calibration_report.md").read_text()
    assert "## Residuals per CCD" in md and "ccd2.theta" in md and "## Flags" in md
    assert calibration_dict(run)["chi2_pass"] is True
