"""The measurement model of one image: platform + interior + camera, composed.

For an observation (ccd, C, L) of ground point X (in the model's object frame):
    tau = L dt;  X_S(tau), R(tau) = platform.exterior(state, tau)
    predicted (x, y) = collinearity(X, X_S, R, f)              (the calibration paper
    (Rodrigues, "Aspectos teóricos da calibração geométrica em órbita de sensores remotos
    imageadores lineares do tipo pushbroom") Eq. 20, 28, 36, 37)
    measured  (x_c, y_c) = interior.correct(state, ccd, C)     (the calibration paper Eq. 1-19, 34, 35)
    residual = predicted - measured   [m in the focal plane]
The state is a dict role -> full parameter vector of that block (fixed parameters
included). tau = line_delay + L dt is the time of the line after the image's time origin
(factors.focal_plane.Camera). A multi-band camera's observations carry a band index
(`band`, 0 = reference band): band b is computed by the band's own model (`band_model(b)`:
the band's layout and line timing, factors.band_alignment.BandInterior), so the same
ground point seen in two bands is seen at two times and from two positions of the
platform. Jacobians follow by the chain rule from the pieces' own Jacobians. The same model
serves the factors, the simulator, ground-to-image and image-to-ground.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

import numpy as np
import numpy.typing as npt

from . import compiled_model
from .band_alignment import BandInterior
from .collinearity import project, ray_direction, through_rotation
from .domain import ModelDomainError
from .exterior import Exterior, Need, Rates, TakesNeed, skew
from .focal_plane import Camera
from .frames import EcefFrame, TopocentricFrame, intersect_height, intersect_plane_z
from .interior import INTERIOR, Interior, InteriorModel
from .platform_models import ATTITUDE, ECEF, TRAJECTORY
from .platforms import Platform

POINT = "point"
__all__ = ["ImageModel", "TRAJECTORY", "ATTITUDE", "INTERIOR", "POINT"]


class ImageModel:
    """Sensor model of one image: `camera`, `platform` (exterior composer), object `frame`,
    `interior` model (default: the focal-plane interior orientation of the camera)."""

    def __init__(self, camera: Camera, platform: Platform, frame: EcefFrame | TopocentricFrame | None = None,
                 interior: Interior | None = None) -> None:
        if frame is None:
            if platform.frame != ECEF:
                raise ValueError(f"model {platform.name} works in a local frame; give one")
            frame = EcefFrame()
        self.camera = camera
        self.platform = platform
        self.frame = frame
        self.interior: Interior = interior if interior is not None else InteriorModel(camera)
        if camera.bands and not isinstance(self.interior, InteriorModel):
            raise ValueError(f"camera {camera.name}: bands need the focal-plane interior orientation "
                             f"(a vendor product's own interior has one band)")
        self._band_models: dict[int, ImageModel] = {0: self}

    def band_model(self, b: int) -> ImageModel:
        """The ImageModel of band b of a multi-band camera (0: this model)."""
        b = int(b)
        if b not in self._band_models:
            if not 0 < b <= len(self.camera.bands):
                raise ValueError(f"camera {self.camera.name}: no band index {b}")
            self._band_models[b] = ImageModel(self.camera.band_camera(b), self.platform, self.frame,
                                              BandInterior(self.camera, b))
        return self._band_models[b]

    def tau(self, L: npt.ArrayLike) -> np.ndarray:
        """Line times tau (N,) [s after the image's time origin] of lines L."""
        return self.camera.line_delay + np.asarray(L, dtype=float) * self.camera.line_period

    def exterior(self, state: Mapping[str, np.ndarray], L: npt.ArrayLike) -> Exterior:
        """The platform's exterior at lines L."""
        return self.platform.exterior(state, self.tau(L))

    def residuals(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike, L: npt.ArrayLike,
                  X: npt.ArrayLike, need: Need | None = None,
                  band: npt.ArrayLike | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Residuals (N, 2) [m] and Jacobians {role: (N, 2, n_role)}, POINT included.

        `band`: optional band indices (N,) of the observations: each band's rows are computed
        by its band model and the Jacobians of a role are zero on rows that do not read it.
        """
        if band is None or not self.camera.bands:
            return self._residuals(state, ccd, C, L, X, need)
        band = self.camera.check_band(band, np.shape(C)[0])
        groups = np.unique(band)
        if groups.size == 1:
            return self.band_model(groups[0])._residuals(state, ccd, C, L, X, need)
        ccd, C, L, X = np.asarray(ccd), np.asarray(C, dtype=float), np.asarray(L, dtype=float), np.asarray(X, dtype=float)
        r, J = np.empty((band.size, 2)), {}
        for b in groups:
            rows = band == b
            rb, Jb = self.band_model(b)._residuals(state, ccd[rows], C[rows], L[rows], X[rows], need)
            r[rows] = rb
            for role, Jr in Jb.items():
                if role not in J:
                    J[role] = np.zeros((band.size, 2, Jr.shape[2]))
                J[role][rows] = Jr
        return r, J

    def _residuals(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike, L: npt.ArrayLike,
                   X: npt.ArrayLike, need: Need | None = None,
                   ext: Exterior | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """residuals() of observations of this model's own band (its docstring); `ext`: the
        exterior at lines L when the caller has it (ground-to-image: motion).

        `need`: optional {role: column indices of the role's parameters}: J[role] then holds
        only those columns (in that order) and a role given no column is not differentiated
        (absent from J); roles not named keep every column. The chain rule per role,
            d r / d p = -J_X dX_S/dp + P (dR/dp)^T D - d(x_c, y_c)/dp,
        runs on the restricted columns only. A platform may give a role as exterior.Rates
        (camera-frame rates omega of intermediate variables s, dR/ds = R [omega]x, and
        dX_S/ds, ds/dp); with u = R^T (X - X_S) and P = d xy / du:
            d r / d p = P ([u]x omega - R^T dX_S/ds) ds/dp.

        A model that factors.compiled_model covers is evaluated there (numba kernels, the same
        result) unless `ext` is given.

        Raises ModelDomainError (factors.domain) when a point lies behind the camera or the
        state is outside a piece's range (CCD bending angle, orbit arc span)."""
        if ext is None and compiled_model.applies(self):
            r, J_X, J_c = compiled_model.residuals(self, state, self.tau(L), ccd, C, X, need)
            return r, {POINT: J_X, **J_c}
        restricted = need is not None and getattr(self.platform, "takes_need", False)
        if ext is None:
            ext = (cast(TakesNeed, self.platform).exterior(state, self.tau(L), need=need) if restricted
                   else self.exterior(state, L))
        xy, J_X, P, D, u = project(np.asarray(X, dtype=float), ext.XS, ext.R, self.interior.focal_length)
        if np.any(u[:, 2] >= 0):
            raise ModelDomainError("ground point behind the camera (check the initial orientation)")
        x_c, y_c, J_int = self.interior.correct(state, ccd, C)
        J = {POINT: J_X}
        Rt = Su = None
        for role, entry in ext.jac.items():
            idx = None if need is None else need.get(role)
            if idx is not None and len(idx) == 0:
                continue
            if isinstance(entry, Rates):         # du/ds = [u]x omega - R^T dX_S/ds
                if Su is None:
                    Rt, Su = np.swapaxes(ext.R, 1, 2), skew(u)
                du = Su @ entry.omega
                if entry.dXS is not None:
                    du = du - Rt @ entry.dXS
                Jr = P @ du
                if entry.ds_dp is not None:
                    Jr = Jr @ entry.ds_dp
                J[role] = J.get(role, 0.0) + Jr
                continue
            dXS, dR = entry[:2]
            if idx is not None and not restricted:
                dXS = None if dXS is None else dXS[..., idx]
                dR = None if dR is None else dR[..., idx]
            Jr = 0.0
            if dXS is not None:
                Jr = Jr - J_X @ dXS
            if dR is not None:
                Jr = Jr + through_rotation(P, D, dR)
            J[role] = J.get(role, 0.0) + Jr
        for role, Ji in J_int.items():
            idx = None if need is None else need.get(role)
            if idx is not None:
                if len(idx) == 0:
                    continue
                Ji = Ji[:, :, idx]
            J[role] = J.get(role, 0.0) - Ji
        return xy - np.stack([x_c, y_c], -1), J

    def motion(self, state: Mapping[str, np.ndarray], L: npt.ArrayLike) -> Exterior:
        """X_S, R and their time derivatives at lines L, the parameter Jacobians only where the
        platform cannot skip them (a platform's optional ``motion(state, tau)``: the exterior
        without parameter Jacobians, e.g. factors.orbit_attitude)."""
        motion = getattr(self.platform, "motion", None)
        return cast(Exterior, motion(state, self.tau(L))) if motion is not None else self.exterior(state, L)

    def predicted_line_rate(self, state: Mapping[str, np.ndarray], L: npt.ArrayLike, X: np.ndarray) -> np.ndarray:
        """d predicted (x, y) / d L (N, 2), via the platform's time derivatives (motion)."""
        return self._line_rate(self.motion(state, L), X)

    def _line_rate(self, ext: Exterior, X: np.ndarray) -> np.ndarray:
        """predicted_line_rate of points X seen from the exterior `ext` (with time derivatives)."""
        _, J_X, P, D, _ = project(X, ext.XS, ext.R, self.interior.focal_length)
        rate = -np.einsum("nij,nj->ni", J_X, cast(np.ndarray, ext.dXS_dtau)) + through_rotation(P, D, cast(np.ndarray, ext.dR_dtau)[..., None])[..., 0]
        return rate * self.camera.line_period

    def ground_to_image(self, state: Mapping[str, np.ndarray], X: npt.ArrayLike, tol: float = 1e-8,
                        max_iter: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ccd, C, L) of ground points X (N, 3) (object frame).

        For a given CCD, Newton on (C, L): each step solves d r/d(C, L) delta = -r with the
        analytic line rate of the prediction and the column derivative of the measured
        coordinates; it converges in a few steps from the scene centre for every line.
        The CCD is then chosen from the solved column: a point re-solved on the CCD its
        column belongs to keeps that CCD when the new column stays in the CCD's range;
        near a CCD junction, where the CCDs' own shifts can make the point fall in both
        ranges or in neither, the solution whose column lies in (or nearest to) its own
        CCD's range is kept. Raises ModelDomainError when Newton does not converge to `tol`
        pixels in `max_iter` steps (or residuals refuses the point).
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        layout = self.camera.layout
        n = X.shape[0]
        C = np.full(n, (layout.n_image_columns - 1) / 2.0)
        L = np.full(n, (self.camera.n_lines - 1) / 2.0)
        ccd = layout.ccd_of_column(C)
        C, L = self._newton_fixed_ccd(state, X, ccd, C, L, tol, max_iter)
        best = (ccd, C, L, self._outside(ccd, C))
        tried = [ccd]
        for _ in range(layout.n_ccd):
            new = layout.ccd_of_column(best[1])
            redo = (new != best[0]) & np.all([new != t for t in tried], axis=0)
            if not np.any(redo):
                break
            Cn, Ln = self._newton_fixed_ccd(state, X[redo], new[redo], best[1][redo], best[2][redo], tol, max_iter)
            better = self._outside(new[redo], Cn) < best[3][redo]
            idx = np.flatnonzero(redo)[better]
            ccd_b, C_b, L_b, out_b = (a.copy() for a in best)
            ccd_b[idx], C_b[idx], L_b[idx] = new[idx], Cn[better], Ln[better]
            out_b[idx] = self._outside(new[idx], C_b[idx])
            best = (ccd_b, C_b, L_b, out_b)
            tried.append(new)
        return best[0], best[1], best[2]

    def ground_to_ccd(self, state: Mapping[str, np.ndarray], X: npt.ArrayLike, ccd: npt.ArrayLike,
                      C: npt.ArrayLike, L: npt.ArrayLike, tol: float = 1e-8,
                      max_iter: int = 30) -> tuple[np.ndarray, np.ndarray]:
        """(C, L) of points X (N, 3) on the given CCDs (N,) from the start (C, L), without
        re-choosing the CCD: where a staggered mosaic's overlap detectors of a CCD see a
        point (its column may lie past the CCD's own range). ModelDomainError as
        ground_to_image."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return self._newton_fixed_ccd(state, X, np.asarray(ccd, dtype=int), np.asarray(C, dtype=float),
                                      np.asarray(L, dtype=float), tol, max_iter)

    def _outside(self, ccd: np.ndarray, C: np.ndarray) -> np.ndarray:
        """How far (columns) C lies outside the image-column range of its CCD (0 inside)."""
        lay = self.camera.layout
        lo = np.take(lay.first_column, ccd) - 0.5
        hi = lo + np.take(lay.n_columns, ccd)
        return np.maximum(0.0, np.maximum(lo - C, C - hi))

    def _newton_fixed_ccd(self, state: Mapping[str, np.ndarray], X: np.ndarray, ccd: np.ndarray, C: np.ndarray,
                          L: np.ndarray, tol: float, max_iter: int) -> tuple[np.ndarray, np.ndarray]:
        none = {role: () for role in self.platform.blocks}          # residuals only
        for _ in range(max_iter):
            ext = self.motion(state, L)                              # one exterior per step
            r, _ = self._residuals(state, ccd, C, L, X, need=none, ext=ext)
            dL = self._line_rate(ext, X)
            dC = -self.interior.column_derivative(state, ccd, C)
            det = dC[:, 0] * dL[:, 1] - dC[:, 1] * dL[:, 0]
            stepC = -(r[:, 0] * dL[:, 1] - r[:, 1] * dL[:, 0]) / det
            stepL = -(dC[:, 0] * r[:, 1] - dC[:, 1] * r[:, 0]) / det
            C, L = C + stepC, L + stepL
            if np.max(np.abs(stepC)) < tol and np.max(np.abs(stepL)) < tol:
                return C, L
        raise ModelDomainError(f"ground-to-image did not converge to {tol} px in {max_iter} iterations")

    def pose(self, state: Mapping[str, np.ndarray], L: npt.ArrayLike) -> Exterior:
        """The exterior at lines L; without the parameter derivatives when the platform can
        skip them (`takes_need`: exterior(..., need=) with no column of any block)."""
        if getattr(self.platform, "takes_need", False):
            return cast(TakesNeed, self.platform).exterior(state, self.tau(L),
                                                          need={role: () for role in self.platform.blocks})
        return self.exterior(state, L)

    def rays(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike,
             L: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Origins (N, 3) and unit directions (N, 3), object frame, of the rays of (ccd, C, L)."""
        ext = self.pose(state, np.asarray(L, dtype=float))
        x_c, y_c, _ = self.interior.correct(state, np.asarray(ccd), np.asarray(C, dtype=float))
        d = ray_direction(ext.R, x_c, y_c, self.interior.focal_length)
        return ext.XS, d / np.linalg.norm(d, axis=1, keepdims=True)

    def image_to_ground(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike, C: npt.ArrayLike,
                        L: npt.ArrayLike, height: npt.ArrayLike | None = None,
                        plane_z: npt.ArrayLike | None = None) -> np.ndarray:
        """Object-frame points where the rays of (ccd, C, L) reach the ellipsoidal `height`
        (ECEF geometry, any frame) or the plane Z = `plane_z` of a local frame.
        ModelDomainError when a ray misses the height or the intersection does not converge
        (frames.intersect_height); ValueError for a wrong choice of height / plane_z."""
        if (height is None) == (plane_z is None):
            raise ValueError("give exactly one of height (ellipsoidal, m) or plane_z (local frame Z, m)")
        XS, d = self.rays(state, ccd, C, L)
        if plane_z is not None:
            if self.platform.frame == ECEF:
                raise ValueError("plane_z intersection needs a model in a local frame")
            return intersect_plane_z(XS, d, plane_z)
        P = intersect_height(self.frame.to_ecef(XS), d @ self.frame.rotation.T, cast(npt.ArrayLike, height))
        return self.frame.from_ecef(P)
