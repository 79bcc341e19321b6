"""jitter.md of ``pbcal experiments jitter``: the set-up, the acceptance checks per
case and the table of graphs.experiments.jitter_runs, with each case's figure (jitter_<case>.png).

Checks of a case the design check accepts: amplitude error <= 10 %, phase error <= 10 deg
(the RMS over seeds of one recovery's error, worst axis; the bias of the seeds' mean and the
worst single seed are shown beside them, not checked), mean misregistration after <= 0.1 px, knot NEES (bias and
drift removed, graphs.experiments.jitter_runs.knot_nees) inside its two-sided 99 % band and, where
the band alignment is estimated with the jitter, its NEES inside its band. A case the
design check refuses passes when its frequency is at or above the Nyquist rate
1 / (2 dt) of the smallest time separation of its parallax pairs (it must be refused)
and fails otherwise (a recoverable jitter refused).
"""

from collections.abc import Mapping, Sequence
from typing import Any

from ..output.summaries import markdown_table

LIMITS = {"amplitude_error_pct": 10.0, "phase_error_deg": 10.0, "misreg_after_px": 0.1}
TABLE = ("case", "frequency_hz", "amplitude_px", "recoverable", "amplitude_error_pct", "amplitude_bias_pct",
         "amplitude_error_max_pct", "phase_error_deg", "phase_error_max_deg",
         "misreg_before_px", "misreg_after_px", "knot_nees", "nees_low", "nees_high", "knot_nees_coefficients",
         "alignment_nees", "checkpoint_rmse_before_m", "checkpoint_rmse_after_m")


def case_checks(row: Mapping[str, Any]) -> list[tuple[str, bool]]:
    """[(what, passed)] of one row of jitter.csv (module docstring)."""
    nyquist = 0.5 / row["time_separation_s"]
    if not row["recoverable"]:
        above = row["frequency_hz"] >= nyquist
        return [(f"{row['frequency_hz']:g} Hz {'at or above' if above else 'below'} the Nyquist rate "
                 f"{nyquist:.1f} Hz of dt = {row['time_separation_s'] * 1e3:.1f} ms: refused by the design check "
                 f"({row['design']})", above)]
    out = [(f"{col.replace('_', ' ')} {row[col]:.3g} <= {limit:g}{_spread(row, col)}", row[col] <= limit)
           for col, limit in LIMITS.items()]
    for col, low, high in (("knot_nees", "nees_low", "nees_high"),
                           ("alignment_nees", "alignment_nees_low", "alignment_nees_high")):
        if row.get(col) is not None:
            out.append((f"{col.replace('_', ' ')} {row[col]:.3f} in [{row[low]:.3f}, {row[high]:.3f}]",
                        row[low] <= row[col] <= row[high]))
    return out


def _spread(row: Mapping[str, Any], col: str) -> str:
    """' (bias b, worst seed w)' of an amplitude or phase error column, '' without them."""
    if "_error_" not in col:
        return ""
    head, unit = col.split("_error_")
    bias, worst = row.get(f"{head}_bias_{unit}"), row.get(f"{head}_error_max_{unit}")
    return "" if worst is None else f" (bias of the mean {bias:.3g}, worst seed {worst:.3g})"


def jitter_markdown(rows: Sequence[Mapping[str, Any]], seconds: float) -> str:
    """The text of jitter.md (module docstring)."""
    seeds = rows[0]["seeds"] if rows else 0
    lines = ["# Jitter recovered from band and CCD parallax", "",
             f"{len(rows)} cases, {seeds} noise seeds each, {seconds:.0f} s. Simulation: the staggered PRISM-like "
             "focal plane (CCDs 1 and 3 ahead by 100 lines, dt = 37 ms) or the PAN + 4 MS camera (band-to-band "
             "features), a vendor-style platform whose smooth metadata attitude carries bias and drift errors; "
             "'before' adjusts without a jitter correction, 'after' with knots at half the stated band's "
             "Nyquist spacing 1 / (2 f_c) (oversampled 2 x) and the stated PSD (graphs/experiments/jitter_runs.py). Amplitude "
             "and phase errors: RMS over the seeds of one recovery's error (worst axis). NEES: e' P^+ e / n over "
             "seeds, P the unscaled covariance; knot_nees is of the knots less each axis' bias and drift (M e, "
             "pseudo-inverse of M P M'; those directions trade against the platform's attitude bias and rate, "
             "fixed by the priors), knot_nees_coefficients of every coefficient (e' P^-1 e; reported, not "
             "checked); alignment_nees of the band alignment (e' P^-1 e).", "", "## Checks", ""]
    for r in rows:
        checks = case_checks(r)
        verdict = "pass" if all(ok for _, ok in checks) else "FAIL"
        lines.append(f"- **{r['case']}** ({verdict}): " + "; ".join(f"{w} {'✓' if ok else '✗'}" for w, ok in checks))
    lines += ["", "## Table", "", markdown_table([{c: r.get(c) for c in TABLE} for r in rows], TABLE), "", "## Figures", ""]
    lines += [f"![{r['case']}](jitter_{r['case']}.png)" for r in rows if r.get("png")]
    return "\n".join(lines) + "\n"
