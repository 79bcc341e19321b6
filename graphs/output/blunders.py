"""The observations of a run as a user checks them for blunders: residuals.csv, the
suspect observations (Baarda's w-test), what data snooping removed and what a robust kernel
down-weighted, in results.json and in the report (graphs.output.job_report).

residuals.csv, one row per image observation in the adjustment (RESIDUAL_COLUMNS):
image_id, camera (the job's camera name), band (empty when the camera has no bands),
point_id, ccd, column, line (the measurement, pbcal pixel convention), v_line_px, v_column_px
(residual predicted - measured in pixels: v_line along track = focal-plane x, v_column across
track = y), and per coordinate the redundancy number r_line, r_column (diagonal of the
observation's 2x2 block M of the redundancy matrix), Baarda's w_line, w_column (w = e /
sqrt(M_jj), e the whitened residual, a-priori sigma0 = 1; N(0, 1) under H0) and the minimal
detectable blunder mdb_line_px, mdb_column_px (delta0 sigma / sqrt(M_jj), alpha0 = 0.001,
power 0.8: delta0 = 4.13); then the observation's figures: redundancy = r_line + r_column =
trace(M) (of 2), w = the coordinate's w with the larger |w| (signed), mdb_px = the larger of
the two MDBs, and weight = the robust kernel's weight w(u) of the observation (u the norm
of its whitened residual; 1 without a kernel; the figures above are then those of the
converged reweighted system). Baarda, "A testing procedure for use in geodetic networks"
(1968); the numbers: graphs.analysis.reliability.

Suspect observations: |w| > 3.29, the two-sided critical value of the w-test at alpha0 =
0.001 (one coordinate, sigma0 known), sorted by |w|. Among n observations of good data about
n (1 - (1 - alpha0)^2) exceed it by chance (13 of a strip's 6,500), so the verdict names the
largest only when it also exceeds the critical value of the largest |w| of all 2n coordinates
at the family-wise level reliability.FAMILYWISE (reliability.per_test_level; 4.62 for 13,000
coordinates at 0.05), the value [solver] snooping removes observations above.
Result folders of earlier versions have residuals.csv with vx_px (= v_line_px) and vy_px (=
v_column_px) and no reliability columns: result_folder.read_csv reads them under the new names.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from scipy import stats

from ..adjustment.variables import Solution
from ..analysis.reliability import FAMILYWISE, ObservationTests, Snooping, observation_tests, per_test_level
from .summaries import markdown_table

if TYPE_CHECKING:
    import gtsam

    from ..adjustment.result import AdjustmentResult
    from ..adjustment.robust import MEstimator

ALPHA0 = 0.001                                   # level of the w-test of one coordinate
CRITICAL_W = float(stats.norm.isf(ALPHA0 / 2))   # 3.29
TABLE_ROWS = 50                                  # rows of a report table; results.json has all
RESIDUAL_COLUMNS = ("image_id", "camera", "band", "point_id", "ccd", "column", "line", "v_line_px", "v_column_px",
                    "r_line", "r_column", "redundancy", "w_line", "w_column", "w", "mdb_line_px", "mdb_column_px",
                    "mdb_px", "weight")
REQUIRED_COLUMNS = ("image_id", "point_id", "ccd", "column", "line", "v_line_px", "v_column_px")
TEXT_COLUMNS = ("image_id", "camera", "band", "point_id")
EARLIER_NAMES = {"vx_px": "v_line_px", "vy_px": "v_column_px"}     # residuals.csv of earlier versions
REJECTED_COLUMNS = ("image_id", "point_id", "ccd", "column", "line", "w", "critical_w", "solve")


def residual_rows(result: AdjustmentResult, cameras: Mapping[str, str] | None = None,
                  kernel: gtsam.noiseModel.mEstimator.Base | None = None,
                  tests: ObservationTests | None = None) -> list[dict[str, Any]]:
    """One row per observation in the adjustment (RESIDUAL_COLUMNS, module docstring);
    `cameras`: {image id: the job's camera name} (default: the camera of the image's model);
    `kernel`: the robust kernel of the solve, None for least squares; `tests`: the
    observation tests of `result` at ALPHA0 when already made (data snooping's last), else
    made here. The reliability columns are empty when the adjustment's redundancy is too
    small for the tests."""
    sol = cast(Solution, result.solution)      # a solver's result carries its solution
    t = tests
    if t is None:
        try:
            t = observation_tests(sol, ALPHA0)
        except ValueError:                     # redundancy of 2 or less: no tests
            t = None
    out, n = [], 0
    for iid, batch, rows in sol.batches:
        r, m = result.residuals_px[iid], result.measurements[iid]
        cam = result.models[iid].camera
        weight = (np.array([cast("MEstimator", kernel).weight(u) for u in batch.whitened_norms(sol.values).tolist()])
                  if kernel is not None else np.ones(len(rows)))
        for k, row in enumerate(rows):
            d: dict[str, Any] = dict(
                image_id=iid, camera=(cameras or {}).get(iid, cam.name),
                band=cam.band_names[int(batch.band[k])] if cam.bands and batch.band is not None else "",
                point_id=m.point_ids[row], ccd=int(m.ccd[row]), column=float(m.C[row]), line=float(m.L[row]),
                v_line_px=float(r[k, 0]), v_column_px=float(r[k, 1]), weight=float(weight[k]))
            if t is not None:
                rx, w, mdb = t.r_xy[n], t.w[n], t.mdb_px[n]
                d.update(r_line=float(rx[0]), r_column=float(rx[1]), redundancy=float(rx.sum()), w_line=float(w[0]),
                         w_column=float(w[1]), w=float(w[int(np.argmax(np.abs(w)))]), mdb_line_px=float(mdb[0]),
                         mdb_column_px=float(mdb[1]), mdb_px=float(mdb.max()))
            else:
                d.update({c: "" for c in RESIDUAL_COLUMNS if c not in d})
            out.append(d)
            n += 1
    return out


SHOWN = ("image_id", "camera", "band", "point_id", "ccd", "column", "line", "v_line_px", "v_column_px", "w",
         "redundancy", "mdb_px")


def suspect_observations(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The observations of residual_rows with |w| > CRITICAL_W, largest |w| first."""
    out = [{k: r[k] for k in SHOWN} for r in rows if r["w"] != "" and abs(r["w"]) > CRITICAL_W]
    return sorted(out, key=lambda r: -abs(r["w"]))


def downweighted_observations(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The observations of residual_rows whose robust weight is below 1, lowest weight first."""
    return sorted(({**{k: r[k] for k in SHOWN}, "weight": r["weight"]} for r in rows if r["weight"] < 1.0),
                  key=lambda r: r["weight"])


def snooping_entry(s: Snooping) -> dict[str, Any]:
    """results.json "snooping": the test, its critical value, the solves with the chi-square
    verdict and sigma0^2 of each, the removed observations in order and the notes."""
    return {"statistic": s.test, "test": "Baarda w (a-priori sigma0 = 1)" if s.test == "w" else "Pope tau (sigma0 "
            "estimated)",
            "alpha0": s.tests.alpha, "familywise_alpha": s.familywise, "critical": s.critical, "solves": s.solves,
            "chi2_pass_per_solve": [p for p, _ in s.chi2], "sigma0_sq_per_solve": [v for _, v in s.chi2],
            "removed": [{"image_id": r.image_id, "point_id": r.point_id, "ccd": r.ccd, "column": r.column,
                         "line": r.line, "w": r.statistic, "critical_w": r.critical, "solve": r.solve}
                        for r in s.rejected],
            "notes": list(s.notes)}


def rejected_rows(s: Snooping) -> list[dict[str, Any]]:
    """rejected.csv: the observations data snooping removed, in order (REJECTED_COLUMNS)."""
    return [{"image_id": r.image_id, "point_id": r.point_id, "ccd": r.ccd, "column": r.column, "line": r.line,
             "w": r.statistic, "critical_w": r.critical, "solve": r.solve} for r in s.rejected]


def blunder_entries(rows: Sequence[Mapping[str, Any]], robust: str | None,
                    snooping: Snooping | None) -> dict[str, Any]:
    """The results.json keys of this module: "blunder_test" (level, critical value),
    "suspect_observations", "downweighted_observations" (with a robust kernel, else absent)
    and "snooping" (with [solver] snooping, else absent)."""
    n = sum(r["w"] != "" for r in rows)
    doc: dict[str, Any] = {
        "blunder_test": {"test": "Baarda w per coordinate, a-priori sigma0 = 1", "alpha0": ALPHA0,
                         "critical_w": CRITICAL_W, "n_observations": n,
                         "expected_over_critical": n * -np.expm1(2 * np.log1p(-ALPHA0)),
                         "familywise_alpha": FAMILYWISE,
                         "critical_largest_w": float(stats.norm.isf(per_test_level(FAMILYWISE, 2 * n) / 2))},
        "suspect_observations": suspect_observations(rows)}
    if robust is not None:
        doc["downweighted_observations"] = downweighted_observations(rows)
    if snooping is not None:
        doc["snooping"] = snooping_entry(snooping)
    return doc


def suspect_words(doc: Mapping[str, Any]) -> str:
    """'; suspect observation: point P in image I (w ...)' of the largest |w| over the critical
    value, or '' (none, or a folder of an earlier version)."""
    sus = doc.get("suspect_observations") or []
    if not sus:
        return ""
    s, test = sus[0], doc["blunder_test"]
    where = f"point {s['point_id']} in image {s['image_id']}"
    big = test.get("critical_largest_w")            # absent in folders written before it
    if big is not None and abs(s["w"]) <= big:
        return (f"; no suspect observation: the largest w, {s['w']:+.2f} ({where}), is within ±{big:.2f}, the "
                f"critical value of the largest of {2 * test['n_observations']} coordinates; {len(sus)} beyond "
                f"±{CRITICAL_W:.2f}, about {test['expected_over_critical']:.0f} expected by chance")
    return (f"; suspect observation: {where} (CCD {s['ccd']}, column {s['column']:.1f}, line {s['line']:.1f}), "
            f"w {s['w']:+.2f}" + (f", and {len(sus) - 1} more beyond ±{CRITICAL_W:.2f}" if len(sus) > 1 else ""))


def _number(v: Any, spec: str) -> str:
    """v formatted by `spec`; '' (no reliability figures) stays ''."""
    return "" if v == "" or v is None else format(v, spec)


def _table(rows: Sequence[Mapping[str, Any]], extra: tuple[str, ...] = ()) -> str:
    shown = [{"image": r["image_id"], "point": r["point_id"], "CCD": r["ccd"], "column": f"{r['column']:.1f}",
              "line": f"{r['line']:.1f}", "v line (px)": f"{r['v_line_px']:+.2f}",
              "v column (px)": f"{r['v_column_px']:+.2f}", "w": _number(r["w"], "+.2f"),
              "redundancy": _number(r["redundancy"], ".3f"), "MDB (px)": _number(r["mdb_px"], ".2f"),
              **{e: f"{r[e]:.3f}" for e in extra}} for r in rows[:TABLE_ROWS]]
    cols = ("image", "point", "CCD", "column", "line", "v line (px)", "v column (px)", "w", "redundancy",
            "MDB (px)") + extra
    more = (f"\nThe {TABLE_ROWS} first of {len(rows)} are shown; all are in results.json and residuals.csv.\n"
            if len(rows) > TABLE_ROWS else "")
    return markdown_table(shown, cols) + more


def blunder_sections(doc: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(title, markdown) of the report's sections on blunders: the suspect observations, what
    data snooping removed, what a robust kernel down-weighted (absent in folders of earlier
    versions)."""
    if "suspect_observations" not in doc:
        return []
    test = doc["blunder_test"]
    sus = doc["suspect_observations"]
    words = (f"Baarda's w-test of every image observation (per coordinate, a-priori sigma0 = 1): w = v / (sigma "
             f"sqrt(r)), critical value {test['critical_w']:.2f} (two-sided, alpha0 = {test['alpha0']:g}). "
             f"redundancy: r of the observation (of 2: line and column); MDB: the minimal detectable blunder "
             f"(power 0.8) of its weaker coordinate; w: that of the coordinate with the larger |w|. "
             "Per-observation figures of every observation: residuals.csv.\n\n")
    if "critical_largest_w" in test:
        words += (f"Of {test['n_observations']} good observations about {test['expected_over_critical']:.1f} exceed "
                  f"{test['critical_w']:.2f} by chance; an observation is a likely blunder when its |w| also exceeds "
                  f"{test['critical_largest_w']:.2f}, the critical value of the largest |w| of all "
                  f"{2 * test['n_observations']} coordinates at the family-wise level {test['familywise_alpha']:g} "
                  "(Sidak), the value [solver] snooping removes above.\n\n")
    if doc.get("statistics", {}).get("robust_kernel"):
        words += "With a robust kernel these are the figures of the converged reweighted system.\n\n"
    body = (f"{len(sus)} observation(s) over the critical value {test['critical_w']:.2f}, largest |w| first:\n\n"
            + _table(sus) if sus else f"No observation over the critical value {test['critical_w']:.2f}.\n")
    out = [("Suspect observations (w-test)", words + body)]
    snoop = doc.get("snooping")
    if snoop is not None:
        verdicts = ", ".join("pass" if p else "FAIL" for p in snoop["chi2_pass_per_solve"])
        md = (f"[solver] snooping = true: solve, test, remove the observation with the largest |{snoop['statistic']}| "
              f"over {snoop['critical']:.2f} ({snoop['test']}, "
              + (f"the largest of all coordinates at the family-wise level {snoop['familywise_alpha']:g}"
                 if snoop.get("familywise_alpha") else f"alpha0 = {snoop['alpha0']:g}") + "), re-solve; "
              f"{snoop['solves']} solve(s), {len(snoop['removed'])} observation(s) removed; chi-square per solve: "
              f"{verdicts}. The removed observations (also in rejected.csv) are not in residuals.csv.\n\n")
        if snoop["removed"]:
            md += markdown_table([{"order": n + 1, "image": r["image_id"], "point": r["point_id"], "CCD": r["ccd"],
                                   "column": f"{r['column']:.1f}", "line": f"{r['line']:.1f}",
                                   "w when removed": f"{r['w']:.2f}"} for n, r in enumerate(snoop["removed"])],
                                 ("order", "image", "point", "CCD", "column", "line", "w when removed"))
        md += "".join(f"- {n}\n" for n in snoop["notes"])
        out.append(("Data snooping", md))
    down = doc.get("downweighted_observations")
    if down is not None:
        md = (f"Robust kernel {doc['statistics']['robust_kernel']}: {len(down)} observation(s) down-weighted (weight "
              "below 1: the norm of the whitened residual beyond the kernel's tuning constant for Huber, every "
              "non-zero residual for Cauchy and Tukey), lowest weight first.\n\n")
        out.append(("Down-weighted observations (robust kernel)", md + (_table(down, ("weight",)) if down else "")))
    return out
