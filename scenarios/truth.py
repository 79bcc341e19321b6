"""Physical truth of a simulated image: the integrated orbit and an orbital-frame attitude.

``OrbitalTruthPlatform`` is a parameter-free platform with the interface of factors'
platform models (``name``, ``frame``, ``blocks``, ``exterior(state, tau)``), so the simulator
uses the very same ImageModel (collinearity, ground-to-image, image-to-ground) as the
estimator.

Orbital frame from the ECEF state (X, V): z_o = X/|X| (radial, up), y_o = X x V/|X x V|
(orbit normal), x_o = y_o x z_o (along track). Camera to ECEF:
    R(t) = [x_o y_o z_o] R_Z(yaw(t)) R_Y(pitch + tilt) R_X(roll),  yaw(t) = yaw0 + yaw_rate t,
so the camera looks along -z_c, tilted by `tilt` about y_c.
"""

import numpy as np

from pbcal.factors.exterior import Exterior
from pbcal.factors.platform_models import ECEF
from pbcal.factors.rotation import rotation_zyx


class OrbitalTruthPlatform:
    """Projection centre on an integrated orbit arc, camera attitude relative to the
    orbital frame: roll, pitch (+ view tilt), yaw(t). t = t_first + tau."""

    frame = ECEF
    blocks: dict[str, tuple[str, ...]] = {}
    fixed_attitude: tuple[str, ...] = ()

    def __init__(self, name, arc, t_first, roll, pitch, yaw, yaw_rate, tilt):
        self.name, self.arc, self.t_first = name, arc, float(t_first)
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
        return R_orb @ rotation_zyx(self.roll, self.pitch + self.tilt, self.yaw + self.yaw_rate * tau)

    def exterior(self, state, tau, h=1e-3):
        """Exterior at tau; dR/dtau by central differences over +-h seconds."""
        tau = np.asarray(tau, dtype=float)
        s = self.arc.state(self.t_first + tau)
        dR = (self.rotation(tau + h) - self.rotation(tau - h)) / (2 * h)
        return Exterior(s[:, :3], self.rotation(tau), s[:, 3:], dR)
