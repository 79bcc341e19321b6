"""Band-alignment (ABE) calibration runs on the simulated multispectral field
(scenarios.multispectral): the job of a configuration, the run over seeds with normalised
errors against the truth, and the band-to-band registration on independent check features.

Registration of band b at a check feature measured in the PAN at (C_p, L_p) and in band b
at (C_b, L_b): the PAN ray is intersected with the terrain at the feature's height (a
known DEM), the point is projected into band b, and d = (C_b, L_b) - projection in band
pixels; the misregistration is the RMS length sqrt(mean |d|^2) over the features. Its
noise-limited expected value: with M the 2 x 2 derivative of the band position with respect
to the PAN pixel (numeric) and G the derivative with respect to the band's alignment
parameters (numeric), E|d|^2 = 2 sigma_b^2 + sigma_p^2 tr(M M^T) + tr(G Sigma G^T), Sigma
the band alignment's covariance reported by the run (zero before calibration: then the
misalignment itself dominates).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast

import gtsam
import numpy as np

from pbcal.factors.band_alignment import BAND, BAND_NAMES, BAND_UNITS, band_block
from pbcal.factors.focal_plane import Camera
from pbcal.factors.frames import ecef_to_geodetic
from pbcal.factors.parameters import FREE, ParameterBlock, ValueSpec
from pbcal.factors.sensor_model import ImageModel
from pbcal.scenarios.calibration_field import CalibrationField
from pbcal.scenarios.multispectral import BandField, simulate_band_field

from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..adjustment.assembler import assemble
from ..adjustment.tie_points import initial_tie_points
from ..adjustment.keys import block_label, labelled, parameter_label, parse_label
from ..adjustment.units import display_unit, sigma_text, value_text
from ..adjustment.variables import Solution
from ..builders.calibration import CalibrationJob, CalibrationResult, calibrate, calibration_adjustment
from .calibration_runs import CalibrationConfig, add_seed, camera_blocks, field_job, seed_statistics
from ..builders.orientation import ImageMeasurements
from ..output.summaries import markdown_table

STEP = {"shift_x": 1e-7, "shift_y": 1e-7, "rotation": 1e-6, "scale": 1e-6}   # numeric derivatives of G
# surveyed targets of the field per configuration: the joint run estimates the PAN camera too,
# which on 64 targets was unstable from the laboratory values (the LM left the CCD bending
# range in some seeds); it uses the 240 targets of the PAN calibration field
FIELDS = {"fixed": dict(n_side=(8, 8), n_check_targets=10), "joint": dict(n_side=(16, 15), n_check_targets=40)}


@dataclass
class BandConfig:
    """Modes of the MS bands' alignment parameters (the PAN's stay fixed); `camera`: the
    PAN's interior, CCD and mounting blocks fixed at the truth ("fixed": ABE alone, the
    camera calibrated before) or estimated with calibration_runs.CalibrationConfig
    ("joint")."""

    bands: dict[str, str] = field(default_factory=lambda: {n: FREE for n in BAND_NAMES})
    camera: str = "fixed"


def band_blocks(camera: Camera, config: BandConfig, values: Sequence[ValueSpec] | None = None) -> list[ParameterBlock]:
    """One band-alignment block per band; the reference band's fixed at zero."""
    out = [band_block()]
    for b in range(1, len(camera.band_names)):
        out.append(band_block(None if values is None else values[b], config.bands))
    return out


def band_job(bf: BandField, config: BandConfig | None = None) -> CalibrationJob:
    """CalibrationJob of the band field: the PAN targets and the band-to-band features of
    every pass (the features are tie points: they have no ground coordinates)."""
    config = config or BandConfig()
    fld = cast(CalibrationField, bf.field)          # scenarios types the PAN field and the camera as object
    camera = cast(Camera, bf.camera)
    if config.camera == "fixed":
        blocks = camera_blocks(camera, CalibrationConfig(interior={}, ccd={}, mounting={}), fld.truth_interior,
                               fld.truth_ccds, fld.truth_mounting)
    elif config.camera == "joint":
        blocks = camera_blocks(camera, CalibrationConfig(), mounting_values=fld.lab_mounting)
    else:
        raise ValueError(f"band run: camera must be 'fixed' or 'joint', not {config.camera!r}")
    job = field_job(fld, blocks=blocks)
    job.camera = camera
    for img in job.images:
        m, o = img.measurements, bf.features[img.name]
        img.measurements = ImageMeasurements(
            list(m.point_ids) + [bf.feature_ids[i] for i in o["point"]], np.concatenate([m.ccd, o["ccd"]]),
            np.concatenate([m.C, o["C"]]), np.concatenate([m.L, o["L"]]), np.concatenate([m.sigma_px, o["sigma_px"]]),
            np.concatenate([np.zeros(len(m.point_ids), dtype=int), o["band"]]))
    job.bands = band_blocks(camera, config)
    return job


def calibrate_bands(job: CalibrationJob, config: BandConfig) -> CalibrationResult:
    """Solve a band job. Joint runs start from a preliminary solution: the laboratory mounting
    values are off by hundreds of arcsec (a kilometre on the ground), so the band-to-band tie
    points intersected with them lie hundreds of metres off, and from there the LM ended in a
    local minimum (sigma0^2 ~ 1.5-1.8, boresight tens of sigmas off) in about 1 seed in 4.
    The preliminary run is the same job without the tie points (the PAN targets only); the
    joint adjustment then starts at its solution with the tie points intersected there. The
    graph and its priors are the joint job's own, so the estimate and its covariance are the
    joint adjustment's."""
    if config.camera != "joint":
        return calibrate(job)
    targets = set(job.gcp_ids) | set(job.check_ids)
    pre_job = replace(job, bands=None, images=[replace(img, measurements=img.measurements.rows(
        [k for k, p in enumerate(img.measurements.point_ids) if p in targets])) for img in job.images])
    pre = calibrate(pre_job)
    asm = assemble(calibration_adjustment(job))
    ties = initial_tie_points(asm.adjustment, lambda img: pre.states[img.name], asm.models)
    pre_solution = cast(Solution, pre.solution)        # a solver's result carries its solution
    values, pre_values, pre_keys = gtsam.Values(), pre_solution.values, pre_solution.point_keys
    points = {k: p for p, k in asm.point_keys.items()}
    for k in asm.values.keys():
        p = points.get(k)
        if p is None:
            values.insert(k, pre_values.atVector(k) if pre_values.exists(k) else asm.values.atVector(k))
        else:
            values.insert(k, ties[p] if p in ties else pre_values.atPoint3(pre_keys[p]))
    asm.values = values
    return CalibrationResult(**vars(solve_adjustment(asm)))


def truth_of(bf: BandField) -> dict[str, float]:
    """{label.name: truth} of the MS bands' alignment parameters."""
    out = {}
    for b, name in enumerate(cast(Camera, bf.camera).band_names[1:], 1):      # the PAN + MS camera
        out.update(labelled(block_label(BAND, None, False, band=name), BAND_NAMES, bf.truth_alignment[b]))
    return out


def registration(bf: BandField, model: ImageModel, state: Mapping[str, np.ndarray], band: int,
                 cov: np.ndarray | None = None) -> tuple[float, float]:
    """(misregistration RMS [band px], noise-limited expected value [band px]) of band `band`
    on the check features with `model` (the ImageModel of pass 0) at `state`; `cov`: the
    (4, 4) covariance of the band's alignment parameters (None: not estimated)."""
    o, pan = bf.check, model.band_model(0)
    bm = model.band_model(band)
    both = np.intersect1d(o["point"][o["band"] == 0], o["point"][o["band"] == band])
    rp = {p: k for k, p in zip(np.flatnonzero(o["band"] == 0), o["point"][o["band"] == 0])}
    rb = {p: k for k, p in zip(np.flatnonzero(o["band"] == band), o["point"][o["band"] == band])}
    ip, ib = np.array([rp[p] for p in both]), np.array([rb[p] for p in both])
    _, _, h = ecef_to_geodetic(bf.X_check[both])

    def band_position(st: Mapping[str, np.ndarray], C: np.ndarray, L: np.ndarray) -> np.ndarray:
        X = pan.image_to_ground(st, o["ccd"][ip], C, L, height=h)
        _, Cb, Lb = bm.ground_to_image(st, X)
        return np.stack([Cb, Lb], -1)
    pred = band_position(state, o["C"][ip], o["L"][ip])
    d = np.stack([o["C"][ib], o["L"][ib]], -1) - pred
    misreg = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    hp = 1e-3
    M = np.stack([(band_position(state, o["C"][ip] + hp * e[0], o["L"][ip] + hp * e[1]) - pred) / hp
                  for e in ((1, 0), (0, 1))], -1)                                      # (n, 2, 2)
    sig_p, sig_b = o["sigma_px"][ip], o["sigma_px"][ib]
    e2 = 2 * sig_b**2 + sig_p**2 * np.einsum("nij,nij->n", M, M)
    if cov is not None:
        G = np.zeros((len(ip), 2, 4))
        for k, n in enumerate(BAND_NAMES):
            st = dict(state)
            st[BAND] = np.array(state[BAND], dtype=float)
            st[BAND][band, k] += STEP[n]
            G[:, :, k] = (band_position(st, o["C"][ip], o["L"][ip]) - pred) / STEP[n]
        e2 = e2 + np.einsum("nik,kl,nil->n", G, cov, G)
    return misreg, float(np.sqrt(np.mean(e2)))


def band_covariance(res: AdjustmentResult, name: str) -> np.ndarray:
    """(4, 4) unscaled covariance of band `name`'s alignment parameters (zeros where fixed)."""
    index = {n: i for i, n in enumerate(res.parameter_names)}
    block = block_label(BAND, None, False, band=name)
    idx = [index.get(parameter_label(block, n)) for n in BAND_NAMES]
    cov = np.zeros((4, 4))
    for a, i in enumerate(idx):
        for b, j in enumerate(idx):
            if i is not None and j is not None:
                cov[a, b] = res.covariance[i, j]
    return cov


def run_band_seeds(seeds: Iterable[int], config: BandConfig | None = None,
                   progress: Callable[[int, CalibrationResult], object] | None = None
                   ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """bands rows (band, parameter, truth, mean_estimate, mean_sigma, mean_norm_err,
    std_norm_err, seeds) and registration rows (band, misreg_before_px, misreg_after_px,
    misreg_expected_px), each a mean over the seeds."""
    rows: dict[str, dict[str, Any]] = {}
    reg: dict[str, list[tuple[float, float, float]]] = {}
    config = config or BandConfig()
    for seed in seeds:
        bf = simulate_band_field(seed, **FIELDS[config.camera])
        job = band_job(bf, config)
        res = calibrate_bands(job, config)
        est, sig = res.estimates(), res.sigmas()
        truth = truth_of(bf)
        add_seed(rows, truth, est, sig, truth)
        image = job.images[0].name
        model, after = res.models[image], res.states[image]
        before = {**after, BAND: np.zeros_like(after[BAND])}
        for b, name in enumerate(cast(Camera, bf.camera).band_names[1:], start=1):      # the PAN + MS camera
            m_before, _ = registration(bf, model, before, b)
            m_after, expected = registration(bf, model, after, b, band_covariance(res, name))
            reg.setdefault(name, []).append((m_before, m_after, expected))
        if progress:
            progress(seed, res)
    out = []
    for label, r in rows.items():
        st = seed_statistics(r)
        p = parse_label(label)
        out.append(dict(band=p.band, parameter=p.name, truth=r["truth"],
                        mean_estimate=st["mean_estimate"], mean_sigma=st["mean_sigma"], mean_norm_err=st["mean_z"],
                        std_norm_err=st["std_z"], max_abs_norm_err=st["max_abs_z"], beyond_3_sigma=st["beyond_3"],
                        seeds=st["seeds"]))
    registration_rows = [dict(band=name, misreg_before_px=float(np.mean([v[0] for v in vals])),
                              misreg_after_px=float(np.sqrt(np.mean([v[1] ** 2 for v in vals]))),
                              misreg_expected_px=float(np.sqrt(np.mean([v[2] ** 2 for v in vals]))), seeds=len(vals))
                         for name, vals in reg.items()]
    return out, registration_rows


BANDS_COLUMNS = ("band", "parameter", "truth", "mean_estimate", "mean_sigma", "mean_norm_err", "std_norm_err",
                 "max_abs_norm_err", "beyond_3_sigma", "seeds")
BANDS_SHOWN = BANDS_COLUMNS[:2] + ("unit",) + BANDS_COLUMNS[2:]
REGISTRATION_COLUMNS = ("band", "misreg_before_px", "misreg_after_px", "misreg_expected_px", "seeds")
ZY3_MS_REGISTRATION_PX = 0.15     # ZY-3 multispectral band-to-band registration after calibration (published)


def verdicts(rows: Sequence[Mapping[str, Any]],
             registration_rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, bool]]:
    """The acceptance checks, as (statement, passed) pairs: normalised errors consistent
    with N(0, 1) (|mean| <= 3 / sqrt(n); std inside the two-sided 99.7 % chi-square interval
    of a sample std of n values; at most the 0.27 % expected share of |z| > 3, with slack of
    three binomial sigmas), and misregistration after <= 1.2 x expected and <= 0.1 px."""
    from scipy.stats import chi2
    out = []
    for r in rows:
        n = r["seeds"]
        lo, hi = (np.sqrt(chi2.ppf(q, n - 1) / (n - 1)) for q in (0.00135, 0.99865)) if n > 1 else (np.nan, np.nan)
        out.append((f"band {r['band']} {r['parameter']}: mean z {r['mean_norm_err']:+.3f} within +-{3 / np.sqrt(n):.3f}, "
                    f"std z {r['std_norm_err']:.3f} in [{lo:.3f}, {hi:.3f}]",
                    abs(r["mean_norm_err"]) <= 3 / np.sqrt(n) and lo <= r["std_norm_err"] <= hi))
    z_all = sum(r["beyond_3_sigma"] for r in rows)
    n_all = sum(r["seeds"] for r in rows)
    p = 0.0027
    out.append((f"{z_all} of {n_all} estimates beyond 3 sigma (expected {p * n_all:.1f} +- {np.sqrt(p * n_all):.1f})",
                z_all <= p * n_all + 3 * np.sqrt(n_all * p * (1 - p))))
    for r in registration_rows:
        out.append((f"band {r['band']}: misregistration after {r['misreg_after_px']:.4f} px <= 1.2 x expected "
                    f"{r['misreg_expected_px']:.4f} px and <= 0.1 px",
                    r["misreg_after_px"] <= 1.2 * r["misreg_expected_px"] and r["misreg_after_px"] <= 0.1))
    return out


def _displayed(row: Mapping[str, Any]) -> dict[str, Any]:
    """A bands row with truth, mean estimate and mean sigma in the display unit of its parameter
    (the field's camera has a focal length: its shifts are focal-plane lengths, in µm)."""
    d = display_unit(BAND, row["parameter"], dict(zip(BAND_NAMES, BAND_UNITS))[row["parameter"]])
    f, sf, s = float(d["factor"]), float(d["sigma_factor"]), row["mean_sigma"]
    return {**row, "unit": d["unit"], "truth": value_text(row["truth"] * f, s * f),
            "mean_estimate": value_text(row["mean_estimate"] * f, s * f), "mean_sigma": sigma_text(s * sf)}


def band_markdown(rows: Sequence[Mapping[str, Any]], registration_rows: Sequence[Mapping[str, Any]],
                  config: BandConfig) -> str:
    checks = verdicts(rows, registration_rows)
    after = ", ".join(f"{r['band']} {r['misreg_after_px']:.3f}" for r in registration_rows)
    return "\n".join([
        "# Band alignment (ABE) on the simulated multispectral field\n",
        f"PAN + B, G, R, NIR (scenarios.multispectral; Pleiades-1B band layout on PRISM-like optics), two passes, "
        f"band alignment free, PAN camera {config.camera}. z = (estimate - truth) / sigma (unscaled covariance).\n",
        "Truth, mean estimate and mean sigma in the units people quote (graphs.adjustment.units; bands.csv keeps "
        "SI).\n",
        markdown_table([_displayed(r) for r in rows], BANDS_SHOWN), "",
        "## Band-to-band registration on independent check features (MS pixels, RMS length)\n",
        markdown_table(registration_rows, REGISTRATION_COLUMNS), "",
        "## Checks\n", *(f"- {'PASS' if ok else 'FAIL'}: {text}" for text, ok in checks), "",
        "## Comparison\n",
        f"ZY-3's multispectral camera is reported to reach about {ZY3_MS_REGISTRATION_PX} px band-to-band "
        f"registration after on-orbit calibration; here the after-calibration figures are "
        f"{after} px, limited by the "
        f"simulated feature-matching noise (0.05 MS px per band, 0.1 PAN px), not by the model. A real camera adds "
        f"what this simulation leaves out: attitude jitter between the band exposures, band-dependent optical "
        f"distortion, and matching errors on spectrally different features.", ""])
