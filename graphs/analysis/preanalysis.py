"""Pre-analysis: the expected precision of a planned design, before any observation.

A planned job carries measurements computed from the nominal geometry (ground-to-image of
the nominal state: no noise), surveyed coordinates equal to the nominal ones and priors
centred on the nominal values, with the sigmas the real observations will have. Solving it
with the project's solver (orient_image / calibrate) returns the nominal state itself (the
residuals vanish; checked), so the covariance the solver reports is
    Sigma = (A' P A)^-1  with A linearised AT THE NOMINAL STATE,
the expected (unscaled, sigma0 = 1) covariance of every parameter. Checkpoints / ground
points: first-order propagation (graphs.analysis.uncertainty.Propagator.ground_of_pixel, analytic)
of the parameter covariance and of the pixel sigma to the point intersected at its own
height, in E, N, U at the point.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar, cast

import numpy as np
import numpy.typing as npt

from pbcal.factors.frames import ecef_to_geodetic

from ..adjustment.result import AdjustmentResult
from ..adjustment.variables import Solution
from ..builders.calibration import CalibrationJob
from .uncertainty import Propagator, covariance_products

if TYPE_CHECKING:
    from ..builders.orientation import OrientationJob

Job = TypeVar("Job", "OrientationJob", "CalibrationJob")

RESIDUAL_TOL = 1e-8          # v'Pv of a noise-free plan


@dataclass
class PreAnalysis:
    """Expected precision of a plan: parameter names and unscaled covariance at the nominal
    state, sigmas, and per ground point (ids) the expected E, N, U sigmas [m] of its
    intersection from each image (image name -> (n, 3))."""

    names: list[str]
    covariance: np.ndarray
    result: AdjustmentResult
    ground_ids: list[str] | None = None
    ground_sigma_enu: dict[str, np.ndarray] | None = None

    @property
    def sigmas(self) -> dict[str, float]:
        return dict(zip(self.names, np.sqrt(np.diag(self.covariance))))

    def correlations(self, threshold: float = 0.9) -> list[tuple[str, str, float]]:
        return covariance_products(self.result).joint().strong_correlations(threshold)


def preanalysis(job: Job, solve: Callable[[Job], AdjustmentResult],
                points: tuple[Sequence[str], npt.ArrayLike] | None = None,
                sigma_px: float | None = None) -> PreAnalysis:
    """PreAnalysis of a noise-free planned job. solve: orient_image or calibrate.
    points: (ids, X ECEF (n, 3)) whose ground precision to predict (default: the job's
    checkpoints); sigma_px: pixel sigma of their measurement (default: the job's first)."""
    res = solve(job)
    if res.chi2.vtpv > RESIDUAL_TOL:
        raise ValueError(f"the plan is not noise-free (v'Pv = {res.chi2.vtpv:.3g}): pre-analysis needs "
                         f"measurements computed from the nominal geometry and priors at the nominal values")
    out = PreAnalysis(list(res.parameter_names), np.asarray(res.covariance), res)
    if points is None:
        ids = list(job.check_ids)
        X = job.ground.X[[job.ground.ids.index(p) for p in ids]] if ids else np.zeros((0, 3))
    else:
        ids, X = list(points[0]), np.asarray(points[1], float)
    if len(ids):
        if sigma_px is None:
            m = job.images[0].measurements if isinstance(job, CalibrationJob) else job.measurements
            sigma_px = float(np.asarray(m.sigma_px)[0])
        out.ground_ids, out.ground_sigma_enu = ids, {}
        solution = cast(Solution, res.solution)      # a solver's result carries its solution
        for name, batch, _ in solution.batches:
            pr = Propagator(solution, name)
            model = batch.model
            _, C, L = model.ground_to_image(pr.state, model.frame.from_ecef(X))
            gu = pr.ground_of_pixel(C, L, height=ecef_to_geodetic(X)[2], sigma_px=sigma_px)
            out.ground_sigma_enu[name] = np.sqrt(np.maximum(np.diagonal(gu.cov_enu, axis1=1, axis2=2), 0.0))
    return out
