"""Monte-Carlo consistency: are the reported covariances honest?

A scenario is repeated over N noise seeds; for every seed and parameter block b (label
before the first '.' of the parameter names: trajectory[pass0], attitude[pass0], interior,
ccd2, mounting, ...) the normalised estimation error squared
    NEES_b = e_b' Sigma_b^-1 e_b,   e_b = estimate_b - truth_b,
with Sigma_b the block's UNSCALED covariance (a-priori sigma0 = 1, the noise simulated
with the sigmas the jobs assume). If the covariance is honest and the problem linear,
NEES_b ~ chi2(d_b) and N * mean NEES_b ~ chi2(N d_b): the mean must lie in the two-sided
99 % band [chi2(0.005; N d_b) / N, chi2(0.995; N d_b) / N].
Also per parameter: the spread of the estimates (standard deviation over seeds) against the
mean reported sigma (and against a pre-analysis sigma, see graphs.analysis.preanalysis).

Scenarios: "field" (the calibration field, calibration_runs.field_job with
weighted_bending_config; truth = the simulated OA model, camera blocks and mounting) and
"prism:<model>" (one PRISM nadir image, distribution 1, whose truth is the platform
model fitted to the noise-free physical scene, as tests/conftest.model_truth: 1 px,
0.5 m). The ECEF position-rotation models (K1, K2, J2-*) are nearly collinear: at 1 px
their joint NEES is inflated by the curvature of the valley (tests/test_recovery.py), so
NEES is reported per block.

Execution: seeds run in parallel on local processes (concurrent.futures.ProcessPoolExecutor,
`workers`, default all cores); results are ordered by seed and depend on the seed only, so
they equal the serial run (workers=1). With `scheduler` (a Dask distributed address, e.g.
"tcp://host:8786", or a distributed.Client) the seeds run on that cluster instead. A
progress line (a bar on a terminal: graphs.output.progress) is written to stderr as seeds finish.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from scipy import stats

from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY

from ..adjustment.keys import block_label, labelled
from ..output.progress import Progress
from pbcal.factors.domain import ModelDomainError
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.interior import CCD_NAMES, ccd_blocks
from pbcal.factors.parameters import FREE, WEIGHTED
from pbcal.factors.platforms import platform
from pbcal.factors.sensor_model import ImageModel
from pbcal.scenarios.calibration_field import CalibrationField, simulate_calibration_field
from pbcal.scenarios.prism import simulate_prism_scene
from .calibration_runs import CalibrationConfig, camera_blocks, field_job, truth_of
from .prism import scene_job
from ..adjustment.estimability import SingularDesignError
from ..adjustment.keys import ParameterId
from ..adjustment.optimizer import OptimizationError
from ..adjustment.result import AdjustmentResult
from ..builders.calibration import calibrate
from ..builders.orientation import ImageMeasurements, OrientationJob, orient_image

if TYPE_CHECKING:
    from distributed import Client


@dataclass
class Trial:
    """One seed: per parameter the error and reported sigma, per block the NEES and dof."""

    seed: int
    names: list[str]
    error: np.ndarray
    sigma: np.ndarray
    nees: dict[str, float]      # block -> NEES
    dof: dict[str, int]         # block -> dimension
    sigma0_sq: float


def _blocks(ids: Sequence[ParameterId]) -> dict[str, list[int]]:
    """{block label: [indices]} of keys.ParameterId `ids`."""
    out: dict[str, list[int]] = {}
    for i, p in enumerate(ids):
        out.setdefault(p.block.label, []).append(i)
    return out


def trial_from(seed: int, result: AdjustmentResult, truth: Mapping[str, float]) -> Trial:
    """Trial of a result (parameter_names, covariance, estimates()) against truth
    {label.name: value}."""
    names = [n for n in result.parameter_names if n in truth]
    if len(names) != len(result.parameter_names):
        missing = [n for n in result.parameter_names if n not in truth]
        raise ValueError(f"no truth for {', '.join(missing[:5])}")
    est = result.estimates()
    e = np.array([est[n][0] - truth[n] for n in names])
    cov = np.asarray(result.covariance)
    nees, dof = {}, {}
    for b, idx in _blocks(result.parameter_ids).items():
        S = cov[np.ix_(idx, idx)]
        nees[b] = float(e[idx] @ np.linalg.solve(S, e[idx]))
        dof[b] = len(idx)
    return Trial(seed, names, e, np.sqrt(np.diag(cov)), nees, dof, float(result.sigma0_sq))


# --- scenarios ------------------------------------------------------------------------

def field_truth(fld: CalibrationField) -> dict[str, float]:
    t = dict(truth_of(fld))
    for p in fld.passes:
        for role in (TRAJECTORY, ATTITUDE):
            t.update(labelled(block_label(role, p.name, len(fld.passes) > 1), getattr(p.platform, role).names,
                              p.truth[role]))
    return t


def weighted_bending_config() -> CalibrationConfig:
    """calibration_runs' default configuration with the CCD bendings weighted by a
    laboratory prior of 1e-3 rad (truth <= 5e-4 rad). With the bendings free, CCD 3 (38
    observations at the field edge) has sigma(delta) ~ 6e-3 rad, and on some seeds an LM
    trial step leaves the interior model's 0.01 rad validity range (ValueError)."""
    return CalibrationConfig(ccd={"a0": FREE, "b0": FREE, "py": FREE, "theta": FREE, "delta": WEIGHTED},
                             ccd_sigma={"delta": 1e-3})


def field_trial(seed: int, config: CalibrationConfig | str | None = "weighted-bending") -> Trial | None:
    """Trial of the calibration field for `seed`; config: a CalibrationConfig, None (the
    default configuration) or "weighted-bending" (weighted_bending_config; the bending
    priors' values are drawn per seed as truth + N(0, 1e-3 rad)). A solve that fails
    (the model refuses the values: ModelDomainError; a singular design: SingularDesignError;
    no convergence: OptimizationError) gives None; the tables count these. Any other
    exception (a bug, or a job the simulator built wrongly) propagates."""


    if isinstance(config, str):
        if config != "weighted-bending":
            raise ValueError(f"unknown field configuration {config!r}")
        config = weighted_bending_config()
    config = config or CalibrationConfig()
    fld = simulate_calibration_field(seed)
    blocks = None
    if any(m == WEIGHTED for m in config.ccd.values()):
        # a weighted CCD parameter's prior value is a measurement: draw it per seed
        # (truth + N(0, sigma)), else the spread of the prior-dominated parameters is
        # smaller than their covariance by construction
        rng = np.random.default_rng(50_000 + seed)
        vals = np.stack([b.values for b in ccd_blocks(fld.camera.layout)])
        for n, m in config.ccd.items():
            if m == WEIGHTED:
                j = CCD_NAMES.index(n)
                vals[:, j] = fld.truth_ccds[:, j] + rng.normal(0.0, config.ccd_sigma[n], len(vals))
        blocks = camera_blocks(fld.camera, config, ccd_values=vals, mounting_values=fld.lab_mounting)
    try:
        return trial_from(seed, calibrate(field_job(fld, config, blocks=blocks)), field_truth(fld))
    except (ModelDomainError, SingularDesignError, OptimizationError):
        return None


@functools.lru_cache(maxsize=8)
def prism_truth(model: str, view: str = "nadir", distribution: int = 1
                ) -> tuple[OrientationJob, dict[str, float], ImageModel, np.ndarray, np.ndarray, np.ndarray]:
    """(exact job, truth {label.name: value}, ImageModel, X_true, C, L) of a PRISM image whose
    truth is `model` fitted to the noise-free physical scene (tests/conftest.model_truth)."""
    import dataclasses


    s = simulate_prism_scene(0, sigma_px=0.0, sigma_ground=0.0)
    s.sigma_px, s.sigma_ground = 1.0, 0.5
    job = scene_job(s, view, model, distribution)
    job = dataclasses.replace(job, local_origin=np.mean(s.X_true[s.distributions[distribution][0]], axis=0))
    fit = orient_image(job)
    frame = cast(EcefFrame | TopocentricFrame, fit.frame)      # orientation sets it
    m = ImageModel(job.camera, platform(model), frame)
    ccd, C, L = m.ground_to_image(fit.state(), frame.from_ecef(s.X_true))
    exact = dataclasses.replace(job, measurements=ImageMeasurements(job.measurements.point_ids, ccd, C, L,
                                                                    np.ones(C.shape)))
    return exact, {k: v for k, (v, _) in fit.estimates().items()}, m, s.X_true, C, L


def prism_job(model: str, seed: int, sigma_px: float = 1.0, sigma_ground: float = 0.5, view: str = "nadir",
              distribution: int = 1) -> tuple[OrientationJob, dict[str, float]]:
    """A noisy job of the model-truth PRISM scene for `seed` (noise as conftest.noisy_job)."""
    import dataclasses

    job, truth, m, X_true, C0, L0 = prism_truth(model, view, distribution)
    rng = np.random.default_rng(seed)
    C = C0 + rng.normal(0, sigma_px, C0.shape)
    L = L0 + rng.normal(0, sigma_px, L0.shape)
    meas = ImageMeasurements(job.measurements.point_ids, m.camera.layout.ccd_of_column(C), C, L,
                             np.full(C.shape, sigma_px))
    X = X_true + rng.normal(0, sigma_ground, X_true.shape)
    ground = dataclasses.replace(job.ground, X=X, sigma=np.full(X.shape, sigma_ground))
    return dataclasses.replace(job, measurements=meas, ground=ground), truth


def prism_trial(seed: int, model: str = "ON1", sigma_px: float = 1.0, sigma_ground: float = 0.5) -> Trial:
    job, truth = prism_job(model, seed, sigma_px, sigma_ground)
    return trial_from(seed, orient_image(job), truth)


def scenario_function(scenario: str, **kw: Any) -> Callable[[int], Trial | None]:
    """Picklable seed -> Trial function of a scenario name ("field", "prism:<model>")."""
    if scenario == "field":
        return functools.partial(field_trial, **kw)
    if scenario.startswith("prism:"):
        return functools.partial(prism_trial, model=scenario.split(":", 1)[1], **kw)
    raise ValueError(f"unknown Monte-Carlo scenario {scenario!r}: use 'field' or 'prism:<model>'")


# --- execution ------------------------------------------------------------------------

def run_trials(fn: Callable[[int], Trial | None], seeds: Iterable[int], workers: int | None = None,
               scheduler: str | Client | None = None, progress: bool = False) -> list[Trial | None]:
    """[fn(seed) for seed in seeds], ordered by seed: serial (workers=1), local processes
    (default: os.cpu_count()) or a Dask cluster (`scheduler`: address or Client). With
    `progress`, the seeds done go to stderr (graphs.output.progress)."""
    seeds = list(seeds)
    if not seeds:
        raise ValueError("no seeds to run")
    with Progress(len(seeds), "Monte-Carlo", "seed", quiet=not progress) as bar:
        return _run_trials(fn, seeds, workers, scheduler, lambda k: bar.step(f"Monte-Carlo: {k}/{len(seeds)} seeds"))


def _run_trials(fn: Callable[[int], Trial | None], seeds: Sequence[int], workers: int | None,
                scheduler: str | Client | None, done: Callable[[int], object]) -> list[Trial | None]:
    out: dict[int, Trial | None] = {}
    if scheduler is not None:
        from distributed import Client, as_completed as dask_completed
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        try:
            futures = client.map(fn, seeds, pure=False)
            index = {f.key: s for f, s in zip(futures, seeds)}
            for k, f in enumerate(dask_completed(futures), 1):
                out[index[f.key]] = f.result()
                done(k)
        finally:
            if client is not scheduler:
                client.close()
    elif (workers or os.cpu_count() or 1) == 1:
        for k, s in enumerate(seeds, 1):
            out[s] = fn(s)
            done(k)
    else:
        with ProcessPoolExecutor(workers or os.cpu_count()) as ex:
            seed_of = {ex.submit(fn, s): s for s in seeds}
            try:
                for k, f in enumerate(as_completed(seed_of), 1):
                    out[seed_of[f]] = f.result()
                    done(k)
            except BaseException:               # an error, Ctrl-C or SIGTERM: the seeds not started are dropped
                ex.shutdown(wait=True, cancel_futures=True)
                raise
    return [out[s] for s in seeds]


def consistency(seeds: Iterable[int], scenario: str = "field", workers: int | None = None,
                scheduler: str | Client | None = None, progress: bool = False, **kw: Any) -> list[Trial | None]:
    """Trials of `scenario` over `seeds` (see run_trials)."""
    return run_trials(scenario_function(scenario, **kw), seeds, workers, scheduler, progress)


def nees_band(n_seeds: int, dof: int, level: float = 0.99) -> tuple[float, float]:
    """Two-sided `level` band of the mean NEES over n_seeds: chi2(N d) quantiles / N."""
    lo, hi = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], n_seeds * dof)
    return float(lo / n_seeds), float(hi / n_seeds)


def consistency_table(trials: Sequence[Trial | None], level: float = 0.99) -> list[dict[str, Any]]:
    """One row per block: block, dof, seeds, mean_nees, lower, upper, inside (failed
    solves, None trials, are left out: `seeds` counts the successful ones)."""
    trials = [t for t in trials if t is not None]
    rows = []
    for b, d in trials[0].dof.items():
        vals = np.array([t.nees[b] for t in trials])
        lo, hi = nees_band(len(vals), d, level)
        m = float(vals.mean())
        rows.append(dict(block=b, dof=d, seeds=len(vals), mean_nees=m, lower=lo, upper=hi,
                         inside=int(lo <= m <= hi)))
    return rows


def spread_table(trials: Sequence[Trial | None],
                 reference: Mapping[str, float] | None = None) -> list[dict[str, Any]]:
    """Per parameter: standard deviation of the errors over seeds, mean reported sigma,
    their ratio, and (with reference {name: sigma}, e.g. a pre-analysis) reference / spread."""
    trials = [t for t in trials if t is not None]
    names = trials[0].names
    E = np.array([t.error for t in trials])
    S = np.array([t.sigma for t in trials])
    rows = []
    for j, n in enumerate(names):
        spread = float(E[:, j].std(ddof=1))
        r = dict(name=n, spread=spread, mean_sigma=float(S[:, j].mean()), sigma_over_spread=float(S[:, j].mean() / spread))
        if reference is not None:
            r["reference_sigma"] = float(reference[n])
            r["reference_over_spread"] = float(reference[n] / spread)
        rows.append(r)
    return rows
