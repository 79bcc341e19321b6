"""Physical truth of a simulated image: the integrated orbit and an orbital-frame attitude.

These are parameter-free platform pieces with the interface of factors' trajectory and
attitude models (``names``, ``evaluate(p, tau)``), so the simulator uses the very same
ImageModel (collinearity, ground-to-image, image-to-ground) as the estimator.

Orbital frame from the ECEF state (X, V): z_o = X/|X| (radial, up), y_o = X x V/|X x V|
(orbit normal), x_o = y_o x z_o (along track). Camera to ECEF:
    R(t) = [x_o y_o z_o] R_Z(yaw(t)) R_Y(pitch + tilt) R_X(roll),  yaw(t) = yaw0 + yaw_rate t,
so the camera looks along -z_c, tilted by `tilt` about y_c. The Euler angles
(omega, phi, kappa) of R (ECEF) are returned, as the position-rotation models expect.
"""

import numpy as np

from pbcal.factors.rotation import angles_from_rotation, rotation_zyx


class OrbitTrajectory:
    """Position from an integrated orbit arc at t = t_first + tau; no parameters."""

    names = ()

    def __init__(self, arc, t_first):
        self.arc, self.t_first = arc, float(t_first)

    def evaluate(self, p, tau):
        s = self.arc.state(self.t_first + np.asarray(tau, dtype=float))
        return s[:, :3], np.zeros((s.shape[0], 3, 0)), s[:, 3:]


class OrbitalFrameAttitude:
    """Camera attitude relative to the orbital frame: roll, pitch (+ view tilt), yaw(t)."""

    names = ()

    def __init__(self, arc, t_first, roll, pitch, yaw, yaw_rate, tilt):
        self.arc, self.t_first = arc, float(t_first)
        self.roll, self.pitch, self.yaw, self.yaw_rate, self.tilt = roll, pitch, yaw, yaw_rate, tilt

    def rotation(self, tau):
        tau = np.asarray(tau, dtype=float)
        s = self.arc.state(self.t_first + tau)
        X, V = s[:, :3], s[:, 3:]
        z = X / np.linalg.norm(X, axis=1, keepdims=True)
        y = np.cross(X, V)
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        x = np.cross(y, z)
        R_orb = np.stack([x, y, z], axis=-1)
        R_cam = rotation_zyx(self.roll, self.pitch + self.tilt, self.yaw + self.yaw_rate * tau)
        return R_orb @ R_cam

    def evaluate(self, p, tau, h=1e-3):
        tau = np.asarray(tau, dtype=float)
        ang = np.stack(angles_from_rotation(self.rotation(tau)), -1)
        d_tau = (np.stack(angles_from_rotation(self.rotation(tau + h)), -1)
                 - np.stack(angles_from_rotation(self.rotation(tau - h)), -1)) / (2 * h)
        return ang, np.zeros((tau.shape[0], 3, 0)), d_tau
