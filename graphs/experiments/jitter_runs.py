"""`pbcal experiments jitter`: jitter recovered from parallax on the simulated PRISM-like
pushbroom (scenarios.jitter), written to jitter.csv (and jitter_<case>.png, the first
seed's estimated against injected jitter with its 95 % band, graphs.output.jitter_plots).

Cases: a jitter injected into the truth, seen through staggered-CCD overlaps (parallax
"ccds", dt = 37 ms) or band-to-band tie features of the PAN + 4 MS camera ("bands": PAN to
MS 0.150-0.169 s, MS to MS 6.5 ms). Per case and seed (the noise), two adjustments of the
same observations with the vendor-style platform (factors.ephemeris.CorrectedPlatform on
the smooth metadata attitude, corrections weighted 0 +- 10 arcsec, 1 arcsec/s, 1e-4 s):
"before" without a jitter correction, "after" with knots (factors.jitter). The jitter
design is the case's stated band f_c and one stated jitter level for every case (PSD
with stationary sigma PRIOR_SIGMA_PX = 1.5 px per axis, the bound of PRISM's reported
0.3-1 px; not tuned per case); roll and pitch are estimated (AXES); knots every
1 / (2 f_c) / OVERSAMPLE s (the band's Nyquist spacing, oversampled 2 x: about 5 knots
per period at the band's edge, where a cubic B-spline represents a sinusoid to 0.5 %, its
amplitude to 0.01 %; finer knots would resolve the frequency 1/dt the parallax cannot
see, which the design check refuses). The design check decides `recoverable`; a refused
case has no "after".

Columns: injected frequency (Hz; band-limited cases: band centre) and amplitude (px, the
largest axis; band-limited: sqrt(2) x RMS); amplitude_error_pct and phase_error_deg: the
RMS over the seeds of the error of one recovery (bias and scatter together), the worst
injected axis (signed errors per seed: single frequency: least-squares fit of sin, cos at
the known frequency plus a quadratic; band-limited: RMS ratio and the phase of the analytic
signals' correlation); _bias_: the error of the seeds' mean (worst axis); _error_max_: the
worst single seed and axis; misreg_before_px / misreg_after_px: RMS over the
noise-free check pairs of |(p_b - p_a) - (true_b - true_a)| (reference-band px), mean
over seeds; time_separation_s / _max_s: the smallest and largest |dt| of the parallax pairs;
checkpoint planimetric RMSE before/after (m, mean over seeds); knot_nees: mean over seeds
of e' P^+ e / n of the knots' jitter, e = M (estimated - true knots) per estimated axis
(true: the least-squares spline of the injected jitter), P^+ the pseudo-inverse of
M P_k M' (P_k the knots' unscaled covariance), M = I - A (A'A)^-1 A' with A = [1, k]
removing each axis' bias and drift over the knots (a B-spline reproduces constants and
lines, so this is the correction's bias and drift over time), n = rank (knots - 2 per
axis): the bias and drift trade against the platform's own attitude bias and rate (the
product's attitude corrections), so their split is fixed by the two priors, not by the
data, and a deterministic injected jitter is no sample of those priors (as in the jitter
plot, graphs.output.jitter_plots); knot_nees_coefficients: the same over every knot coefficient,
bias and drift included (reported, not tested); nees_low, nees_high (and
nees_coefficients_low, _high): the two-sided 99 % band, chi2(0.005 / 0.995; S n) / (S n)
for S seeds.
"""

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from scipy.signal import hilbert
from scipy.stats import chi2

from pbcal.factors.band_alignment import BAND, BAND_NAMES, band_block, time_of
from pbcal.factors.ephemeris import ATTITUDE_CORRECTION, TIME_OFFSET, CorrectedPlatform
from pbcal.factors.focal_plane import Camera
from pbcal.factors.interior import ccd_blocks, interior_block
from pbcal.factors.parameters import FREE
from pbcal.factors.jitter import (JITTER, AttitudeSpline, GaussMarkovPSD, HarmonicJitter, JitterDesignError, JitterSeries,
                                  parallax_pairs)
from pbcal.factors.platforms import Platform
from pbcal.factors.sensor_model import ImageModel
from pbcal.scenarios.jitter import (IFOV, JitterScene, band_limited, simulate_band_jitter_scene, simulate_jitter_scene,
                                    sinusoid)

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment, CameraBlocks, ImageBlocks
from ..adjustment.ground import GroundPoints, ImageMeasurements
from ..adjustment.jitter_graph import knot_index
from ..output.jitter_plots import detrended, jitter_curve, jitter_figure
from ..builders.product import correction_blocks

OVERSAMPLE = 2
PRIOR_SIGMA_PX = 1.5              # stated jitter level: stationary sigma per axis, every case
AXES = ("roll", "pitch")          # yaw jitter of a pixel moves the overlaps by ~0.02 px: not estimated
IMAGE = "nadir"
COLUMNS = ("case", "frequency_hz", "amplitude_px", "recoverable", "amplitude_error_pct", "phase_error_deg",
           "amplitude_bias_pct", "amplitude_error_max_pct", "phase_bias_deg", "phase_error_max_deg",
           "misreg_before_px", "misreg_after_px", "knot_nees", "nees_low", "nees_high", "checkpoint_rmse_before_m",
           "checkpoint_rmse_after_m", "knot_nees_coefficients", "nees_coefficients_low", "nees_coefficients_high",
           "free_alignment", "alignment_nees", "alignment_nees_low", "alignment_nees_high",
           "band_hz", "knot_spacing_s", "n_knots", "parallax", "time_separation_s", "time_separation_max_s", "seeds",
           "design")



@dataclass(frozen=True)
class Case:
    """A jitter case: the injected jitter, the stated band f_c [Hz], the frequency for the
    table [Hz], the parallax that sees it ("ccds": staggered CCDs, "bands": band-to-band
    features) and whether the band alignment is misaligned in the truth and estimated
    jointly with the jitter (free, from zero; the reference band stays the datum)."""

    jitter: HarmonicJitter         # the truth
    band_hz: float
    frequency_hz: float
    parallax: str
    free_alignment: bool = False


PRISM_JITTER = sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0))
CASES = {
    "prism-6.5hz": Case(PRISM_JITTER, 8.0, 6.5, "ccds"),
    "sine-3hz": Case(sinusoid(3.0, (1.0, 0.3, 0.0), (-40.0, 10.0, 0.0)), 4.0, 3.0, "ccds"),
    "sine-10hz": Case(sinusoid(10.0, (0.4, 0.5, 0.0), (120.0, -60.0, 0.0)), 12.0, 10.0, "ccds"),
    "random-4-8hz": Case(band_limited(4.0, 8.0, (0.4, 0.3, 0.0), seed=7), 9.0, 6.0, "ccds"),
    "bands-aster-1.5hz": Case(sinusoid(1.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0)), 2.0, 1.5, "bands"),
    "bands-prism-6.5hz": Case(PRISM_JITTER, 8.0, 6.5, "bands"),
    "bands-prism-6.5hz-free-alignment": Case(PRISM_JITTER, 8.0, 6.5, "bands", free_alignment=True),
    "sine-16hz-above-nyquist": Case(sinusoid(16.0, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0)), 18.0, 16.0, "ccds"),
    "sine-27hz-blind": Case(sinusoid(27.0, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0)), 30.0, 27.0, "ccds"),
}


def case_scene(case: Case, seed: int, n_lines: int) -> JitterScene:
    """The simulated scene of a case (scenarios.jitter), `seed` the noise."""
    if case.parallax == "ccds":
        return simulate_jitter_scene(case.jitter, seed, n_lines=n_lines)
    return simulate_band_jitter_scene(case.jitter, seed, n_lines=n_lines, misaligned=case.free_alignment)


def jitter_series(scene: JitterScene, band_hz: float, sigma_rad: float, oversample: float = OVERSAMPLE,
                  axes: Sequence[str] = AXES) -> JitterSeries:
    """JitterSeries over the span of the scene's parallax pairs: stated PSD (stationary
    sigma, corner band_hz) and knots at the band's Nyquist spacing / oversample."""
    psd = GaussMarkovPSD.with_sigma(sigma_rad, band_hz)
    tau = time_of(cast(Camera, scene.camera), scene.obs["band"], np.asarray(scene.obs["L"], dtype=float))
    rows, _ = parallax_pairs(scene.obs["ids"], tau)
    tau = tau[rows]
    spline = AttitudeSpline.covering(tau.min(), tau.max(), psd.nyquist_spacing() / oversample)
    return JitterSeries(spline, spline.blocks(axes), psd)


def jitter_adjustment(scene: JitterScene, series: JitterSeries | None = None,
                      free_alignment: bool = False) -> Adjustment:
    """The Adjustment of the scene: corrected metadata platform, optionally with jitter
    knots; with `free_alignment` every non-reference band's alignment is estimated (free,
    from zero)."""
    cam = cast(Camera, scene.camera)            # scenarios types the camera and the reference platform as object
    bands = None
    if free_alignment:
        bands = [band_block()] + [band_block(modes={n: FREE for n in BAND_NAMES}) for _ in cam.band_names[1:]]
    att, dtb = correction_blocks()
    platform = CorrectedPlatform(cast(Platform, scene.reference), 0.5 * (cam.n_lines - 1) * cam.line_period)
    o = scene.obs
    m = ImageMeasurements(o["ids"], o["ccd"], o["C"], o["L"], o["sigma"], o["band"])
    img = ImageBlocks(IMAGE, cam.name, platform, {ATTITUDE_CORRECTION: att, TIME_OFFSET: dtb}, m, jitter=series)
    return Adjustment([CameraBlocks(cam.name, cam, interior_block(), ccd_blocks(cam.layout), bands=bands)], [img],
                      GroundPoints(scene.ids, scene.X_survey, scene.sigma), scene.gcp_ids, scene.check_ids,
                      what="jitter adjustment")


def misregistration(scene: JitterScene, model: ImageModel, state: Mapping[str, np.ndarray]) -> float:
    """RMS over the check pairs of |(p_b - p_a) - (true_b - true_a)| in reference-band
    pixels (each band's displacement scaled by its pixel size over the reference's)."""
    cp = scene.check_pairs
    d = [np.zeros((len(cp["X"]), 2)) for _ in range(2)]
    for s in range(2):
        for b in np.unique(cp["band"][:, s]):
            rows = cp["band"][:, s] == b
            bm = model.band_model(b)
            C, L = bm.ground_to_ccd(state, cp["X"][rows], cp["ccd"][rows, s], cp["C"][rows, s], cp["L"][rows, s])
            scale = bm.camera.pixel_size / model.camera.pixel_size
            d[s][rows] = scale * np.stack([C - cp["C"][rows, s], L - cp["L"][rows, s]], 1)
    return float(np.sqrt(np.mean(np.sum((d[1] - d[0]) ** 2, 1))))


def _fit_sinusoid(tau: np.ndarray, y: np.ndarray, f: float) -> tuple[float, float]:
    A = np.stack([np.sin(2 * np.pi * f * tau), np.cos(2 * np.pi * f * tau), np.ones_like(tau), tau, tau ** 2], 1)
    a, b = np.linalg.lstsq(A, y, rcond=None)[0][:2]
    return np.hypot(a, b), np.arctan2(b, a)


def axis_errors(jitter: HarmonicJitter, spline: AttitudeSpline, knots: np.ndarray,
                tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed amplitude errors [%] and phase errors [deg] (n_axes,) of the injected axes
    (module docstring)."""
    est = spline.angles({JITTER: knots}, tau)[0]
    true = jitter.value(tau)[0]
    single = len(jitter.frequencies) == 1
    amp, phase = [], []
    for a in np.flatnonzero(np.max(np.abs(jitter.amplitudes), axis=0) > 0):
        if single:
            f = float(jitter.frequencies[0])
            (A1, p1), (A0, p0) = _fit_sinusoid(tau, est[:, a], f), _fit_sinusoid(tau, true[:, a], f)
        else:
            e, t = detrended(tau, est[:, a], degree=2), detrended(tau, true[:, a], degree=2)
            A1, A0 = np.std(e), np.std(t)
            p1, p0 = np.angle(np.sum(hilbert(e) * np.conj(hilbert(t)))), 0.0
        amp.append(100.0 * (A1 - A0) / A0)
        phase.append(np.degrees(np.angle(np.exp(1j * (p1 - p0)))))
    return np.array(amp), np.array(phase)


def knot_nees(res: AdjustmentResult, series: JitterSeries, jitter: HarmonicJitter,
              gauge_free: bool = True) -> tuple[float, int]:
    """e' P^+ e of the knots and its dimension (module docstring): with `gauge_free`, of
    the knots less each axis' bias and drift; otherwise of every coefficient."""
    truth = series.spline.fit(lambda t: jitter.value(t)[0])
    axes = series.index
    idx = knot_index(res.parameter_ids, IMAGE, series.spline.n_knots)[:, axes].reshape(-1)
    e = (res.states[IMAGE][JITTER] - truth)[:, axes].reshape(-1)
    P = res.covariance[np.ix_(idx, idx)]
    if not gauge_free:
        return float(e @ np.linalg.solve(P, e)), e.size
    n, d = series.spline.n_knots, axes.size
    k = np.arange(n, dtype=float)
    Me = detrended(k, e.reshape(n, d)).reshape(-1)             # knot-major, as idx
    MP = np.moveaxis(detrended(k, np.moveaxis(detrended(k, P.reshape(n, d, n, d)), 2, 0)), 0, 2)
    lam, V = np.linalg.eigh(MP.reshape(n * d, n * d))
    keep = np.argsort(lam)[2 * d:]                            # M removes 2 directions per axis
    z = (V[:, keep].T @ Me) / np.sqrt(lam[keep])
    return float(z @ z), int(keep.size)


def alignment_nees(res: AdjustmentResult, scene: JitterScene) -> tuple[float, int]:
    """e' P^-1 e of the estimated band-alignment parameters, e = estimated - true
    (scene.state[BAND]), P their unscaled covariance, and its dimension."""
    names = cast(Camera, scene.camera).band_names         # the scene's camera
    idx = [i for i, p in enumerate(res.parameter_ids) if p.block.kind == BAND]
    est = res.estimates()
    e = np.array([est[res.parameter_ids[i].label][0]
                  - scene.state[BAND][names.index(res.parameter_ids[i].block.band)][BAND_NAMES.index(
                      res.parameter_ids[i].name)] for i in idx])
    return float(e @ np.linalg.solve(res.covariance[np.ix_(idx, idx)], e)), e.size


def _checkpoint_rmse(res: AdjustmentResult) -> float:
    cp = res.image_checkpoints[IMAGE]
    return float(np.hypot(cp.rmse_e, cp.rmse_n))


# statistic -> its columns in jitter.csv (value, 99 % band low, high)
NEES_COLUMNS = {"knots": ("knot_nees", "nees_low", "nees_high"),
                "coefficients": ("knot_nees_coefficients", "nees_coefficients_low", "nees_coefficients_high"),
                "alignment": ("alignment_nees", "alignment_nees_low", "alignment_nees_high")}


def run_case(name: str, seeds: Sequence[int], n_lines: int = 4000, progress: Callable[[str], object] | None = None,
             figure: bool = True) -> dict[str, Any]:
    """One row of jitter.csv (module docstring); with `figure`, row["png"]: the jitter plot
    of the first seed (graphs.output.jitter_plots, base64 PNG)."""
    case = CASES[name]
    jitter = case.jitter
    rms = np.sqrt(np.sum(np.asarray(jitter.amplitudes) ** 2, axis=0) / 2.0)      # per axis [rad]
    amp_px = float(np.sqrt(2.0) * rms.max() / IFOV)     # the amplitude of a single sinusoid
    row: dict[str, Any] = dict(case=name, frequency_hz=case.frequency_hz, amplitude_px=amp_px, band_hz=case.band_hz,
                               seeds=len(seeds), parallax=case.parallax, free_alignment=case.free_alignment)
    acc: dict[str, list[Any]] = {k: [] for k in ("amp", "phase", "mb", "ma", "cb", "ca", *NEES_COLUMNS)}
    for seed in seeds:
        scene = case_scene(case, seed, n_lines)
        series = jitter_series(scene, case.band_hz, PRIOR_SIGMA_PX * IFOV)
        tau = time_of(cast(Camera, scene.camera), scene.obs["band"], np.asarray(scene.obs["L"], dtype=float))
        dt = np.abs(parallax_pairs(scene.obs["ids"], tau)[1])
        row.update(knot_spacing_s=series.spline.spacing, n_knots=series.spline.n_knots,
                   time_separation_s=float(np.min(dt[dt > 0])), time_separation_max_s=float(dt.max()))
        before = solve_adjustment(assemble(jitter_adjustment(scene, free_alignment=case.free_alignment)))
        acc["mb"].append(misregistration(scene, before.models[IMAGE], before.states[IMAGE]))
        acc["cb"].append(_checkpoint_rmse(before))
        try:
            asm = assemble(jitter_adjustment(scene, series, case.free_alignment))
        except JitterDesignError as e:
            row.update(recoverable=False, design=str(e))
            if progress:
                progress(f"{name} seed {seed}: refused by the design check")
            continue
        after = solve_adjustment(asm)
        sp = series.spline
        tau = np.linspace(sp.tau_a, sp.tau_a + (sp.n_knots - 3) * sp.spacing, 4 * n_lines)
        a, p = axis_errors(jitter, series.spline, after.states[IMAGE][JITTER], tau)
        acc["amp"].append(a)
        acc["phase"].append(p)
        acc["ma"].append(misregistration(scene, after.models[IMAGE], after.states[IMAGE]))
        acc["ca"].append(_checkpoint_rmse(after))
        if figure and "png" not in row:
            est, sig = jitter_curve(after, IMAGE, series, tau)
            row["png"] = jitter_figure(tau, detrended(tau, jitter.value(tau)[0]), est, sig, IFOV,
                                       f"{name}, seed {seed}: estimated vs injected (bias and drift removed), "
                                       f"95 % band")
        acc["knots"].append(knot_nees(after, series, jitter))
        acc["coefficients"].append(knot_nees(after, series, jitter, gauge_free=False))
        if case.free_alignment:
            acc["alignment"].append(alignment_nees(after, scene))
        if progress:
            q, n = acc["knots"][-1]
            progress(f"{name} seed {seed}: misregistration {acc['mb'][-1]:.3f} -> {acc['ma'][-1]:.3f} px, "
                     f"knot NEES {q / n:.3f}")
    row.update(misreg_before_px=float(np.mean(acc["mb"])), checkpoint_rmse_before_m=float(np.mean(acc["cb"])))
    if acc["knots"]:
        row.update(recoverable=True, design="accepted", misreg_after_px=float(np.mean(acc["ma"])),
                   checkpoint_rmse_after_m=float(np.mean(acc["ca"])))
        for key, col, unit in (("amp", "amplitude", "pct"), ("phase", "phase", "deg")):
            err = np.array(acc[key])                        # (seeds, injected axes), signed
            row.update({f"{col}_error_{unit}": float(np.max(np.sqrt(np.mean(err ** 2, 0)))),
                        f"{col}_bias_{unit}": float(np.max(np.abs(err.mean(0)))),
                        f"{col}_error_max_{unit}": float(np.max(np.abs(err)))})
    for key, (col, low, high) in NEES_COLUMNS.items():
        if acc[key]:
            q, n = np.sum(acc[key], axis=0)
            row.update({col: float(q / n), low: float(chi2.ppf(0.005, n) / n), high: float(chi2.ppf(0.995, n) / n)})
    return row
