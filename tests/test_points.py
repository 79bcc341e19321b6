"""points.csv, points.geojson and the checkpoint sigmas of a strip run (graphs.output.points,
graphs.analysis.uncertainty): the columns and their meaning, the point covariances against the
solver's, the multi-image intersection covariance against a finite-difference propagation of
the intersection pbcal reports, GDAL reading the GeoJSON, result folders of earlier versions,
and the point sigmas against the truth over a few seeds (graphs.experiments.point_sigmas)."""

import csv
import json
import shutil
import subprocess

import gtsam
import numpy as np
import pytest
from scipy import stats

from pbcal.factors.collinearity import intersect_ray_groups
from pbcal.factors.frames import enu_axes
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.adjustment.result import solve_adjustment
from pbcal.graphs.analysis.uncertainty import (Propagator, multi_image_checkpoint_covariances, point_covariance,
                                               reference_band_rows)
from pbcal.graphs.cli import main
from pbcal.graphs.experiments.point_sigmas import band_99
from pbcal.graphs.experiments.simulate import SIMULATED_JOBS
from pbcal.graphs.jobs import load_job
from pbcal.graphs.output.points import MULTI_CHECKPOINT_COLUMNS, POINT_COLUMNS, point_rows
from pbcal.scenarios.geodesy import to_ecef


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def strip_run(tmp_path_factory):
    """(loaded job, AdjustmentResult) of the simulated strip, seed 0."""
    folder = tmp_path_factory.mktemp("strip")
    loaded = load_job(SIMULATED_JOBS["strip"](str(folder), 0))
    return loaded, solve_adjustment(assemble(loaded.adjustment), loaded.lm)


def test_points_csv_of_a_strip_run(simulated_job, tmp_path):
    job = simulated_job.copy("strip", tmp_path / "job", solved=True)
    res = job / "result"
    pts = rows(res / "points.csv")
    assert tuple(pts[0]) == POINT_COLUMNS
    doc = json.loads((res / "results.json").read_text())
    graph = [g for g in doc["ground_points"] if g["kind"] != "checkpoint"]
    assert {r["point_id"] for r in pts} == {g["id"] for g in graph} and len(pts) == doc["statistics"]["n_gcp"] + \
        doc["statistics"]["n_tie_points"]
    assert {r["kind"] for r in pts} == {"gcp", "tie"}
    assert doc["point_coordinates"]["crs"] == "EPSG:31982" and "unscaled" in doc["point_coordinates"]["covariance"]
    by_id = {g["id"]: g for g in graph}
    for r in pts[:5] + pts[-5:]:
        X = to_ecef("EPSG:31982", float(r["x"]), float(r["y"]), float(r["z"]))[0]
        X2 = to_ecef("EPSG:4979", float(r["lon_deg"]), float(r["lat_deg"]), float(r["h_m"]))[0]
        assert np.linalg.norm(X - X2) < 1e-3                     # the job's CRS and geodetic agree
        assert float(r["z"]) == pytest.approx(float(r["h_m"]), abs=1e-6)   # UTM + ellipsoidal height
        assert by_id[r["point_id"]]["sigma_u_m"] == float(r["sigma_u_m"])
        assert int(r["n_rays"]) >= 2 and 0.0 < float(r["convergence_deg"]) < 90.0 and float(r["rms_px"]) < 5.0
    gcp = [r for r in pts if r["kind"] == "gcp"]
    prior = 0.5                                        # the strip's GCP survey sigma (scenarios.triplet)
    assert all(float(r["sigma_e_m"]) < prior for r in gcp)          # the images add to the survey
    md = (res / "report.md").read_text()
    assert "## Triangulated points" in md and "| tie | " in md


def test_point_sigmas_are_the_solver_point_marginals(strip_run):
    loaded, result = strip_run
    out = point_rows(result, loaded.adjustment, loaded.ground_crs)
    for r in (out[0], out[len(out) // 2], out[-1]):
        _, S, _ = point_covariance(result, r["point_id"])
        assert [r[f"sigma_{a}_m"] for a in "enu"] == pytest.approx(np.sqrt(np.diag(S)), rel=1e-9)
        assert r["corr_eu"] == pytest.approx(S[0, 2] / np.sqrt(S[0, 0] * S[2, 2]), abs=1e-9)


def _intersections(loaded, result, values, pixel=None):
    """The multi-image checkpoint intersections (ECEF) as adjustment.result computes them, from
    the states of `values`; pixel = (image, row, dC, dL) shifts one measurement."""
    adj, sol = loaded.adjustment, result.solution
    chk = {p: i for i, p in enumerate(result.multi_checkpoints.ids)}
    g, o, d = [], [], []
    for img in adj.images:
        m = reference_band_rows(img.measurements)
        rows_ = np.array([r for r, p in enumerate(m.point_ids) if p in chk], dtype=int)
        if not rows_.size:
            continue
        batch = next(b for n, b, _ in sol.batches if n == img.name)
        C, L = np.asarray(m.C, float)[rows_].copy(), np.asarray(m.L, float)[rows_].copy()
        if pixel is not None and pixel[0] == img.name:
            k = int(np.flatnonzero(rows_ == pixel[1])[0])
            C[k] += pixel[2]
            L[k] += pixel[3]
        oo, dd = batch.model.rays(batch.state(values), np.asarray(m.ccd)[rows_], C, L)
        frame = batch.model.frame
        g.append([chk[m.point_ids[r]] for r in rows_])
        o.append(frame.to_ecef(oo))
        d.append(frame.to_ecef(oo + dd) - frame.to_ecef(oo))
    X, _ = intersect_ray_groups(np.concatenate(g), np.concatenate(o), np.concatenate(d), len(chk))
    return X


def test_multi_image_checkpoint_covariance_matches_finite_differences(strip_run):
    """The first-order covariance U^-1 + U^-1 W Sigma W' U^-1 of the multi-image checkpoints
    against central differences of the least-squares ray intersection pbcal reports, with
    respect to every non-point parameter (covariance of the solution) and every pixel
    coordinate (its sigma)."""
    loaded, result = strip_run
    sol, adj = result.solution, loaded.adjustment
    multi = result.multi_checkpoints
    cov = multi_image_checkpoint_covariances(sol, adj, multi)
    pr = Propagator(sol, adj.images[0].name)
    X0 = _intersections(loaded, result, sol.values)
    ref = np.array([adj.ground.X[adj.ground.ids.index(p)] for p in multi.ids])
    A = enu_axes(ref)
    assert np.allclose(np.einsum("nij,ni->nj", A, X0 - ref), multi.error_enu, atol=1e-6)
    sig = np.sqrt(np.maximum(np.diag(pr.cov), 1e-30))
    K = np.zeros((len(X0), 3, pr.n))
    for key in pr.keys:
        for i in range(sol.variables.blocks[key].n_variables):
            j = pr.offset[key] + i
            h = 0.1 * sig[j]            # smaller steps drown in the rounding of the rays' frame transforms
            Xs = []
            for s in (h, -h):
                v = gtsam.Values(sol.values)
                vec = v.atVector(key).copy()
                vec[i] += s
                v.update(key, vec)
                Xs.append(_intersections(loaded, result, v))
            K[:, :, j] = np.einsum("nij,ni->nj", A, Xs[0] - Xs[1]) / (2 * h)
    C_fd = K @ pr.cov @ np.swapaxes(K, 1, 2)
    chk = {p: i for i, p in enumerate(multi.ids)}
    for img in adj.images:
        m = reference_band_rows(img.measurements)
        pi = Propagator(sol, img.name)
        for r, p in enumerate(m.point_ids):
            if p in chk:
                K_px = np.stack([A[chk[p]].T @ (_intersections(loaded, result, sol.values, (img.name, r, dC, dL))
                                                - _intersections(loaded, result, sol.values, (img.name, r, -dC, -dL))
                                                )[chk[p]] / 0.2 for dC, dL in ((0.1, 0.0), (0.0, 0.1))], -1)
                N_px = pi.pixel_covariance(m.ccd[r:r + 1], m.C[r:r + 1], m.L[r:r + 1],
                                           pi.model.frame.from_ecef(X0[chk[p]][None]), float(m.sigma_px[r]))[0]
                C_fd[chk[p]] += K_px @ N_px @ K_px.T       # the factor's pixel noise (focal plane, isotropic)
    s, s_fd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2)), np.sqrt(np.diagonal(C_fd, axis1=1, axis2=2))
    assert np.allclose(s, s_fd, rtol=0.03), np.max(np.abs(s / s_fd - 1))
    assert np.max(np.abs(cov - C_fd)) < 0.03 * np.max(np.abs(C_fd))


def test_checkpoint_sigmas_in_checkpoints_csv_and_results(simulated_job, tmp_path):
    res = simulated_job.copy("strip", tmp_path / "job", solved=True) / "result"
    doc = json.loads((res / "results.json").read_text())
    cps = rows(res / "checkpoints.csv")
    assert "du_m" not in cps[0] and {"sigma_e_m", "sigma_n_m", "z_e", "z_n"} <= set(cps[0])
    for r in cps:
        assert float(r["z_e"]) == pytest.approx(float(r["de_m"]) / float(r["sigma_e_m"]))
    nadir = doc["checkpoints"]["nadir0"]
    assert len(nadir["points"]) == nadir["n"] and nadir["median_sigma_e_m"] > 0
    multi = rows(res / "checkpoints_multi_image.csv")
    assert tuple(multi[0]) == MULTI_CHECKPOINT_COLUMNS and len(multi) == doc["checkpoints_multi_image"]["n"]
    for r in multi:
        assert float(r["z_u"]) == pytest.approx(float(r["du_m"]) / float(r["sigma_u_m"]))
    mi = doc["checkpoints_multi_image"]
    assert mi["weak_geometry"] == [] and mi["median_sigma_u_m"] > mi["median_sigma_e_m"]
    md = (res / "report.md").read_text()
    assert "sigma U" in md and "tan(convergence)" not in md


def test_pbcal_analyze_keeps_its_checkpoint_sigmas(simulated_job, tmp_path):
    """analyze's single-image checkpoint sigmas come from the same function as the run's."""
    job = simulated_job.copy("strip", tmp_path / "job")
    assert main(["analyze", str(job / "job.toml"), "-o", str(tmp_path / "an"), "-q"]) == 0
    a = json.loads((tmp_path / "an" / "analysis.json").read_text())
    assert a["checkpoints"] and all(len(s) == 3 and s[0] > 0 for v in a["checkpoints"].values() for s in v.values())


@pytest.mark.skipif(shutil.which("ogrinfo") is None, reason="GDAL's ogrinfo is not installed")
def test_points_geojson_opens_with_gdal(simulated_job, tmp_path):
    res = simulated_job.copy("strip", tmp_path / "job", solved=True) / "result"
    gj = json.loads((res / "points.geojson").read_text())
    n = len(rows(res / "points.csv"))
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == n
    f = gj["features"][0]
    assert f["geometry"]["coordinates"] == [f["properties"][k] for k in ("lon_deg", "lat_deg", "h_m")]
    out = subprocess.run(["ogrinfo", "-so", "-al", str(res / "points.geojson")], capture_output=True, text=True,
                         check=True).stdout
    assert f"Feature Count: {n}" in out and "3D Point" in out and "sigma_u_m: Real" in out


def test_result_folder_of_an_earlier_version_still_renders(simulated_job, tmp_path):
    """A folder without points.csv, checkpoints_multi_image.csv, the sigma columns and the new
    results.json keys, with the du_m column: `pbcal report DIR` renders it."""
    res = simulated_job.copy("strip", tmp_path / "job", solved=True) / "result"
    for name in ("points.csv", "points.geojson", "checkpoints_multi_image.csv"):
        (res / name).unlink()
    doc = json.loads((res / "results.json").read_text())
    del doc["point_coordinates"]
    for g in doc["ground_points"]:
        for k in list(g):
            if k not in ("id", "kind", "e_m", "n_m"):
                del g[k]
    for v in doc["checkpoints"].values():
        for k in ("median_sigma_e_m", "median_sigma_n_m", "rms_z_e", "rms_z_n", "sigmas", "points"):
            del v[k]
    for k in list(doc["checkpoints_multi_image"]):
        if k not in ("n", "rmse_e_m", "rmse_n_m", "rmse_u_m", "rmse_3d_m", "median_convergence_deg"):
            del doc["checkpoints_multi_image"][k]
    (res / "results.json").write_text(json.dumps(doc))
    old = ["image_id,point_id,e_m,n_m,de_m,dn_m,du_m"] + [
        f"{r['image_id']},{r['point_id']},{r['e_m']},{r['n_m']},{r['de_m']},{r['dn_m']},1e-06"
        for r in rows(res / "checkpoints.csv")]
    (res / "checkpoints.csv").write_text("\n".join(old) + "\n")
    (res / ".pbcal-manifest.json").unlink()
    assert main(["report", str(res), "-q"]) == 0
    md = (res / "report.md").read_text()
    assert "RMSE 3D" in md and "## Triangulated points" not in md


def test_band_of_the_mean_of_chi_square_values():
    lo, hi = band_99(3, 1000)
    assert lo < 3.0 < hi and stats.chi2.cdf(hi * 1000, 3000) == pytest.approx(0.995)


@pytest.mark.slow
def test_point_sigmas_against_the_truth_over_seeds(tmp_path, capsys):
    """`pbcal experiments points` over 4 seeds of the simulated strip: the mean z^2 = e' C^-1 e
    of points.csv against the truth lies within the 99 % band from the spread of the per-seed
    means (the points of a seed share its parameter errors), recomputed here from
    point_seeds.csv, and every per-axis mean within 0.7 .. 1.4."""
    out = tmp_path / "points"
    assert main(["experiments", "points", "--seeds", "4", "--first-seed", "100", "-o", str(out)]) == 0
    assert "mean z2 = e' C^-1 e" in capsys.readouterr().out and (out / "points.md").is_file()
    with open(out / "point_seeds.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["seed"]) for r in rows] == [100, 101, 102, 103]
    n = np.array([float(r["n_points"]) for r in rows])
    means = np.array([float(r["mean_z2"]) for r in rows])
    mean = float(np.sum(n * means) / n.sum())
    half = stats.t.ppf(0.995, 3) * means.std(ddof=1) / 2
    assert 3 - half <= mean <= 3 + half and 2.4 < mean < 3.6, rows
    for a in "enu":
        assert 0.7 < np.sum(n * np.array([float(r[f"mean_z2_{a}"]) for r in rows])) / n.sum() < 1.4, rows
    assert main(["experiments", "points", "--seeds", "1", "-o", str(tmp_path / "one")]) == 2
    assert "--seeds must be at least 2" in capsys.readouterr().err


def test_two_passes_a_degree_apart_are_flagged_weak(simulated_job, tmp_path):
    """The calibration field's two passes meet at about 1.1 deg: the multi-image table and the
    flags say that the geometry is weak, and the propagated sigma U explains the RMSE U."""
    res = simulated_job.copy("prism-calibration", tmp_path / "cal", solved=True) / "result"
    mi = json.loads((res / "results.json").read_text())["checkpoints_multi_image"]
    assert mi["median_convergence_deg"] < 2.0 and len(mi["weak_geometry"]) == mi["n"]
    assert 0.5 < mi["rmse_u_m"] / mi["median_sigma_u_m"] < 2.0
    md = (res / "report.md").read_text()
    assert f"weak: {mi['n']} of {mi['n']} below 10 deg convergence" in md and "- weak intersection geometry" in md


def test_z2_variance_of_correlated_points_against_monte_carlo(simulated_job, tmp_path):
    """z2_variance (2 tr(BCBC) from the factored joint covariance) is the variance of
    sum_p e_p' C_pp^-1 e_p for e drawn from the joint covariance C = D + F S^-1 F' formed
    densely, on a solved strip cut to 200 points; and 6 n for independent points."""
    from pbcal.graphs.experiments.point_sigmas import correlated_band_99, z2_variance

    loaded = load_job(simulated_job.copy("strip", tmp_path / "strip") / "job.toml")
    system = solve_adjustment(assemble(loaded.adjustment), loaded.lm).solution.system
    D, F, Sinv = system.point_gains()
    keep = np.arange(0, len(D), max(len(D) // 200, 1))[:200]

    class Cut:                                           # the same system, 200 of its points
        def point_gains(self):
            return D[keep], F[keep], Sinv
    D2, F2 = D[keep], F[keep]
    n = len(keep)
    C = F2.reshape(3 * n, -1) @ Sinv @ F2.reshape(3 * n, -1).T
    for p in range(n):
        C[3 * p:3 * p + 3, 3 * p:3 * p + 3] += D2[p]
    B = np.linalg.inv(np.array([C[3 * p:3 * p + 3, 3 * p:3 * p + 3] for p in range(n)]))
    rng = np.random.default_rng(1)
    e = (np.linalg.cholesky(C) @ rng.standard_normal((3 * n, 4000))).T.reshape(4000, n, 3)
    q = np.einsum("tpi,pij,tpj->t", e, B, e)
    v = z2_variance(Cut())
    assert q.mean() == pytest.approx(3 * n, rel=0.02) and q.var() == pytest.approx(v, rel=0.1)
    assert v > 1.2 * 6 * n                               # the points of a strip are not independent

    class Independent:
        def point_gains(self):
            return D2, np.zeros_like(F2), Sinv
    assert z2_variance(Independent()) == pytest.approx(6 * n)
    assert correlated_band_99(n, 6.0 * n) == pytest.approx(band_99(3, n), rel=1e-3)
