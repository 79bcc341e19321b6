"""The jitter correction (factors.jitter, graphs.adjustment.jitter_graph): B-spline, Jacobians of the
corrected rotation over every kind of platform against central differences, the PSD
prior's discrete-time variances against the integral of the PSD, the design check, and
recovery of an injected jitter from staggered-CCD parallax."""

import numpy as np
import pytest
from scipy.integrate import quad

from pbcal.factors.jitter import (JITTER, AttitudeSpline, GaussMarkovPSD, JitterDesignError, JitteredPlatform,
                                  JitterSeries, bspline_weights, check_design, parallax_pairs)
from pbcal.factors.sensor_model import POINT
from pbcal.graphs.adjustment.result import solve_adjustment
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.builders.calibration import calibration_adjustment
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.experiments.jitter_runs import (PRIOR_SIGMA_PX, axis_errors, jitter_adjustment, jitter_series,
                                      knot_nees, misregistration)
from pbcal.graphs.jobs.write import write_jitter_job
from pbcal.graphs.builders.orientation import orientation_adjustment
from pbcal.graphs.builders.strip import build_strip, triplet_job
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.jitter import IFOV, simulate_jitter_scene, sinusoid
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.triplet import simulate_triplet_strip

from test_jacobians import assert_jac, central


def test_bspline_partition_of_unity_and_rate():
    u = np.linspace(0, 1, 11)
    B, dB = bspline_weights(u)
    np.testing.assert_allclose(B.sum(1), 1.0, atol=1e-15)
    np.testing.assert_allclose(dB.sum(1), 0.0, atol=1e-15)
    np.testing.assert_allclose(dB, (bspline_weights(u + 1e-6)[0] - bspline_weights(u - 1e-6)[0]) / 2e-6, atol=1e-8)
    sp = AttitudeSpline.covering(0.1, 1.3, 0.05)
    assert sp.n_knots == 27 and sp.spacing == pytest.approx(0.05)
    c = np.random.default_rng(0).normal(0, 1e-6, (sp.n_knots, 3))
    tau = np.linspace(0.1, 1.3, 50)
    d, dd, _ = sp.angles({JITTER: c}, tau)
    num = (sp.angles({JITTER: c}, tau + 1e-6)[0] - sp.angles({JITTER: c}, tau - 1e-6)[0]) / 2e-6
    assert_jac(dd[1:-1], num[1:-1])
    held = sp.angles({JITTER: c}, np.array([0.0, 2.0]))     # outside the span: the end values, no rate
    np.testing.assert_allclose(held[0], sp.angles({JITTER: c}, np.array([0.1, 1.3]))[0])
    assert np.all(held[1] == 0)


def test_spline_fit_represents_the_band():
    """Knots at the Nyquist spacing of the band / 2 (4 per period at the band's edge) represent
    a sinusoid there to 2 %, and one at 6.5 Hz (4.9 per period) to 0.6 %."""
    sp = AttitudeSpline.covering(0.0, 1.5, 1 / (2 * 8.0) / 2)
    tau = np.linspace(0.05, 1.45, 500)
    for freq, tol in ((8.0, 2e-2), (6.5, 6e-3)):
        f = lambda t: np.stack([np.sin(2 * np.pi * freq * t + 0.3)] * 3, 1)
        assert np.max(np.abs(sp.angles({JITTER: sp.fit(f)}, tau)[0] - f(tau))) < tol


def _jittered(batch, rng):
    """The batch's model with a random spline jitter composed onto its platform (its span
    beyond the observations', so that no difference crosses the span's ends)."""
    tau = batch.model.tau(batch.L)
    pad = 0.1 * (tau.max() - tau.min())
    sp = AttitudeSpline.covering(tau.min() - pad, tau.max() + pad, (tau.max() - tau.min()) / 7)
    model = type(batch.model)(batch.model.camera, JitteredPlatform(batch.model.platform, sp), batch.model.frame,
                              batch.model.interior)
    return model, rng.normal(0, 2e-5, (sp.n_knots, 3))


def _check_batch(asm, n=8):
    rng = np.random.default_rng(5)
    for _, batch, _ in asm.batches[:2]:
        values = asm.values
        st = batch.state(values)
        model, knots = _jittered(batch, rng)
        st[JITTER] = knots
        sel = np.linspace(0, len(batch.C) - 1, n).astype(int)
        args = (batch.ccd[sel], batch.C[sel], batch.L[sel], batch.points(values)[sel] + 30.0)
        r, J = model.residuals(st, *args)
        # the restricted path (need: the platforms' rate form, no time derivatives) agrees
        r0, J0 = model.residuals(st, *args, need={role: () for role in model.platform.blocks})
        np.testing.assert_allclose(r0, r, rtol=0, atol=1e-12)
        full = {role: np.arange(np.size(st[role])) for role in model.platform.blocks}
        _, Jn = model.residuals(st, *args, need=full)
        for role in full:
            if role in J:
                np.testing.assert_allclose(Jn[role], J[role], rtol=1e-7, atol=1e-9 * np.max(np.abs(J[role])))
        for role in list(batch.blocks) + [JITTER]:
            if role not in J:
                continue
            if role == JITTER:
                first = model.platform.series.support(model.tau(args[2]))[0]
                for i in range(n):                  # each observation w.r.t. its 4 support knots
                    def r_knots(v, i=i):
                        k = knots.copy()
                        k[first[i]:first[i] + 4] = v.reshape(4, 3)
                        return model.residuals({**st, JITTER: k}, *args)[0][i]
                    # relative to the block's largest entry: the cross-axis columns (roll on x,
                    # ~1e-6 of the block) sit at the differences' rounding
                    Jn = central(r_knots, knots[first[i]:first[i] + 4].ravel(), [1e-7] * 12)
                    assert np.max(np.abs(J[JITTER][i] - Jn)) < 1e-6 * np.max(np.abs(Jn))
                continue
            p = np.asarray(st[role], dtype=float)
            h = 1e-7 / np.maximum(np.max(np.abs(J[role]), axis=(0, 1)), 1e-12)

            def r_of(q, role=role):
                return model.residuals({**st, role: q}, *args)[0]
            assert_jac(J[role], central(r_of, p, h))
        X = args[3]
        hp = 1e-7 / np.max(np.abs(J[POINT]))
        for i in range(n):
            def r_point(x, i=i):
                Xi = X.copy()
                Xi[i] = x
                return model.residuals(st, *args[:3], Xi)[0][i]
            assert_jac(J[POINT][i], central(r_point, X[i], [hp] * 3))
        rate = model.predicted_line_rate(st, args[2], X)          # dR'/dtau through the jitter
        xy = lambda L: model.residuals(st, args[0], args[1], L, X)[0]
        assert_jac(rate, (xy(args[2] + 0.05) - xy(args[2] - 0.05)) / 0.1)


@pytest.mark.parametrize("case", ["position-rotation K1", "orbit-attitude", "orbit-arc views", "vendor corrections"])
def test_jacobians_over_every_platform(case):
    if case == "position-rotation K1":
        asm = assemble(orientation_adjustment(scene_job(simulate_prism_scene(0), "nadir", "K1", 1)))
    elif case == "orbit-attitude":
        asm = assemble(calibration_adjustment(field_job(simulate_calibration_field(0))))
    elif case == "orbit-arc views":
        asm = build_strip(triplet_job(simulate_triplet_strip(0, n_points=60), "rich", "shared"))
    else:
        asm = assemble(jitter_adjustment(simulate_jitter_scene(sinusoid(6.5, (0.5, 0.3, 0), (0, 0, 0)), 0,
                                                               n_lines=1200, tie_every=20)))
    _check_batch(asm)


def test_psd_discrete_variances_from_the_integral():
    psd = GaussMarkovPSD(2.0e-12, 8.0)
    S = lambda f: psd.level / (1 + (f / psd.corner_hz) ** 2)
    var = quad(S, 0, np.inf)[0]
    assert psd.sigma ** 2 == pytest.approx(var, rel=1e-9)
    for spacing in (0.005, 0.0156, 0.05):
        phi, sw = psd.ar1(spacing)
        cov = quad(S, 0, np.inf, weight="cos", wvar=2 * np.pi * spacing)[0]    # int S(f) cos(2 pi f dk) df
        assert phi * var == pytest.approx(cov, rel=1e-6)               # autocovariance at one knot step
        assert sw ** 2 == pytest.approx(var - cov ** 2 / var, rel=1e-6)   # the AR(1) innovation
    assert GaussMarkovPSD.with_sigma(3e-6, 8.0).sigma == pytest.approx(3e-6)
    with pytest.raises(JitterDesignError, match="PSD level must be a positive number"):
        GaussMarkovPSD(-1.0, 8.0)


def _series(spacing, fc, span=(0.0, 1.0)):
    sp = AttitudeSpline.covering(*span, spacing)
    return JitterSeries(sp, sp.blocks(("roll", "pitch")), GaussMarkovPSD.with_sigma(1e-6, fc))


def test_design_check_refusals():
    t = np.linspace(0.0, 0.96, 400)
    pairs = np.stack([t, t + 0.037], 1)
    assert check_design(_series(1 / 40, 8.0), pairs) == pytest.approx(0.037)
    with pytest.raises(JitterDesignError, match=r"knots every 0.015625 s resolve up to 32 Hz, beyond the frequency "
                                                 r"1/dt = 27 Hz that parallax at the time separation dt = 0.037 s "
                                                 r"cannot see"):
        check_design(_series(1 / 64, 8.0), pairs)
    with pytest.raises(JitterDesignError, match=r"knots every 0.1 s cannot resolve the jitter band up to 8 Hz; "
                                                 r"the Nyquist rate needs a spacing of at most 0.0625 s"):
        check_design(_series(0.1, 8.0), pairs)
    with pytest.raises(JitterDesignError, match=r"jitter band up to 16 Hz is at or above the Nyquist rate "
                                                 r"1/\(2 dt\) = 13.5 Hz of the smallest along-track time separation"):
        check_design(_series(1 / 40, 16.0), pairs)
    with pytest.raises(JitterDesignError, match="no observation pair sees the same point at two times"):
        check_design(_series(1 / 40, 8.0), np.stack([t, t], 1))
    with pytest.raises(JitterDesignError, match=r"knot interval 0 .* holds 0 observation\(s\) of parallax pairs, "
                                                 r"fewer than the 2 attitude unknowns"):
        check_design(_series(1 / 40, 8.0, span=(-0.2, 1.0)), pairs)
    with pytest.raises(ValueError, match="jitter axes must be some of roll, pitch, yaw"):
        AttitudeSpline.covering(0, 1, 0.1).blocks(("heading",))


def test_parallax_pairs_time_separation():
    rows, dt = parallax_pairs(["a", "b", "a", "c", "b", "a"], np.array([10.0, 5.0, 110.0, 7.0, 4.0, 60.0]) * 1e-3)
    assert rows.tolist() == [[0, 5], [5, 2], [4, 1]]            # consecutive in time, per point
    np.testing.assert_allclose(dt, [0.05, 0.05, 1e-3])


@pytest.fixture(scope="module")
def recovered():
    jit = sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0))
    scene = simulate_jitter_scene(jit, 1, n_lines=2000, tie_every=10)
    series = jitter_series(scene, 8.0, PRIOR_SIGMA_PX * IFOV)
    before = solve_adjustment(assemble(jitter_adjustment(scene)))
    after = solve_adjustment(assemble(jitter_adjustment(scene, series)))
    return jit, scene, series, before, after


def test_jitter_recovered_from_staggered_ccd_parallax(recovered):
    jit, scene, series, before, after = recovered
    assert after.converged and after.chi2.passed
    m0 = misregistration(scene, before.models["nadir"], before.states["nadir"])
    m1 = misregistration(scene, after.models["nadir"], after.states["nadir"])
    assert m0 > 0.4 and m1 < 0.1
    sp = series.spline
    tau = np.linspace(sp.tau_a, sp.tau_a + (sp.n_knots - 3) * sp.spacing, 4000)
    amp, phase = axis_errors(jit, sp, after.states["nadir"][JITTER], tau)
    assert np.all(np.abs(amp) < 10.0) and np.all(np.abs(phase) < 10.0)
    q, n = knot_nees(after, series, jit, gauge_free=False)
    assert n == 2 * sp.n_knots and 0.5 < q / n < 1.5      # one seed: loose; the experiment tests the band
    q, n = knot_nees(after, series, jit)                   # less each axis' bias and drift
    assert n == 2 * (sp.n_knots - 2) and 0.5 < q / n < 1.5
    assert np.all(after.states["nadir"][JITTER][:, 2] == 0)   # yaw not estimated


def test_knot_labels_and_redundancy(recovered):
    *_, series, _, after = recovered
    names = after.parameter_names
    assert "jitter0.roll" in names and f"jitter{series.spline.n_knots - 1}.pitch" in names
    assert not any(n.endswith(".yaw") and n.startswith("jitter") for n in names)


def test_job_file_jitter_table(tmp_path):
    from pbcal.graphs.jobs import JobError, load_job
    scene = simulate_jitter_scene(sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0)), 0, n_lines=1200, tie_every=10)
    table = {"knot_spacing_s": 0.031, "psd_rad2_per_hz": 2 * (1.5 * IFOV) ** 2 / (np.pi * 8.0), "corner_hz": 8.0}
    asm = assemble(load_job(str(write_jitter_job(tmp_path, scene, table))).adjustment)
    series = asm.adjustment.images[0].jitter
    assert series.psd.sigma == pytest.approx(1.5 * IFOV) and series.spline.spacing <= 0.031
    assert len(asm.image_keys["nadir"][JITTER]) == series.spline.n_knots
    assert asm.models["nadir"].camera.layout.dx[1] == pytest.approx(100 * 7.1e-6)
    with pytest.raises(JitterDesignError, match=r"image nadir jitter: knots every 0.08\d* s cannot resolve the "
                                                 r"jitter band up to 8 Hz"):
        assemble(load_job(str(write_jitter_job(tmp_path, scene, {**table, "knot_spacing_s": 0.1}))).adjustment)
    with pytest.raises(JobError, match=r"images\[0\].jitter.axes: must name some of roll, pitch, yaw"):
        load_job(str(write_jitter_job(tmp_path, scene, {**table, "axes": ["roll", "roll"]})))
    with pytest.raises(JobError, match=r"images\[0\].jitter: unknown key\(s\) spacing"):
        load_job(str(write_jitter_job(tmp_path, scene, {**table, "spacing": 1})))
    with pytest.raises(JobError, match="which an orientation job does not take: write the image as a one-image strip"):
        load_job(str(write_jitter_job(tmp_path, scene, table, kind="orientation")))



@pytest.fixture(scope="module")
def small_jitter_scene():
    return simulate_jitter_scene(sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0)), 0, n_lines=1200, tie_every=10)


TABLE = {"knot_spacing_s": 0.031, "psd_rad2_per_hz": 2 * (1.5 * IFOV) ** 2 / (np.pi * 8.0), "corner_hz": 8.0}


@pytest.mark.parametrize("change, message", [
    ({"psd_rad2_per_hz": 1e308}, r"images\[0\].jitter: psd_rad2_per_hz = 1e\+308 with corner_hz = 8 give a "
     r"stationary sigma sqrt\(pi S_0 f_c / 2\) of inf rad, outside the sanity range"),
    ({"psd_rad2_per_hz": 1e-300}, r"images\[0\].jitter: psd_rad2_per_hz = 1e-300 .* outside the sanity range"),
    ({"corner_hz": 1e-300}, r"images\[0\].jitter: psd_rad2_per_hz = .* with corner_hz = 1e-300 .* outside the "
     r"sanity range"),
    ({"psd_rad2_per_hz": 1e7, "corner_hz": 1e-19}, r"images\[0\].jitter: corner_hz = 1e-19 with knots every "
     r"[\d.]+ s \(knot_spacing_s\) give a sigma between neighbouring knots of [\d.]+e-16 rad, outside the sanity"),
    ({"knot_spacing_s": 1e-300}, r"images\[0\].jitter.knot_spacing_s: jitter knots every 1e-300 s over [\d.]+ s make "
     r"[\d.]+e\+299 knots, more than 100000$"),
])
def test_jitter_table_refused_by_name(small_jitter_scene, tmp_path, capsys, change, message):
    """Values that once solved into overflowing weights (a RuntimeWarning, then 'SVD did not
    converge' or a 'singular design' blaming the knots), passed silently, or printed a
    300-digit knot count."""
    import re
    import warnings
    from pbcal.graphs.cli import main
    job = write_jitter_job(tmp_path / "job", small_jitter_scene, {**TABLE, **change})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["run", str(job), "-q", "--no-history"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pbcal: error: ") and err.count("\n") == 1 and re.search(message, err.strip()), err
    assert not (tmp_path / "job" / "result").exists()


def test_jitter_plot_band(recovered):
    import base64
    from pbcal.graphs.output.jitter_plots import detrended, jitter_curve, jitter_figure
    jit, scene, series, _, after = recovered
    sp = series.spline
    tau = np.linspace(sp.tau_a, sp.tau_a + (sp.n_knots - 3) * sp.spacing, 400)
    est, sig = jitter_curve(after, "nadir", series, tau)
    true = detrended(tau, jit.value(tau)[0])
    assert np.all(np.isfinite(sig[:, :2])) and np.all(np.isnan(sig[:, 2]))
    assert np.all(sig[:, :2] < 0.2 * IFOV)             # the detrended jitter is sharp (not the prior's 1.5 px)
    inside = np.abs(est[:, :2] - true[:, :2]) <= 1.96 * sig[:, :2]
    assert inside.mean() > 0.85                        # the 95 % band holds the injected jitter
    raw, raw_sig = jitter_curve(after, "nadir", series, tau, detrend=False)
    assert np.all(raw_sig[:, :2] > sig[:, :2])        # bias and drift: split with the platform by the priors
    png = base64.b64decode(jitter_figure(tau, true, est, sig, IFOV))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_experiments_jitter_command(tmp_path, capsys):
    import csv
    from pbcal.graphs.cli import main
    out = tmp_path / "jit"
    assert main(["experiments", "jitter", "-o", str(out), "--cases", "sine-27hz-blind", "--seeds", "1", "-q"]) == 0
    (row,) = list(csv.DictReader(open(out / "jitter.csv")))
    assert row["recoverable"] == "False" and "at or above the Nyquist rate" in row["design"]     # refused, not a fitted illusion
    assert float(row["misreg_before_px"]) < 0.02                              # 27 Hz = 1/dt: invisible
    assert "**sine-27hz-blind** (pass)" in (out / "jitter.md").read_text()    # refused, as it must be
    assert main(["experiments", "jitter", "-o", str(tmp_path / "x"), "--cases", "nope"]) == 2
    assert "unknown jitter case(s) nope" in capsys.readouterr().err


def test_jitter_recovered_from_band_parallax():
    """ASTER-like 1.5 Hz jitter seen only through band-to-band tie features (PAN + 4 MS
    bands, no staggered CCDs): each observation's knots from its own band's line time."""
    from pbcal.factors.band_alignment import time_of
    from pbcal.scenarios.jitter import simulate_band_jitter_scene
    jit = sinusoid(1.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0))
    scene = simulate_band_jitter_scene(jit, 2, n_lines=3000, n_features=(40, 10), n_check=(8, 5))
    tau = time_of(scene.camera, scene.obs["band"], np.asarray(scene.obs["L"], dtype=float))
    _, dt = parallax_pairs(scene.obs["ids"], tau)
    delays = np.sort([b.line_delay for b in scene.camera.bands])
    assert np.min(np.abs(dt)) == pytest.approx(np.min(np.diff(delays)), rel=0.05)   # MS to MS: 6.5 ms
    series = jitter_series(scene, 2.0, PRIOR_SIGMA_PX * IFOV)
    before = solve_adjustment(assemble(jitter_adjustment(scene)))
    asm = assemble(jitter_adjustment(scene, series))
    batch = asm.batches[0][1]                        # a feature's MS rows read later knots than its PAN row
    first = series.spline.support(time_of(scene.camera, batch.band, batch.L))[0]
    np.testing.assert_array_equal(batch.knot_keys[:, 0], np.array(asm.image_keys["nadir"][JITTER])[first])
    after = solve_adjustment(asm)
    m0 = misregistration(scene, before.models["nadir"], before.states["nadir"])
    m1 = misregistration(scene, after.models["nadir"], after.states["nadir"])
    assert m0 > 0.3 and m1 < 0.1 and after.chi2.passed
    sp = series.spline
    amp, phase = axis_errors(jit, sp, after.states["nadir"][JITTER],
                             np.linspace(sp.tau_a, sp.tau_a + (sp.n_knots - 3) * sp.spacing, 2000))
    assert np.all(np.abs(amp) < 10.0) and np.all(np.abs(phase) < 10.0)


def test_jitter_with_free_band_alignment():
    """Jitter and a misaligned band alignment estimated together from band-to-band features:
    both recovered within their covariance (one seed, loose: the experiment tests the band)."""
    from pbcal.graphs.experiments.jitter_runs import run_case
    row = run_case("bands-prism-6.5hz-free-alignment", range(1), n_lines=3000, figure=False)
    assert row["recoverable"] and row["free_alignment"]
    assert row["misreg_after_px"] < 0.1 < row["misreg_before_px"]
    assert row["amplitude_error_pct"] < 10.0 and row["phase_error_deg"] < 10.0
    assert 0.3 < row["alignment_nees"] < 3.0 and 0.5 < row["knot_nees"] < 1.5


def test_jitter_report_checks():
    from pbcal.graphs.experiments.jitter_findings import case_checks, jitter_markdown
    ok = dict(case="a", seeds=5, recoverable=True, time_separation_s=0.037, frequency_hz=6.5, amplitude_error_pct=3.0,
              phase_error_deg=2.0, misreg_after_px=0.05, knot_nees=1.0, nees_low=0.9, nees_high=1.1)
    assert all(p for _, p in case_checks(ok))
    assert not all(p for _, p in case_checks({**ok, "knot_nees": 0.85}))
    assert not all(p for _, p in case_checks({**ok, "alignment_nees": 2.0, "alignment_nees_low": 0.5,
                                              "alignment_nees_high": 1.6}))
    refused = dict(ok, recoverable=False, design="refused")
    assert not case_checks(refused)[0][1]                       # 6.5 Hz < 13.5 Hz: a recoverable jitter refused
    assert case_checks({**refused, "frequency_hz": 16.0})[0][1]
    md = jitter_markdown([ok, {**refused, "frequency_hz": 16.0}], 1.0)
    assert "**a** (pass)" in md and md.count("(pass)") == 2


def test_reliability_of_a_jittered_image(recovered):
    """Redundancy numbers, tests and minimal detectable blunders over a graph whose
    observation factors also read jitter knots: the redundancy numbers sum to the
    adjustment's redundancy; a staggered-overlap tie point is controlled (r > 0)."""
    from pbcal.graphs.analysis import reliability as R
    *_, after = recovered
    frs = R.factor_redundancies(after.solution)
    assert sum(fr.r for fr in frs) == pytest.approx(after.redundancy, abs=1e-6)
    rel = R.reliability(after.solution)
    assert np.all(rel.r_xy > 0) and np.all(np.isfinite(rel.mdb_px))
    assert any(str(p).startswith("jitter") for pair in rel.worst_parameter for p in pair)   # blunders move knots


def test_prior_jacobian_is_the_graphs_knot_priors(recovered):
    """jitter_graph.prior_jacobian (the remark's v'Pv share) is the whitened Jacobian of the
    priors knot_priors adds to the graph, axis by axis."""
    import gtsam
    from pbcal.graphs.adjustment.jitter_graph import knot_priors, prior_jacobian
    *_, series, _, _ = recovered
    n, d = series.spline.n_knots, series.index.size
    keys = [gtsam.symbol("J", k) for k in range(n)]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    rng = np.random.default_rng(3)
    c = rng.normal(0, series.psd.sigma, (n, d))
    for k in range(n):
        values.insert(keys[k], c[k])
    assert knot_priors(graph, series, keys) == n * d
    ordering = gtsam.Ordering()
    for k in keys:
        ordering.push_back(k)
    A, b = graph.linearize(values).jacobian(ordering)
    J = prior_jacobian(series)
    for a in range(d):
        cols = np.arange(n) * d + a
        rows = np.flatnonzero(np.any(A[:, cols] != 0, axis=1))
        np.testing.assert_allclose(np.abs(A[np.ix_(rows, cols)]).sum(), np.abs(J).sum(), rtol=1e-12)
        np.testing.assert_allclose(A[np.ix_(rows, cols)].T @ A[np.ix_(rows, cols)], J.T @ J, rtol=1e-10)
        np.testing.assert_allclose(np.sum(b[rows] ** 2), np.sum((J @ c[:, a]) ** 2), rtol=1e-10)
