"""The result folder of a job run: results.json, residuals.csv, checkpoints.csv, report.md and a
self-contained report.html (plots embedded as base64 PNG, graphs.output.plots).

The folder is written atomically: everything goes into a temporary sibling folder which is
renamed to the result folder at the end, with a manifest (.pbcal-manifest.json) listing
every file; an existing result folder is replaced only with ``overwrite`` and only when pbcal
wrote it (scenarios.outputs). The reports are
rendered from the files alone (``render_reports``), so ``pbcal report DIR`` re-renders them.

results.json: run metadata (pbcal version, job file, job hash, UTC date, kind, sensor),
every parameter's estimate in SI with its unit, mode and sigmas (unscaled: a-priori
sigma0 = 1; scaled by sigma0^2), its identity beside its label (kind, owner: the image, camera
or arc id, ccd: the CCD or jitter-knot index or null, band: the band name or null;
graphs.adjustment.keys.BlockId; read from the label in folders of earlier versions, which
lack the four, the owner then null where the label does not show it), its display unit and factor (graphs.adjustment.units: shown = SI x
factor), its glossary line and, when estimated, its sigma inflation sqrt((R^-1)_ii) and the
three parameters most correlated with it, and its significance and datum entries (prior_value,
prior_sigma, t, significant, fixed_by; top level: significance, datum, correlation_threshold;
graphs.output.significance_report); the unscaled covariance and correlation of the
non-point parameters; the statistics (image points n_obs = n_image_points, observations
2 n_obs, prior rows, unknowns, redundancy, GCP / checkpoint / tie-point counts, v'Pv,
sigma0^2, sigma0 and its 95 % interval, chi-square band and verdict); the ground points in the
local frame (GCPs and checkpoints surveyed, tie points solved); residual RMSE per CCD in
pixels; the image columns of each CCD [first, count] per image; checkpoint figures per image (mean, standard deviation, RMSE, t-test per axis); the
initial_error (the LM cost at the initial values, before iteration 1; absent in folders of
earlier versions, whose convergence plot then starts at iteration 1); the iterations (error,
lambda, time); "jitter": the high-frequency attitude of every image
with [images.jitter] (spline, stated PSD, knots and their per-axis covariance, the
detrended RMS per axis; graphs.output.jitter_report; absent in folders of earlier versions: no
jitter). report.md and report.html: graphs.output.job_report.
residuals.csv: one row per image observation with its residual (v_line_px, v_column_px),
redundancy numbers, Baarda w and MDB, and robust weight (graphs.output.blunders, which also
gives results.json "blunder_test", "suspect_observations" (|w| > 3.29, largest first),
"downweighted_observations" (robust kernel) and "snooping" ([solver] snooping = true; its
removed observations also in rejected.csv)); residuals.csv of earlier versions (vx_px, vy_px)
is read under the new names.
checkpoints.csv: image_id, point_id, e_m, n_m (surveyed position in the local geodetic frame
at the GCP centroid), de_m, dn_m (estimated - surveyed; the single-image intersection is at
the surveyed height: folders of earlier versions give its du_m ~ 1e-6 m, which carries no
information) and the propagated sigmas and normalised errors sigma_e_m, sigma_n_m, z_e, z_n;
checkpoints_multi_image.csv, points.csv and points.geojson: graphs.output.points, whose
figures results.json also holds ("ground_points" gains the points.csv columns for the
points of the graph, "point_coordinates" says their CRS and labelling; "checkpoints" and
"checkpoints_multi_image" gain the sigmas, normalised errors and the points).
"""

from __future__ import annotations

import base64
import csv
import datetime
import json
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

from pbcal import __version__

from pbcal.scenarios.atomic import atomic_write_bytes, atomic_write_text
from pbcal.scenarios.files import checked_header, csv_text
from pbcal.scenarios.inputs import open_input
from pbcal.scenarios.manifest import refresh_manifest
from pbcal.scenarios.outputs import atomic_folder

from .blunders import (EARLIER_NAMES, REJECTED_COLUMNS, REQUIRED_COLUMNS, RESIDUAL_COLUMNS, TEXT_COLUMNS,
                       blunder_entries, rejected_rows, residual_rows)
from .jitter_report import check_jitter, jitter_entries
from .result_checks import check_statistics, check_unedited
from .significance_report import significance_entries, significance_flags
from .job_report import report_html, report_markdown
from .plots import figures
from ..adjustment.variables import Solution
from ..adjustment.keys import block_label, parameter_label, parse_label
from ..adjustment.statistics import correlation
from ..adjustment.units import cameras_of, display_estimates
from .points import (CHECKPOINT_SIGMA_COLUMNS, MULTI_CHECKPOINT_COLUMNS, POINT_COLUMNS, SIGMAS, checkpoint_sigmas,
                     multi_checkpoint_figures, multi_checkpoint_rows, point_rows, points_description, points_geojson,
                     weak_geometry_flags)

if TYPE_CHECKING:
    from ..analysis.reliability import Snooping
    from ..adjustment.result import AdjustmentResult
    from ..adjustment.problem import Adjustment
    from ..adjustment.checkpoints import Checkpoints



class SolvedJob(Protocol):
    """What a result folder (and the history's record of a run) reads of a loaded job: the
    structure of graphs.jobs.load.LoadedJob that the layers below the job files may name."""

    kind: str
    path: str
    name: str
    sensor: str
    output: str
    image_ids: list[str]
    ground_ids: list[str]
    ground_ecef: np.ndarray
    job_hash: str
    adjustment: Adjustment
    history: dict[str, Any]
    priors: dict[str, Any] | None
    ground_crs: str

    def run_history(self) -> dict[str, Any] | None: ...

    def run_priors(self) -> dict[str, Any] | None: ...


CHECKPOINT_COLUMNS = ("image_id", "point_id", "e_m", "n_m", "de_m", "dn_m")   # of every version (earlier: and du_m)


def _finite(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def checkpoint_rows(loaded: SolvedJob, result: AdjustmentResult) -> dict[str, list[dict[str, Any]]]:
    """{image: one row per checkpoint measurement (CHECKPOINT_COLUMNS without image_id, then
    points.CHECKPOINT_SIGMA_COLUMNS)}, surveyed E, N in the result's local geodetic frame; the
    single-image intersection is at the surveyed height, so it has no U error."""
    enu = dict(zip(loaded.ground_ids, result.local.from_ecef(loaded.ground_ecef)))
    sig = checkpoint_sigmas(result, loaded.adjustment) if result.image_checkpoints else {}
    return {iid: [dict(point_id=p, e_m=float(enu[p][0]), n_m=float(enu[p][1]), de_m=float(e[0]), dn_m=float(e[1]), **s)
                  for p, e, s in zip(cp.ids, cp.error_enu, sig[iid])] for iid, cp in result.image_checkpoints.items()}


def _checkpoint_figures(c: Checkpoints) -> dict[str, Any]:
    """RMSE, mean and standard deviation of the errors per axis (E, N) and the t-test of the
    mean against zero (statistics.bias_t_test)."""
    e = np.asarray(c.error_enu, dtype=float)
    std = e[:, :2].std(axis=0, ddof=1) if len(e) > 1 else np.full(2, np.nan)
    return {"n": len(c.ids), "rmse_e_m": c.rmse_e, "rmse_n_m": c.rmse_n,
            "mean_e_m": float(e[:, 0].mean()), "mean_n_m": float(e[:, 1].mean()),
            "std_e_m": _finite(std[0]), "std_n_m": _finite(std[1]),
            "t_e": _finite(c.t_e), "t_n": _finite(c.t_n), "t_critical": _finite(c.t_critical)}


def _sigma_figures(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """results.json checkpoints[image] additions: the median propagated sigma and the RMS of
    the normalised errors per axis (1 expected) and the checkpoint rows themselves."""
    return {**{f"median_sigma_{a}_m": float(np.median([r[f"sigma_{a}_m"] for r in rows])) for a in "en"},
            **{f"rms_z_{a}": float(np.sqrt(np.mean([r[f"z_{a}"] ** 2 for r in rows]))) for a in "en"},
            "sigmas": SIGMAS, "points": [dict(r) for r in rows]}


def _correlation_figures(names: Sequence[str], cov: np.ndarray,
                         partners: int = 3) -> dict[str, tuple[float, list[tuple[str, float]]]]:
    """{name: (sigma inflation, [(most correlated parameter, rho)] x partners)}: the inflation
    sqrt((R^-1)_ii) is the parameter's sigma over its sigma with every other parameter known
    (R the correlation matrix; 1 / (1 - multiple correlation^2) = (R^-1)_ii)."""
    if len(names) < 2:
        return {}
    corr = correlation(cov)
    try:
        infl = np.sqrt(np.maximum(np.diag(np.linalg.inv(corr)), 1.0))
    except np.linalg.LinAlgError:
        return {}
    order = np.argsort(-np.abs(corr - np.eye(len(names))), axis=1)[:, :partners]
    return {n: (float(infl[i]), [(names[j], float(corr[i, j])) for j in order[i]]) for i, n in enumerate(names)}


def _ground_points(loaded: SolvedJob, result: AdjustmentResult) -> list[dict[str, Any]]:
    """[{id, kind (gcp, checkpoint, tie), e_m, n_m}] in the local geodetic frame: GCPs and
    checkpoints at their surveyed position, tie points at their solved one."""
    adj = loaded.adjustment
    kind = {**{p: "gcp" for p in adj.gcp_ids}, **{p: "checkpoint" for p in adj.check_ids}}
    rows = [i for i, p in enumerate(loaded.ground_ids) if p in kind]
    ids = [loaded.ground_ids[i] for i in rows]
    enu = result.local.from_ecef(loaded.ground_ecef[rows]) if rows else np.zeros((0, 3))
    out = [dict(id=p, kind=kind[p], e_m=float(x[0]), n_m=float(x[1])) for p, x in zip(ids, enu)]
    tie = [p for p in result.points if p not in kind]
    if tie:
        xyz = result.local.from_ecef(np.array([result.points[p] for p in tie]))
        out += [dict(id=p, kind="tie", e_m=float(x[0]), n_m=float(x[1])) for p, x in zip(tie, xyz)]
    return out


def results_document(loaded: SolvedJob, result: AdjustmentResult, seconds: float | None = None,
                     residuals: Sequence[Mapping[str, Any]] | None = None,
                     snooping: Snooping | None = None) -> dict[str, Any]:
    """The JSON-ready results of a run (see module docstring); `residuals`: its residual_rows
    (made when not given), `snooping`: the data snooping of the run ([solver] snooping)."""
    adj = loaded.adjustment
    est = display_estimates(result, cameras_of(adj))
    for k, (infl, top) in _correlation_figures(result.parameter_names, result.covariance).items():
        est[k]["sigma_inflation"] = infl
        est[k]["most_correlated_with"] = [{"parameter": o, "rho": rho} for o, rho in top]
    chi2 = result.chi2
    multi = result.multi_checkpoints
    r = max(result.redundancy, 1)
    points = _ground_points(loaded, result)
    triangulated = {row["point_id"]: row for row in point_rows(result, adj, loaded.ground_crs)}
    for g in points:
        g.update({k: v for k, v in triangulated.get(g["id"], {}).items() if k not in ("point_id", "kind")})
    single = checkpoint_rows(loaded, result)
    enu = dict(zip(loaded.ground_ids, result.local.from_ecef(loaded.ground_ecef)))
    multi_rows = multi_checkpoint_rows(result, adj, enu)
    doc = {
        "run": {"pbcal_version": __version__, "job_file": os.path.abspath(loaded.path),
                "job_file_from_result": os.path.relpath(os.path.abspath(loaded.path), os.path.abspath(loaded.output)),
                "job_name": loaded.name,
                "job_hash_sha256": loaded.job_hash, "kind": loaded.kind, "sensor": loaded.sensor,
                "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "seconds": seconds, "images": loaded.image_ids,
                "priors_from_history_run": loaded.priors["run"] if loaded.priors else None,
                "history": loaded.run_history(), "priors": loaded.run_priors()},
        "images": {name: {"platform": m.platform.name, "object_frame": m.frame.name,
                          "ccd_columns": [[int(f), int(n)] for f, n in zip(m.camera.layout.first_column,
                                                                           m.camera.layout.n_columns)]}
                   for name, m in result.models.items()},
        "local_frame": result.local.name,
        "estimates": est,
        "parameters": result.parameter_names,
        "covariance_unscaled": result.covariance.tolist(),
        "correlation": correlation(result.covariance).tolist(),
        "statistics": {"n_obs": result.n_obs, "n_image_points": result.n_obs, "n_observations": 2 * result.n_obs,
                       "n_prior_rows": result.n_prior, "n_unknowns": result.n_unknowns,
                       "n_gcp": sum(p["kind"] == "gcp" for p in points),
                       "n_checkpoints": sum(p["kind"] == "checkpoint" for p in points),
                       "n_tie_points": sum(p["kind"] == "tie" for p in points),
                       "redundancy": result.redundancy, "vtpv": chi2.vtpv,
                       "sigma0_sq": chi2.sigma0_sq, "sigma0": float(np.sqrt(chi2.sigma0_sq)),
                       "chi2_band_95": [chi2.lower, chi2.upper],
                       "sigma0_band_95": [float(np.sqrt(chi2.lower / r)), float(np.sqrt(chi2.upper / r))],
                       "chi2_pass": None if result.robust else bool(chi2.passed),      # robust: not chi-square
                       "condition_number": float(result.condition),
                       "covariance": "unscaled (a-priori sigma0 = 1); sigma_scaled = sigma * sqrt(sigma0_sq)",
                       "robust_kernel": result.robust},
        "ground_points": points,
        "point_coordinates": points_description(loaded.ground_crs, float(np.sqrt(chi2.sigma0_sq))),
        "checkpoints": {iid: {**_checkpoint_figures(c), **_sigma_figures(single[iid])}
                        for iid, c in result.image_checkpoints.items()},
        "checkpoints_initial": {iid: _checkpoint_figures(c) for iid, c in result.image_checkpoints_initial.items()},
        "checkpoints_multi_image": None if multi is None else {
            "n": len(multi.ids), "rmse_e_m": float(multi.rmse_enu[0]), "rmse_n_m": float(multi.rmse_enu[1]),
            "rmse_u_m": float(multi.rmse_enu[2]), "rmse_3d_m": multi.rmse_3d,
            "median_convergence_deg": float(np.median(multi.convergence_deg)), **multi_checkpoint_figures(multi_rows)},
        "initial_error": result.initial_error,
        "iterations": [{"iteration": it.iteration, "error": it.error, "lambda": it.lambda_, "seconds": it.seconds}
                       for it in result.iterations],
        "residuals_per_ccd": result.ccd_residuals,
        "flags": list(result.flags),
        "correlations_above_threshold": [{"a": a, "b": b, "rho": r} for a, b, r in result.correlations],
        "jitter": jitter_entries(adj, result),
    }
    doc.update(significance_entries(result, adj, est))
    doc["flags"] += significance_flags(doc)
    doc.update(blunder_entries(residual_rows(result, _cameras(adj), adj.robust) if residuals is None else residuals,
                               result.robust, snooping))
    doc["flags"] += weak_geometry_flags(doc["checkpoints_multi_image"])
    return doc


def _cameras(adj: Adjustment) -> dict[str, str]:
    """{image id: the job's camera name} (residuals.csv)."""
    return {img.name: img.camera for img in adj.images}


def read_csv(path: str, columns: Sequence[str] | None = None, min_rows: int = 0) -> list[dict[str, Any]]:
    """Rows of a result CSV (ccd as int, image_id, camera, band and point_id as text, other
    columns as float; an empty reliability cell of residuals.csv as None; residuals.csv of
    earlier versions with vx_px, vy_px under their names v_line_px, v_column_px). Every defect -- a
    missing or unreadable file, a header without `columns`, a value that is not a number,
    fewer than `min_rows` rows -- is a ValueError naming the file (and line)."""
    name = os.path.basename(path)
    try:
        with open_input(path, "r", newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            header = checked_header(path, reader.fieldnames or [])
            rows = [(reader.line_num, r) for r in reader]
    except FileNotFoundError:
        raise ValueError(f"{path}: cannot read the result file: it is missing (a result folder holds "
                         f"results.json, residuals.csv and checkpoints.csv)") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path}: cannot read the result file ({exc})") from None
    renamed = {old: new for old, new in EARLIER_NAMES.items() if old in header and new not in header}
    header = [renamed.get(c, c) for c in header]
    missing = [c for c in (columns or ()) if c not in header]
    if missing:
        raise ValueError(f"{path}: not a pbcal {name}: the header lacks {', '.join(missing)}")
    out = []
    for line, r in rows:
        if None in r or any(v is None for v in r.values()):
            raise ValueError(f"{path}, line {line}: wrong number of fields")
        r = {renamed.get(k, k): v for k, v in r.items()}
        for k, v in r.items():
            if k in TEXT_COLUMNS:
                continue
            if k in RESIDUAL_COLUMNS and k not in REQUIRED_COLUMNS and v == "":
                r[k] = None                    # no reliability figures (redundancy too small for the tests)
            else:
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


def write_result_folder(folder: str, loaded: SolvedJob, result: AdjustmentResult, seconds: float | None = None,
                        overwrite: bool = False, snooping: Snooping | None = None) -> dict[str, Any]:
    """Write the result folder atomically with its manifest (see module docstring and
    scenarios.outputs: an existing folder is replaced only with ``overwrite`` and only when
    pbcal wrote it; otherwise OutputRefused); returns the results document."""
    folder = os.path.abspath(folder)
    with atomic_folder(folder, "run", overwrite) as tmp:
        res = residual_rows(result, _cameras(loaded.adjustment), loaded.adjustment.robust,
                            None if snooping is None else snooping.tests)     # snooping's last tests are the run's
        doc = results_document(loaded, result, seconds, res, snooping)
        with open(os.path.join(tmp, "results.json"), "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        cps = [{"image_id": iid, **row} for iid, c in doc["checkpoints"].items() for row in c["points"]]
        multi = (doc["checkpoints_multi_image"] or {}).get("points", [])
        pts = [{"point_id": g["id"], **{k: g[k] for k in POINT_COLUMNS[1:]}} for g in doc["ground_points"] if "x" in g]
        for name, rows, cols in (("residuals.csv", res, RESIDUAL_COLUMNS),
                                 ("checkpoints.csv", cps, CHECKPOINT_COLUMNS + CHECKPOINT_SIGMA_COLUMNS),
                                 ("checkpoints_multi_image.csv", multi, MULTI_CHECKPOINT_COLUMNS),
                                 ("points.csv", pts, POINT_COLUMNS)):
            with open(os.path.join(tmp, name), "w", encoding="utf-8", newline="") as f:
                f.write(csv_text(rows, cols))
        if snooping is not None:
            with open(os.path.join(tmp, "rejected.csv"), "w", encoding="utf-8", newline="") as f:
                f.write(csv_text(rejected_rows(snooping), REJECTED_COLUMNS))
        with open(os.path.join(tmp, "points.geojson"), "w", encoding="utf-8") as f:
            f.write(points_geojson(pts))
        render_reports(tmp)
    return doc


# ---------------------------------------------------------------------------- reports

def read_results(folder: str) -> dict[str, Any]:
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
    except RecursionError:
        raise ValueError(f"{path}: cannot read the result file: damaged, not a results document (arrays or "
                         f"objects nested too deeply to be read)") from None
    _identity_of_earlier_versions(path, doc)
    _check_results(path, doc)
    return doc


def _identity_of_earlier_versions(path: str, doc: object) -> None:
    """Estimates written before results.json kept their identity (no kind, owner, ccd or band:
    none of the four) get it from their label (keys.parse_label), the owner only where the
    label shows it (None otherwise), so that result folders of earlier versions stay readable.
    An estimate with some of the four and not all is damaged (_check_identity says so)."""
    est = doc.get("estimates") if isinstance(doc, dict) else None
    for label, e in est.items() if isinstance(est, dict) else ():
        if isinstance(e, dict) and not set(_IDENTITY) & set(e):
            try:
                p = parse_label(label)
            except ValueError as exc:
                raise ValueError(f"{path}: damaged: estimate {exc}") from None
            e.update(kind=p.kind, owner=p.owner, ccd=p.ccd, band=p.band)


def load_result_folder(folder: str) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, Any]]]:
    """(results document, residual rows, checkpoint rows) of a result folder (read_results;
    the CSV files likewise checked)."""
    doc = read_results(folder)
    return (doc, read_csv(os.path.join(folder, "residuals.csv"), REQUIRED_COLUMNS, min_rows=1),
            read_csv(os.path.join(folder, "checkpoints.csv"), CHECKPOINT_COLUMNS))


# what the reports read from results.json: key -> type (a dict: the keys of that table)
_RESULTS_SCHEMA = {
    "run": {"job_name": str, "kind": str, "sensor": str, "images": list, "pbcal_version": str, "utc": str,
            "job_hash_sha256": str},
    "statistics": {"n_obs": (int, float), "redundancy": (int, float), "vtpv": (int, float),
                   "sigma0_sq": (int, float), "chi2_band_95": list, "chi2_pass": (bool, type(None)),
                   "condition_number": (int, float), "n_observations": (int, float), "n_prior_rows": (int, float),
                   "n_unknowns": (int, float), "n_gcp": int, "n_checkpoints": int, "n_tie_points": int,
                   "sigma0": (int, float), "sigma0_band_95": list},
    "estimates": dict, "parameters": list, "correlation": list, "iterations": list, "residuals_per_ccd": list,
    "checkpoints": dict, "ground_points": list,
}
_DISPLAY = {"unit": str, "factor": (int, float), "sigma_unit": str, "sigma_factor": (int, float)}
_IDENTITY = {"kind": str, "owner": (str, type(None)), "ccd": (int, type(None)), "band": (str, type(None))}   # BlockId


def _check_results(path: str, doc: object, schema: Mapping[str, Any] = _RESULTS_SCHEMA, where: str = "") -> None:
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
        _check_results(path, e.get("display"), _DISPLAY, f"estimates.{k}.display")
        _check_identity(path, k, e)
    if not where and "jitter" in doc:
        check_jitter(path, doc["jitter"], doc["run"]["images"])


def _check_identity(path: str, label: str, e: Mapping[str, Any]) -> None:
    """An estimate's kind, owner, ccd and band (keys.BlockId.identity) are there, of their
    types, and give back its label (keys.block_label, the owner shown when the label shows one)."""
    _check_results(path, e, _IDENTITY, f"estimates.{label}")
    try:
        parts = parse_label(label)
    except ValueError as exc:
        raise ValueError(f"{path}: damaged: estimate {exc}") from None
    block = block_label(e["kind"], e["owner"] or "", parts.owner is not None, e["ccd"], e["band"])
    if (parts.owner is not None and e["owner"] is None) or parameter_label(block, parts.name) != label:
        raise ValueError(f"{path}: damaged: estimate {label!r} has kind {e['kind']!r}, owner {e['owner']!r}, "
                         f"ccd {e['ccd']!r} and band {e['band']!r}, which do not give its label")


def _allows_bool(kind: object) -> bool:
    return kind is bool or (isinstance(kind, tuple) and bool in kind)


def render_reports(folder: str) -> None:
    """(Re-)write report.md, report.html and the plots' PNG files (graphs.output.plots.figures)
    of a result folder from its files, each atomically, and their entries in its manifest
    when it has one. Edited results or inconsistent statistics are refused first, nothing
    written (graphs.output.result_checks)."""
    doc, res, cps = load_result_folder(folder)
    check_unedited(folder)
    check_statistics(os.path.join(folder, "results.json"), doc)
    plots = figures(doc, res, cps)
    md, html = report_markdown(doc), report_html(doc, plots)      # all rendered before any file is replaced
    atomic_write_text(os.path.join(folder, "report.md"), md)
    atomic_write_text(os.path.join(folder, "report.html"), html)
    for _, name, png in plots:
        atomic_write_bytes(os.path.join(folder, name), base64.b64decode(png))
    refresh_manifest(folder, ["report.md", "report.html", *(name for _, name, _ in plots)])
