"""The pre-analysis studies of ``pbcal experiments preanalysis`` (graphs.analysis.preanalysis on
planned designs of the built-in simulated scenes).

- ``gcp_study``: PRISM scene (the model-truth image of montecarlo.prism_truth), precision
  of the parameters and of the ground at all 23 points versus the number and layout of the
  GCPs (layouts: "spread" = farthest-point sampling from the corner points, "central" =
  the points nearest to the scene centre).
- ``interior_study``: calibration field with one view direction (pass 0 only) against two,
  for sets of free interior parameters: estimable (rank and datum checks pass), the largest
  correlation and the sigmas of the interior parameters.
"""

import dataclasses
from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from pbcal.factors.focal_plane import Camera
from pbcal.factors.interior import INTERIOR
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.parameters import FREE
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY
from pbcal.scenarios.calibration_field import CalibrationField, simulate_calibration_field

from ..adjustment.estimability import SingularDesignError
from ..adjustment.optimizer import OptimizationError
from ..analysis.preanalysis import preanalysis
from ..analysis.uncertainty import covariance_products
from ..builders.calibration import calibrate
from ..builders.orientation import OrientationJob, orient_image
from .calibration_runs import CalibrationConfig, camera_blocks, field_job
from .montecarlo import prism_truth


def planned_field(seed: int = 0, passes: int = 2) -> CalibrationField:
    """The calibration field as a plan: exact measurements, exact survey, metadata priors
    (orbit data, star tracker, laboratory mounting) at the truth; job sigmas 0.3 px, 0.1 m."""
    fld = simulate_calibration_field(seed, sigma_px=0.0, sigma_ground=0.0, passes=passes)
    fld.sigma_px, fld.sigma_ground = 0.3, 0.1
    for p in fld.passes:
        p.orbit_data = p.truth[TRAJECTORY].copy()
        p.star_tracker = p.truth[ATTITUDE].copy()
    fld.lab_mounting = fld.passes[0].truth[MOUNTING].copy()
    return fld


def planned_prism(model: str = "ON1",
                  gcp_ids: Sequence[str] | None = None) -> tuple[OrientationJob, list[str], np.ndarray]:
    """(plan job, all point ids, ECEF) of the model-truth PRISM image with exact survey;
    gcp_ids: the GCPs (default: distribution 1), every other point is a checkpoint."""
    job, _, _, X_true, _, _ = prism_truth(model)
    ids = list(job.ground.ids)
    gcp = list(job.gcp_ids) if gcp_ids is None else list(gcp_ids)
    ground = dataclasses.replace(job.ground, X=X_true.copy())
    return dataclasses.replace(job, ground=ground, gcp_ids=gcp, check_ids=[p for p in ids if p not in gcp]), ids, X_true


def gcp_layout(ids: Sequence[str], X: np.ndarray, n: int, layout: str) -> list[str]:
    """n point ids of a layout: "spread" (farthest-point sampling from the point farthest
    from the centroid) or "central" (nearest to the centroid)."""
    if not 1 <= n <= len(ids):
        raise ValueError(f"{n} GCPs asked for from {len(ids)} points")
    d = np.linalg.norm(X - X.mean(axis=0), axis=1)
    if layout == "central":
        return [ids[i] for i in np.argsort(d)[:n]]
    if layout != "spread":
        raise ValueError(f"unknown GCP layout {layout!r}: use 'spread' or 'central'")
    chosen = [int(np.argmax(d))]
    while len(chosen) < n:
        dist = np.min(np.linalg.norm(X[:, None] - X[chosen][None], axis=2), axis=1)
        chosen.append(int(np.argmax(dist)))
    return [ids[i] for i in chosen]


def gcp_study(model: str = "ON1", counts: Sequence[int] = (6, 9, 14, 23),
              layouts: Sequence[str] = ("spread", "central")) -> list[dict[str, Any]]:
    """Rows: model, layout, n_gcp, largest parameter sigma in units of the reported one
    at 23 GCPs is not meaningful across models, so the rows give the sigmas of every
    trajectory/attitude parameter and the mean / max expected horizontal ground sigma
    sqrt(s_E^2 + s_N^2) over ALL 23 points (GCPs included, intersected from the image).
    A layout that cannot be analysed (ValueError: refused by validation, a singular design or
    the model's domain; OptimizationError: no convergence) gives a row with `error`."""
    _, ids, X = planned_prism(model)
    rows: list[dict[str, Any]] = []
    for layout in layouts:
        for n in counts:
            gcp = gcp_layout(ids, X, n, layout)
            job, _, _ = planned_prism(model, gcp)
            try:
                pa = preanalysis(job, orient_image, points=(ids, X))
            except (ValueError, OptimizationError) as exc:
                # the layout refused (too few GCPs, a singular design, outside the model's
                # domain: ValueError and its subclasses) or no convergence; a bug propagates
                rows.append(dict(model=model, layout=layout, n_gcp=n, error=str(exc)))
                continue
            s = next(iter(cast(dict[str, np.ndarray], pa.ground_sigma_enu).values()))    # given points: computed
            h = np.hypot(s[:, 0], s[:, 1])
            rows.append(dict(model=model, layout=layout, n_gcp=n, mean_ground_sigma_m=float(h.mean()),
                             max_ground_sigma_m=float(h.max()), sigmas=pa.sigmas))
    return rows


INTERIOR_SETS = (("df",), ("df", "K1"), ("x0", "y0"), ("x0", "y0", "df"), ("x0", "y0", "df", "K1"),
                 ("df", "K1", "K2"), ("df", "K1", "P1", "P2"))


def interior_study(sets: Sequence[Sequence[str]] = INTERIOR_SETS, passes: Sequence[int] = (1, 2),
                   max_correlation: float = 0.99) -> list[dict[str, Any]]:
    """Rows: passes, interior set, estimable (rank/datum checks pass and no correlation
    above max_correlation among the interior parameters and with the rest), the largest
    |correlation| of an interior parameter and with what, the interior sigmas. The CCD
    shape parameters are fixed at their true values (only the global interior set is
    estimated), mounting weighted by its laboratory prior."""
    rows = []
    for n_pass in passes:
        fld = planned_field(passes=n_pass)
        for s in sets:
            cfg = CalibrationConfig(interior={n: FREE for n in s}, ccd={})
            blocks = camera_blocks(cast(Camera, fld.camera), cfg, fld.truth_interior, fld.truth_ccds,
                                   fld.lab_mounting)                    # the field's camera
            row = dict(passes=n_pass, interior="+".join(s))
            try:
                pa = preanalysis(field_job(fld, cfg, blocks=blocks), calibrate, points=([], np.zeros((0, 3))))
            except SingularDesignError as exc:
                rows.append({**row, "estimable": False, "reason": str(exc)})
                continue
            names = pa.names
            interior = {p.label for p in pa.result.parameter_ids if p.block.kind == INTERIOR}
            corr = covariance_products(pa.result).joint().correlation
            worst = (0.0, "", "")
            for i, n in enumerate(names):
                if n not in interior:
                    continue
                for j, m in enumerate(names):
                    if j != i and abs(corr[i, j]) > abs(worst[0]):
                        worst = (float(corr[i, j]), n, m)
            rows.append({**row, "estimable": abs(worst[0]) <= max_correlation, "max_correlation": worst[0],
                         "between": f"{worst[1]} ~ {worst[2]}",
                         "sigmas": {n: v for n, v in pa.sigmas.items() if n in interior}})
    return rows
