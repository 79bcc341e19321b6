"""Image chips of the simulated calibration field (scenarios.calibration_field): one chip per
observation of every pass, showing a signalised target rendered at the point's true image
position (scenarios.chips), and the chip list that `pbcal measure` reads.

The targets cycle through the kinds by point (circle, cross, L, ...) with sizes CHIP_SIZES
at signal-to-noise ratio `snr`, with the simulated imaging of scenarios.chips (PSF_PX,
LINE_GSD_RATIO). The approximate position in the list is the true one off by up to 1.5 px in each
axis, as a prediction from the metadata would be; the chip is cut around it.
"""

import os

import numpy as np

from pbcal.factors.sensor_model import ImageModel

from .atomic import atomic_write_text
from .chip_files import CHIP_COLUMNS, write_chip
from .files import csv_text
from .chips import LINE_GSD_RATIO, PSF_PX, ChipTarget, render_chip

KINDS = ("circle", "cross", "L")
CHIP_SIZES = {"circle": (14.0, 0.0), "cross": (28.0, 3.5), "L": (28.0, 3.5)}     # size_px, width_px
APPROX_PX = 1.5


def write_field_chips(folder, fld, seed, min_side, snr=50.0):
    """Write folder/chips/*.tif and folder/chips.csv for every observation of `fld`;
    `min_side(kind, size, width)` gives the chip side (pbcal.measure.min_chip_side). Returns
    the number of chips."""
    rng = np.random.default_rng([seed, 77])
    os.makedirs(os.path.join(folder, "chips"), exist_ok=True)
    rows = []
    for p in fld.passes:
        model = ImageModel(fld.camera, p.platform)
        idx = p.observations["point"]
        ccd, C, L = model.ground_to_image(p.truth, fld.X_true[idx])
        for i, c, l, k in zip(idx, C, L, ccd):
            kind = KINDS[i % len(KINDS)]
            size, width = CHIP_SIZES[kind]
            side = min_side(kind, size, width)
            approx = np.array([c, l]) + rng.uniform(-APPROX_PX, APPROX_PX, 2)
            origin = np.floor(approx).astype(int) - side // 2
            t = ChipTarget(kind, float(c - origin[0]), float(l - origin[1]), size, width,
                           float(rng.uniform(-10, 10)) if kind != "circle" else 0.0, LINE_GSD_RATIO)
            name = f"chips/{fld.point_ids[i]}_{p.name}.tif"
            write_chip(os.path.join(folder, name), render_chip(t, (side, side), snr, PSF_PX, rng=rng))
            rows.append(dict(zip(CHIP_COLUMNS, (name, fld.point_ids[i], p.name, int(k), approx[0], approx[1],
                                                int(origin[0]), int(origin[1]), kind, size, width or None))))
    atomic_write_text(os.path.join(folder, "chips.csv"), csv_text(rows, CHIP_COLUMNS))
    return len(rows)
