"""The triangulated points of a run (points.csv, points.geojson, results.json "ground_points")
and the checkpoints' propagated sigmas (checkpoints.csv, checkpoints_multi_image.csv,
results.json "checkpoints" and "checkpoints_multi_image").

points.csv: one row per ground point of the graph (GCPs and tie points; checkpoints are not
in the adjustment), POINT_COLUMNS:

- x, y, z: the adjusted point in the job's CRS, the CRS of its (first) ground-control file
  (EPSG:4978 ECEF when the job has none), x = easting or longitude, y = northing or
  latitude whatever the CRS's own axis order (the job file's default axis_order = "xy"),
  z = ellipsoidal height (geocentric CRS: X, Y, Z); metres, or degrees for a geographic CRS;
  transformed from ECEF by pyproj as the job's ground file was read into ECEF
  (scenarios.geodesy), so that x, y, z of a GCP compare with its ground.csv row;
- lon_deg, lat_deg, h_m: geodetic longitude, latitude and ellipsoidal height of the model
  ECEF on GRS80 (factors.frames.ecef_to_geodetic; ITRF ~ SIRGAS 2000 ~ WGS84: for a job CRS
  on another realisation, e.g. EPSG:4979, x, y, z differ from them by the pyproj datum
  shift, centimetres);
- sigma_e_m, sigma_n_m, sigma_u_m, corr_en, corr_eu, corr_nu: the point's 3x3 covariance in
  the local geodetic E, N, U axes AT THE POINT (analysis.uncertainty.point_covariances_enu,
  the structured solver's point marginals), UNSCALED (a-priori sigma0 = 1, as the estimates'
  "sigma"); scaled sigma = sigma x sigma0 (results.json statistics.sigma0);
- n_rays: image measurements of the point in its reference band (one per image for a
  single-band camera); convergence_deg: the largest angle between its rays
  (adjustment.checkpoints.convergence_angles; 0 for one ray);
- rms_px: RMS of its image residuals over every band and both coordinates,
  sqrt(sum(v_x^2 + v_y^2) / (2 n)) [px].

points.geojson (RFC 7946): a FeatureCollection, one Point feature per row at [lon_deg,
lat_deg, h_m] (h above the WGS 84 ellipsoid), its properties the row.

Checkpoints (checkpoints.csv, CHECKPOINT_SIGMA_COLUMNS beside the errors): each
single-image measurement's propagated sigma E, N at the solution (intersection at its
surveyed height with the parameters' covariance and its pixel noise:
analysis.uncertainty.single_image_checkpoint_covariances) and its normalised errors z = error /
sigma per axis. Multi-image checkpoints (checkpoints_multi_image.csv, MULTI_CHECKPOINT_COLUMNS):
the intersection error E, N, U, its propagated sigmas and correlations
(analysis.uncertainty.multi_image_checkpoint_covariances), z per axis, z2 = e' C^-1 e
(chi-square with 3 degrees of freedom under the model), n_rays and convergence_deg. All
sigmas unscaled (a-priori sigma0 = 1).

The report (output.job_report) gains points_section: per kind the median and largest sigmas.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from pbcal.factors.frames import ecef_to_geodetic
from pbcal.scenarios.geodesy import from_ecef

from ..adjustment.checkpoints import convergence_angles
from ..adjustment.variables import Solution
from .summaries import markdown_table
from ..adjustment.ground import reference_band_rows
from ..analysis.uncertainty import (UNSCALED, multi_image_checkpoint_covariances, point_covariances_enu,
                                    single_image_checkpoint_covariances)

if TYPE_CHECKING:
    from ..adjustment.problem import Adjustment
    from ..adjustment.result import AdjustmentResult

POINT_COLUMNS = ("point_id", "kind", "x", "y", "z", "lon_deg", "lat_deg", "h_m", "sigma_e_m", "sigma_n_m",
                 "sigma_u_m", "corr_en", "corr_eu", "corr_nu", "n_rays", "convergence_deg", "rms_px")
CHECKPOINT_SIGMA_COLUMNS = ("sigma_e_m", "sigma_n_m", "z_e", "z_n")
MULTI_CHECKPOINT_COLUMNS = ("point_id", "e_m", "n_m", "de_m", "dn_m", "du_m", "sigma_e_m", "sigma_n_m", "sigma_u_m",
                            "corr_en", "corr_eu", "corr_nu", "z_e", "z_n", "z_u", "z2", "n_rays", "convergence_deg")
SIGMAS = UNSCALED + "; scaled sigma = sigma x sigma0"

# convergence below which a multi-image intersection is flagged as weak: for two rays of
# intersection angle gamma and equal precision across each ray, the error along their
# bisector (the height, for rays fore and aft) over the error along the base is
# cot(gamma / 2): 11.4 at 10 deg (see checkpoint_geometry_words)
WEAK_CONVERGENCE_DEG = 10.0


def _covariance_columns(cov: np.ndarray) -> dict[str, float]:
    """sigma_e_m, sigma_n_m, sigma_u_m and corr_en, corr_eu, corr_nu of a Sigma_ENU (3, 3)."""
    s = np.sqrt(np.maximum(np.diagonal(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = cov / np.outer(s, s)
    out = {f"sigma_{a}_m": float(v) for a, v in zip("enu", s)}
    out.update({f"corr_{a}{b}": float(r[i, j]) if np.isfinite(r[i, j]) else 0.0
                for a, b, i, j in (("e", "n", 0, 1), ("e", "u", 0, 2), ("n", "u", 1, 2))})
    return out


def _rays_of_points(result: AdjustmentResult, adj: Adjustment,
                    point_ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n_rays (N,), convergence_deg (N,), rms_px (N,)) of `point_ids` from the solved images."""
    at = {p: i for i, p in enumerate(point_ids)}
    group, direction = [], []
    sq, n_res = np.zeros(len(point_ids)), np.zeros(len(point_ids))
    for iid, _, rows in cast(Solution, result.solution).batches:     # a solver's result carries its solution
        m, v = result.measurements[iid], result.residuals_px[iid]
        idx = np.array([at.get(m.point_ids[r], -1) for r in rows], dtype=int)
        ok = idx >= 0
        np.add.at(sq, idx[ok], np.sum(v[ok] ** 2, axis=1))
        np.add.at(n_res, idx[ok], 2)
    for img in adj.images:
        m = reference_band_rows(img.measurements)
        rows = np.array([r for r, p in enumerate(m.point_ids) if p in at], dtype=int)
        if rows.size and img.name in result.states:
            _, d = result.models[img.name].rays(result.states[img.name], np.asarray(m.ccd)[rows],
                                                np.asarray(m.C)[rows], np.asarray(m.L)[rows])
            group.append(np.array([at[m.point_ids[r]] for r in rows], dtype=int))
            direction.append(d)
    g = np.concatenate(group) if group else np.zeros(0, dtype=int)
    d = np.concatenate(direction) if direction else np.zeros((0, 3))
    rms = np.sqrt(sq / np.maximum(n_res, 1))                # 0 for a point without image residuals
    return np.bincount(g, minlength=len(point_ids)), convergence_angles(g, d, len(point_ids)), rms


def point_rows(result: AdjustmentResult, adj: Adjustment, crs: str) -> list[dict[str, Any]]:
    """One row per ground point of the graph (POINT_COLUMNS; module docstring), GCPs first in
    the graph's order; `crs`: the job's CRS (jobs.load.LoadedJob.ground_crs)."""
    sol = cast(Solution, result.solution)
    gcps = set(adj.gcp_ids)
    ids = [p for p in sol.point_keys if p in gcps] + [p for p in sol.point_keys if p not in gcps]
    if not ids:
        return []
    X, cov, _ = point_covariances_enu(result, ids)
    x, y, z = (np.atleast_1d(a) for a in from_ecef(crs, X))
    lon, lat, h = ecef_to_geodetic(X)
    n_rays, conv, rms = _rays_of_points(result, adj, ids)
    return [{"point_id": p, "kind": "gcp" if p in gcps else "tie", "x": float(x[i]), "y": float(y[i]),
             "z": float(z[i]), "lon_deg": float(lon[i]), "lat_deg": float(lat[i]), "h_m": float(h[i]),
             **_covariance_columns(cov[i]), "n_rays": int(n_rays[i]), "convergence_deg": float(conv[i]),
             "rms_px": float(rms[i])} for i, p in enumerate(ids)]


def points_geojson(rows: Sequence[Mapping[str, Any]]) -> str:
    """points.geojson (RFC 7946) of point_rows: one Point feature per row at [lon, lat, h]."""
    features = [{"type": "Feature", "id": r["point_id"],
                 "geometry": {"type": "Point", "coordinates": [r["lon_deg"], r["lat_deg"], r["h_m"]]},
                 "properties": dict(r)} for r in rows]
    return json.dumps({"type": "FeatureCollection", "features": features}, indent=1) + "\n"


def points_description(crs: str, sigma0: float) -> dict[str, Any]:
    """results.json "point_coordinates": what x, y, z and the point sigmas are."""
    return {"crs": crs, "axes": "x = easting or longitude, y = northing or latitude, z = ellipsoidal height "
                                "(geocentric CRS: X, Y, Z)",
            "geodetic": "lon_deg, lat_deg, h_m: GRS80 ellipsoid (ITRF ~ WGS84)",
            "covariance": f"E, N, U at each point; {SIGMAS}", "sigma0": sigma0}


def checkpoint_sigmas(result: AdjustmentResult, adj: Adjustment) -> dict[str, list[dict[str, float]]]:
    """{image: [CHECKPOINT_SIGMA_COLUMNS per checkpoint measurement]} in the order of
    result.image_checkpoints[image] (module docstring)."""
    cov = single_image_checkpoint_covariances(cast(Solution, result.solution), adj)
    out: dict[str, list[dict[str, float]]] = {}
    for iid, cp in result.image_checkpoints.items():
        ids, c = cov[iid]
        if ids != cp.ids:
            raise RuntimeError(f"image {iid}: checkpoint sigmas in another order than the checkpoint errors")
        s = np.sqrt(np.maximum(np.diagonal(c, axis1=1, axis2=2), 0.0))
        out[iid] = [{"sigma_e_m": float(si[0]), "sigma_n_m": float(si[1]), "z_e": float(e[0] / si[0]),
                     "z_n": float(e[1] / si[1])} for si, e in zip(s, cp.error_enu)]
    return out


def multi_checkpoint_rows(result: AdjustmentResult, adj: Adjustment,
                          surveyed_enu: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """MULTI_CHECKPOINT_COLUMNS of each multi-image checkpoint (module docstring); `surveyed_enu`:
    point id -> surveyed position in the result's local frame."""
    multi = result.multi_checkpoints
    if multi is None:
        return []
    cov = multi_image_checkpoint_covariances(cast(Solution, result.solution), adj, multi)
    out = []
    for p, e, c, n, g in zip(multi.ids, multi.error_enu, cov, multi.n_rays, multi.convergence_deg):
        cols = _covariance_columns(c)
        s = np.array([cols[f"sigma_{a}_m"] for a in "enu"])
        out.append({"point_id": p, "e_m": float(surveyed_enu[p][0]), "n_m": float(surveyed_enu[p][1]),
                    "de_m": float(e[0]), "dn_m": float(e[1]), "du_m": float(e[2]), **cols,
                    **{f"z_{a}": float(e[i] / s[i]) for i, a in enumerate("enu")},
                    "z2": float(e @ np.linalg.solve(c, e)), "n_rays": int(n), "convergence_deg": float(g)})
    return out


def multi_checkpoint_figures(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """results.json checkpoints_multi_image additions: the median propagated sigmas, the mean
    z2 (3 expected), the weak intersections and the rows themselves."""
    if not rows:
        return {}
    weak = [r["point_id"] for r in rows if r["convergence_deg"] < WEAK_CONVERGENCE_DEG]
    return {**{f"median_sigma_{a}_m": float(np.median([r[f"sigma_{a}_m"] for r in rows])) for a in "enu"},
            "mean_z2": float(np.mean([r["z2"] for r in rows])), "sigmas": SIGMAS,
            "weak_convergence_deg": WEAK_CONVERGENCE_DEG, "weak_geometry": weak, "points": [dict(r) for r in rows]}


def weak_geometry_flags(multi: Mapping[str, Any] | None) -> list[str]:
    """results.json flags: the multi-image checkpoints intersected below WEAK_CONVERGENCE_DEG."""
    if not multi or not multi.get("weak_geometry"):
        return []
    ratio = 1.0 / np.tan(np.radians(WEAK_CONVERGENCE_DEG / 2))
    return [f"weak intersection geometry: {len(multi['weak_geometry'])} of {multi['n']} multi-image checkpoints meet "
            f"at a convergence below {WEAK_CONVERGENCE_DEG:g} deg (median {multi['median_convergence_deg']:.2f} deg): "
            f"their height error is over cot({WEAK_CONVERGENCE_DEG / 2:g} deg) = {ratio:.1f} times the along-base one; "
            f"judge RMSE U against sigma U"]


def points_section(doc: Mapping[str, Any]) -> str:
    """The report's triangulated-points section: per kind the count, the median and largest
    sigma E, N, U, the median rays and convergence and the largest residual RMS; "" for a
    results document without the points (earlier versions)."""
    pts = [g for g in doc.get("ground_points", []) if "sigma_u_m" in g]
    if not pts:
        return ""
    rows = []
    for kind in ("gcp", "tie"):
        k = [g for g in pts if g["kind"] == kind]
        if k:
            s = np.array([[g[f"sigma_{a}_m"] for a in "enu"] for g in k])
            rows.append({"kind": kind, "n": len(k),
                         **{f"median sigma {a} (m)": float(v) for a, v in zip("ENU", np.median(s, axis=0))},
                         **{f"max sigma {a} (m)": float(v) for a, v in zip("ENU", s.max(axis=0))},
                         "median rays": float(np.median([g["n_rays"] for g in k])),
                         "median convergence (deg)": float(np.median([g["convergence_deg"] for g in k])),
                         "max RMS (px)": max(g["rms_px"] for g in k)})
    pc = doc.get("point_coordinates", {})
    return (f"Every GCP and tie point of the adjustment in points.csv and points.geojson: coordinates in "
            f"{pc.get('crs', 'the job CRS')} and geodetic, sigmas {pc.get('covariance', 'in E, N, U at each point')}, "
            f"rays, convergence and residual RMS.\n\n" + markdown_table(rows, tuple(rows[0])))
