"""Focal-plane (look-angle) correction of a product's interior orientation.

A vendor product's interior (look angles, or a focal plane) is the reference; the
correction block (role FOCAL_PLANE_CORRECTION) scales and shifts the corrected across-track
coordinate of the array:

    x_c' = x_c
    y_c' = y_c (1 + scale) + offset        scale [-], offset [same unit as y_c: m, or rad
                                           for a look-angle interior with f = 1]

For a look-angle interior (x_c, y_c) = (psi_along, psi_across) with f = 1, `scale` is the
relative change of the across-track angular pixel size (a focal-length error seen across
track) and `offset` a constant across-track look-angle shift. Jacobians: dy_c'/dscale =
y_c, dy_c'/doffset = 1; the reference interior's own Jacobians (if it has parameters) are
carried through with the factor (1 + scale) on the y row.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from .interior import Interior

FOCAL_PLANE_CORRECTION = "focal_plane_correction"
FOCAL_PLANE_CORRECTION_NAMES = ("across_scale", "across_offset")


class CorrectedInterior:
    """`reference` interior (LookAngleInterior or InteriorModel) with the correction block."""

    def __init__(self, reference: Interior) -> None:
        self.reference = reference
        self.focal_length = reference.focal_length
        self.blocks = {**getattr(reference, "blocks", {}), FOCAL_PLANE_CORRECTION: FOCAL_PLANE_CORRECTION_NAMES}

    def _scale_offset(self, state: Mapping[str, np.ndarray]) -> tuple[float, float]:
        p = np.asarray(state[FOCAL_PLANE_CORRECTION], dtype=float).reshape(-1)
        if p.size != 2:
            raise ValueError(f"{FOCAL_PLANE_CORRECTION} block has {p.size} values, expected 2 "
                             f"({', '.join(FOCAL_PLANE_CORRECTION_NAMES)})")
        return p[0], p[1]

    def correct(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        x, y, J = self.reference.correct(state, ccd, C)
        s, o = self._scale_offset(state)
        out = {}
        for role, Jr in J.items():
            Jr = np.array(Jr, copy=True)
            Jr[:, 1, :] *= 1.0 + s
            out[role] = Jr
        Jc = np.zeros((x.shape[0], 2, 2))
        Jc[:, 1, 0] = y
        Jc[:, 1, 1] = 1.0
        out[FOCAL_PLANE_CORRECTION] = Jc
        return x, y * (1.0 + s) + o, out

    def column_derivative(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                          C: npt.ArrayLike) -> np.ndarray:
        d = np.array(self.reference.column_derivative(state, ccd, C), copy=True)
        s, _ = self._scale_offset(state)
        d[:, 1] *= 1.0 + s
        return d

