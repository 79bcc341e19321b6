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

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .exterior import skew


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of (N, 3) arrays: np.cross's arithmetic without its axis handling (which costs
    more than the products on the few thousand rows of an image)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def orbital_frame(X: npt.ArrayLike, V: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R_O (N, 3, 3) and its derivatives dR_O/dX, dR_O/dV (N, 3, 3, 3) (last axis: the
    component of X or V)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    V = np.atleast_2d(np.asarray(V, dtype=float))
    I = np.eye(3)
    rX = np.linalg.norm(X, axis=-1)[:, None, None]
    z = X / rX[:, :, 0]
    n = cross(X, V)
    rn = np.linalg.norm(n, axis=-1)[:, None, None]
    y = n / rn[:, :, 0]
    x = cross(y, z)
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


def orbital_frame_rates(X: npt.ArrayLike, V: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """R_O (N, 3, 3) and its rotation rates theta (N, 3, 6) w.r.t. the state s = (X, V):
    dR_O/ds_k = R_O [theta_k]x, theta = vee(R_O^T dR_O/ds) = (z . dy/ds, x . dz/ds, y . dx/ds).
    With n = X x V: dz/dX = (I - z z^T)/|X|, dy = (I - y y^T) dn/|n|, x = y x z, hence
        z . dy/dX = -(z x V)/|n|,  z . dy/dV = 0,  x . dz/dX = x/|X|,  x . dz/dV = 0,
        y . dx/ds = -x . dy/ds:  (x x V)/|n| for X,  -(x x X)/|n| for V."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    V = np.atleast_2d(np.asarray(V, dtype=float))
    rX = np.linalg.norm(X, axis=-1)[:, None]
    z = X / rX
    n = cross(X, V)
    rn = np.linalg.norm(n, axis=-1)[:, None]
    y = n / rn
    x = cross(y, z)
    theta = np.zeros((X.shape[0], 3, 6))
    theta[:, 0, :3] = -cross(z, V) / rn
    theta[:, 1, :3] = x / rX
    theta[:, 2, :3] = cross(x, V) / rn
    theta[:, 2, 3:] = -cross(x, X) / rn
    return np.stack([x, y, z], axis=-1), theta
