"""``pbcal experiments targets -o DIR``: the measurement methods (pbcal.measure) on simulated
chips (scenarios.chips) of known truth, per method x SNR (10, 20, 50, 100) x target size:
bias and RMS of the measured position against the truth and the mean reported sigma.

The centroid is run on circles only (on a cross it is unbiased too but several times noisier
than the line fit; on an L it is not the target point). Sizes: circles 10, 14, 20 px
(diameter), crosses and L targets 20, 28, 36 px with bars max(2, size / 8) px wide.

Imaging (stated in targets.md): PSF sigmas 0.5 px across track and 0.65 px along track
(optics plus the motion during one line's integration), lines sampling 1.1 times the ground
of a column (a circle is an ellipse in the chip), 16-bit chips, contrast 2000 DN over a
500 DN background with a gradient, noise sigma contrast / SNR; the target at a random
sub-pixel position, crosses and L targets turned by up to 10 deg, the approximate position
given to the method off by up to 1.5 px in each axis.

Per row of targets.csv (errors e = measured - true, in chip pixels; Sigma the reported
covariance; n measured chips):

    bias_px = |mean e|,   rms_px = sqrt(mean |e|^2 / 2),   mean_sigma_px = sqrt(mean trace(Sigma) / 2)
    ratio = rms_px / mean_sigma_px,   nees = mean e' Sigma^-1 e / 2   (1 for honest sigmas)
    bias_se_px = sqrt((var e_C + var e_L) / n)   (the standard error of bias_px: its noise)

with the same per axis (column, line). The requirement: bias <= 0.05 px at SNR >= 20
and ratio in [0.8, 1.25] (column `meets`). Chips that fail to measure are counted (`failed`).
"""

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from pbcal.measure import MeasureFailure, measure_chip, min_chip_side
from pbcal.scenarios.chips import LINE_GSD_RATIO, PSF_PX, random_target, render_chip

from ..output.summaries import markdown_table

SNRS = (10, 20, 50, 100)
CASES = (("centroid", "circle", (10, 14, 20)), ("ellipse", "circle", (10, 14, 20)),
         ("lines", "cross", (20, 28, 36)), ("lines", "L", (20, 28, 36)))
APPROX_PX = 1.5
MAX_TILT_DEG = 10.0
BIAS_MAX_PX, RATIO_RANGE, BIAS_SNR = 0.05, (0.8, 1.25), 20
COLUMNS = ("method", "target", "snr", "size_px", "width_px", "n", "failed", "bias_px", "rms_px", "mean_sigma_px",
           "ratio", "nees", "bias_se_px", "bias_column_px", "bias_line_px", "rms_column_px", "rms_line_px",
           "mean_sigma_column_px", "mean_sigma_line_px", "meets")


def bar_width(size_px: float) -> float:
    return max(2.0, size_px / 8)


def run_case(method: str, target: str, size_px: float, snr: float, n: int,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """(errors (k, 2), covariances (k, 2, 2), failures) over n simulated chips."""
    width = bar_width(size_px) if target != "circle" else 0.0
    side = min_chip_side(target, size_px, width)
    E, S, failed = [], [], 0
    for _ in range(n):
        t = random_target(target, size_px, (side, side), rng, width, LINE_GSD_RATIO, MAX_TILT_DEG)
        chip = render_chip(t, (side, side), snr, PSF_PX, gradient=(3.0, -2.0), rng=rng)
        approx = (t.column + rng.uniform(-APPROX_PX, APPROX_PX), t.line + rng.uniform(-APPROX_PX, APPROX_PX))
        try:
            m = measure_chip(chip, approx, target, size_px, width, method, saturation=65535.0)
        except MeasureFailure:
            failed += 1
            continue
        E.append((m.column - t.column, m.line - t.line))
        S.append(m.cov)
    return np.array(E).reshape(-1, 2), np.array(S).reshape(-1, 2, 2), failed


def summary_row(method: str, target: str, size_px: float, snr: float, E: np.ndarray, S: np.ndarray,
                failed: int) -> dict[str, Any]:
    """One row of targets.csv (module docstring)."""
    row: dict[str, Any] = {"method": method, "target": target, "snr": snr, "size_px": float(size_px),
           "width_px": bar_width(size_px) if target != "circle" else 0.0, "n": len(E), "failed": failed}
    if not len(E):
        return {**row, **{c: float("nan") for c in COLUMNS[7:-1]}, "meets": "no"}
    bias, rms = E.mean(axis=0), np.sqrt(np.mean(E ** 2, axis=0))
    sig = np.sqrt(np.mean(S[:, [0, 1], [0, 1]], axis=0))
    nees = float(np.mean(np.einsum("ki,kij,kj->k", E, np.linalg.inv(S), E))) / 2
    row.update(bias_px=float(np.hypot(*bias)), bias_se_px=float(np.sqrt(np.sum(E.var(axis=0)) / len(E))),
               rms_px=float(np.sqrt(np.mean(rms ** 2))),
               mean_sigma_px=float(np.sqrt(np.mean(sig ** 2))), nees=nees,
               bias_column_px=float(bias[0]), bias_line_px=float(bias[1]), rms_column_px=float(rms[0]),
               rms_line_px=float(rms[1]), mean_sigma_column_px=float(sig[0]), mean_sigma_line_px=float(sig[1]))
    row["ratio"] = row["rms_px"] / row["mean_sigma_px"]
    ok = RATIO_RANGE[0] <= row["ratio"] <= RATIO_RANGE[1] and (snr < BIAS_SNR or row["bias_px"] <= BIAS_MAX_PX)
    row["meets"] = "yes" if ok else "no"
    return row


def n_rows() -> int:
    """The rows target_experiments writes: methods x target sizes x SNRs."""
    return sum(len(sizes) for _, _, sizes in CASES) * len(SNRS)


def target_experiments(n: int = 200, seed: int = 0,
                       progress: Callable[[dict[str, Any]], object] | None = None) -> list[dict[str, Any]]:
    """n_rows() rows (summary_row), `progress(row)` after each."""
    rows = []
    for method, target, sizes in CASES:
        for size in sizes:
            for snr in SNRS:
                rng = np.random.default_rng([seed, SNRS.index(snr), int(size), CASES.index((method, target, sizes))])
                rows.append(summary_row(method, target, size, snr, *run_case(method, target, size, snr, n, rng)))
                if progress:
                    progress(rows[-1])
    return rows


def targets_markdown(rows: Sequence[Mapping[str, Any]], n: int, seed: int) -> str:
    meets = sum(r["meets"] == "yes" for r in rows)
    return "\n".join([
        "# Target measurement on simulated chips\n",
        f"{n} chips per row (seed {seed}); PSF sigma {PSF_PX[0]} px (columns), {PSF_PX[1]} px (lines); a line "
        f"covers {LINE_GSD_RATIO} times the ground of a column; 16-bit chips, contrast 2000 DN, noise "
        f"contrast / SNR; approximate positions off by up to {APPROX_PX} px; crosses and L targets turned by up to "
        f"{MAX_TILT_DEG:g} deg; bar width max(2, size / 8) px.\n",
        f"Requirement: bias <= {BIAS_MAX_PX} px at SNR >= {BIAS_SNR}, RMS / reported sigma in "
        f"[{RATIO_RANGE[0]}, {RATIO_RANGE[1]}]: met by {meets} of {len(rows)} rows.\n",
        markdown_table(rows, ("method", "target", "snr", "size_px", "n", "failed", "bias_px", "bias_se_px", "rms_px",
                              "mean_sigma_px", "ratio", "nees", "meets"),
                       {"bias_px": ".4f", "bias_se_px": ".4f", "rms_px": ".4f", "mean_sigma_px": ".4f", "ratio": ".3f", "nees": ".3f",
                        "size_px": "g"})])
