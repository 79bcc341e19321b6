"""Orbital reference frame from the state vector, with derivatives (the calibration paper
(Rodrigues, "Aspectos teóricos da calibração geométrica em órbita de sensores remotos
imageadores lineares do tipo pushbroom") Eq. 25-27).

pbcal's orbital frame, in the object (ECEF) frame:
    z_o = X / |X|                 radial, away from the Earth
    y_o = (X x V) / |X x V|       orbit normal
    x_o = y_o x z_o               along track (the direction of V for a circular orbit)
R_O = [x_o y_o z_o] maps orbital-frame vectors to ECEF.

Differences from the printed Eq. 25 (on purpose): the calibration paper points z to the Earth's centre and
y against the orbit normal; pbcal's frame is that one turned 180 deg about x, so that a
camera with zero attitude and boresight looks along -z as every pbcal camera does (roll is
unchanged; pitch and yaw change sign). Eq. 25 normalises with L_P L_V, which is exact only
when X is perpendicular to V; pbcal normalises X x V itself, so R_O is always a rotation.
"""

import numpy as np

from .exterior import skew


def orbital_frame(X, V):
    """R_O (N, 3, 3) and its derivatives dR_O/dX, dR_O/dV (N, 3, 3, 3) (last axis: the
    component of X or V)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    V = np.atleast_2d(np.asarray(V, dtype=float))
    I = np.eye(3)
    rX = np.linalg.norm(X, axis=-1)[:, None, None]
    z = X / rX[:, :, 0]
    n = np.cross(X, V)
    rn = np.linalg.norm(n, axis=-1)[:, None, None]
    y = n / rn[:, :, 0]
    x = np.cross(y, z)
    dz_dX = (I - z[:, :, None] * z[:, None, :]) / rX
    dy_dn = (I - y[:, :, None] * y[:, None, :]) / rn
    dy_dX = dy_dn @ (-skew(V))
    dy_dV = dy_dn @ skew(X)
    dx_dX = -skew(z) @ dy_dX + skew(y) @ dz_dX
    dx_dV = -skew(z) @ dy_dV
    R = np.stack([x, y, z], axis=-1)
    dR_dX = np.stack([dx_dX, dy_dX, dz_dX], axis=2)        # (N, row, column, component)
    dR_dV = np.stack([dx_dV, dy_dV, np.zeros_like(dz_dX)], axis=2)
    return R, dR_dX, dR_dV
