"""Interior orientation: corrected camera-frame coordinates of a measured pixel (seed 2 Eq. 34-35).

This issue's parameter set is the principal point (x0, y0) and the focal-length change df
(seed 2 Eq. 4-7). The block is a named parameter vector, so further terms of Eq. 34-35
(radial, decentring, scale, per-CCD shift/scale/rotation/bending) extend ``NAMES`` and
``InteriorModel.correct`` without changing its callers.

    x_bar = x_s + dx_i - x0,   y_bar = y_s + dy_i - y0            (Eq. 3-5)
    x_c = x_bar + dx_f,  dx_f = -x_bar * df / f                   (Eq. 6)
    y_c = y_bar + dy_f,  dy_f = -y_bar * df / f                   (Eq. 7)

The collinearity equations use the nominal f (Eq. 36-37); df acts through dx_f, dy_f. The
corrections are evaluated at the uncorrected x_bar, y_bar (the papers' first-order form).
"""

import numpy as np

from .parameters import ParameterBlock

INTERIOR = "interior"
NAMES = ("x0", "y0", "df")
UNITS = ("m", "m", "m")


def interior_block(values=(0.0, 0.0, 0.0), modes=("fixed",) * 3, sigmas=None):
    """The interior block; by default all fixed at zero (the nominal calibration)."""
    return ParameterBlock(NAMES, values, modes, sigmas, UNITS)


class InteriorModel:
    """Interior orientation of a focal-plane camera; its block has the role INTERIOR."""

    names = NAMES

    def __init__(self, camera):
        self.camera = camera
        self.focal_length = camera.focal_length

    @property
    def blocks(self):
        return {INTERIOR: self.names}

    def correct(self, state, ccd, C):
        """Corrected (x_c, y_c) (N,), (N,) and their Jacobians {INTERIOR: (N, 2, 3)}."""
        x0, y0, df = state[INTERIOR]
        f = self.camera.focal_length
        x_cam, y_cam = self.camera.layout.camera_coordinates(ccd, C)
        xb, yb = x_cam - x0, y_cam - y0
        s = 1.0 - df / f
        J = np.zeros(xb.shape + (2, 3))
        J[:, 0, 0] = -s
        J[:, 1, 1] = -s
        J[:, 0, 2] = -xb / f
        J[:, 1, 2] = -yb / f
        return xb * s, yb * s, {INTERIOR: J}

    def column_derivative(self, state, ccd, C):
        """d(x_c, y_c)/dC (N, 2) at the measured column (for ground-to-image Newton steps)."""
        s = 1.0 - state[INTERIOR][2] / self.camera.focal_length
        d = np.zeros(np.shape(C) + (2,))
        d[:, 1] = self.camera.layout.pixel_size * s
        return d
