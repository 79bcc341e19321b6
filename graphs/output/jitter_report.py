"""The jitter of a run in its result folder (factors.jitter, graphs.output.jitter_plots): the
"jitter" entry of results.json, its check, the reports' Jitter section and figure.

results.json "jitter": {image id: entry} for every image with [images.jitter] ({} without),
an entry holding what the section and figure are rendered from (angles in rad, SI):

    tau_first_s, knot_spacing_s, n_knots      the spline: knot k peaks at
                                              tau_first_s + (k - 1) knot_spacing_s
    psd_rad2_per_hz, corner_hz, sigma_rad     the stated PSD S_0, f_c and its stationary sigma
                                              sqrt(pi S_0 f_c / 2)
    axes                                      the estimated axes (of roll, pitch, yaw)
    ifov_rad                                  pixel size / focal length of the image's camera
                                              (px = angle / ifov)
    knots_rad                                 (n_knots, 3) estimated roll, pitch, yaw knots
    knot_covariance_unscaled                  {axis: (n_knots, n_knots)} per estimated axis
    detrended                                 {axis: {rms_rad, mean_sigma_rad}}

The curve is sampled at CURVE_SAMPLES per knot interval over the span of the spline
tau_first_s .. tau_first_s + (n_knots - 3) knot_spacing_s; `detrended` gives, per estimated
axis, the RMS of the correction less its least-squares bias and drift over those samples,
sqrt(mean((M delta)^2)), and the mean of its unscaled sigma (graphs.output.jitter_plots.spline_curve):
bias and drift trade against the platform's own attitude bias and rate, so only the rest
is the jitter the parallax determines.

check_jitter refuses, naming the key, an entry whose values are not of a run: not numbers
(strings, booleans), times beyond the longest image (TIME_BOUND_S), angles beyond pi,
sigmas outside the prior sanity range (graphs.adjustment.sanity.SIGMA_BOUNDS), a sigma_rad that is not
that of the stated PSD, an IFOV outside the sensor ranges, a knot covariance that is not
symmetric positive semi-definite.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Collection, Mapping
from typing import TYPE_CHECKING, Any, NoReturn, TypeGuard

import numpy as np

from pbcal.factors.jitter import ANGLES, JITTER, AttitudeSpline, GaussMarkovPSD, axes_problem

from .jitter_plots import jitter_figure, knot_covariances, spline_curve
from ..adjustment.sanity import SENSOR_BOUNDS, SENSOR_RANGES, SIGMA_BOUNDS
from .summaries import markdown_table
from ..adjustment.units import ARCSEC_PER_RAD

if TYPE_CHECKING:
    from ..adjustment.result import AdjustmentResult
    from ..adjustment.problem import Adjustment

CURVE_SAMPLES = 16                # samples of the curve per knot interval
_POSITIVE = ("knot_spacing_s", "psd_rad2_per_hz", "corner_hz", "sigma_rad", "ifov_rad")
TIME_BOUND_S = SENSOR_BOUNDS["lines"] * SENSOR_RANGES["line_period_s"][1]      # the longest image a job describes
IFOV_RANGE = (SENSOR_RANGES["pixel_size_m"][0] / SENSOR_RANGES["focal_length_m"][1],
              SENSOR_RANGES["pixel_size_m"][1] / SENSOR_RANGES["focal_length_m"][0])


def jitter_entries(adjustment: Adjustment, result: AdjustmentResult) -> dict[str, dict[str, Any]]:
    """{image id: results.json jitter entry (module docstring)} of the jittered images."""
    out: dict[str, dict[str, Any]] = {}
    for img in adjustment.images:
        if img.jitter is None:
            continue
        series, cam = img.jitter, result.models[img.name].camera
        sp, psd = series.spline, series.psd
        cov = knot_covariances(result, img.name, series)
        entry: dict[str, Any] = {"tau_first_s": sp.tau_a, "knot_spacing_s": sp.spacing, "n_knots": sp.n_knots,
                 "psd_rad2_per_hz": psd.level, "corner_hz": psd.corner_hz, "sigma_rad": psd.sigma,
                 "axes": [ANGLES[a] for a in series.index], "ifov_rad": cam.pixel_size / cam.focal_length,
                 "knots_rad": np.asarray(result.states[img.name][JITTER], dtype=float).tolist(),
                 "knot_covariance_unscaled": {ANGLES[a]: P.tolist() for a, P in cov.items()}}
        tau, est, sigma = curve(entry)
        entry["detrended"] = {ANGLES[a]: {"rms_rad": float(np.sqrt(np.mean(est[:, a] ** 2))),
                                          "mean_sigma_rad": float(np.mean(sigma[:, a]))} for a in cov}
        out[img.name] = entry
    return out


def spline_of(entry: Mapping[str, Any]) -> AttitudeSpline:
    """The AttitudeSpline of an entry."""
    return AttitudeSpline(float(entry["tau_first_s"]), float(entry["knot_spacing_s"]), int(entry["n_knots"]))


def curve(entry: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tau (n,) [s], detrended correction (n, 3) [rad], its unscaled sigma (n, 3) [rad, NaN
    for a fixed axis]) of an entry, at CURVE_SAMPLES per knot interval."""
    sp = spline_of(entry)
    tau = sp.tau_a + np.linspace(0.0, (sp.n_knots - 3) * sp.spacing, CURVE_SAMPLES * (sp.n_knots - 3) + 1)
    cov = {ANGLES.index(a): np.asarray(P, dtype=float) for a, P in entry["knot_covariance_unscaled"].items()}
    est, sigma = spline_curve(sp, np.asarray(entry["knots_rad"], dtype=float), cov, tau, detrend=True)
    return tau, est, sigma


def check_jitter(path: str, jitter: object, images: Collection[str]) -> None:
    """ValueError naming the key of the first defect of a results.json "jitter" value
    (`images`: the run's image ids, which its entries must name)."""
    def bad(key: str, what: str) -> NoReturn:
        raise ValueError(f"{path}: damaged: 'jitter.{key}' {what}")

    if not isinstance(jitter, dict):
        raise ValueError(f"{path}: damaged: 'jitter' is not a JSON object")
    for name, e in jitter.items():
        if name not in images:
            bad(name, f"names no image of the run ({', '.join(map(str, images))})")
        if not isinstance(e, dict):
            bad(name, "is not a JSON object")
        for k in ("tau_first_s", "n_knots", *_POSITIVE, "axes", "knots_rad", "knot_covariance_unscaled",
                  "detrended"):
            if k not in e:
                bad(f"{name}.{k}", "is missing")
        for k in ("tau_first_s", "n_knots", *_POSITIVE):
            v = e[k]
            if not _finite(v):
                bad(f"{name}.{k}", f"is not a finite number ({v!r})")
            if k in _POSITIVE and v <= 0:
                bad(f"{name}.{k}", f"must be positive, got {v!r}")
        n = e["n_knots"]
        if not isinstance(n, int) or n < 4:
            bad(f"{name}.n_knots", f"must be a whole number of at least 4, got {n!r}")
        if abs(e["tau_first_s"]) > TIME_BOUND_S:
            bad(f"{name}.tau_first_s", f"is beyond +-{TIME_BOUND_S:g} s, the longest image ({e['tau_first_s']!r})")
        end = e["tau_first_s"] + (n - 3) * e["knot_spacing_s"]
        if not (np.isfinite(end) and e["tau_first_s"] < end <= TIME_BOUND_S):
            bad(f"{name}.knot_spacing_s", f"makes a span that is not a finite positive time within the longest image "
                f"({e['knot_spacing_s']!r} s x {n - 3} intervals from {e['tau_first_s']!r} s)")
        for k, (lo, hi) in (("sigma_rad", SIGMA_BOUNDS), ("ifov_rad", IFOV_RANGE)):
            if not lo <= e[k] <= hi:
                bad(f"{name}.{k}", f"is outside [{lo:g}, {hi:g}] rad ({e[k]!r})")
        if not math.isclose(e["sigma_rad"], GaussMarkovPSD(e["psd_rad2_per_hz"], e["corner_hz"]).sigma, rel_tol=1e-9):
            bad(f"{name}.sigma_rad", f"is not the stationary sigma sqrt(pi psd_rad2_per_hz corner_hz / 2) of the "
                f"entry's PSD ({e['sigma_rad']!r})")
        axes = e["axes"]
        problem = axes_problem(axes)
        if problem:
            bad(f"{name}.axes", problem)
        if np.any(np.abs(_matrix(bad, f"{name}.knots_rad", e["knots_rad"], (n, 3))) > np.pi):
            bad(f"{name}.knots_rad", "holds an angle beyond pi rad")
        for k in ("knot_covariance_unscaled", "detrended"):
            if not isinstance(e[k], dict) or sorted(e[k]) != sorted(axes):
                bad(f"{name}.{k}", f"must hold one entry per estimated axis ({', '.join(axes)})")
        for a in axes:
            key = f"{name}.knot_covariance_unscaled.{a}"
            P = _matrix(bad, key, e["knot_covariance_unscaled"][a], (n, n))
            if not _covariance(P):
                bad(key, f"is not a covariance (symmetric, positive semi-definite, sigmas at most {SIGMA_BOUNDS[1]:g} rad)")
            d = e["detrended"][a]
            for k, hi in (("rms_rad", np.pi), ("mean_sigma_rad", SIGMA_BOUNDS[1])):
                v = d.get(k) if isinstance(d, dict) else None
                if not _finite(v):
                    bad(f"{name}.detrended.{a}.{k}", f"is not a finite number ({v!r})")
                if not 0 <= v <= hi:
                    bad(f"{name}.detrended.{a}.{k}", f"is outside [0, {hi:g}] rad ({v!r})")


def _finite(v: object) -> TypeGuard[float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _matrix(bad: Callable[[str, str], NoReturn], key: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    """`value` as a float array of `shape`: a list of lists of JSON numbers (no strings,
    booleans or nulls), all finite."""
    if not (isinstance(value, list) and len(value) == shape[0]
            and all(isinstance(r, list) and len(r) == shape[1] for r in value)
            and {type(x) for r in value for x in r} <= {int, float}):
        bad(key, f"is not a {shape[0]} x {shape[1]} array of numbers")
    m = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(m)):
        bad(key, "holds a value that is not a finite number")
    return m


def _covariance(P: np.ndarray) -> bool:
    """Whether P is symmetric positive semi-definite (to rounding) with sigmas within the
    prior sanity bound."""
    d = np.diag(P)
    if not np.allclose(P, P.T, rtol=1e-9, atol=0.0) or np.any(d < 0) or np.any(d > SIGMA_BOUNDS[1] ** 2):
        return False
    try:
        np.linalg.cholesky(P + 1e-9 * max(float(d.max()), np.finfo(float).tiny) * np.eye(len(P)))
    except np.linalg.LinAlgError:
        return False
    return True


def _angle(x: float, ifov: float) -> str:
    """An angle [rad] as 'px (arcsec)' text."""
    return f"{x / ifov:.3f} px ({x * ARCSEC_PER_RAD:.3f} arcsec)"


def jitter_section(doc: Mapping[str, Any]) -> str:
    """The Jitter section (markdown) of the jittered images of a results document."""
    parts = ["High-frequency attitude correction per jittered image: roll, pitch, yaw on the knots of a cubic "
             "B-spline composed onto the platform rotation, with the AR(1) knot priors of the stated PSD "
             "S(f) = S_0 / (1 + (f / f_c)^2) (docs/models.md 6.5). The correction is shown without its bias and "
             "drift over the span (they trade against the platform's own attitude bias and rate, which the "
             "priors split); sigma unscaled (a-priori sigma0 = 1). px = angle / IFOV, IFOV = pixel size / "
             "focal length.\n"]
    for name, e in doc["jitter"].items():
        ifov = e["ifov_rad"]
        span = (e["n_knots"] - 3) * e["knot_spacing_s"]
        design = [("knots", f"{e['n_knots']} over {span:.4g} s from tau {e['tau_first_s']:.4g} s"),
                  ("knot spacing", f"{e['knot_spacing_s']:.6g} s (resolves up to {0.5 / e['knot_spacing_s']:.3g} Hz)"),
                  ("PSD level S_0", f"{e['psd_rad2_per_hz']:.4g} rad^2/Hz"),
                  ("corner frequency f_c", f"{e['corner_hz']:g} Hz"),
                  ("stationary sigma", _angle(e["sigma_rad"], ifov)),
                  ("IFOV", f"{ifov * ARCSEC_PER_RAD:.4f} arcsec"),
                  ("estimated axes", ", ".join(e["axes"]))]
        rows = [{"axis": a, "RMS (px)": f"{d['rms_rad'] / ifov:.3f}",
                 "RMS (arcsec)": f"{d['rms_rad'] * ARCSEC_PER_RAD:.3f}",
                 "mean sigma (px)": f"{d['mean_sigma_rad'] / ifov:.3f}",
                 "mean sigma (arcsec)": f"{d['mean_sigma_rad'] * ARCSEC_PER_RAD:.3f}"}
                for a, d in e["detrended"].items()]
        parts += [f"### Image {name}\n", markdown_table([{"quantity": q, "value": v} for q, v in design],
                                                        ("quantity", "value")),
                  "Estimated correction, bias and drift removed, over the span:\n",
                  markdown_table(rows, ("axis", "RMS (px)", "RMS (arcsec)", "mean sigma (px)",
                                        "mean sigma (arcsec)"))]
    return "\n".join(parts)


def jitter_figures(doc: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """[(title, PNG file name, base64 PNG)]: the estimated correction of each jittered image
    over time with its 95 % band (bias and drift removed); the file jitter_<image id>.png (the
    id's characters other than letters, digits, '.', '-' and '_' as '_')."""
    out: list[tuple[str, str, str]] = []
    for name, e in doc.get("jitter", {}).items():
        tau, est, sigma = curve(e)
        title = f"Jitter of image {name}: estimated correction (bias and drift removed), 95 % band"
        out.append((title, f"jitter_{re.sub(r'[^A-Za-z0-9._-]', '_', name)}.png",
                    jitter_figure(tau, None, est, sigma, e["ifov_rad"], title)))
    return out
