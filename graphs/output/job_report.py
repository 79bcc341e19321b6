"""report.md and report.html of a result folder, rendered from its results document alone
(results.json; graphs.output.result_folder) in the units people quote (graphs.adjustment.units):

- summary: job, sensor, images and their platform models;
- adjustment statistics: image points and observations (x and y), prior rows, unknowns,
  redundancy r = observations + prior rows - unknowns, v'Pv, sigma0 with its 95 % acceptance
  interval sqrt(chi2(r; 2.5 %, 97.5 %) / r), the chi-square verdict in words and the
  Levenberg-Marquardt cost from the initial values to the solution (results.json
  initial_error; a folder of an earlier version, without it, shows the iterations only);
- the estimated parameters (estimate and sigmas in the display unit, the a-priori value and
  sigma of a weighted one, the t-value and its verdict) and a glossary row per parameter
  (meaning, equation);
- the parameters that are not significant and what to do, and the datum
  (graphs.output.significance_report);
- the parameters whose sigma is large because of a correlation, in words: the sigma
  inflation sqrt((R^-1)_ii) (sigma over the sigma with every other parameter known) and the
  most correlated parameter, with the reason the two are hard to separate (by the blocks the
  job estimates: a shared boresight only where it has a mounting block); the number of pairs
  with |rho| above the job's threshold, apart from how many of them are listed;
- residual RMS and mean per CCD (pixels);
- the suspect observations of Baarda's w-test (|w| > 3.29), what data snooping removed and
  what a robust kernel down-weighted (graphs.output.blunders); the chi-square verdict names
  the suspect observation with the largest |w|;
- checkpoints: mean, standard deviation and RMSE of the errors per axis and the Student
  t-test of the mean against zero (the PRISM paper, Rodrigues, Mitishita & Ferreira,
  "Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma", Eq. 24),
  with the median propagated sigma; the multi-image intersection's RMSE beside its
  propagated sigmas and mean z2, flagged weak below output.points.WEAK_CONVERGENCE_DEG;
- the triangulated points (output.points.points_section): per kind the median and largest
  sigmas E, N, U, rays, convergence and residual RMS;
- the jitter of every jittered image (graphs.output.jitter_report): its design and the estimated
  correction's RMS per axis without bias and drift, with its mean sigma;
- flags; in the HTML the plots (graphs.output.plots, graphs.output.jitter_report), embedded as PNG
  (the result folder holds them as PNG files too: graphs.output.result_folder.render_reports).
"""

from __future__ import annotations

import html
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from .blunders import blunder_sections, suspect_words
from .jitter_report import jitter_section
from .significance_report import prior_cells, significance_section
from .points import WEAK_CONVERGENCE_DEG, points_section
from .summaries import markdown_table
from ..adjustment.keys import parameter_label, parse_label
from ..adjustment.significance import PAIR_ADVICE
from ..adjustment.statistics import chi_square_test
from ..adjustment.units import shown, sigma_text

# table cells aligned right: a number with an optional unit, or an interval of numbers
_NUMBER = re.compile(r"[-+]?(\d[\d.]*|\.\d+)(e[-+]?\d+)?( [^\s]+)?|\[[-+\d., e]+\]")
INFLATION_SHOWN = 10.0          # sigma inflation from which a parameter's correlation is explained
EXPLAINED_MAX = 12
CORRELATIONS_SHOWN = 20         # rows of the table of the pairs above the correlation threshold


def verdict(passed: bool | None, doc: Mapping[str, Any] | None = None) -> str:
    """The chi-square verdict; None (a robust solve: sigma0^2 is not chi-square distributed) is n/a;
    with the results document `doc`, followed by the suspect observation (the largest |w| over
    the critical value, graphs.output.blunders) when there is one."""
    return ("n/a (robust kernel)" if passed is None else "pass" if passed else "FAIL") + suspect_words(doc or {})


def _prior_fit(sigma0_sq: object, redundancy: object) -> str:
    """The prior run's sigma0^2 beside its unscaled covariance, and whether it lies outside
    its two-sided 95 % chi-square band (then the a-priori sigmas the prior keeps did not fit
    that run: its sigmas are too small by about sqrt(sigma0^2), or too large by about
    1 / sqrt(sigma0^2))."""
    if not isinstance(sigma0_sq, (int, float)) or not isinstance(redundancy, (int, float)) or redundancy <= 0:
        return ""
    test = chi_square_test(sigma0_sq * redundancy, int(redundancy))
    out = f" (its sigma0^2 {sigma0_sq:.4f}, redundancy {int(redundancy)}"
    if test.passed:
        return out + ")"
    return (out + f": outside its 95 % band [{test.lower / redundancy:.4f}, {test.upper / redundancy:.4f}], so "
            f"its a-priori sigmas did not fit that run and the prior sigmas are about "
            f"{math.sqrt(max(sigma0_sq, 1 / sigma0_sq)):.3g} times too {'small' if sigma0_sq > 1 else 'large'})")


def _history_clause(run: Mapping[str, Any]) -> str:
    """The report's words on the calibration history: where the priors came from, where the
    run is recorded."""
    pri, hist = run.get("priors"), run.get("history") or {}
    out = ""
    if pri:
        out += (f"; priors (full covariance, unscaled) from history run {pri['run']} ({pri['utc']}) in "
                f"`{pri['database']}`{_prior_fit(pri.get('sigma0_sq'), pri.get('redundancy'))}")
    elif run.get("priors_from_history_run"):
        out += f"; priors from history run {run['priors_from_history_run']}"
    if hist.get("run_id") is not None:
        out += f"; recorded as history run {hist['run_id']} in `{hist['database']}`"
    return out


def _chi2_words(st: Mapping[str, Any]) -> str:
    lo, hi = st["sigma0_band_95"]
    if st["chi2_pass"] is None:
        return "not tested: with a robust kernel sigma0^2 is not chi-square distributed"
    if st["chi2_pass"]:
        return (f"pass: sigma0 {st['sigma0']:.4f} lies in [{lo:.4f}, {hi:.4f}], the residuals agree with the "
                "a-priori observation and prior sigmas")
    if st["sigma0"] > hi:
        return (f"FAIL: sigma0 {st['sigma0']:.4f} is above {hi:.4f}: the residuals are larger than the a-priori "
                "sigmas allow (a blunder, a model that does not fit, or sigmas too optimistic)")
    return (f"FAIL: sigma0 {st['sigma0']:.4f} is below {lo:.4f}: the residuals are smaller than the a-priori "
            "sigmas predict (sigmas too pessimistic)")


def _statistics(doc: Mapping[str, Any]) -> str:
    st = doc["statistics"]
    rows = [
        ("image points", st["n_image_points"], "measured (column, line) of a ground point in an image"),
        ("observations", st["n_observations"], f"{st['n_image_points']} image points x 2 (x and y)"),
        ("ground points", f"{st['n_gcp']} GCP, {st['n_checkpoints']} checkpoints, {st['n_tie_points']} tie",
         "checkpoints are not in the adjustment"),
        ("prior rows", st["n_prior_rows"], "weighted parameters and the 3 surveyed coordinates of each GCP"),
        ("unknowns", st["n_unknowns"], "free and weighted parameters and 3 coordinates per GCP and tie point"),
        ("redundancy r", st["redundancy"], "observations + prior rows - unknowns"),
        ("v'Pv", f"{st['vtpv']:.4f}", "weighted sum of squared residuals (observations and priors)"),
        ("sigma0 (a posteriori)", f"{st['sigma0']:.4f}", f"sqrt(v'Pv / r); sigma0^2 = {st['sigma0_sq']:.4f}; "
         "a-priori sigma0 = 1"),
        ("95 % interval of sigma0", "[{:.4f}, {:.4f}]".format(*st["sigma0_band_95"]),
         "sqrt(chi2(r) 2.5 % and 97.5 % quantiles / r); v'Pv in [{:.3f}, {:.3f}]".format(*st["chi2_band_95"])),
        ("chi-square test", verdict(st["chi2_pass"], doc), _chi2_words(st)),
        ("condition number", f"{st['condition_number']:.3g}", "of the column-normalised Jacobian"),
        ("iterations", len(doc["iterations"]), "Levenberg-Marquardt"),
    ]
    if doc.get("initial_error") is not None and doc["iterations"]:        # absent in folders of earlier versions
        rows.append(("cost 0.5 v'Pv", f"{doc['initial_error']:.6g} -> {doc['iterations'][-1]['error']:.6g}",
                     "initial (metadata and a-priori values) -> final, as minimised by Levenberg-Marquardt"))
    return markdown_table([dict(quantity=q, value=v, meaning=m) for q, v, m in rows], ("quantity", "value", "meaning"))


def _parameters(doc: Mapping[str, Any]) -> str:
    est = {k: e for k, e in doc["estimates"].items() if e["mode"] != "fixed"}
    rows = []
    for k, e in est.items():
        v, s, ss = shown(e)
        rows.append({"parameter": k, "mode": e["mode"], "estimate": v, "sigma": s, "sigma scaled by sigma0": ss,
                     **prior_cells(e)})
    table = markdown_table(rows, ("parameter", "mode", "estimate", "sigma", "sigma scaled by sigma0", "prior",
                                  "prior sigma", "t", "significant"))
    gloss: list[dict[str, str]] = []
    seen: set[str] = set()
    for k, e in est.items():
        name = parameter_label(e["kind"], parse_label(k).name)
        if name not in seen:
            seen.add(name)
            d = e["display"]
            unit = d["unit"] if d["unit"] == d["sigma_unit"] else f"{d['unit']} (sigma in {d['sigma_unit']})"
            gloss.append({"parameter": name, "meaning": e.get("meaning") or "", "unit shown": unit,
                          "SI unit": e["unit"], "factor": f"{d['factor']:.6g}"})
    return ("Estimates and sigmas in the units people quote; results.json keeps every value in SI with its "
            "display unit and factor (shown = SI x factor). sigma: unscaled (a-priori sigma0 = 1); scaled: "
            "times the a-posteriori sigma0; prior: the job's a-priori value and sigma of a weighted parameter; t and "
            "significant: the test of Parameter significance below. Fixed parameters are listed in results.json.\n\n"
            + table
            + "\n### Glossary\n\n" + markdown_table(gloss, ("parameter", "meaning", "unit shown", "SI unit", "factor")))


POSITION, ANGLE = {"trajectory", "orbit"}, {"attitude", "mounting", "attitude_correction"}
REASONS = {
    "position and attitude": "a shift of the sensor position and a rotation of its attitude move the image points "
    "almost alike over a narrow field of view (the near-collinearity of position and attitude): the data fix their "
    "combination, not each one, and the ground coordinates stay well determined",
    "velocity and attitude rate": "a change of the sensor velocity and an attitude rate move the image points almost "
    "alike along the scene (the same near-collinearity, for the rates)",
    "boresight and attitude": "the boresight misalignment and the platform attitude rotate the camera alike, so an "
    "image sees only their sum, and the attitudes of the passes move together with the shared boresight; passes with "
    "different attitudes and the attitude priors separate them",
    "attitudes of two images": "the attitudes of two images rotate their rays alike, and what the images share (tie "
    "points, the orbit arc, the camera's interior orientation) carries their common rotation from one to the other: "
    "the data fix their difference better than each one; the control points and the attitude priors fix the rest",
    "principal point and attitude": "a shift of the principal point (x0, y0) and a rotation of the attitude (pitch, "
    "roll) move every image point of the camera almost alike (x0 / f is an angle): the data fix their sum; images "
    "of different attitudes and the attitude priors separate them",
    "focal plane": "both displace the image points of the CCD almost alike along its short length; a datum choice or "
    "more varied image positions separate them",
    "time and pitch": "a line-time offset and a pitch rotation move the image almost alike along track",
    "several parameters": "no single correlation is large: the parameter is nearly a combination of several others",
    "similar effect": "the two move the image points almost alike, so the data separate them only weakly",
}


def _why(a: str, b: str, est: Mapping[str, Mapping[str, Any]]) -> str | None:
    """The REASONS key of why parameters a and b are hard to separate; None when no rule applies."""
    (ka, oa), (kb, ob) = (est[a]["kind"], est[a]["owner"]), (est[b]["kind"], est[b]["owner"])
    kinds, units = {ka, kb}, {est[a]["unit"], est[b]["unit"]}
    if kinds & POSITION and kinds & ANGLE and units == {"m/s", "rad/s"}:
        return "velocity and attitude rate"
    if kinds & POSITION and kinds & ANGLE and units == {"m", "rad"}:
        return "position and attitude"
    if kinds == {"attitude", "mounting"}:
        return "boresight and attitude"
    if kinds == {"attitude"} and oa != ob:         # a shared boresight only where the job estimates one
        mounting = any(e["kind"] == "mounting" and e["mode"] != "fixed" for e in est.values())
        return "boresight and attitude" if mounting else "attitudes of two images"
    if kinds == {"attitude", "interior"}:
        return "principal point and attitude"
    if kinds <= {"interior", "ccd", "focal_plane_correction"}:
        return "focal plane"
    if "time_offset" in kinds:
        return "time and pitch"
    return None


def _explain(k: str, est: Mapping[str, Mapping[str, Any]]) -> tuple[str, str]:
    """(bullet text, REASONS key) of a parameter with a large sigma inflation."""
    e, f = est[k], est[k]["sigma_inflation"]
    top = e["most_correlated_with"]
    off = 1.0 / (f * f) / (1.0 + math.sqrt(max(0.0, 1.0 - 1.0 / (f * f))))       # 1 - multiple correlation
    mult = f"{1 - off:.6f}" if off > 1e-6 else f"1 - {off:.1e}"
    pairs = ", ".join(f"{o['parameter']} ({o['rho']:+.4f})" for o in top)
    why = next(((o["parameter"], w) for o in top if abs(o["rho"]) >= 0.8
                and (w := _why(k, o["parameter"], est)) is not None), None)
    if abs(top[0]["rho"]) < 0.8:
        key, words = "several parameters", "several parameters"
    elif why is None:
        key, words = "similar effect", f"with {top[0]['parameter']}: similar effect"
    else:
        key, words = why[1], f"with {why[0]}: {why[1]}"
    return (f"- {k}: sigma {shown(e)[1]} is {sigma_text(f)} times its sigma with every other parameter known (multiple "
            f"correlation {mult}); most correlated with {pairs}. Why: {words} (below).", key)


def _correlations(doc: Mapping[str, Any]) -> str:
    est = doc["estimates"]
    infl = sorted(((e["sigma_inflation"], k) for k, e in est.items()
                   if e.get("sigma_inflation", 0) >= INFLATION_SHOWN and e.get("most_correlated_with")),
                  reverse=True)
    out = ["sigma inflation = sigma / (sigma with every other parameter known) = 1 / sqrt(1 - R^2), R the multiple "
           f"correlation of the parameter with all the others; explained from {INFLATION_SHOWN:g}.\n"]
    told = [_explain(k, est) for _, k in infl[:EXPLAINED_MAX]]
    out += [t for t, _ in told]
    if len(infl) > EXPLAINED_MAX:
        out.append(f"- and {len(infl) - EXPLAINED_MAX} more parameters with an inflation of "
                   f"{INFLATION_SHOWN:g} or more (results.json, sigma_inflation).")
    if not infl:
        out.append(f"No parameter's sigma is inflated {INFLATION_SHOWN:g} times or more by correlations.")
    else:
        out += ["", "Why the parameters above are hard to separate:\n"]
        out += [f"- {key}: {REASONS[key]}." for key in dict.fromkeys(key for _, key in told)]
    strong = doc.get("correlations_above_threshold") or []
    if strong:
        thr = doc.get("correlation_threshold")
        limit = "|rho| above the job's correlation threshold" if thr is None else f"|rho| > {thr:g}"
        listed = f"the {CORRELATIONS_SHOWN} largest shown" if len(strong) > CORRELATIONS_SHOWN else "all shown"
        out += ["", f"{len(strong)} pair(s) of parameters with {limit}, {listed}; {PAIR_ADVICE}.\n",
                markdown_table([{"parameter a": c["a"], "parameter b": c["b"], "rho": f"{c['rho']:+.4f}"}
                                for c in strong[:CORRELATIONS_SHOWN]], ("parameter a", "parameter b", "rho"))]
    return "\n".join(out) + "\n"


def _residuals(doc: Mapping[str, Any]) -> str:
    per_ccd = doc["residuals_per_ccd"]
    cam = tuple(k for k in ("camera", "band") if per_ccd and k in per_ccd[0])
    rows = [{**{c: r[c] for c in cam}, "CCD": r["ccd"], "image points": r["n"], "RMS x (px)": r["rmse_x_px"],
             "RMS y (px)": r["rmse_y_px"], "mean x (px)": r["mean_x_px"], "mean y (px)": r["mean_y_px"]}
            for r in per_ccd]
    return ("Image residuals, predicted - measured, in pixels: x along track (line), y across track (column).\n\n"
            + markdown_table(rows, cam + ("CCD", "image points", "RMS x (px)", "RMS y (px)", "mean x (px)",
                                          "mean y (px)")))


def _bias(v: Mapping[str, Any], axis: str) -> str:
    t, tc = v[f"t_{axis}"], v["t_critical"]
    return "n/a" if t is None or tc is None else "yes" if t > tc else "no"


def _checkpoints(doc: Mapping[str, Any]) -> str:
    cols = ("image", "orientation", "n", "mean E (m)", "s E (m)", "RMSE E (m)", "t E", "bias E",
            "mean N (m)", "s N (m)", "RMSE N (m)", "t N", "bias N", "t critical", "sigma E (m)", "sigma N (m)")
    rows: list[dict[str, Any]] = []
    words: list[str] = []
    for label, table in (("adjusted", doc["checkpoints"]), ("initial", doc.get("checkpoints_initial") or {})):
        for k, v in table.items():
            rows.append({"image": k, "orientation": label, "n": v["n"], "t critical": v["t_critical"],
                         **{f"{x} {a.upper()} (m)": v[f"{key}_{a}_m"] for x, key in (("mean", "mean"), ("s", "std"),
                            ("RMSE", "rmse")) for a in "en"},
                         "t E": v["t_e"], "t N": v["t_n"], "bias E": _bias(v, "e"), "bias N": _bias(v, "n"),
                         **{f"sigma {a.upper()} (m)": v.get(f"median_sigma_{a}_m", "") for a in "en"}})
            if label == "adjusted" and v["t_critical"] is not None:
                words.append(f"- {k}: mean error E {v['mean_e_m']:+.3f} m (t {v['t_e']:.3f}), N {v['mean_n_m']:+.3f} m "
                             f"(t {v['t_n']:.3f}) against t critical {v['t_critical']:.3f}: "
                             + _bias_words(_bias(v, "e"), _bias(v, "n")))
    if not rows:
        return "No checkpoints.\n"
    md = ("Errors estimated - surveyed (m) in E, N at each checkpoint, each measurement intersected at the point's "
          "own height with the adjusted and with the initial orientation; s: standard deviation (n - 1). Bias test "
          "per axis: H0 mean error = 0, t = |mean| / s x sqrt(n) against t(n - 1; 97.5 %) (the PRISM paper Eq. 24). "
          "sigma: the median propagated sigma of a checkpoint (parameters' covariance and pixel noise, unscaled; "
          "each one's and its error / sigma in checkpoints.csv)."
          "\n\n"
          + markdown_table(rows, cols) + "\n" + "\n".join(words) + "\n")
    multi = doc.get("checkpoints_multi_image")
    if multi:
        md += _multi_checkpoints(multi)
    return md


def _multi_checkpoints(multi: Mapping[str, Any]) -> str:
    """The multi-image checkpoint table: RMSE per axis beside the median propagated sigma
    (results of earlier versions: no sigmas), the convergence, and a flag for weak
    intersection geometry (output.points.WEAK_CONVERGENCE_DEG)."""
    conv = multi.get("median_convergence_deg")
    limit = multi.get("weak_convergence_deg", WEAK_CONVERGENCE_DEG)
    weak = multi.get("weak_geometry")
    if weak is None:                    # earlier versions: judged on the median convergence
        flag = "" if conv is None else f"weak: convergence below {limit:g} deg" if conv < limit else "ok"
    else:
        flag = f"weak: {len(weak)} of {multi['n']} below {limit:g} deg convergence" if weak else "ok"
    row = {"n": multi["n"], **{f"RMSE {a} (m)": multi[f"rmse_{a.lower()}_m"] for a in "ENU"},
           **{f"sigma {a} (m)": multi.get(f"median_sigma_{a.lower()}_m", "") for a in "ENU"},
           "RMSE 3D (m)": multi["rmse_3d_m"], "mean z2": multi.get("mean_z2", ""),
           "convergence (deg)": "" if conv is None else f"{conv:.2f}", "geometry": flag}
    return ("\nMulti-image intersection of all rays of a checkpoint (adjusted orientation); sigma: the median "
            "propagated sigma (parameters' covariance and pixel noise, unscaled); z2 = e' C^-1 e per point (3 "
            "expected; the survey error of the checkpoint adds to e); convergence: the median largest angle between "
            "a point's rays. For two rays of intersection angle gamma, each known to sigma_r across the ray, the error "
            "along their bisector (the height, for rays fore and aft) is sigma_r / (sqrt 2 sin(gamma/2)) and along the "
            "base sigma_r / (sqrt 2 cos(gamma/2)): U over the along-base error is cot(gamma/2), 2.0 at 53 deg, 11 at "
            f"10 deg, 104 at 1.1 deg; errors of the orientation common to the rays add to both. Below {limit:g} deg "
            "the geometry is flagged weak: compare the RMSE with the propagated sigma, not across axes.\n\n"
            + markdown_table([row], tuple(row)))


def _bias_words(e: str, n: str) -> str:
    if e == "no" and n == "no":
        return "no bias: neither mean differs significantly from zero."
    axes = " and ".join(a for a, b in (("E", e), ("N", n)) if b == "yes")
    return f"biased in {axes}: the mean error differs significantly from zero." if axes else "not testable."


def _sections(doc: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(title, markdown) sections shared by report.md and report.html."""
    run = doc["run"]
    head = (f"Job `{run['job_name']}` ({run['kind']}), sensor {run['sensor']}, images {', '.join(run['images'])}; "
            f"pbcal {run['pbcal_version']}, {run['utc']}, job hash `{run['job_hash_sha256'][:16]}`"
            + _history_clause(run) + ".\n")
    if doc.get("images"):
        head += "\n" + "; ".join(f"image {k}: platform {v['platform']}, object frame {v['object_frame']}"
                                for k, v in doc["images"].items()) + ".\n"
    out = [("Summary", head), ("Adjustment statistics", _statistics(doc)), ("Parameters", _parameters(doc)),
           ("Parameter significance and datum", significance_section(doc)),
           ("Correlations", _correlations(doc)), ("Residuals per CCD (pixels)", _residuals(doc)),
           ("Checkpoints", _checkpoints(doc))]
    points = points_section(doc)
    if points:
        out.append(("Triangulated points", points))
    out += blunder_sections(doc)
    if doc.get("jitter"):
        out.append(("Jitter", jitter_section(doc)))
    if doc.get("flags") is not None:
        out.append(("Flags", "\n".join(f"- {f}" for f in doc["flags"] or ["none"]) + "\n"))
    return out


def report_markdown(doc: Mapping[str, Any]) -> str:
    parts = [f"# pbcal report: {doc['run']['job_name']}\n"]
    for title, md in _sections(doc):
        parts += [f"## {title}\n", md]
    parts.append("Plots: see report.html and the PNG files of this folder.\n")
    return "\n".join(parts)


def _md_to_html(md: str) -> str:
    """Renderer for the markdown written here: tables, bullet lists, ### headings, paragraphs."""
    out: list[str] = []
    table: list[str] = []
    items: list[str] = []

    def flush() -> None:
        if table:
            cells = [[html.escape(c.strip().replace("\\|", "|")) for c in re.split(r"(?<!\\)\|", r.strip()[1:-1])]
                     for r in table]                        # cells split at the unescaped "|" (markdown_table)
            head, body = cells[0], cells[2:]
            out.append("<table><thead><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr></thead><tbody>"
                       + "".join("<tr>" + "".join(f"<td class='num'>{c}</td>" if _NUMBER.fullmatch(c)
                                                  else f"<td>{c}</td>" for c in r) + "</tr>" for r in body)
                       + "</tbody></table>")
            table.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>")
            items.clear()
    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        if line.startswith("- "):
            items.append(html.escape(line[2:]).replace("`", ""))
            continue
        flush()
        if line.startswith("### "):
            out.append(f"<h3>{html.escape(line[4:])}</h3>")
        elif line.strip():
            out.append(f"<p>{html.escape(line).replace('`', '')}</p>")
    flush()
    return "\n".join(out)


_STYLE = ("body{font-family:sans-serif;max-width:1150px;margin:auto;padding:0 12px;line-height:1.35}"
          "table{border-collapse:collapse;font-size:85%;margin:6px 0}td,th{border:1px solid #bbb;padding:2px 6px}"
          "td{text-align:left}td.num{text-align:right;white-space:nowrap}th{background:#eee}"
          "td:first-child{white-space:nowrap}img{max-width:100%;display:block;margin:6px 0}"
          "h2{border-bottom:1px solid #999;margin-top:1.6em}figure{margin:0 0 1.2em 0}"
          "figcaption{font-weight:bold;margin:4px 0}")


def report_html(doc: Mapping[str, Any], plots: Sequence[tuple[str, str, str]]) -> str:
    """report.html: the sections of report.md and the `plots` (plots.figures: title, file, base64
    PNG) embedded, so that the page stands alone."""
    title = html.escape(f"pbcal report: {doc['run']['job_name']}")
    parts = ["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>", f"<title>{title}</title>",
             f"<style>{_STYLE}</style></head><body>", f"<h1>{title}</h1>"]
    for name, md in _sections(doc):
        parts += [f"<h2>{html.escape(name)}</h2>", _md_to_html(md)]
    parts.append("<h2>Plots</h2>")
    for name, _, png in plots:
        parts += [f"<figure><figcaption>{html.escape(name)}</figcaption>",
                  f"<img alt='{html.escape(name)}' src='data:image/png;base64,{png}'></figure>"]
    parts.append("</body></html>\n")
    return "\n".join(parts)
