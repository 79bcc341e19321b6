"""The experiment matrix of the PRISM paper (Rodrigues, Mitishita & Ferreira, "Orientação de
imagens PRISM-ALOS utilizando diferentes modelos de plataforma") on the simulated PRISM scene:
8 models x 2 distributions
x 2 views (experiments 1-16 backward, 17-32 nadir, numbered as the PRISM paper Tables 3 and 7).

For each seed the scene is simulated once (scenarios.prism, under the conditions of
scenarios.prism_conditions: "paper" or "ideal") and the 32 orientations run on it; one row
per experiment and seed. With several seeds a summary gives the mean and the
standard deviation of each figure per experiment.
"""

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, cast

import numpy as np

from pbcal.factors.platforms import POSITION_ROTATION, models_of
from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.files import csv_text
from pbcal.scenarios.prism import PrismScene
from pbcal.scenarios.prism_conditions import IDEAL, Conditions

from ..adjustment.checkpoints import Checkpoints
from ..builders.orientation import (GroundPoints, ImageMeasurements, Metadata, OrientationJob, OrientationResult,
                                    orient_image)
from ..output.summaries import markdown_table

MODELS = models_of(POSITION_ROTATION)
VIEW_ORDER = ("backward", "nadir")
COLUMNS = ("experiment", "view", "distribution", "model", "seed", "n_gcp", "n_check", "redundancy",
           "sigma0_sq", "sigma0", "chi2", "chi2_critical", "chi2_lower", "chi2_pass", "rmse_xs_mm", "rmse_ys_mm",
           "rmse_xs_px", "rmse_ys_px", "rmse_XL_m", "rmse_YL_m", "t_XL", "t_YL", "t_critical",
           "kappa_rate_arcsec_s", "kappa_accel_arcsec_s2", "iterations", "condition")
ARCSEC = np.radians(1.0 / 3600.0)


def experiment_number(view: str, distribution: int, model: str) -> int:
    return VIEW_ORDER.index(view) * 16 + (distribution - 1) * 8 + MODELS.index(model) + 1


def scene_job(scene: PrismScene, view: str, model: str, distribution: int,
              constraints: dict[str, float] | None = None) -> OrientationJob:
    """OrientationJob for one experiment on a simulated PRISM scene (`constraints`: values of
    the model's absolute constraints, orientation.constrain_attitude)."""
    img = scene.images[view]
    obs = scene.observations[view]
    n = len(scene.point_ids)
    ground = GroundPoints(list(scene.point_ids), scene.X_survey, np.full((n, 3), scene.sigma_ground))
    pid = [scene.point_ids[i] for i in obs["point"]]
    meas = ImageMeasurements(pid, obs["ccd"], obs["C"], obs["L"], np.full(len(pid), scene.sigma_px))
    s = img.ephemeris(np.zeros(1))[0]
    meta = Metadata(s[:3], s[3:], img.nominal_rotation)
    gcp, chk = scene.distributions[distribution]
    return OrientationJob(img.camera, model, meas, ground, [scene.point_ids[i] for i in gcp],
                          [scene.point_ids[i] for i in chk], meta, constraints=constraints)


def experiment_row(result: OrientationResult, view: str, distribution: int, model: str, seed: int) -> dict[str, Any]:
    px = result.pixel_size
    cp = cast(Checkpoints, result.checkpoints)        # a scene job has checkpoints (its distribution's)
    return dict(
        experiment=experiment_number(view, distribution, model), view=view, distribution=distribution,
        model=model, seed=seed, n_gcp=result.n_gcp, n_check=len(cp.ids), redundancy=result.redundancy,
        sigma0_sq=result.sigma0_sq, sigma0=float(np.sqrt(result.sigma0_sq)), chi2=result.chi2.vtpv, chi2_critical=result.chi2.upper,
        chi2_lower=result.chi2.lower, chi2_pass=int(result.chi2.passed),
        rmse_xs_mm=result.rmse_x * 1e3, rmse_ys_mm=result.rmse_y * 1e3,
        rmse_xs_px=result.rmse_x / px, rmse_ys_px=result.rmse_y / px,
        rmse_XL_m=cp.rmse_e, rmse_YL_m=cp.rmse_n, t_XL=cp.t_e, t_YL=cp.t_n, t_critical=cp.t_critical,
        kappa_rate_arcsec_s=_kappa_term(result, 3), kappa_accel_arcsec_s2=_kappa_term(result, 4),
        iterations=len(result.iterations), condition=result.condition)


def _kappa_term(result: OrientationResult, k: int) -> float:
    """Estimated kappa rate (k = 3, d1 or a4) or quadratic term (k = 4, d2 or b4) ["/s, "/s^2]
    (the attitude block's units are rad/s and rad/s^2 for every model); NaN when absent."""
    att = result.blocks["attitude"].values
    return float(att[k] / ARCSEC) if len(att) > k else float("nan")


def run_experiments(seeds: Iterable[int] = (0,), models: Sequence[str] = MODELS, views: Sequence[str] = VIEW_ORDER,
                    distributions: Sequence[int] = (1, 2), progress: Callable[[dict[str, Any]], object] | None = None,
                    conditions: Conditions = IDEAL,
                    constraints: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Rows (dicts with COLUMNS) of the experiment matrix for every seed, on the scene of
    `conditions` (scenarios.prism_conditions.Conditions); `constraints`: scene_job's."""
    rows = []
    for seed in seeds:
        scene = conditions.scene(seed)
        for view in views:
            for d in distributions:
                for model in models:
                    res = orient_image(scene_job(scene, view, model, d, constraints))
                    rows.append(experiment_row(res, view, d, model, seed))
                    if progress:
                        progress(rows[-1])
    rows.sort(key=lambda r: (r["seed"], r["experiment"]))
    return rows


def summarize(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Mean and standard deviation over seeds of every numeric figure, per experiment."""
    out = []
    for e in sorted({r["experiment"] for r in rows}):
        group = [r for r in rows if r["experiment"] == e]
        s = {k: group[0][k] for k in ("experiment", "view", "distribution", "model")}
        s["n_seeds"] = len(group)
        for k in COLUMNS[5:]:
            vals = np.array([r[k] for r in group], dtype=float)
            if np.all(np.isnan(vals)):                 # a term the model does not have
                s[f"{k}_mean"] = s[f"{k}_std"] = float("nan")
                continue
            s[f"{k}_mean"] = float(vals.mean())
            s[f"{k}_std"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
        out.append(s)
    return out


ADJUSTMENT = ("experiment", "view", "distribution", "model", "seed", "n_gcp", "redundancy", "sigma0", "chi2",
              "chi2_critical", "chi-square test", "rmse_xs_mm", "rmse_ys_mm", "rmse_xs_px", "rmse_ys_px")
ACCURACY = ("experiment", "view", "distribution", "model", "seed", "n_check", "rmse_XL_m", "rmse_YL_m",
            "t_XL", "t_YL", "t_critical")


def _chi2_words(r: Mapping[str, Any]) -> str:
    if r["chi2"] > r["chi2_critical"]:
        return "rejected (too large)"
    return "rejected (too small)" if r["chi2"] < r["chi2_lower"] else "accepted"


def experiments_markdown(rows: Sequence[Mapping[str, Any]], summary: Sequence[Mapping[str, Any]] | None = None,
                         preface: Sequence[str] = (), study: str = "") -> str:
    """The experiment matrix in the shape of the PRISM paper (Rodrigues, Mitishita & Ferreira,
    "Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma") Tables 4/8
    (adjustment), 5/9 (checkpoint RMSE) and 6/10 (t tests), plus mean/spread over seeds when
    there are several. `preface`: lines stating the simulation's set-up; `study`: markdown of
    the comparison with the paper (graphs.experiments.prism_findings), placed before the tables."""
    fmts = {"rmse_xs_mm": ".4f", "rmse_ys_mm": ".4f", "chi2": ".3f", "chi2_critical": ".2f", "sigma0": ".3f"}
    rows = [{**r, "chi-square test": _chi2_words(r)} for r in rows]
    out = ["# PRISM experiment matrix (simulated scene)\n",
           "Experiments 1-16: backward view, 17-32: nadir (the PRISM paper Tables 3, 7). Distribution 1: "
           "14 GCP + 9 checkpoints; 2: 9 GCP + 14 checkpoints. chi2 = v'Pv against the 97.5 % "
           "quantile with the adjustment's redundancy; the test accepts when v'Pv lies inside the two-sided 95 % "
           "band (sigma0 = sqrt(v'Pv / redundancy), a-priori sigma0 = 1). "
           "Checkpoint errors in the local geodetic frame at the GCP centroid (X_L east, Y_L north); "
           "t: Student bias test (the PRISM paper Eq. 24).\n"]
    if preface:
        out += ["## Simulation set-up\n", "".join(f"- {line}\n" for line in preface)]
    out += [study, "## Adjustment (Tables 4, 8)\n", markdown_table(rows, ADJUSTMENT, fmts),
            "\n## Checkpoint accuracy and bias tests (Tables 5, 6, 9, 10)\n", markdown_table(rows, ACCURACY)]
    if summary and summary[0]["n_seeds"] > 1:
        cols = ["experiment", "view", "distribution", "model", "n_seeds"]
        figs = ["sigma0", "chi2", "rmse_xs_px", "rmse_ys_px", "rmse_XL_m", "rmse_YL_m", "t_XL", "t_YL"]
        flat = []
        for s in summary:
            d = {c: s[c] for c in cols}
            d["chi-square accepted"] = f"{round(s['chi2_pass_mean'] * s['n_seeds'])} of {s['n_seeds']}"
            for f in figs:
                d[f] = f"{s[f + '_mean']:.3f} ± {s[f + '_std']:.3f}"
            flat.append(d)
        out += ["\n## Mean ± standard deviation over seeds\n",
                markdown_table(flat, cols + ["chi-square accepted"] + figs)]
    return "\n".join(out)


def write_experiments(folder: str, rows: Sequence[Mapping[str, Any]], summary: Sequence[Mapping[str, Any]],
                      preface: Sequence[str] = (), study: str = "") -> None:
    atomic_write_text(os.path.join(folder, "experiments.csv"), csv_text(rows, COLUMNS))
    if summary and summary[0]["n_seeds"] > 1:
        cols = list(summary[0].keys())
        atomic_write_text(os.path.join(folder, "experiments_summary.csv"), csv_text(summary, cols))
    atomic_write_text(os.path.join(folder, "experiments.md"), experiments_markdown(rows, summary, preface, study))
