"""Interior orientation: corrected camera-frame coordinates of a measured pixel
(the calibration paper (Rodrigues, "Aspectos teóricos da calibração geométrica em órbita de
sensores remotos imageadores lineares do tipo pushbroom") Eq. 4-19, 34-35), with a global block
and one block per CCD.

Global block (role INTERIOR): x0, y0 principal point; df focal-length change; K1, K2, K3
radial; P1, P2 decentring; sx, sy optical scale. Per-CCD block (role CCD, one per CCD):
a0, b0 shift; py pixel-size change (m); theta rotation; delta bending angle; dx, dy the
CCD centre offset from the principal point (nominal values from the layout). With
x_s, y_s the CCD-frame coordinates of the pixel (focal_plane, Eq. 1-2) and
    x_bar = x_s + dx_i + a0_i - x0,  y_bar = y_s + dy_i + b0_i - y0,  r^2 = x_bar^2 + y_bar^2:
    x_c = x_bar + dx_f + dx_r + dx_d + dx_s + dx_theta + dx_delta        (Eq. 34)
    y_c = y_bar + dy_f + dy_r + dy_d + dy_s + dy_theta + dy_ps           (Eq. 35)
    dx_f = -x_bar df / f,  dy_f = -y_bar df / f                        (Eq. 6, 7)
    dx_r = x_bar (K1 r^2 + K2 r^4 + K3 r^6),  dy_r likewise            (Eq. 10-12)
    dx_d = P1 (r^2 + 2 x_bar^2) + 2 P2 x_bar y_bar,
    dy_d = 2 P1 x_bar y_bar + P2 (r^2 + 2 y_bar^2)                     (Brown's decentring)
    dx_s = sx x_bar,  dy_s = sy y_bar                                  (Eq. 8, 9)
    dx_theta = y_s sin(theta),  dy_theta = -y_s (1 - cos(theta))        (Eq. 14, 15; sign below)
    dx_delta = -r_b (cos(y_s / r_b) - cos(delta / 2)),
               r_b = n_c PS / (2 sin(delta / 2))                       (Eq. 17-19)
    dy_ps = -y_s py / PS                                               (Eq. 13)
The corrections are evaluated at the uncorrected coordinates (the papers' first-order
form); the collinearity uses the nominal f, so a "weighted f" is df with a prior.
Eq. 15 prints dy_theta = +y_s (1 - cos theta), the distance from the nominal position to
the rotated detector's projection onto the y_s axis; as a correction of the coordinate
(Eq. 35 adds it to the nominal y) that projection lies nearer the CCD centre, y_s cos theta,
so the correction is -y_s (1 - cos theta): a CCD rotated by theta puts detector y_s at
(y_s sin theta, y_s cos theta). Second order (~1e-8 m for theta = 1e-3 rad at a PRISM CCD end).
Eq. 34 does not list the decentring terms; they are added (Brown's P1, P2) so that a
calibration can test them.
Bending: with s = sin(delta/2) and l = n_c PS, Eq. 18 is evaluated as its expansion
dx_delta = s (y_s^2 / l - l / 4) - s^3 (y_s^4 / (3 l^3) + l / 16), exact to O(s^5 l)
(below 1e-15 m for |delta| < 0.01 rad, i.e. bending up to 6 pixels) and free of the
0/0 of the printed form at delta = 0: zero at the CCD ends, -l s / 4 (about -l delta / 8)
at its centre.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from .domain import ModelDomainError
from .parameters import ModeSpec, ParameterBlock, ValueSpec, named_block

if TYPE_CHECKING:
    from .focal_plane import Camera, CCDLayout

INTERIOR, CCD = "interior", "ccd"
NAMES = ("x0", "y0", "df", "K1", "K2", "K3", "P1", "P2", "sx", "sy")
UNITS = ("m", "m", "m", "m-2", "m-4", "m-6", "m-1", "m-1", "-", "-")
CCD_NAMES = ("a0", "b0", "py", "theta", "delta", "dx", "dy")
CCD_UNITS = ("m", "m", "m", "rad", "rad", "m", "m")
MAX_DELTA = 0.01


class Interior(Protocol):
    """The interior-orientation protocol of factors.sensor_model.ImageModel: InteriorModel,
    factors.band_alignment.BandInterior, factors.look_angles.LookAngleInterior and
    factors.interior_correction.CorrectedInterior follow it. ``blocks`` ({role: parameter
    names}) is read with getattr where an interior may have it."""

    @property
    def focal_length(self) -> float: ...

    def correct(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Corrected camera-frame (x_c, y_c) (N,), (N,) and their Jacobians per block role."""
        ...

    def column_derivative(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                          C: npt.ArrayLike) -> np.ndarray:
        """d(x_c, y_c)/dC (N, 2) at the measured columns."""
        ...


def interior_block(values: ValueSpec | None = None, modes: ModeSpec | None = None,
                   sigmas: ValueSpec | None = None) -> ParameterBlock:
    """The global interior block; by default all fixed at zero (the nominal calibration).
    `values`, `modes`, `sigmas` may be dicts by name or full sequences; a name the block does
    not have raises parameters.UnknownParameterError (a ValueError)."""
    return named_block("interior", NAMES, UNITS, np.zeros(len(NAMES)), values, modes, sigmas)


def ccd_blocks(layout: CCDLayout, values: ValueSpec | None = None, modes: ModeSpec | None = None,
               sigmas: ValueSpec | None = None) -> list[ParameterBlock]:
    """One block per CCD, all fixed by default, dx_i and dy_i at the layout's values.
    `values`, `modes`, `sigmas`: dicts by name applying to every CCD (or None); an unknown
    name raises parameters.UnknownParameterError (a ValueError)."""
    out = []
    for i in range(layout.n_ccd):
        base = np.zeros(len(CCD_NAMES))
        base[5], base[6] = layout.dx[i], layout.dy[i]
        out.append(named_block("CCD", CCD_NAMES, CCD_UNITS, base, values, modes, sigmas))
    return out




def _bending(delta: np.ndarray, y: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.sin(delta / 2.0)
    c = np.cos(delta / 2.0)
    a = y * y / length - length / 4.0
    b = y**4 / (3.0 * length**3) + length / 16.0
    g = s * a - s**3 * b
    dg_ddelta = 0.5 * c * (a - 3.0 * s * s * b)
    dg_dy = s * 2.0 * y / length - s**3 * 4.0 * y**3 / (3.0 * length**3)
    return g, dg_ddelta, dg_dy


class InteriorModel:
    """Interior orientation of a linear-array focal plane (roles INTERIOR and CCD)."""

    names = NAMES
    blocks = {INTERIOR: NAMES, CCD: CCD_NAMES}

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        self.focal_length = camera.focal_length

    def _terms(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike) -> dict[str, Any]:
        layout = self.camera.layout
        x0, y0, df, K1, K2, K3, P1, P2, sx, sy = state[INTERIOR]
        q = np.asarray(state[CCD])[np.asarray(ccd, dtype=int)]           # (N, 7)
        a0, b0, py, th, de, dxi, dyi = q.T
        if np.any(np.abs(de) > MAX_DELTA):
            raise ModelDomainError(f"CCD bending angle above {MAX_DELTA} rad: outside the model's range")
        x_s, y_s = layout.ccd_coordinates(ccd, C)
        xb = x_s + dxi + a0 - x0
        yb = y_s + dyi + b0 - y0
        r2 = xb * xb + yb * yb
        F = K1 * r2 + K2 * r2**2 + K3 * r2**3
        dF = K1 + 2 * K2 * r2 + 3 * K3 * r2**2
        length = layout.n_detectors * layout.pixel_size
        g, dg_dde, dg_dy = _bending(de, y_s, length)
        f, PS = self.focal_length, layout.pixel_size
        x_c = xb * (1 - df / f + F + sx) + P1 * (r2 + 2 * xb * xb) + 2 * P2 * xb * yb + y_s * np.sin(th) + g
        y_c = yb * (1 - df / f + F + sy) + 2 * P1 * xb * yb + P2 * (r2 + 2 * yb * yb) - y_s * (1 - np.cos(th)) - y_s * py / PS
        # partial derivatives w.r.t. x_bar, y_bar
        base = 1 - df / f + F
        dxx = base + sx + 2 * xb * xb * dF + 6 * P1 * xb + 2 * P2 * yb
        dxy = 2 * xb * yb * dF + 2 * P1 * yb + 2 * P2 * xb
        dyx = 2 * xb * yb * dF + 2 * P1 * yb + 2 * P2 * xb
        dyy = base + sy + 2 * yb * yb * dF + 2 * P1 * xb + 6 * P2 * yb
        return dict(x_c=x_c, y_c=y_c, xb=xb, yb=yb, r2=r2, y_s=y_s, th=th, py=py, PS=PS, f=f,
                    dxx=dxx, dxy=dxy, dyx=dyx, dyy=dyy, dg_dde=dg_dde, dg_dy=dg_dy)

    def correct(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Corrected (x_c, y_c) (N,), (N,) and their Jacobians {INTERIOR: (N, 2, 10),
        CCD: (N, 2, 7) w.r.t. each observation's own CCD block}. ModelDomainError when a
        CCD bending angle |delta| exceeds MAX_DELTA (the bending series' range)."""
        t = self._terms(state, ccd, C)
        xb, yb, r2, y_s, f = t["xb"], t["yb"], t["r2"], t["y_s"], t["f"]
        n = xb.shape[0]
        Jg = np.zeros((n, 2, len(NAMES)))
        Jg[:, 0, 0], Jg[:, 1, 0] = -t["dxx"], -t["dyx"]                  # x0
        Jg[:, 0, 1], Jg[:, 1, 1] = -t["dxy"], -t["dyy"]                  # y0
        Jg[:, 0, 2], Jg[:, 1, 2] = -xb / f, -yb / f                      # df
        for k, p in ((3, 1), (4, 2), (5, 3)):                            # K1..K3
            Jg[:, 0, k], Jg[:, 1, k] = xb * r2**p, yb * r2**p
        Jg[:, 0, 6], Jg[:, 1, 6] = r2 + 2 * xb * xb, 2 * xb * yb          # P1
        Jg[:, 0, 7], Jg[:, 1, 7] = 2 * xb * yb, r2 + 2 * yb * yb          # P2
        Jg[:, 0, 8] = xb                                                 # sx
        Jg[:, 1, 9] = yb                                                 # sy
        Jc = np.zeros((n, 2, len(CCD_NAMES)))
        Jc[:, 0, 0], Jc[:, 1, 0] = t["dxx"], t["dyx"]                    # a0
        Jc[:, 0, 1], Jc[:, 1, 1] = t["dxy"], t["dyy"]                    # b0
        Jc[:, 1, 2] = -y_s / t["PS"]                                     # py
        Jc[:, 0, 3], Jc[:, 1, 3] = y_s * np.cos(t["th"]), -y_s * np.sin(t["th"])  # theta
        Jc[:, 0, 4] = t["dg_dde"]                                        # delta
        Jc[:, :, 5] = Jc[:, :, 0]                                        # dx (as a0)
        Jc[:, :, 6] = Jc[:, :, 1]                                        # dy (as b0)
        return t["x_c"], t["y_c"], {INTERIOR: Jg, CCD: Jc}

    def column_derivative(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike,
                          C: npt.ArrayLike) -> np.ndarray:
        """d(x_c, y_c)/dC (N, 2) at the measured column (for ground-to-image Newton steps)."""
        t = self._terms(state, ccd, C)
        PS = t["PS"]
        dx = t["dxy"] + np.sin(t["th"]) + t["dg_dy"]
        dy = t["dyy"] - (1 - np.cos(t["th"])) - t["py"] / PS
        return np.stack([dx, dy], -1) * PS


def interior_state(layout: CCDLayout, interior: ParameterBlock | None = None,
                   ccds: Sequence[ParameterBlock] | None = None) -> dict[str, np.ndarray]:
    """Full interior state {INTERIOR: (10,), CCD: (n_ccd, 7)} from blocks (default nominal)."""
    interior = interior if interior is not None else interior_block()
    ccds = ccds if ccds is not None else ccd_blocks(layout)
    return {INTERIOR: interior.values, CCD: np.stack([b.values for b in ccds])}
