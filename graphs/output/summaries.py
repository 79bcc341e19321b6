"""Reports: CSV, markdown tables, calibration summaries (JSON-ready),
written atomically (scenarios.atomic)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from pbcal.scenarios.atomic import atomic_write_text

from ..adjustment.units import display_estimates, shown, value_text

if TYPE_CHECKING:
    from ..adjustment.result import AdjustmentResult
    from ..builders.calibration import CalibrationResult


def markdown_table(rows: Iterable[Mapping[str, Any]], columns: Sequence[str],
                   formats: Mapping[str, str] | None = None) -> str:
    formats = formats or {}
    head = "| " + " | ".join(columns) + " |\n|" + "|".join("---" for _ in columns) + "|\n"
    body = "".join("| " + " | ".join(_fmt(r[c], formats.get(c)).replace("|", "\\|") for c in columns) + " |\n"
                   for r in rows)         # a "|" in a cell (|w|, |rho|) escaped, as GitHub markdown does
    return head + body


def _fmt(v: object, f: str | None = None) -> str:
    if f:
        return format(v, f)
    if isinstance(v, float):
        text = f"{v:.3f}" if abs(v) < 1e4 else f"{v:.3e}"
        return "0.000" if text == "-0.000" else text
    return "n/a" if v is None else str(v)


def _displayed(result: AdjustmentResult) -> dict[str, dict[str, Any]]:
    """display_estimates of an adjustment result with its (first) image's camera."""
    camera = next(iter(result.models.values())).camera
    return display_estimates(result, lambda kind, owner: camera)


def calibration_dict(result: CalibrationResult, truth: Mapping[str, float] | None = None) -> dict[str, Any]:
    """JSON-ready calibration report: estimates, sigmas (unscaled and scaled), correlations
    above the threshold, flags, statistics, residuals per CCD, checkpoints."""
    sig_u, sig_s = result.sigmas(), result.sigmas(scaled=True)
    est = {k: {"value": v, "mode": m, "sigma_unscaled": sig_u.get(k), "sigma_scaled": sig_s.get(k),
               **({"truth": truth[k]} if truth and k in truth else {})}
           for k, (v, m) in result.estimates().items()}
    return {
        "estimates": est,
        "parameters": result.parameter_names,
        "covariance_unscaled": result.covariance.tolist(),
        "covariance_scaled_by_sigma0_sq": result.covariance_scaled.tolist(),
        "correlations_above_threshold": [{"a": a, "b": b, "rho": r} for a, b, r in result.correlations],
        "condition_number_correlation_matrix": result.correlation_condition,
        "flags": result.flags,
        "n_obs": result.n_obs, "redundancy": result.redundancy, "vtpv": result.chi2.vtpv,
        "sigma0_sq": result.sigma0_sq, "chi2_band_95": [result.chi2.lower, result.chi2.upper],
        "chi2_pass": result.chi2.passed, "iterations": len(result.iterations),
        "residuals_per_ccd": result.ccd_residuals,
        "checkpoints": {k: {"ids": c.ids, "rmse_XL_m": c.rmse_e, "rmse_YL_m": c.rmse_n, "t_XL": c.t_e,
                            "t_YL": c.t_n, "t_critical": c.t_critical} for k, c in result.checkpoints.items()},
    }


def calibration_markdown(result: CalibrationResult, truth: Mapping[str, float] | None = None) -> str:
    d = calibration_dict(result, truth)
    lines = ["# Calibration run\n",
             f"{d['n_obs']} image points = {2 * d['n_obs']} observations (x and y), redundancy {d['redundancy']}, "
             f"v'Pv {d['vtpv']:.3f}, "
             f"sigma0^2 {d['sigma0_sq']:.4f}, chi-square 95 % band [{d['chi2_band_95'][0]:.1f}, "
             f"{d['chi2_band_95'][1]:.1f}]: {'pass' if d['chi2_pass'] else 'FAIL'}; {d['iterations']} iterations; "
             f"condition number of the correlation matrix {d['condition_number_correlation_matrix']:.3g}.\n",
             "## Camera parameters\n",
             "In the units people quote (calibration_report.json keeps SI).\n",
             "| parameter | mode | estimate | sigma (unscaled) | sigma (scaled) |" + (" truth |" if truth else ""),
             "|---|---|---|---|---|" + ("---|" if truth else "")]
    for k, e in _displayed(result).items():
        if k.startswith(("trajectory", "attitude")):
            continue
        row = f"| {k} | {e['mode']} | " + " | ".join(shown(e)) + " |"
        if truth:
            f, s = e["display"]["factor"], e["sigma"]
            row += f" {value_text(truth[k] * f, None if s is None else s * f)} {e['display']['unit']} |" \
                if k in truth else " |"
        lines.append(row)
    per_ccd = d["residuals_per_ccd"]
    lines += ["", "## Residuals per CCD (pixels)\n", markdown_table(per_ccd, (("band",) if per_ccd and "band" in
              per_ccd[0] else ()) + ("ccd", "n", "rmse_x_px", "rmse_y_px", "mean_x_px", "mean_y_px")),
              "## Flags\n", *(f"- {f}" for f in d["flags"] or ["none"]),
              "", f"## Correlated pairs: {len(d['correlations_above_threshold'])} above the |rho| threshold"
              + (", the 40 largest listed\n" if len(d["correlations_above_threshold"]) > 40 else "\n")]
    lines += [f"- {c['a']} ~ {c['b']}: {c['rho']:+.4f}" for c in d["correlations_above_threshold"][:40]]
    lines += ["", "## Checkpoints (local geodetic frame at the GCP centroid)\n"]
    lines += [f"- {k}: {len(c['ids'])} checkpoints, RMSE X_L {c['rmse_XL_m']:.3f} m, Y_L {c['rmse_YL_m']:.3f} m"
              for k, c in d["checkpoints"].items()]
    return "\n".join(lines) + "\n"


def write_calibration(folder: str, result: CalibrationResult, truth: Mapping[str, float] | None = None,
                      prefix: str = "calibration_report") -> None:
    atomic_write_text(os.path.join(folder, f"{prefix}.json"), json.dumps(calibration_dict(result, truth), indent=2))
    atomic_write_text(os.path.join(folder, f"{prefix}.md"), calibration_markdown(result, truth))
