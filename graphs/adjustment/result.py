"""Solve an assembled adjustment and judge it: the one result type of every job.

``solve_adjustment`` runs the shared solve step (solve.solve: rank check with points
eliminated, the project's LM loop with the vectorised error, covariance of all non-point
blocks from the QR Bayes tree) and computes, for any job:

- redundancy r = observation rows + prior rows - unknowns, v'Pv, sigma0^2 = v'Pv / r and
  the two-sided chi-square test (statistics; with a robust kernel v'Pv is that of the
  converged reweighted system, and sigma0^2 is not chi-square distributed: said in the flags);
- estimates of every parameter (fixed ones included) by label, their unscaled sigmas
  (a-priori sigma0 = 1) and sigma0^2-scaled sigmas, the unscaled covariance and
  correlations of the non-point parameters, every correlation above the threshold and the
  condition number of the correlation matrix;
- residuals (predicted - measured, focal plane / pixel size) per observation and their
  statistics per camera and CCD;
- weighted camera parameters not determined beyond their prior;
- checkpoints per image (single-image intersection at their own height) with the initial
  and the solved orientation, and by multi-image intersection where two or more rays meet;
- the solved ground points (ECEF) and the solved model state of every image.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from pbcal.factors.domain import ModelDomainError
from pbcal.factors.frames import TopocentricFrame
from pbcal.factors.parameters import WEIGHTED, ParameterBlock
from pbcal.factors.sensor_model import ImageModel

from .assembler import image_state
from .variables import Solution
from .checkpoints import Checkpoints, MultiImageCheckpoints, evaluate_checkpoints, multi_image_checkpoints
from .ground import ImageMeasurements, reference_band_rows, rows_by_point
from .jitter_graph import prior_flags
from .keys import BlockId, ParameterId, parameter_label
from .optimizer import Iteration
from .significance import PAIR_ADVICE
from .units import cameras_of, display_unit, sigma_text
from .solve import solve
from .statistics import AdjustmentSummary, ChiSquareTest, chi_square_test, correlation, rmse

if TYPE_CHECKING:
    from .assembler import Assembled
    from .variables import Variables
    from .optimizer import LMParams, LMResult
    from .robust import MEstimator


@dataclass
class AdjustmentResult(AdjustmentSummary):
    blocks: dict[str, ParameterBlock]   # label -> block at the solution (every block of the job)
    parameter_ids: list[ParameterId]    # the estimated non-point parameters
    covariance: np.ndarray           # unscaled (a-priori sigma0 = 1), parameter_ids order
    n_obs: int                       # image points (each gives 2 observation rows, x and y)
    redundancy: int
    chi2: ChiSquareTest
    condition: float                 # of the column-normalised reduced Jacobian (rank check)
    iterations: list[Iteration]
    converged: bool
    residuals_px: dict[str, np.ndarray]   # image name -> (n, 2) residuals [px] of its observations in the graph
    ccd_residuals: list[dict[str, str | int | float]]   # camera, ccd, n, rmse_x_px, rmse_y_px, mean_x_px, mean_y_px
    correlations: list[tuple[str, str, float]]   # (name_i, name_j, rho) with |rho| above the threshold
    correlation_condition: float     # of the correlation matrix of the non-point parameters
    flags: list[str]
    image_checkpoints: dict[str, Checkpoints]           # image name -> checkpoints (solved orientation)
    image_checkpoints_initial: dict[str, Checkpoints]   # image name -> checkpoints (initial orientation)
    multi_checkpoints: MultiImageCheckpoints | None
    points: dict[str, np.ndarray]    # point id -> ECEF (GCPs and tie points)
    states: dict[str, dict[str, np.ndarray]]   # image name -> model state at the solution
    models: dict[str, ImageModel]    # image name -> model
    measurements: dict[str, ImageMeasurements]
    local: TopocentricFrame          # frame of the E, N, U figures
    solution: Solution | None = None
    robust: str | None = None
    n_prior: int = 0                 # prior rows (weighted parameters, GCP coordinates, joint priors)
    n_unknowns: int = 0              # estimated parameters and point coordinates
    timings: dict[str, float] = field(default_factory=dict)
    block_ids: dict[str, BlockId] = field(default_factory=dict)   # label -> the BlockId of every block of `blocks`
    prior_blocks: dict[str, ParameterBlock] = field(default_factory=dict)   # label -> block as the job gave it
    #   (a-priori values and sigmas of the weighted parameters; significance.parameter_tests)
    initial_error: float | None = None   # LM cost 0.5 v'Pv at the initial values, before iteration 1

    @property
    def parameter_names(self) -> list[str]:
        return [p.label for p in self.parameter_ids]

    def parameters(self) -> dict[str, ParameterId]:
        """{label.name: keys.ParameterId} of every parameter, fixed ones included."""
        return {p.label: p for label, b in self.blocks.items()
                for p in (ParameterId(self.block_ids[label], n, u)
                          for n, u in zip(b.names, b.units or ("",) * len(b.names)))}

    def estimates(self) -> dict[str, tuple[float, str]]:
        """{label.name: (value, mode)} of every parameter, fixed ones included."""
        return {parameter_label(label, n): (float(v), m) for label, b in self.blocks.items()
                for n, v, m in zip(b.names, b.values, b.modes)}

    def units(self) -> dict[str, str]:
        """{label.name: unit} of every parameter."""
        return {k: p.unit for k, p in self.parameters().items()}


def solve_adjustment(asm: Assembled, lm: LMParams | None = None,
                     progress: Callable[[Iteration], object] | None = None) -> AdjustmentResult:
    """Solve `asm` (adjustment.Assembled) and judge it (module docstring)."""
    adj = asm.adjustment
    sv = solve(None if asm.schur else asm.graph, asm.values, asm.variables, asm.point_keys, adj.what,
               asm.nonpoint_keys, lm, progress, error=asm.error,
               linearize=asm.linearize, diagonal=asm.hessian_diagonal,
               system=asm.schur.linearize if asm.schur else None)
    res, cov, var = sv.result, sv.covariance, asm.variables
    solved = var.estimated(res.values)
    redundancy = asm.n_rows + asm.n_prior - sv.n_unknowns
    chi2 = chi_square_test(_vtpv(asm, res), redundancy)
    ids = [p for k in sv.keys for p in var.parameter_ids(k)]
    names = [p.label for p in ids]
    corr = correlation(cov) if cov.size else cov
    flags = list(adj.flags) + _weak_parameters(var, sv.keys, asm, cov)
    if adj.robust is not None:
        flags.append(f"robust kernel {type(adj.robust).__name__}: v'Pv, sigma0^2 and the covariance are those of "
                     f"the converged reweighted system (sigma0^2 is not chi-square distributed)")
    strong = sorted(((names[i], names[j], float(corr[i, j])) for i in range(len(corr)) for j in range(i + 1, len(corr))
                     if abs(corr[i, j]) > adj.correlation_threshold), key=lambda t: -abs(t[2]))
    if strong:
        flags.append(f"{len(strong)} pair(s) of parameters with |rho| > {adj.correlation_threshold:g}; highest "
                     f"{strong[0][0]} ~ {strong[0][1]}: {strong[0][2]:+.4f}; {PAIR_ADVICE}")
    ev = np.linalg.eigvalsh(corr) if corr.size else np.ones(1)
    residuals = {name: batch.residuals(res.values) / batch.pixel_size[:, None] for name, batch, _ in asm.batches}
    states = {img.name: image_state(adj, img, solved, asm.image_keys[img.name], asm.camera_keys[img.camera])
              for img in adj.images}
    points = {p: asm.frame.to_ecef(np.asarray(res.values.atPoint3(k))[None])[0] for p, k in asm.point_keys.items()}
    flags += prior_flags(adj.images, states, redundancy, cov, ids)
    result = AdjustmentResult(
        _all_blocks(asm, solved), ids, cov, asm.n_rows // 2, redundancy, chi2, sv.condition, res.iterations,
        res.converged, residuals, _ccd_statistics(asm, residuals), strong, float(ev[-1] / ev[0]), flags, {}, {},
        None, points, states, asm.models, {img.name: img.measurements for img in adj.images}, asm.local,
        Solution(lambda: asm.graph, res.values, res.system, sv.ordering, var, asm.point_keys, asm.batches),
        None if adj.robust is None else type(adj.robust).__name__, asm.n_prior, sv.n_unknowns,
        block_ids={bid.label: bid for bid, _ in asm.block_ids},
        prior_blocks={bid.label: block for bid, block in asm.block_ids}, initial_error=res.initial_error)
    if adj.check_ids:
        _checkpoints(asm, result)
    return result


def _vtpv(asm: Assembled, res: LMResult) -> float:
    """v'Pv at the solution: 2 x the graph error for least squares; with a robust kernel, that
    of the converged reweighted system, sum w(u) u^2 over the observations (u the norm of an
    observation's whitened residual, w the kernel's weight) plus the priors' squares."""
    kernel = cast("MEstimator | None", asm.adjustment.robust)
    if kernel is None:
        return 2.0 * res.error
    v = 2.0 * asm.priors.error(res.values)
    for _, batch, _ in asm.batches:
        v += sum(kernel.weight(x) * x * x for x in batch.whitened_norms(res.values).tolist())
    return v


def _all_blocks(asm: Assembled, solved: dict[int, ParameterBlock]) -> dict[str, ParameterBlock]:
    """{label: block} of every block of the job (variables at their solved values)."""
    return {bid.label: solved.get(bid.key, block) for bid, block in asm.block_ids}


def _weak_parameters(var: Variables, keys: Sequence[int], asm: Assembled, cov: np.ndarray) -> list[str]:
    """Weighted camera parameters whose posterior sigma is above 90 % of their prior sigma
    (the image blocks are meant to be dominated by their metadata)."""
    camera = {k for c in asm.camera_keys.values() for k in [c["interior"], c["mounting"], *c["ccd"]] if k is not None}
    out: list[str] = []
    start = 0
    sig_all = np.sqrt(np.diag(cov)) if cov.size else np.zeros(0)
    cameras = cameras_of(asm.adjustment)
    for k in keys:
        b = var.blocks[k]
        n = b.n_variables
        if k in camera:
            sig, ids = sig_all[start:start + n], var.parameter_ids(k)
            for j, i in enumerate(b.variable_index):
                if b.modes[i] == WEIGHTED and sig[j] > 0.9 * b.sigmas[i]:
                    p = ids[j]
                    d = display_unit(p.block.kind, p.name, p.unit, cameras(p.block.kind, p.block.owner))
                    f, u = float(d["sigma_factor"]), d["sigma_unit"]
                    out.append(f"{p.label} is not determined beyond its prior "
                               f"(sigma {sigma_text(sig[j] * f)} {u} vs prior {sigma_text(b.sigmas[i] * f)} {u})")
        start += n
    return out


def _ccd_statistics(asm: Assembled, residuals: dict[str, np.ndarray]) -> list[dict[str, str | int | float]]:
    many = len(asm.adjustment.cameras) > 1
    cam_of = {img.name: img.camera for img in asm.adjustment.images}
    out: list[dict[str, str | int | float]] = []
    for cam in asm.adjustment.cameras:
        parts = [(batch.band, batch.ccd, residuals[name]) for name, batch, _ in asm.batches
                 if cam_of[name] == cam.name]
        if not parts:
            continue
        band = np.concatenate([b for b, _, _ in parts])
        ccd = np.concatenate([c for _, c, _ in parts])
        r = np.concatenate([v for _, _, v in parts])
        for b, band_name in enumerate(cam.camera.band_names):      # a multi-band camera: per band and CCD
            for i in range(cam.camera.band_camera(b).layout.n_ccd):
                v = r[(band == b) & (ccd == i)]
                if len(v):
                    row: dict[str, str | int | float] = dict(camera=cam.name) if many else {}
                    row.update({"band": band_name} if cam.camera.bands else {})
                    row.update(ccd=i, n=int(len(v)), rmse_x_px=float(rmse(v[:, 0])), rmse_y_px=float(rmse(v[:, 1])),
                               mean_x_px=float(v[:, 0].mean()), mean_y_px=float(v[:, 1].mean()))
                    out.append(row)
    return out


def _checkpoints(asm: Assembled, result: AdjustmentResult) -> None:
    adj = asm.adjustment
    gidx = {p: i for i, p in enumerate(adj.ground.ids)}
    chk = {p: n for n, p in enumerate(adj.check_ids)}
    chk_idx = np.array([gidx[p] for p in adj.check_ids], dtype=int)
    rays: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for img in adj.images:
        m = reference_band_rows(img.measurements)      # checkpoints are intersected from the reference band
        obs = rows_by_point(m)
        if not any(p in obs for p in adj.check_ids):
            continue
        model = asm.models[img.name]
        result.image_checkpoints[img.name] = evaluate_checkpoints(
            model, result.states[img.name], m, adj.ground, adj.check_ids, chk_idx, obs)
        try:
            result.image_checkpoints_initial[img.name] = evaluate_checkpoints(
                model, asm.state(img.name), m, adj.ground, adj.check_ids, chk_idx, obs)
        except ModelDomainError:
            pass                     # the initial geometry may not reach the ground: no "before" figures
        rows = np.array([r for p, rr in obs.items() if p in chk for r in rr], dtype=int)
        o, d = model.rays(result.states[img.name], np.asarray(m.ccd)[rows], np.asarray(m.C)[rows],
                          np.asarray(m.L)[rows])
        rays.append((np.array([chk[m.point_ids[r]] for r in rows]), asm.frame.to_ecef(o),
                     asm.frame.to_ecef(o + d) - asm.frame.to_ecef(o)))
    if len(result.image_checkpoints) > 1:
        result.multi_checkpoints = multi_image_checkpoints(rays, adj.ground, adj.check_ids, result.image_checkpoints)
