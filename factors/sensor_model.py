"""The measurement model of one image: platform + attitude + interior + camera, composed.

For an observation (ccd, C, L) of ground point X (in the model's object frame):
    tau = L dt;  X_S, (omega, phi, kappa) = platform(tau);  R = R_Z R_Y R_X
    predicted (x, y) = collinearity(X, X_S, R, f)              (seed 2 Eq. 20, 36, 37)
    measured  (x_c, y_c) = interior.correct(ccd, C)            (seed 2 Eq. 1-7, 34, 35)
    residual = predicted - measured   [m in the focal plane]
Jacobians follow by the chain rule from the pieces' own Jacobians. The same model serves
the factors, the simulator, ground-to-image and image-to-ground.
"""

from dataclasses import dataclass

import numpy as np

from .collinearity import project, ray_direction
from .frames import EcefFrame, intersect_height, intersect_plane_z
from .interior import InteriorModel
from .platform_models import ECEF
from .rotation import rotation_zyx_with_derivatives

TRAJECTORY, ATTITUDE, INTERIOR, POINT = "trajectory", "attitude", "interior", "point"


@dataclass
class ImageState:
    """Full parameter vectors of an image's blocks (fixed parameters included)."""

    trajectory: np.ndarray
    attitude: np.ndarray
    interior: np.ndarray


class ImageModel:
    """Sensor model of one image: `camera`, `platform` (a PlatformModel), object `frame`."""

    def __init__(self, camera, platform, frame=None):
        if frame is None:
            if platform.frame != ECEF:
                raise ValueError(f"model {platform.name} works in a local frame; give one")
            frame = EcefFrame()
        self.camera = camera
        self.platform = platform
        self.frame = frame
        self.interior = InteriorModel(camera)

    def tau(self, L):
        return np.asarray(L, dtype=float) * self.camera.line_period

    def exterior(self, state, L):
        """X_S (N,3), R (N,3,3) and the pieces' Jacobians at image lines L."""
        tau = self.tau(L)
        XS, dXS_dp, dXS_dtau = self.platform.trajectory.evaluate(state.trajectory, tau)
        ang, dang_dp, dang_dtau = self.platform.attitude.evaluate(state.attitude, tau)
        R, dR = rotation_zyx_with_derivatives(ang[:, 0], ang[:, 1], ang[:, 2])
        return XS, R, dR, dXS_dp, dang_dp, dXS_dtau, dang_dtau

    def residuals(self, state, ccd, C, L, X):
        """Residuals (N, 2) [m] and Jacobians {TRAJECTORY, ATTITUDE, INTERIOR, POINT}."""
        XS, R, dR, dXS_dp, dang_dp, _, _ = self.exterior(state, L)
        xy, J_X, J_XS, J_ang, u = project(np.asarray(X, dtype=float), XS, R, dR, self.camera.focal_length)
        if np.any(u[:, 2] >= 0):
            raise ValueError("ground point behind the camera (check the initial orientation)")
        x_c, y_c, J_iop = self.interior.correct(state.interior, ccd, C)
        r = xy - np.stack([x_c, y_c], -1)
        J = {TRAJECTORY: J_XS @ dXS_dp, ATTITUDE: J_ang @ dang_dp, INTERIOR: -J_iop, POINT: J_X}
        return r, J

    def predicted_line_rate(self, state, L, X):
        """d predicted (x, y) / d L (N, 2), via the platform's time derivatives."""
        XS, R, dR, _, _, dXS_dtau, dang_dtau = self.exterior(state, L)
        _, _, J_XS, J_ang, _ = project(X, XS, R, dR, self.camera.focal_length)
        dt = self.camera.line_period
        return (np.einsum("nij,nj->ni", J_XS, dXS_dtau) + np.einsum("nij,nj->ni", J_ang, dang_dtau)) * dt

    def ground_to_image(self, state, X, tol=1e-8, max_iter=30):
        """(ccd, C, L) of ground points X (N, 3) (object frame): Newton on (C, L).

        Each step solves the 2x2 system d r/d(C, L) delta = -r with the analytic line rate of
        the prediction and the column derivative of the measured coordinates; the CCD is
        re-assigned from the current column. Converges in a few steps from the scene
        centre for every line of a scene; raises if it does not reach `tol` pixels.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        n = X.shape[0]
        layout = self.camera.layout
        C = np.full(n, (layout.n_image_columns - 1) / 2.0)
        L = np.full(n, (self.camera.n_lines - 1) / 2.0)
        for _ in range(max_iter):
            ccd = layout.ccd_of_column(C)
            r, _ = self.residuals(state, ccd, C, L, X)
            dL = self.predicted_line_rate(state, L, X)
            dC = -self.interior.column_derivative(state.interior, ccd, C)
            det = dC[:, 0] * dL[:, 1] - dC[:, 1] * dL[:, 0]
            stepC = -(r[:, 0] * dL[:, 1] - r[:, 1] * dL[:, 0]) / det
            stepL = -(dC[:, 0] * r[:, 1] - dC[:, 1] * r[:, 0]) / det
            C, L = C + stepC, L + stepL
            if np.max(np.abs(stepC)) < tol and np.max(np.abs(stepL)) < tol and np.all(layout.ccd_of_column(C) == ccd):
                return ccd, C, L
        raise RuntimeError(f"ground-to-image did not converge to {tol} px in {max_iter} iterations")

    def image_to_ground(self, state, ccd, C, L, height=None, plane_z=None):
        """Object-frame points where the rays of (ccd, C, L) reach the ellipsoidal `height`
        (ECEF geometry, any frame) or the plane Z = `plane_z` of a local frame."""
        if (height is None) == (plane_z is None):
            raise ValueError("give exactly one of height (ellipsoidal, m) or plane_z (local frame Z, m)")
        XS, R, _, _, _, _, _ = self.exterior(state, L)
        x_c, y_c, _ = self.interior.correct(state.interior, ccd, C)
        d = ray_direction(R, x_c, y_c, self.camera.focal_length)
        if plane_z is not None:
            if self.platform.frame == ECEF:
                raise ValueError("plane_z intersection needs a model in a local frame")
            return intersect_plane_z(XS, d, plane_z)
        P = intersect_height(self.frame.to_ecef(XS), d @ self.frame.rotation.T, height)
        return self.frame.from_ecef(P)

