"""Mounting of the camera on the platform (the calibration paper (Rodrigues, "Aspectos teóricos
da calibração geométrica em órbita de sensores remotos imageadores lineares do tipo pushbroom")
Eq. 23 and the lever arm of Eq. 28).

Block (role MOUNTING): boresight angles bX, bY, bZ and lever arm dX, dY, dZ (platform
frame, from the platform origin to the camera's perspective centre).
R_C^P = R_Z(bZ) R_Y(bY) R_X(bX) maps camera-frame vectors to the platform frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from .parameters import FIXED, ParameterBlock
from .rotation import rotation_zyx_with_derivatives

MOUNTING = "mounting"
NAMES = ("bX", "bY", "bZ", "dX", "dY", "dZ")
UNITS = ("rad", "rad", "rad", "m", "m", "m")


def mounting_block(values: npt.ArrayLike = (0.0,) * 6, modes: Sequence[str] = (FIXED,) * 6,
                   sigmas: npt.ArrayLike | None = None) -> ParameterBlock:
    """The mounting block (boresight, lever arm), by default fixed at zero."""
    return ParameterBlock(NAMES, values, modes, sigmas, UNITS)


def boresight(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R_C^P (3, 3) and dR_C^P / d(bX, bY, bZ) (3, 3, 3) of a mounting vector p."""
    R, dR = rotation_zyx_with_derivatives(p[0], p[1], p[2])
    return R, dR
