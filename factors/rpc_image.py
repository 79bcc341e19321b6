"""The image model of an RPC product with a bias-compensation block in image space.

Grodecki & Dial, "Block adjustment of high-resolution satellite images described by rational
polynomials", PE&RS 69(1), 2003, Eq. 4-6: the vendor RPC p(X) is the reference and an
adjustment in image space absorbs its bias,

    L = Delta L + p_L(X),   Delta L = a0 + a1 L + a2 C
    C = Delta C + p_C(X),   Delta C = b0 + b1 L + b2 C

with (C, L) the measured column and line (pbcal pixel convention: 0-based pixel centres; the
RPC's own convention is converted by its ``pixel_origin``, scenarios.rpc) and X the ground
point. As in the paper, Delta is evaluated at the measured coordinates, so the bias enters
linearly. The block ``rpc_bias`` holds (a0, a1, a2, b0, b1, b2): a0, b0 in pixels, the
others in pixels per pixel. ``BIAS_MODELS`` are the paper's three choices: offsets only
(a0, b0), offset + drift along the line (a0, a1, b0, b1: a drift in time), and the full
affine; the parameters a model leaves out are fixed at zero.

Residual (2,) = [p_L(X) + Delta L - L, p_C(X) + Delta C - C] * pixel_size: the order (line,
column) is the (x along track, y across track) of the rigorous model (sensor_model), and the
unit pixel size of ``rpc_camera`` makes the residual pixels, so the batches
(collinearity_factor.ImageObservations), the bulk linearisation, the structured Schur solve
and the covariance take RPC images and rigorous images alike.

Jacobians: d r / d(a, b) = pixel_size [[1, L, C, 0, 0, 0], [0, 0, 0, 1, L, C]];
d r / d X = pixel_size dp/d(lon, lat, h) d(lon, lat, h)/d ECEF d ECEF/d X, with
d(lon, lat, h)/d ECEF the inverse of the geodetic Jacobian of GRS80 (meridian radius M,
prime-vertical radius N: rows e^T / ((N + h) cos lat), n^T / (M + h), u^T; lon, lat in
degrees) and d ECEF / d X the object frame's rotation.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .constants import A_E, F_GRS80
from .domain import ModelDomainError
from .exterior import Exterior, Need
from .focal_plane import Camera, CCDLayout
from .frames import EcefFrame, TopocentricFrame, ecef_to_geodetic, enu_axes, geodetic_to_ecef
from .parameters import FIXED, FREE, ParameterBlock
from .sensor_model import POINT, ImageModel

RPC_BIAS = "rpc_bias"
BIAS_NAMES = ("a0", "a1", "a2", "b0", "b1", "b2")
BIAS_UNITS = ("px", "px/px", "px/px", "px", "px/px", "px/px")
# model -> the parameters it estimates (the others are fixed at zero)
BIAS_MODELS = {"offset": ("a0", "b0"), "drift": ("a0", "a1", "b0", "b1"), "affine": BIAS_NAMES}
RPC_PIXEL = 1.0        # pixel size of an RPC image's nominal camera: its "focal plane" is in pixels
E2 = F_GRS80 * (2.0 - F_GRS80)


class GroundProjection(Protocol):
    """An RPC's ground-to-image function in pbcal pixels (scenarios.rpc_source.RpcProjection)."""

    @property
    def source(self) -> str: ...

    @property
    def height_range(self) -> tuple[float, float]: ...

    def project(self, lon: np.ndarray, lat: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C, L) (N,) and d(C, L)/d(lon [deg], lat [deg], h [m]) (N, 2, 3)."""
        ...

    def locate(self, C: np.ndarray, L: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) [deg] of pixels (C, L) at ellipsoidal height h [m]."""
        ...


def bias_block(model: str = "offset") -> ParameterBlock:
    """The rpc_bias block of a bias model (BIAS_MODELS): its parameters free at zero, the
    others fixed at zero. ValueError naming the models for an unknown one."""
    if model not in BIAS_MODELS:
        raise ValueError(f"unknown RPC bias model {model!r}; models: {', '.join(BIAS_MODELS)}")
    modes = [FREE if n in BIAS_MODELS[model] else FIXED for n in BIAS_NAMES]
    return ParameterBlock(BIAS_NAMES, np.zeros(6), modes, units=BIAS_UNITS)


def rpc_camera(name: str, n_columns: int, n_lines: int) -> Camera:
    """The nominal camera of an RPC image: one CCD of `n_columns` columns, `n_lines` lines,
    pixel size RPC_PIXEL (so focal-plane quantities are pixels); its focal length and line
    period are unused (1)."""
    layout = CCDLayout(RPC_PIXEL, int(n_columns), (0,), (int(n_columns),), (0,), (0.0,), (0.0,))
    return Camera(name, 1.0, layout, 1.0, int(n_lines))


class RpcSensor:
    """The platform entry of an RPC image (factors.platforms protocol): one block role,
    rpc_bias, and the RPC; it has no exterior orientation."""

    frame = "ecef"
    fixed_attitude: tuple[str, ...] = ()

    def __init__(self, projection: GroundProjection, name: str = "RPC") -> None:
        self.projection = projection
        self.name = name
        self.blocks: dict[str, tuple[str, ...]] = {RPC_BIAS: BIAS_NAMES}

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        """Refused: an RPC has no projection centre or attitude (ModelDomainError)."""
        raise ModelDomainError(f"{self.projection.source}: an RPC image has no exterior orientation")


def geodetic_jacobian_inverse(lon: np.ndarray, lat: np.ndarray, h: np.ndarray) -> np.ndarray:
    """d(lon [deg], lat [deg], h [m]) / d ECEF [m] (N, 3, 3) on GRS80 (module docstring)."""
    la = np.radians(lat)
    w = np.sqrt(1.0 - E2 * np.sin(la) ** 2)
    N, M = A_E / w, A_E * (1.0 - E2) / w ** 3
    axes = enu_axes(geodetic_to_ecef(lon, lat, h))          # columns e, n, u
    scale = np.stack([np.degrees(1.0 / ((N + h) * np.cos(la))), np.degrees(1.0 / (M + h)), np.ones_like(h)], -1)
    return scale[:, :, None] * np.swapaxes(axes, 1, 2)


class RpcImageModel(ImageModel):
    """ImageModel of an RPC image (module docstring): the same residuals, ground-to-image,
    rays and image-to-ground interface, from the RPC and its rpc_bias block."""

    def __init__(self, camera: Camera, sensor: RpcSensor, frame: EcefFrame | TopocentricFrame | None = None) -> None:
        super().__init__(camera, sensor, frame)
        self.sensor = sensor
        self.projection = sensor.projection

    def band_model(self, b: int) -> ImageModel:
        """This model (an RPC image has one band)."""
        if int(b) != 0:
            raise ValueError(f"{self.projection.source}: an RPC image has one band, no band index {b}")
        return self

    def _geodetic(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lon, lat, h = ecef_to_geodetic(self.frame.to_ecef(np.atleast_2d(np.asarray(X, dtype=float))))
        return np.atleast_1d(lon), np.atleast_1d(lat), np.atleast_1d(h)

    def residuals(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike, L: npt.ArrayLike,
                  X: npt.ArrayLike, need: Need | None = None,
                  band: npt.ArrayLike | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Residuals (N, 2) [pixel_size units: px] and Jacobians {RPC_BIAS: (N, 2, n), POINT:
        (N, 2, 3)} (module docstring); `need` restricts the bias columns as ImageModel's."""
        C, L = np.asarray(C, dtype=float), np.asarray(L, dtype=float)
        lon, lat, h = self._geodetic(X)
        Cp, Lp, Jg = self.projection.project(lon, lat, h)
        a = state[RPC_BIAS]
        dL = a[0] + a[1] * L + a[2] * C
        dC = a[3] + a[4] * L + a[5] * C
        ps = self.camera.pixel_size
        r = np.stack([Lp + dL - L, Cp + dC - C], -1) * ps
        J: dict[str, np.ndarray] = {}
        G = geodetic_jacobian_inverse(lon, lat, h) @ self.frame.rotation
        J[POINT] = Jg[:, ::-1, :] @ G * ps                 # rows (line, column)
        idx = None if need is None else need.get(RPC_BIAS)
        if idx is None or len(idx):
            one, zero = np.ones_like(L), np.zeros_like(L)
            Jb = np.stack([np.stack([one, L, C, zero, zero, zero], -1),
                           np.stack([zero, zero, zero, one, L, C], -1)], 1) * ps
            J[RPC_BIAS] = Jb if idx is None else Jb[:, :, np.asarray(idx, dtype=int)]
        return r, J

    def ground_to_image(self, state: Mapping[str, np.ndarray], X: npt.ArrayLike, tol: float = 1e-8,
                        max_iter: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ccd = 0, C, L) of points X (N, 3): the RPC's (C_p, L_p) with the bias solved for
        the measured coordinates, [1 - b2, -b1; -a2, 1 - a1] (C, L) = (C_p + b0, L_p + a0)."""
        lon, lat, h = self._geodetic(X)
        Cp, Lp, _ = self.projection.project(lon, lat, h)
        a = state[RPC_BIAS]
        A = np.array([[1.0 - a[5], -a[4]], [-a[2], 1.0 - a[1]]])
        CL = np.linalg.solve(A, np.stack([Cp + a[3], Lp + a[0]]))
        return np.zeros(Cp.shape, dtype=int), CL[0], CL[1]

    def ground_to_ccd(self, state: Mapping[str, np.ndarray], X: npt.ArrayLike, ccd: npt.ArrayLike,
                      C: npt.ArrayLike, L: npt.ArrayLike, tol: float = 1e-8,
                      max_iter: int = 30) -> tuple[np.ndarray, np.ndarray]:
        """(C, L) of points X: ground_to_image (one CCD)."""
        _, Cs, Ls = self.ground_to_image(state, X)
        return Cs, Ls

    def _corrected(self, state: Mapping[str, np.ndarray], C: npt.ArrayLike,
                   L: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """The RPC's pixel (C - Delta C, L - Delta L) of measured pixels."""
        C, L = np.atleast_1d(np.asarray(C, dtype=float)), np.atleast_1d(np.asarray(L, dtype=float))
        a = state[RPC_BIAS]
        return C - (a[3] + a[4] * L + a[5] * C), L - (a[0] + a[1] * L + a[2] * C)

    def _located(self, state: Mapping[str, np.ndarray], C: npt.ArrayLike, L: npt.ArrayLike,
                 h: npt.ArrayLike) -> np.ndarray:
        """ECEF points (N, 3) of measured pixels at ellipsoidal heights h [m]."""
        Cr, Lr = self._corrected(state, C, L)
        hh = np.broadcast_to(np.asarray(h, dtype=float), Cr.shape)
        lon, lat = self.projection.locate(Cr, Lr, hh)
        return geodetic_to_ecef(lon, lat, hh)

    def rays(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike,
             L: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Origins (N, 3) and unit directions (N, 3), object frame: the line through the
        pixel's ground points at the top and the bottom of the RPC's height range."""
        top, bottom = self.projection.height_range[1], self.projection.height_range[0]
        P1 = self.frame.from_ecef(self._located(state, C, L, top))
        d = self.frame.from_ecef(self._located(state, C, L, bottom)) - P1
        return P1, d / np.linalg.norm(d, axis=1, keepdims=True)

    def image_to_ground(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike,
                        L: npt.ArrayLike, height: npt.ArrayLike | None = None,
                        plane_z: npt.ArrayLike | None = None) -> np.ndarray:
        """Object-frame points of measured pixels at the ellipsoidal `height` [m] (an RPC is
        a function of the height: `plane_z` is refused with ValueError)."""
        if height is None or plane_z is not None:
            raise ValueError(f"{self.projection.source}: an RPC image intersects at an ellipsoidal height only")
        return self.frame.from_ecef(self._located(state, C, L, height))
