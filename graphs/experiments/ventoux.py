"""``pbcal experiments ventoux``: the real Pleiades 1B pair over Mont Ventoux (scenarios.ventoux)
matched, triangulated and adjusted, from the job ``pbcal simulate ventoux`` writes.

1. Matching: ``pbcal match`` of the job (graphs.jobs.matching) once; its observations serve
   every adjustment below (they are pixel measurements, independent of the RPCs).
2. Free intersection: the unbiased pair (right_image.geom), no DEM prior, no GCP, both RPCs as
   given (the left image's bias fixed as the datum and the right one's too: a free line offset
   of the right image would trade with the heights, 0.67 px per metre); its tie-point heights
   against SRTM (bilinear, EGM96 undulation added): median and NMAD (1.4826 median absolute
   deviation) of h_pbcal - h_SRTM. SRTM's stated accuracy is 16 m absolute at 90 % (LE90;
   Rodriguez et al. 2006, "An assessment of the SRTM topographic products", JPL D-31639), and
   over the forest of these crops the C-band radar height lies within the canopy, whereas the
   matched features are on the canopy's top, so a positive median of some metres is expected.
3. Bias recovery: the biased pair (right_image_bias.geom: line_off + 60 lines) with SRTM height
   priors (sigma VENTOUX_SIGMA_M) and no GCP, the right image's offsets free: its a0 (Grodecki &
   Dial's line offset, L = a0 + p_L(X)) is minus the line_off shift, so the estimate of the
   injected bias is -a0 [lines], with its a-posteriori sigma (scaled by sigma0); the same
   adjustment of the unbiased pair gives that pair's own relative line offset (-a0 too), and
   the difference of the two estimates is the 60 lines; the tie-point heights of the two
   adjustments agree (the bias moves the right image, not the ground).
4. Epipolar residuals (graphs.jobs.matching.epipolar_residuals) of the matches under the
   biased pair's models, before (the RPCs as given) and after the adjustment (their solved bias).
5. Reference chips: N_CHIPS chips of the left crop (CHIP_CELLS^2 cells of CHIP_GSD_M,
   scenarios.ortho.chip_around through the left RPC over SRTM + EGM96) centred on the left
   pixels of the best-textured tie points (smaller structure-tensor eigenvalue,
   measure.matching.texture_strength; at least CHIP_SPACING_PX apart), written to chips/ with
   ground.csv (their centres' lon, lat, SRTM height; the chip column), measured through the
   chip path of pbcal match (graphs.jobs.matching.measure_chips, the unbiased pair's job). The
   truth of a chip in the right crop: its centre is a left-crop pixel; its true position is
   the point of that pixel's ray (left RPC, bias fixed) at the height the adjustment of the
   unbiased pair with SRTM priors gives its tie point, projected into the right image with
   that adjustment's bias: the stereo model's, independent of SRTM's height errors
   (chip_rms_px). Beside it the error against the right RPC as given over SRTM (the chip's
   prediction), split into its component across the epipolar direction (the two RPCs'
   constant offset) and along it, divided by the parallax per metre (SRTM's height error).

ventoux.csv has one row per quantity (quantity, value); ventoux.md the same with the
targets; ventoux.png the tie points on both crops with their residual arrows.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pbcal.factors.frames import ecef_to_geodetic
from pbcal.factors.rpc_image import RPC_BIAS
from pbcal.measure.matching import texture_strength
from pbcal.scenarios.files import csv_text, write_ground
from pbcal.scenarios.ortho import chip_around, write_chip
from pbcal.scenarios.rpc import read_rpc
from pbcal.scenarios.ventoux import BIAS_LINES

from ..adjustment.assembler import assemble
from ..adjustment.keys import block_label, parameter_label
from ..adjustment.result import AdjustmentResult, solve_adjustment
from ..jobs.load import LoadedJob, load_job
from ..jobs.matching import (MatchResult, PlacedImage, epipolar_residuals, ground_chips, match_job, measure_chips,
                             place_images, write_observations)
from ..jobs.write import VENTOUX_SIGMA_M, write_ventoux_job
from ..output.figures import plt, png_base64
from ..output.blunders import residual_rows

NMAD = 1.4826
SRTM_LE90_M = 16.0
N_CHIPS = 15                      # reference chips cut from the left crop
CHIP_CELLS, CHIP_GSD_M = 41, 0.5  # chip side [cells], cell size [m] (the crops' ground sampling)
CHIP_SPACING_PX = 30              # chips' centres at least this far apart in the left crop [px]
TEXTURE_WINDOW_PX = 25            # the structure tensor's window [px]
CHIP_SIGMA_M = 0.5                # ground sigma of the chips' centres in ground.csv [m]
ARROW_SCALE = 200.0               # residual arrows drawn this many times their length
# quantity -> (target text, check) of ventoux.md
TARGETS: dict[str, tuple[str, Callable[[dict[str, float]], bool]]] = {
    "n_tie": (">= 200", lambda q: q["n_tie"] >= 200),
    "epipolar_rms_after_px": ("<= 0.5 px", lambda q: q["epipolar_rms_after_px"] <= 0.5),
    "free_height_median_diff_m": ("within 15 m of SRTM", lambda q: abs(q["free_height_median_diff_m"]) <= 15.0),
    "bias_estimate_lines": (f"within 8 lines of {BIAS_LINES:g}", lambda q: abs(q["bias_estimate_lines"] - BIAS_LINES) <= 8),
    "bias_difference_lines": (f"within 0.5 lines of {BIAS_LINES:g}",
                              lambda q: abs(q["bias_difference_lines"] - BIAS_LINES) <= 0.5),
    "height_rms_biased_vs_unbiased_m": ("<= 0.3 m", lambda q: q["height_rms_biased_vs_unbiased_m"] <= 0.3),
    "chip_rms_px": ("<= 0.3 px", lambda q: q["chip_rms_px"] <= 0.3)}
MEANING = {
    "n_tie": "tie points matched (tracks over the pair)",
    "inlier_fraction": "inliers of the epipolar rejection / matches after ratio test and mutual best",
    "match_sigma_median_px": "median sigma_px of an observation (least-squares matching covariance / 2)",
    "match_sigma_p90_px": "90th percentile of sigma_px",
    "epipolar_rms_before_px": "RMS epipolar residual of the matches, biased pair, RPCs as given [px]",
    "epipolar_rms_after_px": "the same with the solved bias [px]",
    "free_height_median_diff_m": "free intersection (unbiased pair, no DEM prior, no GCP): median h - h_SRTM [m]",
    "free_height_nmad_m": "its NMAD [m] (SRTM: 16 m LE90 absolute; canopy of the forest crops)",
    "bias_estimate_lines": "biased pair with SRTM priors: estimated line_off shift -a0 [lines] (injected 60)",
    "bias_sigma_lines": "its a-posteriori sigma (scaled by sigma0) [lines]",
    "bias_unbiased_lines": "the same adjustment of the unbiased pair: -a0 [lines]",
    "bias_difference_lines": "bias_estimate_lines - bias_unbiased_lines [lines]",
    "height_rms_biased_vs_unbiased_m": "RMS of the tie-point height differences, biased vs unbiased adjustment [m]",
    "height_max_biased_vs_unbiased_m": "their largest absolute difference [m]",
    "n_chips": "reference chips cut from the left crop and measured in the right one",
    "chip_rms_px": "RMS of the chips' right-crop positions against the adjusted stereo model's (left pixel's ray at its "
                   "adjusted height, right bias adjusted) [px]",
    "chip_left_rms_px": "RMS of the chips measured back in the left crop against their centre pixel [px]",
    "chip_vs_rpc_srtm_rms_px": "RMS of the chips' right-crop positions against the right RPC as given over SRTM [px]",
    "chip_across_offset_px": "its mean across the epipolar direction: the two RPCs' offset [px]",
    "chip_across_scatter_px": "the standard deviation of that component [px]",
    "chip_srtm_dh_rms_m": "its component along the epipolar direction / parallax per metre: SRTM's height error, RMS [m]"}


@dataclass
class VentouxStudy:
    """The quantities (MEANING, in that order), the markdown page and the figure (base64 PNG)."""

    quantities: dict[str, float]
    markdown: str
    png: str

    def csv(self) -> str:
        return csv_text([{"quantity": k, "value": v} for k, v in self.quantities.items()], ("quantity", "value"))


def _solve(path: str) -> tuple[LoadedJob, AdjustmentResult]:
    loaded = load_job(path)
    return loaded, solve_adjustment(assemble(loaded.adjustment), loaded.lm)


def _a0(res: AdjustmentResult) -> tuple[float, float]:
    """(-a0, its scaled sigma) of the right image [lines]."""
    label = parameter_label(block_label(RPC_BIAS, "right", True), "a0")
    i = [p.label for p in res.parameter_ids].index(label)
    return (-float(res.blocks[block_label(RPC_BIAS, "right", True)].values[0]),
            float(np.sqrt(res.covariance[i, i] * res.chi2.sigma0_sq)))


def _heights(res: AdjustmentResult, ids: list[str]) -> np.ndarray:
    _, _, h = ecef_to_geodetic(np.array([res.points[p] for p in ids]))
    return np.asarray(h, dtype=float)


def _pixels(rows: list[dict[str, object]], iid: str, image: PlacedImage) -> dict[str, np.ndarray]:
    """{point id: crop pixel (2,)} of the observation rows of image `iid`."""
    return {str(r["point_id"]): np.array([float(str(r["column"])) - image.image.origin[0],
                                          float(str(r["line"])) - image.image.origin[1]])
            for r in rows if r["image_id"] == iid}


def ventoux_study(work: str, step: Callable[[str], None] | None = None) -> VentouxStudy:
    """The study of the module docstring, its jobs and files written into the folder `work`."""
    biased = write_ventoux_job(work, filename="job.toml")
    unbiased = write_ventoux_job(work, "right_image.geom", filename="job-unbiased.toml")
    free = write_ventoux_job(work, "right_image.geom", sigma_m=None, filename="job-free.toml", right_free=False)
    loaded = load_job(biased, observations=False)
    matched: MatchResult = match_job(loaded, step)
    write_observations(os.path.join(work, "observations.csv"), matched)
    q: dict[str, float] = {}
    ids = sorted({str(r["point_id"]) for r in matched.rows})
    sig = np.array([float(str(r["sigma_px"])) for r in matched.rows])
    pair = matched.pairs[0]
    q["n_tie"] = float(matched.n_tracks)
    q["inlier_fraction"] = pair.inliers / pair.matches
    q["match_sigma_median_px"] = float(np.median(sig))
    q["match_sigma_p90_px"] = float(np.percentile(sig, 90))

    lb, rb = _solve(biased)
    placed = place_images(lb)
    surface = lb.adjustment.surface
    assert surface is not None                  # the Ventoux job has a DEM
    xy1, xy2 = (_pixels(matched.rows, p.iid, p) for p in placed)
    a, b = np.array([xy1[p] for p in ids]), np.array([xy2[p] for p in ids])
    q["epipolar_rms_before_px"] = float(np.sqrt(np.mean(epipolar_residuals(placed[0], placed[1], surface, a, b) ** 2)))
    solved = [PlacedImage(p.iid, p.image, p.model, rb.states[p.iid]) for p in placed]
    q["epipolar_rms_after_px"] = float(np.sqrt(np.mean(epipolar_residuals(solved[0], solved[1], surface, a, b) ** 2)))
    if step is not None:
        step("biased pair adjusted with SRTM priors")

    lf, rf = _solve(free)
    dem = lf.dem
    assert dem is not None
    X = np.array([rf.points[p] for p in ids])
    lon, lat, h = ecef_to_geodetic(X)
    d = np.asarray(h) - dem.height(lon, lat)
    q["free_height_median_diff_m"] = float(np.median(d))
    q["free_height_nmad_m"] = float(NMAD * np.median(np.abs(d - np.median(d))))
    if step is not None:
        step("free intersection of the unbiased pair")

    _, ru = _solve(unbiased)
    q["bias_estimate_lines"], q["bias_sigma_lines"] = _a0(rb)
    q["bias_unbiased_lines"] = _a0(ru)[0]
    q["bias_difference_lines"] = q["bias_estimate_lines"] - q["bias_unbiased_lines"]
    dh = _heights(rb, ids) - _heights(ru, ids)
    q["height_rms_biased_vs_unbiased_m"] = float(np.sqrt(np.mean(dh ** 2)))
    q["height_max_biased_vs_unbiased_m"] = float(np.max(np.abs(dh)))
    if step is not None:
        step("unbiased pair adjusted with SRTM priors")
    q.update(chip_quantities(work, unbiased, ru, matched, ids))
    if step is not None:
        step("reference chips measured")
    return VentouxStudy(q, ventoux_markdown(q, rb.chi2.sigma0_sq), ventoux_figure(placed, rb))


def chip_quantities(work: str, unbiased: str, ru: AdjustmentResult, matched: MatchResult,
                    ids: list[str]) -> dict[str, float]:
    """Step 5 of the module docstring: the chips cut, written (chips/, ground.csv) and
    measured; their quantities (MEANING)."""
    loaded = load_job(unbiased, observations=False)
    left, right = place_images(loaded)
    dem = loaded.dem
    assert dem is not None                          # the Ventoux job has a DEM
    texture = texture_strength(left.image.pixels, TEXTURE_WINDOW_PX)
    xy1, xy2 = _pixels(matched.rows, left.iid, left), _pixels(matched.rows, right.iid, right)
    margin = loaded.matching.chip_half_px + loaded.matching.chip_search_px + 2
    (h, w), (hl, wl) = right.image.pixels.shape, left.image.pixels.shape
    fits = [t for t in ids if margin <= xy2[t][0] <= w - 1 - margin and margin <= xy2[t][1] <= h - 1 - margin
            and CHIP_CELLS <= min(xy1[t][0], xy1[t][1], wl - 1 - xy1[t][0], hl - 1 - xy1[t][1])]
    chosen: list[str] = []
    for t in sorted(fits, key=lambda t: -texture[int(round(xy1[t][1])), int(round(xy1[t][0]))]):
        if all(np.max(np.abs(xy1[t] - xy1[u])) >= CHIP_SPACING_PX for u in chosen):
            chosen.append(t)
        if len(chosen) == N_CHIPS:
            break
    rpc = read_rpc(os.path.join(work, "left_image.geom"))
    os.makedirs(os.path.join(work, "chips"), exist_ok=True)
    names, xyz = {}, []
    for k, t in enumerate(chosen, 1):
        chip = chip_around(left.image, rpc, dem, (float(xy1[t][0]), float(xy1[t][1])), CHIP_CELLS, CHIP_GSD_M)
        names[f"G{k:02d}"] = f"chips/G{k:02d}.tif"
        write_chip(chip, os.path.join(work, names[f"G{k:02d}"]))
        lon, lat = chip.centre()
        xyz.append((lon, lat, float(np.ravel(dem.height(lon, lat))[0])))
    gids = list(names)
    write_ground(os.path.join(work, "ground.csv"), gids, xyz, np.full((len(gids), 3), CHIP_SIGMA_M), ["gcp"] * len(gids),
                 names)
    chips_job = load_job(write_ventoux_job(work, "right_image.geom", filename="job-chips.toml", ground="ground.csv"),
                         observations=False)
    placed = place_images(chips_job)
    assert chips_job.adjustment.surface is not None
    rows, _ = measure_chips(placed, chips_job.adjustment.surface, chips_job.dem, ground_chips(chips_job),
                            chips_job.matching)
    measured_l, measured_r = _pixels(rows, left.iid, left), _pixels(rows, right.iid, right)
    done = [(g, t) for g, t in zip(gids, chosen) if g in measured_r]
    solved_l = PlacedImage(left.iid, left.image, left.model, ru.states[left.iid])
    solved_r = PlacedImage(right.iid, right.image, right.model, ru.states[right.iid])
    a = np.array([xy1[t] for _, t in done])
    heights = _heights(ru, [t for _, t in done])
    C, L = solved_l.product(a)
    ray = left.model.image_to_ground(solved_l.state, left.model.camera.layout.ccd_of_column(C), C, L, height=heights)
    truth = solved_r.to_pixels(ray)
    got = np.array([measured_r[g] for g, _ in done])
    ground = np.array([xyz[gids.index(g)] for g, _ in done])
    rpc_r = read_rpc(os.path.join(work, "right_image.geom"))
    predicted = np.stack(rpc_r.ground_to_image(ground[:, 0], ground[:, 1], ground[:, 2]), 1) - np.asarray(right.image.origin)
    def seen(dh: float) -> np.ndarray:              # the right RPC's pixels of the left pixels' rays at SRTM + dh
        hh = ground[:, 2] + dh
        return np.stack(rpc_r.ground_to_image(*rpc.image_to_ground(C, L, hh), hh), 1)

    parallax = np.mean(seen(1.0) - seen(0.0), axis=0)                               # [px per m]
    along = parallax / np.linalg.norm(parallax)
    across = np.array([-along[1], along[0]])
    e = got - predicted
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))  # noqa: E731
    left_back = np.array([measured_l[g] - xy1[t] for g, t in done if g in measured_l])
    return {"n_chips": float(len(done)), "chip_rms_px": rms(got - truth),
            "chip_left_rms_px": rms(left_back) if left_back.size else float("nan"),
            "chip_vs_rpc_srtm_rms_px": rms(e), "chip_across_offset_px": float(np.mean(e @ across)),
            "chip_across_scatter_px": float(np.std(e @ across, ddof=1)),
            "chip_srtm_dh_rms_m": float(np.sqrt(np.mean((e @ along / np.linalg.norm(parallax)) ** 2)))}


def ventoux_markdown(q: dict[str, float], sigma0_sq: float) -> str:
    """ventoux.md: the quantities with their meaning and target."""
    lines = ["# The real Pleiades pair over Mont Ventoux", "",
             "CNES shareloc's public Pleiades 1B crops (2013-08-05, 33 s apart), their RPCs, SRTM 3\" and EGM96 "
             "(scenarios/data/ventoux/PROVENANCE.md). Tie points from `pbcal match`; adjustments of the RPC bias "
             "(Grodecki & Dial 2003) with the left image fixed, no GCP. "
             f"SRTM's stated accuracy: {SRTM_LE90_M:g} m absolute LE90; the crops are forest, where SRTM's C-band "
             f"height lies inside the canopy and the matched features on its top. Matching sigmas assume "
             f"independent pixel noise: sigma0^2 of the biased-pair adjustment is {sigma0_sq:.2f}.", "",
             f"Reference chips: {int(q['n_chips'])} orthoimage chips ({CHIP_CELLS} x {CHIP_CELLS} cells of "
             f"{CHIP_GSD_M:g} m) of the left crop through the left RPC over SRTM, centred on left-crop pixels of "
             "well-textured tie points (chips/, ground.csv), measured in the right crop by the chip path of "
             "`pbcal match`. Their truth: the chip centre is a left-crop pixel; its true position in the right crop "
             "is that pixel's ray at the height the adjustment of the unbiased pair gives its tie point, projected "
             "into the right image with that adjustment's bias (`chip_rms_px`), independent of SRTM's height errors. "
             "Against the right RPC as given over SRTM (`chip_vs_rpc_srtm_rms_px`) the error is the two RPCs' "
             "constant offset across the epipolar direction plus SRTM's height error times the parallax along it.", "",
             "| quantity | value | target | met | meaning |", "|---|---|---|---|---|"]
    for k, v in q.items():
        target = TARGETS.get(k)
        met = "" if target is None else ("yes" if target[1](q) else "NO")
        lines.append(f"| `{k}` | {v:.4g} | {'' if target is None else target[0]} | {met} | {MEANING[k]} |")
    return "\n".join(lines) + "\n"


def _stretched(pixels: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(pixels, (0.5, 99.5))
    return np.asarray(np.clip((pixels - lo) / max(hi - lo, 1e-9), 0, 1))


def ventoux_figure(placed: list[PlacedImage], res: AdjustmentResult) -> str:
    """Both crops with the tie points and their residual arrows (x ARROW_SCALE), base64 PNG."""
    rows = residual_rows(res)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2))
    for ax, p in zip(axes, placed):
        mine: list[dict[str, Any]] = [r for r in rows if r["image_id"] == p.iid]
        c = np.array([r["column"] for r in mine]) - p.image.origin[0]
        l_ = np.array([r["line"] for r in mine]) - p.image.origin[1]
        v_line, v_col = np.array([r["v_line_px"] for r in mine]), np.array([r["v_column_px"] for r in mine])   # RPC: (line, column)
        ax.imshow(_stretched(p.image.pixels.astype(float)), cmap="gray", interpolation="nearest")
        ax.plot(c, l_, "o", ms=3, mfc="none", mec="yellow", label=f"tie points ({len(mine)})")
        ax.quiver(c, l_, v_col, v_line, color="red", angles="xy", scale_units="xy", scale=1.0 / ARROW_SCALE,
                  width=0.003, label=f"residuals x {ARROW_SCALE:g}")
        rms = float(np.sqrt(np.mean(v_col ** 2 + v_line ** 2)))
        ax.set_title(f"{p.iid}: crop at product ({p.image.origin[0]:g}, {p.image.origin[1]:g}); residual RMS "
                     f"{rms:.3f} px", fontsize=9)
        ax.set_xlabel("crop column [px]")
        ax.set_ylabel("crop line [px]")
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("Ventoux pair: tie points of pbcal match, residuals of the biased pair adjusted with SRTM priors "
                 f"(sigma {VENTOUX_SIGMA_M:g} m)", fontsize=10)
    return png_base64(fig)
