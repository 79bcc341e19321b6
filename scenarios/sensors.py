"""Sensor definitions: ALOS PRISM nadir and backward cameras (the PRISM paper (Rodrigues,
Mitishita & Ferreira, "Orientação de imagens PRISM-ALOS utilizando diferentes modelos de
plataforma") Table 1, section 2).

PRISM (JAXA 2010): f = 1939 mm, pixel 7.1 um, line time 0.37 ms, 14496 image columns in
triplet mode; a nominal scene has 16000 lines. The nadir radiometer has 6 CCDs of 4992
detectors butted with 32-detector overlaps; in triplet mode 4 of them are read. pbcal's
column mapping (factors.focal_plane.CCDLayout.mosaic): the 4 central CCDs form a mosaic
of 4 * 4992 - 3 * 32 = 19872 columns (overlaps split at their middle); the image is its
central 14496 columns, so image column C lies on CCD 0..3 as
    CCD 0: C in [0, 2288)      detector c = C + 2688
    CCD 1: C in [2288, 7248)   detector c = C - 2288 + 16
    CCD 2: C in [7248, 12208)  detector c = C - 7248 + 16
    CCD 3: C in [12208, 14496) detector c = C - 12208 + 16
with the CCD centres on one line through the principal point (dx_i = 0,
dy_i = -7440, -2480, 2480, 7440 pixels). The backward camera uses the same focal-plane
layout (a stated simplification), and is tilted by 23.8 deg about the camera y axis so
that it looks behind nadir.

View tilt sign: pbcal's rotations are active (factors.rotation); a backward-looking camera
has phi = +23.8 deg in R = R_Z(kappa) R_Y(phi) R_X(omega) of a local frame. The PRISM paper quotes
-23.8 deg for the same physical tilt in its own angle sense.
"""

import numpy as np

from pbcal.factors.focal_plane import Camera, CCDLayout

PRISM_FOCAL_LENGTH = 1.939
PRISM_PIXEL = 7.1e-6
PRISM_LINE_PERIOD = 0.37e-3
PRISM_COLUMNS = 14496
PRISM_LINES = 16000
PRISM_TILT_DEG = 23.8

VIEWS = ("nadir", "backward")


def prism_camera(view="nadir"):
    """The PRISM camera of a view ('nadir' or 'backward')."""
    if view not in VIEWS:
        raise ValueError(f"unknown PRISM view {view!r}; known views: {', '.join(VIEWS)}")
    layout = CCDLayout.mosaic(n_ccd=4, n_detectors=4992, overlap=32, pixel_size=PRISM_PIXEL,
                              n_image_columns=PRISM_COLUMNS)
    return Camera(f"PRISM-{view}", PRISM_FOCAL_LENGTH, layout, PRISM_LINE_PERIOD, PRISM_LINES,
                  np.radians(PRISM_TILT_DEG) if view == "backward" else 0.0)

