"""Are the point sigmas of points.csv right? Over seeds of the simulated strip (``pbcal
simulate strip --seed S``; graphs.experiments.simulate), each job is run as ``pbcal run`` runs
it (its result folder written), and every point of its points.csv (GCPs and tie points) is
compared with its true position (truth.json "point[ID].ecef_*_m", jobs.write.point_truth):

    e = adjusted - true in E, N, U at the point,   C = the point's 3x3 covariance of
    points.csv (sigmas and correlations, unscaled),   z^2 = e' C^-1 e ~ chi2(3),

and per axis z_a^2 = e_a^2 / sigma_a^2 ~ chi2(1). The mean over n values of independent
chi2(k) variables lies in [chi2(k n; 0.5 %), chi2(k n; 99.5 %)] / n with 99 % probability.

The points of one seed are NOT independent: they share that seed's parameter errors (orbit,
attitudes, interiors), so their z^2 are positively correlated and the mean over the points
of a seed scatters from seed to seed far more than chi2(3n)/n says; its expectation stays 3
(E[e' C^-1 e] = 3 whatever the correlation between points, when C is right). The study
therefore gives the 99 % band of the mean from the joint covariance of all points of each
seed (z2_variance: the exact variance of the sum of the z^2 when the covariance is right,
correlated_band_99), the right band for this design, and, as a check that needs no model,
the 99 % interval of the overall mean from the spread of the per-seed means (Student t with
seeds - 1 degrees of freedom).

``pbcal experiments points --seeds 20 --out DIR`` writes the figures (points.md, and the
per-seed means in point_seeds.csv).
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
from scipy import stats

from pbcal.factors.frames import enu_axes
from pbcal.scenarios.geodesy import to_ecef

from .simulate import SIMULATED_JOBS
from ..adjustment.assembler import assemble
from ..adjustment.result import solve_adjustment
from ..adjustment.schur import SchurSystem
from ..adjustment.variables import Solution
from ..jobs import load_job
from ..jobs.write import POINT_TRUTH
from ..output.result_folder import write_result_folder


def point_z(folder: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(z^2 (N,), z_a^2 per axis E, N, U (N, 3), kind (N,)) of the points of `folder`/result/points.csv
    against `folder`/truth.json (module docstring)."""
    with open(os.path.join(folder, "truth.json"), encoding="utf-8") as f:
        truth = json.load(f)
    with open(os.path.join(folder, "result", "points.csv"), newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    with open(os.path.join(folder, "result", "results.json"), encoding="utf-8") as f:
        crs = json.load(f)["point_coordinates"]["crs"]
    ref = np.array([[truth[f"point[{r['point_id']}].{a}"] for a in POINT_TRUTH] for r in rows])
    X = to_ecef(crs, *(np.array([float(r[c]) for r in rows]) for c in "xyz"))
    e = np.einsum("nij,ni->nj", enu_axes(ref), X - ref)
    s = np.array([[float(r[f"sigma_{a}_m"]) for a in "enu"] for r in rows])
    rho = np.array([[float(r[f"corr_{c}"]) for c in ("en", "eu", "nu")] for r in rows])
    R = np.tile(np.eye(3), (len(rows), 1, 1))
    R[:, 0, 1] = R[:, 1, 0] = rho[:, 0]
    R[:, 0, 2] = R[:, 2, 0] = rho[:, 1]
    R[:, 1, 2] = R[:, 2, 1] = rho[:, 2]
    C = s[:, :, None] * R * s[:, None, :]
    z2 = np.einsum("ni,ni->n", e, np.linalg.solve(C, e[:, :, None])[:, :, 0])
    return z2, (e / s) ** 2, [r["kind"] for r in rows]


def z2_variance(system: SchurSystem) -> float:
    """Var(sum_p z_p^2) over all points of a solved strip when their covariance is right:
    with e ~ N(0, C) over all points jointly and B = blockdiag(C_pp^-1), sum_p z_p^2 = e' B e
    has mean tr(BC) = 3 n and variance 2 tr(BCBC) (the moments of a Gaussian quadratic form).
    C = D + F S^-1 F' (SchurSystem.point_gains, D = blockdiag(U^-1)), so

        tr(BCBC) = sum_p tr((B_p D_p)^2) + 2 tr(S^-1 sum_p K_p' D_p K_p) + tr((S^-1 G)^2),
        K_p = B_p F_p,  G = sum_p F_p' K_p,

    small matrices only (n_c x n_c), never the 3n x 3n joint covariance. Independent points
    (F = 0) give 6 n, the variance of chi2(3 n). z^2 does not depend on the frame of each
    point's axes, so the model frame serves for the E, N, U of points.csv."""
    D, F, Sinv = system.point_gains()
    B = np.linalg.inv(D + F @ Sinv @ F.transpose(0, 2, 1))
    BD = B @ D
    K = B @ F
    t1 = float(np.einsum("nij,nji->", BD, BD))
    H = np.einsum("npi,npq,nqj->ij", K, D, K)
    G = np.einsum("npi,npj->ij", F, K)
    SG = Sinv @ G
    return 2.0 * (t1 + 2.0 * float(np.trace(Sinv @ H)) + float(np.trace(SG @ SG)))


def run_seed(seed: int, base: str) -> tuple[np.ndarray, np.ndarray, list[str], float]:
    """Simulate the strip of `seed` into `base`/seedS, run it (its result folder written) and
    return point_z of it and z2_variance."""
    folder = os.path.join(base, f"seed{seed}")
    loaded = load_job(SIMULATED_JOBS["strip"](folder, seed))
    result = solve_adjustment(assemble(loaded.adjustment), loaded.lm)
    write_result_folder(loaded.output, loaded, result)
    system = cast(Solution, result.solution).system
    if not isinstance(system, SchurSystem):
        raise TypeError("the strip is solved by the structured solver (adjustment.schur)")
    return (*point_z(folder), z2_variance(system))


def correlated_band_99(n: int, variance: float) -> tuple[float, float]:
    """The 99 % band of the mean of n values z^2 whose sum has mean 3 n and `variance`
    (z2_variance summed over seeds): the sum as g chi2(h) with the same two moments
    (Satterthwaite: g = variance / (6 n), h = 18 n^2 / variance), divided by n. For
    independent points (variance 6 n) it is band_99(3, n)."""
    g, h = variance / (6.0 * n), 18.0 * n * n / variance
    return float(g * stats.chi2.ppf(0.005, h) / n), float(g * stats.chi2.ppf(0.995, h) / n)


def band_99(k: int, n: int) -> tuple[float, float]:
    """The 99 % band of the mean of n independent chi2(k) values: chi2(k n; 0.5 %, 99.5 %) / n."""
    return float(stats.chi2.ppf(0.005, k * n) / n), float(stats.chi2.ppf(0.995, k * n) / n)


SEED_COLUMNS = ("seed", "n_points", "mean_z2", "mean_z2_e", "mean_z2_n", "mean_z2_u")


def point_sigma_study(seeds: Sequence[int], base: str | None = None,
                      progress: Callable[[dict[str, Any]], object] | None = None) -> dict[str, Any]:
    """The figures of the study (module docstring) over `seeds`; `base`: where the jobs go
    (default: a temporary folder, removed); `progress`: called with each seed's row
    (SEED_COLUMNS) when it is done."""
    if base is None:
        with tempfile.TemporaryDirectory() as tmp:
            return point_sigma_study(seeds, tmp, progress)
    per_seed = []
    for s in seeds:
        per_seed.append(run_seed(s, base))
        z, a, _, _ = per_seed[-1]
        row = dict(seed=s, n_points=len(z), mean_z2=float(z.mean()), **{f"mean_z2_{c}": float(v) for c, v in
                                                                         zip("enu", a.mean(axis=0))})
        if progress is not None:
            progress(row)
    z2 = np.concatenate([z for z, _, _, _ in per_seed])
    za = np.concatenate([a for _, a, _, _ in per_seed])
    kinds = np.concatenate([k for _, _, k, _ in per_seed])
    means = np.array([z.mean() for z, _, _, _ in per_seed])
    n, m = len(z2), len(seeds)
    t = float(stats.t.ppf(0.995, m - 1)) * float(means.std(ddof=1)) / np.sqrt(m) if m > 1 else float("nan")
    out: dict[str, Any] = {"seeds": list(seeds), "n_points": n, "mean_z2": float(z2.mean()), "band_99_z2": band_99(3, n),
                           "mean_z2_per_axis": dict(zip("ENU", za.mean(axis=0).tolist())),
                           "band_99_axis": band_99(1, n),
                           "per_seed_mean_z2": means.tolist(),
                           "per_seed": [dict(seed=s, n_points=len(z), mean_z2=float(z.mean()),
                                             **{f"mean_z2_{c}": float(v) for c, v in zip("enu", a.mean(axis=0))})
                                        for s, (z, a, _, _) in zip(seeds, per_seed)],
                           "correlated_band_99_z2": correlated_band_99(n, sum(v for _, _, _, v in per_seed)),
                           "seed_spread_band_99_z2": (3.0 - t, 3.0 + t)}
    for kind in ("gcp", "tie"):
        k = kinds == kind
        out[f"mean_z2_{kind}"] = (float(z2[k].mean()), int(k.sum()), band_99(3, int(k.sum())))
    return out


def study_text(f: dict[str, Any]) -> str:
    lo, hi = f["band_99_z2"]
    alo, ahi = f["band_99_axis"]
    slo, shi = f["seed_spread_band_99_z2"]
    clo, chi = f["correlated_band_99_z2"]
    lines = [f"points.csv against truth.json over {len(f['seeds'])} seeds of the simulated strip "
             f"(seeds {f['seeds'][0]}..{f['seeds'][-1]}), {f['n_points']} points (GCPs and tie points):",
             f"mean z2 = e' C^-1 e: {f['mean_z2']:.4f} (3 expected); 99 % band for independent points "
             f"chi2(3n)/n: [{lo:.4f}, {hi:.4f}] -> {'inside' if lo <= f['mean_z2'] <= hi else 'OUTSIDE'}",
             "per axis mean z_a^2 (1 expected; band chi2(n)/n [" + f"{alo:.4f}, {ahi:.4f}]): "
             + ", ".join(f"{a} {v:.4f}" for a, v in f["mean_z2_per_axis"].items())]
    for kind in ("gcp", "tie"):
        v, k, (blo, bhi) = f[f"mean_z2_{kind}"]
        lines.append(f"  {kind}: mean z2 {v:.4f} over {k} points, band [{blo:.4f}, {bhi:.4f}]")
    lines += ["per-seed mean z2: " + " ".join(f"{v:.2f}" for v in f["per_seed_mean_z2"]),
              f"the points of a seed share its parameter errors: 99 % interval of the mean from the spread of the "
              f"per-seed means (t, {len(f['seeds']) - 1} dof) around 3: [{slo:.4f}, {shi:.4f}] -> "
              f"{'inside' if slo <= f['mean_z2'] <= shi else 'OUTSIDE'}",
              f"the 99 % band of the mean z2 of these correlated points from the joint covariance of all points "
              f"(the variance 2 tr(BCBC) of the quadratic form, Satterthwaite): [{clo:.4f}, {chi:.4f}] -> "
              f"{'inside' if clo <= f['mean_z2'] <= chi else 'OUTSIDE'}"]
    return "\n".join(lines) + "\n"
