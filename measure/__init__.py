"""Target measurement on image chips (the calibration paper, Rodrigues, "Aspectos teóricos da
calibração geométrica em órbita de sensores remotos imageadores lineares do tipo pushbroom",
section 6 and its Figure 12): the image position of a signalised target and the covariance
of that position, propagated from the fit.

Methods (one module each), all on a chip in pbcal's pixel convention (column, line; integer
values at pixel centres; (0, 0) the centre of the chip's first pixel):

- `centroid`: intensity-weighted centroid of the background-subtracted chip (any point-symmetric
  target: circles, crosses);
- `ellipse`: a conic fitted to sub-pixel edge points of a circular target (a ground circle is an
  ellipse in a pushbroom image whose line and column sampling differ);
- `lines`: intersection of the centrelines of the two bars of a cross or L target, each
  centreline fitted to sub-pixel bar centres.

`measure_chip(chip, approx, target, size_px, width_px, method)` dispatches; every method
returns a `Measurement` or raises `MeasureFailure` (no target, saturated, off the chip, fit
did not converge). Only numpy and scipy are used here; chip files are read by
scenarios.chip_files.

`matching` (imported on its own, it loads OpenCV): tie points between two images, SIFT
features matched inside predicted windows and refined by least-squares matching with their
covariance, outlier rejection and multi-image tracks; its failures are `MeasureFailure`
with the reasons no texture and too few matches.
"""

from .common import Measurement, MeasureFailure
from .target import DEFAULT_METHOD, METHODS, TARGETS, check_method, measure_chip, min_chip_side

__all__ = ["Measurement", "MeasureFailure", "measure_chip", "check_method", "min_chip_side", "METHODS",
           "DEFAULT_METHOD", "TARGETS"]
