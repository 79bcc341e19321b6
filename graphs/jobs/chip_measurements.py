"""``pbcal measure``: image positions of signalised targets measured on image chips, written
as the observation file a job reads.

    pbcal measure CHIPS.csv -o OBSERVATIONS.csv [--force] [--method M] [--line-gsd-ratio K] [--saturation DN]

CHIPS.csv is a chip list (scenarios.chip_files): per chip its image file, the point and
image it shows, the approximate full-image position of the target, the full-image position
of the chip's first pixel, the target's kind and size. Each chip is measured by the method
of its target (pbcal.measure: ellipse for circles, lines for crosses and L targets; --method
centroid for circles and crosses) and its position moved back to the full image.

Output: the observation file (scenarios.files): point_id, image_id, ccd, column, line,
sigma_px, where sigma_px = sqrt((s_C^2 + (K s_L)^2) / 2) is one sigma for both axes of the
job's observation, from the measured covariance (a line covering K times the ground of a
column, --line-gsd-ratio), followed by sigma_column_px, sigma_line_px, correlation, method,
sigma0 and chip (the job ignores these).

Order of work: the list and the header of every chip are read and checked first (a chip
unreadable, empty, of more than one band, smaller than its target or larger than
chip_files.MAX_CHIP_SIDE); then the chips are read and measured one at a time, so that one
chip's pixels are in memory at a time. A bad chip (any of those, a wrong sample type or NaN
pixels) stops the command with an error naming it (exit code 2) and nothing is written. A
chip whose target cannot be measured (no target, saturated, off the chip, fit did not
converge) is left out and reported on stderr by name, point and reason. The output file
is written atomically and only if it does not exist yet; with --force an existing output is
replaced, and only when it is an observation file pbcal measure wrote (its header is this
file's); when no chip could be measured nothing is written and the command fails.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from pbcal.measure import MeasureFailure, Measurement, check_method, measure_chip, min_chip_side
from pbcal.scenarios.chip_files import ChipError, ChipRow, chip_shape, read_chip, read_chip_list
from pbcal.scenarios.files import FileError, OBSERVATION_COLUMNS, csv_text
from pbcal.scenarios.outputs import check_csv_output, write_csv_output

EXTRA_COLUMNS = ("sigma_column_px", "sigma_line_px", "correlation", "method", "sigma0", "chip")
COLUMNS = OBSERVATION_COLUMNS + EXTRA_COLUMNS          # the header of the file pbcal measure writes
LINE_GSD_RATIO_RANGE = (0.1, 10.0)


def check_chips(chip_list: str, rows: Sequence[ChipRow], method: str | None) -> None:
    """Every chip of the list checked from its file's header before any is measured (ChipError,
    FileError): its method applies to its target, it can be read, and its size lies between
    what its target needs and chip_files.MAX_CHIP_SIDE."""
    for r in rows:
        try:
            check_method(r.target, method)
        except ValueError as exc:
            raise FileError(chip_list, r.line, str(exc)) from None
        h, w = chip_shape(r.path)
        need = min_chip_side(r.target, r.size_px, r.width_px)
        if min(h, w) < need:
            raise ChipError(r.path, f"is {w} x {h} pixels, smaller than its {r.target} target of {r.size_px:g} px "
                            f"(point {r.point_id}) needs: at least {need} x {need} (the target, its blur, a "
                            f"background ring and 2 px for the approximate position)")


def read_chips(rows: Iterable[ChipRow], saturation: float | None
               ) -> Iterator[tuple[ChipRow, np.ndarray, float | None]]:
    """(row, pixels, saturation level) of each chip, read one at a time as they are asked for
    (one chip's pixels in memory at a time); a chip whose pixels are bad (NaN, wrong sample
    type, damaged) raises ChipError when it is reached."""
    for r in rows:
        pixels, sat = read_chip(r.path)
        yield r, pixels, saturation if saturation is not None else sat


def measure_rows(chips: Iterable[tuple[ChipRow, np.ndarray, float | None]], method: str | None
                 ) -> tuple[list[tuple[ChipRow, Measurement]], list[tuple[ChipRow, MeasureFailure]]]:
    """(measured rows, failures): rows are (ChipRow, Measurement in full-image pixels),
    failures (ChipRow, MeasureFailure)."""
    done: list[tuple[ChipRow, Measurement]] = []
    failed: list[tuple[ChipRow, MeasureFailure]] = []
    for r, pixels, sat in chips:
        approx = (r.approx[0] - r.origin[0], r.approx[1] - r.origin[1])
        try:
            m = measure_chip(pixels, approx, r.target, r.size_px, r.width_px, method, sat)
        except MeasureFailure as exc:
            failed.append((r, exc))
            continue
        m.column += r.origin[0]
        m.line += r.origin[1]
        done.append((r, m))
    return done, failed


def observations_text(done: Iterable[tuple[ChipRow, Measurement]], line_gsd_ratio: float) -> str:
    """The observation CSV of the measured rows (module docstring)."""
    rows = [dict(zip(COLUMNS, (r.point_id, r.image_id, r.ccd, m.column, m.line, m.sigma_px(line_gsd_ratio),
                               m.sigma_column, m.sigma_line,
                               f"{m.cov[0, 1] / np.sqrt(m.cov[0, 0] * m.cov[1, 1]):.4f}",   # quoted to 4 decimals
                               m.method, f"{m.sigma0:.4f}", r.chip)))
            for r, m in done]
    return csv_text(rows, COLUMNS)


def measure_chip_list(chips: str, out: str, method: str | None = None, line_gsd_ratio: float = 1.0,
                      saturation: float | None = None, force: bool = False) -> tuple[int, int, str]:
    """Measure every chip of the chip list `chips` and write the observation CSV `out` (module
    docstring; an existing `out` is replaced only with `force` and only when pbcal measure
    wrote it: scenarios.outputs.check_csv_output); a chip that cannot be measured is reported on stderr and left
    out. Returns (chips measured, chips in the list, the path written)."""
    if not LINE_GSD_RATIO_RANGE[0] <= line_gsd_ratio <= LINE_GSD_RATIO_RANGE[1]:
        raise ValueError(f"--line-gsd-ratio must lie in [{LINE_GSD_RATIO_RANGE[0]:g}, "
                         f"{LINE_GSD_RATIO_RANGE[1]:g}], got {line_gsd_ratio}")
    if saturation is not None and not saturation > 0:
        raise ValueError(f"--saturation must be positive, got {saturation}")
    rows = read_chip_list(chips)
    inputs = [chips, *(r.path for r in rows)]
    check_csv_output(out, COLUMNS, "pbcal measure", force, inputs)
    check_chips(chips, rows, method)
    done, failed = measure_rows(read_chips(rows, saturation), method)
    for r, exc in failed:
        print(f"pbcal measure: left out {r.chip} (point {r.point_id}, image {r.image_id}): {exc}", file=sys.stderr)
    if not done:
        raise ValueError(f"{chips}: none of the {len(rows)} chip(s) could be measured; nothing written")
    path = write_csv_output(out, observations_text(done, line_gsd_ratio), COLUMNS, "pbcal measure", force, inputs)
    return len(done), len(rows), path
