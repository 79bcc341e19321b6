"""Band alignment (ABE, the calibration paper (Rodrigues, "Aspectos teóricos da calibração
geométrica em órbita de sensores remotos imageadores lineares do tipo pushbroom") section 2:
the refinement of the spectral band alignment, the third kind of on-orbit calibration).

A multi-band camera (factors.focal_plane.Camera with `bands`) has one CCD set per band in
the common focal plane. The reference band (index 0) is measured with the camera's own
interior orientation (global block and per-CCD blocks, factors.interior). A further band b
is measured with the same global interior block (the same optics: df, distortion), its own
CCDs at their nominal layout positions (dx_i, dy_i of the band's layout, no per-CCD
parameters), and its band-alignment block (role BAND, one per band) relative to the
reference band: with (x_c, y_c) the band's interior-corrected coordinates (interior Eq. 34,
35) and (x_b, y_b) the nominal centre of the band (mean of its CCD centres),

    u = x_c - x_b,  v = y_c - y_b
    x' = x_b + (1 + s) (u cos(theta) - v sin(theta)) + shift_x
    y' = y_b + (1 + s) (u sin(theta) + v cos(theta)) + shift_y

shift_x (along track), shift_y (across track) [m], rotation theta [rad] about the band
centre, scale s [-]. Jacobians: d(x', y')/d(shift_x, shift_y) = I; d/dtheta = (1 + s)
(-u sin - v cos, u cos - v sin); d/ds = (u cos - v sin, u sin + v cos); the interior's own
Jacobians are carried through with (1 + s) R(theta).

The reference band's block exists too (every band has one, so the blocks are indexed like
the bands) but it must stay fixed at zero: it is the datum of the band alignment
(graphs.builders.calibration_design). shift_x is indistinguishable from an error of the band's line
delay (a time shift of its lines moves it along track by the ground speed), so the line
delay is taken as known and shift_x absorbs its error.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .interior import CCD, InteriorModel, ccd_blocks
from .parameters import ModeSpec, ParameterBlock, ValueSpec, named_block

if TYPE_CHECKING:
    from .focal_plane import Camera

BAND = "band"
BAND_NAMES = ("shift_x", "shift_y", "rotation", "scale")
BAND_UNITS = ("m", "m", "rad", "-")


def band_block(values: ValueSpec | None = None, modes: ModeSpec | None = None,
               sigmas: ValueSpec | None = None) -> ParameterBlock:
    """A band-alignment block, by default fixed at zero (nominal alignment). `values`,
    `modes`, `sigmas`: dicts by name or full sequences; an unknown name raises
    parameters.UnknownParameterError."""
    return named_block("band-alignment", BAND_NAMES, BAND_UNITS, [0.0] * 4, values, modes, sigmas)


def band_state(state: Mapping[str, npt.ArrayLike], b: int) -> np.ndarray:
    """The alignment vector (4,) of band b from a model state's BAND entry (n_bands, 4)."""
    if BAND not in state:
        raise ValueError("the state of a multi-band camera needs its band-alignment blocks (role 'band')")
    return np.asarray(state[BAND], dtype=float)[b]


class BandInterior:
    """Interior orientation of band b >= 1 of `camera` (module docstring): the camera's
    interior model on the band's CCDs at their nominal positions, then its alignment."""

    def __init__(self, camera: Camera, b: int) -> None:
        self.b = b
        self.band_camera = camera.band_camera(b)
        self.reference = InteriorModel(self.band_camera)
        self.focal_length = camera.focal_length
        layout = self.band_camera.layout
        self.nominal_ccd = np.stack([blk.values for blk in ccd_blocks(layout)])
        self.centre = np.array([np.mean(layout.dx), np.mean(layout.dy)])

    def _rotation(self, state: Mapping[str, np.ndarray]) -> tuple[float, float, float, float, np.ndarray]:
        ax, ay, th, s = band_state(state, self.b)
        c, n = np.cos(th), np.sin(th)
        return ax, ay, th, s, np.array([[c, -n], [n, c]])

    def correct(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Aligned (x', y') (N,), (N,) and Jacobians {INTERIOR: (N, 2, 10), BAND: (N, 2, 4)}."""
        x, y, J = self.reference.correct({**state, CCD: self.nominal_ccd}, ccd, C)
        ax, ay, th, s, R = self._rotation(state)
        u, v = x - self.centre[0], y - self.centre[1]
        ru = np.stack([R[0, 0] * u + R[0, 1] * v, R[1, 0] * u + R[1, 1] * v], -1)       # R (u, v)
        out = {role: (1.0 + s) * np.einsum("ij,njk->nik", R, Jr) for role, Jr in J.items() if role != CCD}
        Jb = np.zeros((u.shape[0], 2, 4))
        Jb[:, 0, 0] = 1.0
        Jb[:, 1, 1] = 1.0
        Jb[:, 0, 2], Jb[:, 1, 2] = -(1.0 + s) * ru[:, 1], (1.0 + s) * ru[:, 0]
        Jb[:, :, 3] = ru
        out[BAND] = Jb
        xa = self.centre[0] + (1.0 + s) * ru[:, 0] + ax
        ya = self.centre[1] + (1.0 + s) * ru[:, 1] + ay
        return xa, ya, out

    def column_derivative(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                          C: npt.ArrayLike) -> np.ndarray:
        d = self.reference.column_derivative({**state, CCD: self.nominal_ccd}, ccd, C)
        _, _, _, s, R = self._rotation(state)
        return (1.0 + s) * d @ R.T


def time_of(camera: Camera, band: npt.ArrayLike | None, L: npt.ArrayLike) -> np.ndarray:
    """tau (N,) [s after the image's time origin] at which band `band` (indices) exposed
    line L: line_delay_b + L dt_b (factors.focal_plane.Band)."""
    band = camera.check_band(band, np.shape(L)[0])
    delay = np.array([camera.band_camera(b).line_delay for b in range(len(camera.bands) + 1)])
    period = np.array([camera.band_camera(b).line_period for b in range(len(camera.bands) + 1)])
    return delay[band] + np.asarray(L, dtype=float) * period[band]


def time_separation(camera: Camera, band_a: npt.ArrayLike | None, L_a: npt.ArrayLike,
                    band_b: npt.ArrayLike | None, L_b: npt.ArrayLike) -> np.ndarray:
    """Along-track time separation tau_b - tau_a (N,) [s] of pairs of observations of the
    same features in two bands (the band parallax's time base)."""
    return time_of(camera, band_b, L_b) - time_of(camera, band_a, L_a)
