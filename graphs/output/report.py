"""Reports: CSV, markdown tables, orientation and calibration summaries (JSON-ready),
written atomically (scenarios.atomic)."""

import json
import os

import numpy as np

from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.files import csv_text

from ..experiments.prism import COLUMNS
from .units import display_estimates, shown, value_text


def markdown_table(rows, columns, formats=None):
    formats = formats or {}
    head = "| " + " | ".join(columns) + " |\n|" + "|".join("---" for _ in columns) + "|\n"
    body = "".join("| " + " | ".join(_fmt(r[c], formats.get(c)) for c in columns) + " |\n" for r in rows)
    return head + body


def _fmt(v, f=None):
    if f:
        return format(v, f)
    if isinstance(v, float):
        text = f"{v:.3f}" if abs(v) < 1e4 else f"{v:.3e}"
        return "0.000" if text == "-0.000" else text
    return "n/a" if v is None else str(v)


ADJUSTMENT = ("experiment", "view", "distribution", "model", "seed", "n_gcp", "redundancy", "sigma0", "chi2",
              "chi2_critical", "chi-square test", "rmse_xs_mm", "rmse_ys_mm", "rmse_xs_px", "rmse_ys_px")
ACCURACY = ("experiment", "view", "distribution", "model", "seed", "n_check", "rmse_XL_m", "rmse_YL_m",
            "t_XL", "t_YL", "t_critical")


def _chi2_words(r):
    if r["chi2"] > r["chi2_critical"]:
        return "rejected (too large)"
    return "rejected (too small)" if r["chi2"] < r["chi2_lower"] else "accepted"


def experiments_markdown(rows, summary=None, preface=(), study=""):
    """The experiment matrix in the shape of the PRISM paper (Rodrigues, Mitishita & Ferreira,
    "Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma") Tables 4/8
    (adjustment), 5/9 (checkpoint RMSE) and 6/10 (t tests), plus mean/spread over seeds when
    there are several. `preface`: lines stating the simulation's set-up; `study`: markdown of
    the comparison with the paper (graphs.experiments.prism_findings), placed before the tables."""
    fmts = {"rmse_xs_mm": ".4f", "rmse_ys_mm": ".4f", "chi2": ".3f", "chi2_critical": ".2f", "sigma0": ".3f"}
    rows = [{**r, "chi-square test": _chi2_words(r)} for r in rows]
    out = ["# PRISM experiment matrix (simulated scene)\n",
           "Experiments 1-16: backward view, 17-32: nadir (the PRISM paper Tables 3, 7). Distribution 1: "
           "14 GCP + 9 checkpoints; 2: 9 GCP + 14 checkpoints. chi2 = v'Pv against the 97.5 % "
           "quantile with the adjustment's redundancy; the test accepts when v'Pv lies inside the two-sided 95 % "
           "band (sigma0 = sqrt(v'Pv / redundancy), a-priori sigma0 = 1). "
           "Checkpoint errors in the local geodetic frame at the GCP centroid (X_L east, Y_L north); "
           "t: Student bias test (the PRISM paper Eq. 24).\n"]
    if preface:
        out += ["## Simulation set-up\n", "".join(f"- {line}\n" for line in preface)]
    out += [study, "## Adjustment (Tables 4, 8)\n", markdown_table(rows, ADJUSTMENT, fmts),
            "\n## Checkpoint accuracy and bias tests (Tables 5, 6, 9, 10)\n", markdown_table(rows, ACCURACY)]
    if summary and summary[0]["n_seeds"] > 1:
        cols = ["experiment", "view", "distribution", "model", "n_seeds"]
        figs = ["sigma0", "chi2", "rmse_xs_px", "rmse_ys_px", "rmse_XL_m", "rmse_YL_m", "t_XL", "t_YL"]
        flat = []
        for s in summary:
            d = {c: s[c] for c in cols}
            d["chi-square accepted"] = f"{round(s['chi2_pass_mean'] * s['n_seeds'])} of {s['n_seeds']}"
            for f in figs:
                d[f] = f"{s[f + '_mean']:.3f} ± {s[f + '_std']:.3f}"
            flat.append(d)
        out += ["\n## Mean ± standard deviation over seeds\n",
                markdown_table(flat, cols + ["chi-square accepted"] + figs)]
    return "\n".join(out)


def write_experiments(folder, rows, summary, preface=(), study=""):
    atomic_write_text(os.path.join(folder, "experiments.csv"), csv_text(rows, COLUMNS))
    if summary and summary[0]["n_seeds"] > 1:
        cols = list(summary[0].keys())
        atomic_write_text(os.path.join(folder, "experiments_summary.csv"), csv_text(summary, cols))
    atomic_write_text(os.path.join(folder, "experiments.md"), experiments_markdown(rows, summary, preface, study))


def orientation_dict(result):
    """JSON-ready summary of an OrientationResult (SI units; covariances labelled)."""
    cp = result.checkpoints
    d = {
        "model": result.model,
        "object_frame": result.frame.name,
        "estimates": {k: {"value": v, "mode": m} for k, (v, m) in result.estimates().items()},
        "parameters": result.parameter_names,
        "sigma_unscaled": dict(zip(result.parameter_names, np.sqrt(np.diag(result.covariance)).tolist())),
        "sigma_scaled": dict(zip(result.parameter_names, np.sqrt(np.diag(result.covariance_scaled)).tolist())),
        "covariance_unscaled": result.covariance.tolist(),
        "covariance_scaled_by_sigma0_sq": result.covariance_scaled.tolist(),
        "correlation": result.correlation.tolist(),
        "n_obs": result.n_obs, "n_gcp": result.n_gcp, "redundancy": result.redundancy,
        "vtpv": result.chi2.vtpv, "sigma0_sq": result.sigma0_sq,
        "chi2_band_95": [result.chi2.lower, result.chi2.upper], "chi2_pass": result.chi2.passed,
        "rmse_x_m": result.rmse_x, "rmse_y_m": result.rmse_y,
        "rmse_x_px": result.rmse_x / result.pixel_size, "rmse_y_px": result.rmse_y / result.pixel_size,
        "condition_number": result.condition, "iterations": len(result.iterations),
        "converged": result.converged,
    }
    if cp is not None:
        d["checkpoints"] = {"ids": cp.ids, "error_enu_m": cp.error_enu.tolist(), "rmse_XL_m": cp.rmse_e,
                            "rmse_YL_m": cp.rmse_n, "t_XL": cp.t_e, "t_YL": cp.t_n, "t_critical": cp.t_critical}
    return d


def _displayed(result):
    """display_estimates of an adjustment result with its (first) image's camera."""
    camera = next(iter(result.models.values())).camera
    return display_estimates(result, lambda kind, owner: camera)


def orientation_markdown(result):
    d = orientation_dict(result)
    lines = [f"# Orientation, model {result.model}\n", f"Object frame: {d['object_frame']}\n",
             "Estimates in the units people quote (graphs.output.units; result.json keeps SI).\n",
             "| parameter | mode | estimate | sigma (unscaled) | sigma (scaled by sigma0) |",
             "|---|---|---|---|---|"]
    for k, e in _displayed(result).items():
        lines.append(f"| {k} | {e['mode']} | " + " | ".join(shown(e)) + " |")
    lines += ["", f"{d['n_obs']} image points = {2 * d['n_obs']} observations (x and y), GCPs {d['n_gcp']}, "
              f"redundancy {d['redundancy']}.",
              f"v'Pv = {d['vtpv']:.4f}, sigma0^2 = {d['sigma0_sq']:.4f}, chi-square 95 % band "
              f"[{d['chi2_band_95'][0]:.3f}, {d['chi2_band_95'][1]:.3f}]: {'pass' if d['chi2_pass'] else 'FAIL'}.",
              f"Residual RMSE x_s {d['rmse_x_m'] * 1e3:.4f} mm ({d['rmse_x_px']:.3f} px), "
              f"y_s {d['rmse_y_m'] * 1e3:.4f} mm ({d['rmse_y_px']:.3f} px).",
              f"Condition number (column-normalised Jacobian) {d['condition_number']:.3g}; "
              f"{d['iterations']} iterations, converged: {d['converged']}."]
    if "checkpoints" in d:
        c = d["checkpoints"]
        lines += ["", f"Checkpoints ({len(c['ids'])}): RMSE X_L {c['rmse_XL_m']:.3f} m, Y_L {c['rmse_YL_m']:.3f} m; "
                  f"bias t X_L {c['t_XL']:.3f}, Y_L {c['t_YL']:.3f} (critical {c['t_critical']:.3f})."]
    return "\n".join(lines) + "\n"


def write_orientation(folder, result):
    atomic_write_text(os.path.join(folder, "result.json"), json.dumps(orientation_dict(result), indent=2))
    atomic_write_text(os.path.join(folder, "report.md"), orientation_markdown(result))


def calibration_dict(result, truth=None):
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


def calibration_markdown(result, truth=None):
    d = calibration_dict(result, truth)
    lines = ["# Calibration run\n",
             f"{d['n_obs']} image points = {2 * d['n_obs']} observations (x and y), redundancy {d['redundancy']}, "
             f"v'Pv {d['vtpv']:.3f}, "
             f"sigma0^2 {d['sigma0_sq']:.4f}, chi-square 95 % band [{d['chi2_band_95'][0]:.1f}, "
             f"{d['chi2_band_95'][1]:.1f}]: {'pass' if d['chi2_pass'] else 'FAIL'}; {d['iterations']} iterations; "
             f"condition number of the correlation matrix {d['condition_number_correlation_matrix']:.3g}.\n",
             "## Camera parameters\n",
             "In the units people quote (graphs.output.units; calibration_report.json keeps SI).\n",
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
              "", f"## Correlations above the threshold ({len(d['correlations_above_threshold'])})\n"]
    lines += [f"- {c['a']} ~ {c['b']}: {c['rho']:+.4f}" for c in d["correlations_above_threshold"][:40]]
    lines += ["", "## Checkpoints (local geodetic frame at the GCP centroid)\n"]
    lines += [f"- {k}: {len(c['ids'])} checkpoints, RMSE X_L {c['rmse_XL_m']:.3f} m, Y_L {c['rmse_YL_m']:.3f} m"
              for k, c in d["checkpoints"].items()]
    return "\n".join(lines) + "\n"


def write_calibration(folder, result, truth=None, prefix="calibration_report"):
    atomic_write_text(os.path.join(folder, f"{prefix}.json"), json.dumps(calibration_dict(result, truth), indent=2))
    atomic_write_text(os.path.join(folder, f"{prefix}.md"), calibration_markdown(result, truth))


CALIBRATION_COLUMNS = ("name", "block", "truth", "mean_estimate", "mean_sigma", "mean_normalised_error",
                       "std_normalised_error", "max_abs_normalised_error", "seeds")


def write_calibration_experiments(folder, rows, result, truth, transfer):
    """calibration.csv (per parameter over seeds), calibration.md (that table and the
    transfer test) and the first run's calibration_report.json / .md."""
    atomic_write_text(os.path.join(folder, "calibration.csv"), csv_text(rows, CALIBRATION_COLUMNS))
    md = ["# Calibration field over seeds\n",
          "Normalised error z = (estimate - truth) / sigma (unscaled covariance); over many seeds its mean "
          "should be near 0 and its standard deviation near 1.\n",
          markdown_table(rows, CALIBRATION_COLUMNS, {"truth": ".4g", "mean_estimate": ".4g", "mean_sigma": ".3g"}),
          "\n## Transfer to an independent scene (9 GCPs, camera blocks fixed)\n",
          "| camera blocks | checkpoint RMSE X_L (m) | checkpoint RMSE Y_L (m) |", "|---|---|---|"]
    md += [f"| {k} | {e:.3f} | {n:.3f} |" for k, (e, n) in transfer.items()]
    atomic_write_text(os.path.join(folder, "calibration.md"), "\n".join(md) + "\n")
    write_calibration(folder, result, truth)
