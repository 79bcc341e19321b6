"""``pbcal analyze JOB``: pre-analysis of a user's own job, before any measurement exists.

The job's geometry (cameras, images with their metadata or product geometry, ground
points, priors) is assembled as ``pbcal run`` would assemble it. Its observations are, by
what the job has:

- no [[observations]]: every surveyed point whose image position, PREDICTED from the
  metadata (ground-to-image of the initial state), falls inside an image is observed there
  with the sigma given (--sigma-px): the plan of a campaign;
- observation files and ``predict``: their point-image pairs and sigmas, the surveyed
  points' positions predicted from the metadata (tie points keep their measured positions:
  without coordinates there is nothing to predict from);
- observation files: their points, positions and sigmas as measured (the design the run
  will have; an inaccurate metadata, e.g. a launch shift of the mounting of minutes of arc,
  moves predicted points by hundreds of pixels and changes which CCD sees them).

Linearised at
the initial state (points at their surveyed or intersected positions), the expected
covariance of all unknowns is

    Sigma = (A' P A)^-1        (unscaled, a-priori sigma0 = 1; QR Bayes tree)

which a run on measurements of those sigmas reproduces to first order. Reported:

- every non-point parameter's expected sigma and every correlation above the threshold
  (names as in results.json), the condition number of the correlation matrix;
- estimability: the rank check (points eliminated) -- a singular design is reported with
  the parameters it cannot separate, and no covariance is given;
- every GCP and tie point's expected sigma E, N, U (local geodetic frame), and every
  checkpoint's expected E, N, U sigma when intersected from each image at its own height
  (first-order propagation of the parameter covariance and the pixel sigma);
- per observation the minimal detectable blunder (Baarda: delta0 / sqrt(r_i) sigma_i per
  coordinate, alpha0 = 0.001, power 0.8) and its redundancy numbers.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import numpy as np

from pbcal.factors.frames import EcefFrame, enu_axes

from ..adjustment.assembler import assemble, image_models, image_state

from ..adjustment.problem import Adjustment
from ..adjustment.variables import Solution
from ..adjustment.covariance import joint_covariance, point_covariances
from ..adjustment.estimability import SingularDesignError, check_rank
from ..adjustment.ground import ImageMeasurements, project_points
from ..adjustment.optimizer import GraphSystem, key_dimensions
from ..adjustment.solve import ParameterNames
from ..adjustment.statistics import correlation
from ..adjustment.units import cameras_of, display_unit, sigma_text
from pbcal.scenarios.atomic import atomic_write_text
from .reliability import factor_redundancies, observation_tests, reliability
from .uncertainty import single_image_checkpoint_covariances


def predicted_adjustment(adj: Adjustment, sigma_px: float | None = None, planned: bool = False) -> Adjustment:
    """A copy of `adj` whose surveyed points' measurements are predicted from the metadata
    (module docstring); `planned`: the job had no observations: every surveyed point inside
    an image is observed there with `sigma_px` (else the measurements' own sigmas)."""
    frame = adj.frame or EcefFrame()
    models = image_models(adj, validate=False)
    gpos = {p: i for i, p in enumerate(adj.ground.ids)}
    surveyed = set(adj.gcp_ids) | set(adj.check_ids)
    images = []
    for img in adj.images:
        model, m = models[img.name], img.measurements
        ids = [p for p in (adj.gcp_ids + adj.check_ids if planned else dict.fromkeys(m.point_ids)) if p in surveyed]
        X = frame.from_ecef(adj.ground.X[[gpos[p] for p in ids]]) if ids else np.zeros((0, 3))
        ccd, C, L = project_points(model, image_state(adj, img, {}, {}, {}), X)
        cam = model.camera
        inside = np.isfinite(C) & (C >= -0.5) & (C <= cam.layout.n_image_columns - 0.5) & (L >= -0.5) & \
            (L <= cam.n_lines - 0.5)
        sig = {}
        if not planned:
            sig = dict(zip(m.point_ids, np.asarray(m.sigma_px, dtype=float)))
        keep = [k for k in range(len(ids)) if inside[k]]
        rows = [(ids[k], int(ccd[k]), C[k], L[k], sig.get(ids[k], sigma_px), 0) for k in keep]
        if not planned:                          # tie points keep their measured positions (and bands)
            band = np.zeros(len(m.point_ids), dtype=int) if m.band is None else m.band
            rows += [(p, int(c), x, y, s, int(b)) for p, c, x, y, s, b in zip(m.point_ids, m.ccd, m.C, m.L,
                                                                               m.sigma_px, band) if p not in surveyed]
        if any(r[4] is None for r in rows):
            raise ValueError("give the pixel sigma of the planned measurements (--sigma-px)")
        if not rows:
            raise ValueError(f"image {img.name}: no surveyed point falls inside it with the metadata geometry")
        pid, cc, CC, LL, ss, bb = (list(t) for t in zip(*rows))
        images.append(dataclasses.replace(img, measurements=ImageMeasurements(
            pid, np.array(cc), np.array(CC), np.array(LL), np.array(ss, float),
            None if m.band is None else np.array(bb, dtype=int))))
    return dataclasses.replace(adj, images=images)


def analyze(adj: Adjustment, correlation_threshold: float | None = None) -> dict[str, Any]:
    """The pre-analysis document (module docstring) of an Adjustment with predicted
    measurements (predicted_adjustment)."""
    asm = assemble(adj)
    var = asm.variables
    linear = asm.graph.linearize(asm.values)
    dims = key_dimensions(asm.values)
    names_by_key = ParameterNames({k: var.names(k) for k in asm.nonpoint_keys}, asm.point_keys)
    n_obs = asm.n_rows // 2
    doc: dict[str, Any] = {"observations": n_obs, "prior_rows": asm.n_prior,
           "unknowns": int(sum(dims.values())), "redundancy": int(asm.n_rows + asm.n_prior - sum(dims.values())),
           "covariance": "unscaled (a-priori sigma0 = 1), linearised at the initial (metadata) state"}
    try:
        doc["condition_number"] = check_rank(linear, names_by_key, dims, point_keys=list(asm.point_keys.values()))
        doc["estimable"], doc["singular"] = True, None
    except SingularDesignError as exc:
        doc["estimable"], doc["singular"] = False, str(exc)
        return doc
    ordering = asm.ordering
    keys = asm.nonpoint_keys
    cov = joint_covariance(linear, ordering, keys)
    ids = [p for k in keys for p in var.parameter_ids(k)]
    sig = np.sqrt(np.diag(cov))
    camera = cameras_of(adj)
    doc["parameters"] = {p.label: {"sigma": float(s), "unit": p.unit,
                                   "display": display_unit(p.block.kind, p.name, p.unit,
                                                           camera(p.block.kind, p.block.owner))}
                         for p, s in zip(ids, sig)}
    corr = correlation(cov) if cov.size else cov
    thr = adj.correlation_threshold if correlation_threshold is None else correlation_threshold
    doc["correlation_threshold"] = thr
    doc["correlations_above_threshold"] = sorted(
        ({"a": ids[i].label, "b": ids[j].label, "rho": float(corr[i, j])} for i in range(len(ids))
         for j in range(i + 1, len(ids)) if abs(corr[i, j]) > thr), key=lambda c: -abs(c["rho"]))
    ev = np.linalg.eigvalsh(corr) if corr.size else np.ones(1)
    doc["correlation_condition_number"] = float(ev[-1] / ev[0])
    point_ids = list(asm.point_keys)
    P = point_covariances(linear, ordering, keys, [asm.point_keys[p] for p in point_ids])
    R = np.swapaxes(enu_axes(asm.frame.to_ecef(np.array([asm.values.atPoint3(asm.point_keys[p]) for p in point_ids])
                                               .reshape(-1, 3))), 1, 2) @ asm.frame.rotation   # frame -> E, N, U
    enu = np.einsum("nij,njk,nlk->nil", R, P, R)
    gcps = set(adj.gcp_ids)
    doc["points"] = {p: {"role": "gcp" if p in gcps else "tie",
                         "sigma_enu_m": np.sqrt(np.maximum(np.diagonal(c), 0.0)).tolist()} for p, c in zip(point_ids, enu)}
    sol = Solution(asm.graph, asm.values, GraphSystem(linear, ordering, True, {}, asm.values.zeroVectors()), ordering, var,
                   asm.point_keys, asm.batches)
    doc["checkpoints"] = _checkpoints(adj, sol)
    with np.errstate(all="ignore"):
        frs = factor_redundancies(sol)
        try:
            rel = reliability(sol, tests=observation_tests(sol, factors=frs))
        except ValueError as exc:              # too little redundancy for the tests
            doc["observations_reliability"], doc["reliability_note"] = [], str(exc)
            return doc
    meas = {img.name: img.measurements for img in adj.images}
    doc["observations_reliability"] = [
        {"image_id": name, "point_id": meas[name].point_ids[row], "r_x": float(r[0]), "r_y": float(r[1]),
         "mdb_x_px": float(d[0]), "mdb_y_px": float(d[1])}
        for name, row, r, d in zip(rel.images, rel.rows, rel.r_xy, rel.mdb_px)]
    doc["mdb_delta0"] = rel.delta0
    return doc


def _checkpoints(adj: Adjustment, sol: Solution) -> dict[str, dict[str, list[float]]]:
    """{checkpoint: {image: sigma E, N, U}} of single-image intersections at own height
    (uncertainty.single_image_checkpoint_covariances)."""
    out: dict[str, dict[str, list[float]]] = {}
    for name, (ids, cov) in single_image_checkpoint_covariances(sol, adj).items():
        for p, c in zip(ids, cov):
            out.setdefault(p, {})[name] = np.sqrt(np.maximum(np.diagonal(c), 0.0)).tolist()
    return out


def analysis_markdown(doc: dict[str, Any], job_path: str) -> str:
    lines = [f"# pbcal pre-analysis: {job_path}\n",
             f"Observations {doc['observations']}, prior rows {doc['prior_rows']}, unknowns {doc['unknowns']}, "
             f"redundancy {doc['redundancy']}; {doc['covariance']}.\n"]
    if not doc["estimable"]:
        lines.append(f"**Not estimable**: {doc['singular']}\n")
        return "\n".join(lines)
    lines.append(f"Estimable; condition number {doc['condition_number']:.3g}, of the correlation matrix "
                 f"{doc['correlation_condition_number']:.3g}.\n\nExpected sigmas in the units people quote "
                 "(graphs.adjustment.units; analysis.json keeps SI with the unit and the display factor).\n\n"
                 "| parameter | expected sigma | unit |\n|---|---|---|")
    lines += [f"| {k} | {sigma_text(v['sigma'] * v['display']['sigma_factor'])} | {v['display']['sigma_unit']} |"
              for k, v in doc["parameters"].items()]
    if doc["correlations_above_threshold"]:
        lines.append(f"\n{len(doc['correlations_above_threshold'])} pair(s) of parameters with |rho| > "
                     f"{doc['correlation_threshold']:g}:\n")
        lines += [f"- {c['a']} ~ {c['b']}: {c['rho']:+.4f}" for c in doc["correlations_above_threshold"]]
    mdb = doc.get("observations_reliability") or []
    if mdb:
        worst = max(mdb, key=lambda o: max(o["mdb_x_px"], o["mdb_y_px"]))
        lines.append(f"\nMinimal detectable blunder (alpha0 0.001, power 0.8): largest "
                     f"{max(worst['mdb_x_px'], worst['mdb_y_px']):.2f} px at point {worst['point_id']} in image "
                     f"{worst['image_id']}; every observation in analysis.json.")
    return "\n".join(lines) + "\n"


def write_analysis(folder: str, doc: dict[str, Any], job_path: str) -> None:
    """analysis.json and analysis.md into `folder` (a temporary folder of atomic_folder)."""
    atomic_write_text(os.path.join(folder, "analysis.json"), json.dumps(doc, indent=1, default=_json) + "\n")
    atomic_write_text(os.path.join(folder, "analysis.md"), analysis_markdown(doc, job_path))


def _json(v: object) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(type(v))

