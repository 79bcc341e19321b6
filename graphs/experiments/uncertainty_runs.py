"""Experiments behind ``pbcal experiments blunders`` and ``pbcal experiments consistency``.

blunders: the simulated calibration field (graphs.experiments.calibration_runs.field_job: two passes,
200 GCPs, 400 image observations at 0.3 px; configuration `blunder_config`) -- a
single PRISM image has only ~14 GCP observations, too few for 5 % contamination. Per
blunder size class s (px) and seed: 5 % of the image observations (20) get a blunder of
|b| = s px in a random direction of the image (C, L); then
  rmse_clean_m    checkpoint RMSE of the least-squares solve without blunders,
  rmse_blunders_m the same with the blunders,
  rmse_after_m    after iterative data snooping (reliability.data_snooping on the job's
                  Adjustment, the same as `pbcal run` with [solver] snooping: Baarda's
                  w-test, sigma0 known, alpha per coordinate),
(planimetric RMSE sqrt(mean(E^2 + N^2)) over the 40 checkpoints of both passes, metres),
injected / detected (blunders rejected) / false_alarms (clean observations rejected).
Optionally the same for robust kernels (reliability.robust_resolve).

consistency: montecarlo.consistency over seeds (NEES per block vs the 99 % band).

CLI: ``run_blunders`` / ``write_blunders`` and ``run_consistency`` / ``write_consistency``
are plain functions; ``pbcal experiments blunders|consistency`` (graphs.cli) call them.
"""

import dataclasses
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.calibration_field import CalibrationField, simulate_calibration_field
from pbcal.factors.domain import ModelDomainError

from ..adjustment.assembler import assemble
from ..adjustment.problem import Adjustment
from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..builders.calibration import CalibrationJob, CalibrationResult, calibration_adjustment
from .calibration_runs import CalibrationConfig, field_job
from ..adjustment.optimizer import LMParams
from ..adjustment.variables import Solution
from ..analysis.reliability import checkpoints_at, data_snooping, planimetric_rmse, robust_resolve
from pbcal.scenarios.files import csv_text
from .montecarlo import consistency, consistency_table, weighted_bending_config

if TYPE_CHECKING:
    from distributed import Client

SIZES_PX = (5.0, 10.0, 20.0, 30.0, 50.0)
FRACTION = 0.05
BLUNDER_COLUMNS = ("size_px", "injected", "detected", "false_alarms", "rmse_clean_m", "rmse_blunders_m",
                   "rmse_after_m")
CONSISTENCY_COLUMNS = ("block", "dof", "seeds", "mean_nees", "lower", "upper", "inside")
EDGE_PX = 60.0


def blunder_config() -> CalibrationConfig:
    """The configuration of the blunder study: montecarlo.weighted_bending_config (the
    default with CCD bendings weighted by a 1e-3 rad laboratory prior)."""
    return weighted_bending_config()


def inject_blunders(job: CalibrationJob, size_px: float, fraction: float = FRACTION,
                    rng: np.random.Generator | None = None) -> tuple[CalibrationJob, dict[str, set[int]]]:
    """(job with blunders, {image name: set of rows}): `fraction` of the image observations
    of GCPs (those in the adjustment; checkpoint measurements stay clean), chosen at random
    away from the image edges, get a blunder of size_px in a random direction; the CCD
    index follows the new column."""
    rng = rng or np.random.default_rng(0)
    cam = job.camera
    ncol, nlin = cam.layout.n_image_columns, cam.n_lines
    pool, n_total, gcp = [], 0, set(job.gcp_ids)
    for img in job.images:
        m = img.measurements
        is_gcp = np.array([p in gcp for p in m.point_ids])
        ok = is_gcp & (m.C > EDGE_PX) & (m.C < ncol - 1 - EDGE_PX) & (m.L > EDGE_PX) & (m.L < nlin - 1 - EDGE_PX)
        pool += [(img.name, int(r)) for r in np.flatnonzero(ok)]
        n_total += int(is_gcp.sum())
    n = int(round(fraction * n_total))
    if n > len(pool):
        raise ValueError(f"{n} blunders asked for but only {len(pool)} observations are away from the edges")
    pick = [pool[i] for i in rng.choice(len(pool), n, replace=False)]
    chosen: dict[str, set[int]] = {}
    for name, r in pick:
        chosen.setdefault(name, set()).add(r)
    images = []
    for img in job.images:
        m = img.measurements
        C, L = np.array(m.C, dtype=float), np.array(m.L, dtype=float)
        for r in sorted(chosen.get(img.name, ())):
            a = rng.uniform(0, 2 * np.pi)
            C[r] += size_px * np.cos(a)
            L[r] += size_px * np.sin(a)
        meas = dataclasses.replace(m, C=C, L=L, ccd=cam.layout.ccd_of_column(C))
        images.append(dataclasses.replace(img, measurements=meas))
    return dataclasses.replace(job, images=images), chosen


def solved(adj: Adjustment) -> AdjustmentResult:
    """solve_adjustment(assemble(adj)); if a model refuses the values (ModelDomainError, e.g.
    a bending angle outside the interior model's range, reached outside an LM trial step,
    where the optimizer rejects it itself), retry once with a larger initial damping (lambda
    1.0: shorter first steps). Every other exception propagates."""
    try:
        return solve_adjustment(assemble(adj))
    except ModelDomainError:
        return solve_adjustment(assemble(adj), LMParams(lambda_initial=1.0))


def solve(job: CalibrationJob) -> CalibrationResult:
    """The calibration run of `job` (solved)."""
    return CalibrationResult(**vars(solved(calibration_adjustment(job))))


def blunder_trial(fld: CalibrationField, size_px: float, seed: int, alpha: float = 0.001,
                  kernels: Sequence[str] = ()) -> dict[str, Any]:
    """One field, one size class: dict with the BLUNDER_COLUMNS figures of this trial (and
    rmse_<kernel>_m / rmse_<kernel>_clean_m and the robust sigmas for every kernel)."""
    job = field_job(fld, blunder_config())
    clean = solve(job)
    bad_job, chosen = inject_blunders(job, size_px, rng=np.random.default_rng(1000 + seed))
    bad = solve(bad_job)
    snoop = data_snooping(calibration_adjustment(bad_job), solved, alpha=alpha)
    rejected = {(r.image_id, r.row) for r in snoop.rejected}
    truth = {(n, r) for n, rows in chosen.items() for r in rows}
    out: dict[str, Any] = dict(
        size_px=size_px, seed=seed, injected=len(truth), detected=len(truth & rejected),
        false_alarms=len(rejected - truth), clean_observations=clean.n_obs - len(truth),
        rmse_clean_m=planimetric_rmse(clean.checkpoints), rmse_blunders_m=planimetric_rmse(bad.checkpoints),
        rmse_after_m=planimetric_rmse(snoop.result.image_checkpoints),
        solves=snoop.solves)
    for k in kernels:
        for label, j, res in (("clean", job, clean), ("blunders", bad_job, bad)):
            solution = cast(Solution, res.solution)         # a solver's result carries its solution
            try:
                rob = robust_resolve(solution, k)
            except ModelDomainError:           # as solve: retry once with shorter first steps
                rob = robust_resolve(solution, k, lm=LMParams(lambda_initial=1.0))
            out[f"rmse_{k}_{label}_m"] = planimetric_rmse(checkpoints_at(j, rob.solution, rob.values))
            out[f"sigma_{k}_{label}"] = rob.sigmas()
        out["sigma_ls_clean"] = clean.sigmas()
    return out


def run_blunders(seeds: Iterable[int] = (0,), sizes: Sequence[float] = SIZES_PX, alpha: float = 0.001,
                 kernels: Sequence[str] = (),
                 progress: Callable[[dict[str, Any]], object] | None = None) -> list[dict[str, Any]]:
    """Trials for every seed and size class (list of dicts, see blunder_trial)."""
    trials = []
    for seed in seeds:
        fld = simulate_calibration_field(seed)
        for s in sizes:
            try:
                trials.append(blunder_trial(fld, s, seed, alpha, kernels))
            except ModelDomainError as exc:    # a solve still outside the model's range
                trials.append(dict(size_px=s, seed=seed, failed=str(exc)))
            if progress:
                progress(trials[-1])
    return trials


def blunder_table(trials: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per size class: sums of injected / detected / false alarms, mean RMSEs."""
    rows = []
    for s in sorted({t["size_px"] for t in trials}):
        g = [t for t in trials if t["size_px"] == s and "failed" not in t]
        if not g:
            continue
        row = dict(size_px=s, failed=sum(1 for t in trials if t["size_px"] == s and "failed" in t), injected=sum(t["injected"] for t in g), detected=sum(t["detected"] for t in g),
                   false_alarms=sum(t["false_alarms"] for t in g))
        for k in ("rmse_clean_m", "rmse_blunders_m", "rmse_after_m"):
            row[k] = float(np.mean([t[k] for t in g]))
        rows.append(row)
    return rows


def write_csv(path: str, rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """Rows to a CSV file (atomically, floats to 6 significant digits)."""
    atomic_write_text(path, csv_text(rows, columns))
    return path


def write_blunders(out: str, trials: Sequence[Mapping[str, Any]]) -> str:
    return write_csv(os.path.join(out, "blunders.csv"), blunder_table(trials), BLUNDER_COLUMNS)


def run_consistency(seeds: Iterable[int], workers: int | None = None, scheduler: "str | Client | None" = None,
                    progress: bool = True, **kw: Any) -> list[dict[str, Any]]:
    return consistency_table(consistency(seeds, workers=workers, scheduler=scheduler, progress=progress, **kw))


def write_consistency(out: str, rows: Iterable[Mapping[str, Any]]) -> str:
    return write_csv(os.path.join(out, "consistency.csv"), rows, CONSISTENCY_COLUMNS)
