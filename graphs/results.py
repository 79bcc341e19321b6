"""The result folder of a job run: results.json, residuals.csv, checkpoints.csv, report.md and a
self-contained report.html (plots embedded as base64 PNG, graphs.plots).

The folder is written atomically: everything goes into a temporary sibling folder which is
renamed to the result folder at the end, with a manifest (.pbcal-manifest.json) listing
every file; an existing result folder is replaced only with ``overwrite`` and only when pbcal
wrote it (scenarios.outputs). The reports are
rendered from the files alone (``render_reports``), so ``pbcal report DIR`` re-renders them.

results.json: run metadata (pbcal version, job file, job hash, UTC date, kind, sensor),
every parameter's estimate with its mode and sigmas (unscaled: a-priori sigma0 = 1; scaled
by sigma0^2), the unscaled covariance and correlation of the non-point parameters, the
statistics (observations, redundancy, v'Pv, sigma0^2, chi-square band), residual RMSE per
CCD in pixels, checkpoint figures per image, the iterations (error, lambda, time).
residuals.csv: image_id, point_id, ccd, column, line, vx_px, vy_px (focal-plane residual,
predicted - measured, x along track, y across track, in pixels).
checkpoints.csv: image_id, point_id, e_m, n_m (surveyed position in the local geodetic frame
at the GCP centroid) and de_m, dn_m, du_m (estimated - surveyed).
"""

import csv
import datetime
import html
import io
import json
import os

import numpy as np

from pbcal import __version__

from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.manifest import refresh_manifest
from pbcal.scenarios.outputs import atomic_folder

from .report import markdown_table
from .statistics import correlation

RESIDUAL_COLUMNS = ("image_id", "point_id", "ccd", "column", "line", "vx_px", "vy_px")
CHECKPOINT_COLUMNS = ("image_id", "point_id", "e_m", "n_m", "de_m", "dn_m", "du_m")


def _finite(x):
    return None if x is None or not np.isfinite(x) else float(x)


def residual_rows(result):
    """One row per observation in the adjustment (RESIDUAL_COLUMNS)."""
    out = []
    for iid, _, rows in result.solution.batches:
        r, m = result.residuals_px[iid], result.measurements[iid]
        for k, row in enumerate(rows):
            out.append(dict(image_id=iid, point_id=m.point_ids[row], ccd=int(m.ccd[row]), column=float(m.C[row]),
                            line=float(m.L[row]), vx_px=float(r[k, 0]), vy_px=float(r[k, 1])))
    return out


def checkpoint_rows(loaded, result):
    """One row per checkpoint measurement (CHECKPOINT_COLUMNS), surveyed E, N in the
    result's local geodetic frame."""
    enu = dict(zip(loaded.ground_ids, result.local.from_ecef(loaded.ground_ecef)))
    out = []
    for iid, cp in result.image_checkpoints.items():
        for p, e in zip(cp.ids, cp.error_enu):
            out.append(dict(image_id=iid, point_id=p, e_m=float(enu[p][0]), n_m=float(enu[p][1]),
                            de_m=float(e[0]), dn_m=float(e[1]), du_m=float(e[2])))
    return out


def _checkpoint_figures(c):
    return {"n": len(c.ids), "rmse_e_m": c.rmse_e, "rmse_n_m": c.rmse_n, "t_e": _finite(c.t_e),
            "t_n": _finite(c.t_n), "t_critical": _finite(c.t_critical)}


def results_document(loaded, result, seconds=None):
    """The JSON-ready results of a run (see module docstring)."""
    sig_u, sig_s = result.sigmas(), result.sigmas(scaled=True)
    units = result.units()
    est = {k: {"value": v, "mode": m, "unit": units[k], "sigma": _finite(sig_u.get(k)),
               "sigma_scaled": _finite(sig_s.get(k))}
           for k, (v, m) in result.estimates().items()}
    chi2 = result.chi2
    multi = result.multi_checkpoints
    doc = {
        "run": {"pbcal_version": __version__, "job_file": os.path.abspath(loaded.path),
                "job_file_from_result": os.path.relpath(os.path.abspath(loaded.path), os.path.abspath(loaded.output)),
                "job_name": loaded.name,
                "job_hash_sha256": loaded.job_hash, "kind": loaded.kind, "sensor": loaded.sensor,
                "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "seconds": seconds, "images": loaded.image_ids,
                "priors_from_history_run": loaded.priors["run"] if loaded.priors else None,
                "history": loaded.run_history(), "priors": loaded.run_priors()},
        "images": {name: {"platform": m.platform.name, "object_frame": m.frame.name}
                   for name, m in result.models.items()},
        "local_frame": result.local.name,
        "estimates": est,
        "parameters": result.parameter_names,
        "covariance_unscaled": result.covariance.tolist(),
        "correlation": correlation(result.covariance).tolist(),
        "statistics": {"n_obs": result.n_obs, "redundancy": result.redundancy, "vtpv": chi2.vtpv,
                       "sigma0_sq": chi2.sigma0_sq, "chi2_band_95": [chi2.lower, chi2.upper],
                       "chi2_pass": None if result.robust else bool(chi2.passed),      # robust: not chi-square
                       "condition_number": float(result.condition),
                       "covariance": "unscaled (a-priori sigma0 = 1); sigma_scaled = sigma * sqrt(sigma0_sq)",
                       "robust_kernel": result.robust},
        "checkpoints": {iid: _checkpoint_figures(c) for iid, c in result.image_checkpoints.items()},
        "checkpoints_initial": {iid: _checkpoint_figures(c) for iid, c in result.image_checkpoints_initial.items()},
        "checkpoints_multi_image": None if multi is None else {
            "n": len(multi.ids), "rmse_e_m": float(multi.rmse_enu[0]), "rmse_n_m": float(multi.rmse_enu[1]),
            "rmse_u_m": float(multi.rmse_enu[2]), "rmse_3d_m": multi.rmse_3d},
        "iterations": [{"iteration": it.iteration, "error": it.error, "lambda": it.lambda_, "seconds": it.seconds}
                       for it in result.iterations],
        "residuals_per_ccd": result.ccd_residuals,
        "flags": list(result.flags),
        "correlations_above_threshold": [{"a": a, "b": b, "rho": r} for a, b, r in result.correlations],
    }
    return doc


def _csv(rows, columns):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def read_csv(path, columns=None, min_rows=0):
    """Rows of a result CSV (ccd as int, other non-id columns as float). Every defect -- a
    missing or unreadable file, a header without `columns`, a value that is not a number,
    fewer than `min_rows` rows -- is a ValueError naming the file (and line)."""
    name = os.path.basename(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            rows = [(reader.line_num, r) for r in reader]
    except FileNotFoundError:
        raise ValueError(f"{path}: cannot read the result file: it is missing (a result folder holds "
                         f"results.json, residuals.csv and checkpoints.csv)") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path}: cannot read the result file ({exc})") from None
    missing = [c for c in (columns or ()) if c not in header]
    if missing:
        raise ValueError(f"{path}: not a pbcal {name}: the header lacks {', '.join(missing)}")
    out = []
    for line, r in rows:
        if None in r or any(v is None for v in r.values()):
            raise ValueError(f"{path}, line {line}: wrong number of fields")
        for k, v in r.items():
            if k not in ("image_id", "point_id"):
                try:
                    r[k] = int(v) if k == "ccd" else float(v)
                except ValueError:
                    raise ValueError(f"{path}, line {line}: column {k!r}: {v!r} is not a number") from None
                if k != "ccd" and not np.isfinite(r[k]):
                    raise ValueError(f"{path}, line {line}: column {k!r} is {v}")
        out.append(r)
    if len(out) < min_rows:
        raise ValueError(f"{path}: has no data rows")
    return out


def write_result_folder(folder, loaded, result, seconds=None, overwrite=False):
    """Write the result folder atomically with its manifest (see module docstring and
    scenarios.outputs: an existing folder is replaced only with ``overwrite`` and only when
    pbcal wrote it; otherwise OutputRefused); returns the results document."""
    folder = os.path.abspath(folder)
    with atomic_folder(folder, "run", overwrite) as tmp:
        doc = results_document(loaded, result, seconds)
        res = residual_rows(result)
        with open(os.path.join(tmp, "results.json"), "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        for name, rows, cols in (("residuals.csv", res, RESIDUAL_COLUMNS),
                                 ("checkpoints.csv", checkpoint_rows(loaded, result), CHECKPOINT_COLUMNS)):
            with open(os.path.join(tmp, name), "w", encoding="utf-8", newline="") as f:
                f.write(_csv(rows, cols))
        render_reports(tmp)
    return doc


# ---------------------------------------------------------------------------- reports

def read_results(folder):
    """The results document (results.json) of a result folder, checked; a damaged or
    incomplete one is a ValueError naming the file and what is wrong (a read error)."""
    path = os.path.join(folder, "results.json")
    if not os.path.isfile(path):
        raise ValueError(f"{folder}: no results.json (not a pbcal result folder)")
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the result file: damaged, not a results document ({exc})") from None
    _check_results(path, doc)
    return doc


def load_result_folder(folder):
    """(results document, residual rows, checkpoint rows) of a result folder (read_results;
    the CSV files likewise checked)."""
    doc = read_results(folder)
    return (doc, read_csv(os.path.join(folder, "residuals.csv"), RESIDUAL_COLUMNS, min_rows=1),
            read_csv(os.path.join(folder, "checkpoints.csv"), CHECKPOINT_COLUMNS))


# what the reports read from results.json: key -> type (a dict: the keys of that table)
_RESULTS_SCHEMA = {
    "run": {"job_name": str, "kind": str, "sensor": str, "images": list, "pbcal_version": str, "utc": str,
            "job_hash_sha256": str},
    "statistics": {"n_obs": (int, float), "redundancy": (int, float), "vtpv": (int, float),
                   "sigma0_sq": (int, float), "chi2_band_95": list, "chi2_pass": (bool, type(None)),
                   "condition_number": (int, float)},
    "estimates": dict, "parameters": list, "correlation": list, "iterations": list, "residuals_per_ccd": list,
    "checkpoints": dict,
}


def _check_results(path, doc, schema=_RESULTS_SCHEMA, where=""):
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: damaged: {where or 'the document'} is not a JSON object")
    for key, kind in schema.items():
        w = f"{where}.{key}" if where else key
        if key not in doc:
            raise ValueError(f"{path}: damaged: missing {w!r} (not a complete pbcal results document)")
        if isinstance(kind, dict):
            _check_results(path, doc[key], kind, w)
        elif not isinstance(doc[key], kind) or (isinstance(doc[key], bool) and not _allows_bool(kind)):
            raise ValueError(f"{path}: damaged: {w!r} has the wrong type ({type(doc[key]).__name__})")
    for k, e in doc.get("estimates", {}).items() if not where else ():
        if not (isinstance(e, dict) and {"mode", "value", "sigma", "sigma_scaled"} <= set(e)):
            raise ValueError(f"{path}: damaged: estimate {k!r} lacks mode, value, sigma or sigma_scaled")
        numbers = [e["value"]] + [e[n] for n in ("sigma", "sigma_scaled") if e[n] is not None]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in numbers):
            raise ValueError(f"{path}: damaged: estimate {k!r} holds a value or sigma that is not a number")


def _allows_bool(kind):
    return kind is bool or (isinstance(kind, tuple) and bool in kind)


def verdict(passed):
    """The chi-square verdict; None (a robust solve: sigma0^2 is not chi-square distributed) is n/a."""
    return "n/a (robust kernel)" if passed is None else "pass" if passed else "FAIL"


def _history_clause(run):
    """The report's words on the calibration history: where the priors came from, where the
    run is recorded."""
    pri, hist = run.get("priors"), run.get("history") or {}
    out = ""
    if pri:
        out += f"; priors (full covariance) from history run {pri['run']} ({pri['utc']}) in `{pri['database']}`"
    elif run.get("priors_from_history_run"):
        out += f"; priors from history run {run['priors_from_history_run']}"
    if hist.get("run_id") is not None:
        out += f"; recorded as history run {hist['run_id']} in `{hist['database']}`"
    return out


def _sections(doc):
    """(title, markdown) sections shared by report.md and report.html."""
    run, st = doc["run"], doc["statistics"]
    head = (f"Job `{run['job_name']}` ({run['kind']}), sensor {run['sensor']}, images {', '.join(run['images'])}; "
            f"pbcal {run['pbcal_version']}, {run['utc']}, job hash `{run['job_hash_sha256'][:16]}`"
            + _history_clause(run) + ".\n")
    if doc.get("images"):
        head += "\n" + "; ".join(f"image {k}: platform {v['platform']}, object frame {v['object_frame']}"
                                for k, v in doc["images"].items()) + ".\n"
    stats_md = (f"Observations {st['n_obs']}, redundancy {st['redundancy']}, v'Pv {st['vtpv']:.4f}, "
                f"sigma0^2 {st['sigma0_sq']:.4f}; chi-square 95 % band [{st['chi2_band_95'][0]:.3f}, "
                f"{st['chi2_band_95'][1]:.3f}]: {verdict(st['chi2_pass'])}; condition number "
                f"{st['condition_number']:.3g}; {len(doc['iterations'])} iterations.\n")
    rows = [dict(parameter=k, mode=e["mode"], estimate=f"{e['value']:.10g}",
                 sigma="" if e["sigma"] is None else f"{e['sigma']:.4g}",
                 sigma_scaled="" if e["sigma_scaled"] is None else f"{e['sigma_scaled']:.4g}")
            for k, e in doc["estimates"].items() if e["mode"] != "fixed"]
    params_md = ("Estimated parameters (SI units: m, rad, s); sigma: a-priori sigma0 = 1; sigma_scaled: "
                 "scaled by sigma0^2. Fixed parameters are listed in results.json.\n\n"
                 + markdown_table(rows, ("parameter", "mode", "estimate", "sigma", "sigma_scaled")))
    per_ccd = doc["residuals_per_ccd"]
    res_md = markdown_table(per_ccd, tuple(k for k in ("camera", "band") if per_ccd and k in per_ccd[0])
                            + ("ccd", "n", "rmse_x_px", "rmse_y_px", "mean_x_px", "mean_y_px"))
    cp = [dict(image=k, orientation="adjusted", **v) for k, v in doc["checkpoints"].items()]
    cp += [dict(image=k, orientation="initial", **v) for k, v in (doc.get("checkpoints_initial") or {}).items()]
    cp_md = (f"Errors estimated - surveyed in the local geodetic frame {doc.get('local_frame', '')} (E, N), each "
             "measurement intersected at the point's own height with the adjusted and with the initial "
             "orientation; t: Student bias test.\n\n"
             + (markdown_table(cp, ("image", "orientation", "n", "rmse_e_m", "rmse_n_m", "t_e", "t_n", "t_critical"))
                if cp else "No checkpoints.\n"))
    multi = doc.get("checkpoints_multi_image")
    if multi:
        cp_md += ("\nMulti-image intersection of all rays of a checkpoint (adjusted orientation):\n\n"
                  + markdown_table([multi], ("n", "rmse_e_m", "rmse_n_m", "rmse_u_m", "rmse_3d_m")))
    out = [("Summary", head + "\n" + stats_md), ("Parameters", params_md), ("Residuals per CCD (pixels)", res_md),
           ("Checkpoints", cp_md)]
    if doc.get("flags") is not None:
        out.append(("Flags", "\n".join(f"- {f}" for f in doc["flags"] or ["none"]) + "\n"))
    return out


def report_markdown(doc):
    parts = [f"# pbcal report: {doc['run']['job_name']}\n"]
    for title, md in _sections(doc):
        parts += [f"## {title}\n", md]
    parts.append("Plots: see report.html.\n")
    return "\n".join(parts)


def _md_to_html(md):
    """Tiny renderer for the markdown written here: tables, bullets, paragraphs."""
    out, table = [], []

    def flush():
        if table:
            cells = [[html.escape(c.strip()) for c in r.strip().strip("|").split("|")] for r in table]
            head, body = cells[0], cells[2:]
            out.append("<table><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in body) + "</table>")
            table.clear()
    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("- "):
            out.append(f"<li>{html.escape(line[2:])}</li>")
        elif line.strip():
            out.append(f"<p>{html.escape(line).replace('`', '')}</p>")
    flush()
    return "\n".join(out)


def report_html(doc, residuals, checkpoints):
    from .plots import figures
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'>",
             f"<title>pbcal report: {html.escape(doc['run']['job_name'])}</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;"
             "font-size:90%}td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
             "img{max-width:100%}</style></head><body>",
             f"<h1>pbcal report: {html.escape(doc['run']['job_name'])}</h1>"]
    for title, md in _sections(doc):
        parts += [f"<h2>{html.escape(title)}</h2>", _md_to_html(md)]
    parts.append("<h2>Plots</h2>")
    for title, png in figures(doc, residuals, checkpoints):
        parts += [f"<h3>{html.escape(title)}</h3>", f"<img alt='{html.escape(title)}' src='data:image/png;base64,{png}'>"]
    parts.append("</body></html>\n")
    return "\n".join(parts)


def render_reports(folder):
    """(Re-)write report.md and report.html of a result folder from its files (and their
    entries in its manifest, when it has one)."""
    doc, res, cps = load_result_folder(folder)
    atomic_write_text(os.path.join(folder, "report.md"), report_markdown(doc))
    atomic_write_text(os.path.join(folder, "report.html"), report_html(doc, res, cps))
    refresh_manifest(folder, ["report.md", "report.html"])
