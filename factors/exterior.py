"""Exterior orientation of an image line: projection centre X_S and rotation R at time tau,
with their Jacobians w.r.t. every parameter block that shapes them.

Platform models compose their pieces into an ``Exterior``; the collinearity chain rule
(sensor_model) needs nothing else, so position-rotation models, orbit-attitude models and
parameter-free truth or metadata trajectories all plug in the same way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol


import numpy as np
import numpy.typing as npt

from .rotation import rotation_zyx_with_derivatives

if TYPE_CHECKING:
    from .attitude import KappaPolynomialAttitude
    from .trajectory import KeplerTrajectory, PolynomialTrajectory


# {role: column indices of the role's parameters to differentiate} (sensor_model.ImageModel.residuals)
Need = Mapping[str, np.ndarray | tuple[int, ...]]


@dataclass
class Exterior:
    XS: np.ndarray                 # (N, 3) projection centre, object frame
    R: np.ndarray                  # (N, 3, 3) camera -> object frame
    dXS_dtau: np.ndarray | None    # (N, 3); None from a restricted exterior (need=)
    dR_dtau: np.ndarray | None     # (N, 3, 3); likewise
    # role -> (dXS/dp (N,3,n) or None, dR/dp (N,3,3,n) or None), or Rates
    jac: dict[str, tuple[np.ndarray | None, np.ndarray | None] | Rates] = field(default_factory=dict)


@dataclass
class Rates:
    """A block's Jacobian through intermediate variables s (sensor_model.residuals):
    dX_S/dp = dXS ds_dp and dR/dp_k = R [omega ds_dp[:, :, k]]x (camera-frame rates)."""
    dXS: np.ndarray | None         # (N, 3, k); None: X_S does not depend on s
    omega: np.ndarray              # (N, 3, k)
    ds_dp: np.ndarray | None = None   # (N, k, n); None: s are the parameters


class TakesNeed(Protocol):
    """A platform whose ``exterior`` takes ``need=`` and restricts its Jacobians to those
    columns (its ``takes_need`` is True; factors.platforms.Platform)."""

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray, need: Need | None = None) -> Exterior:
        """The exterior at times tau, Jacobians only of the `need` columns."""
        ...


def skew(a: npt.ArrayLike) -> np.ndarray:
    """[a]x (..., 3, 3) of vectors a (..., 3): [a]x b = a x b."""
    a = np.asarray(a, dtype=float)
    S = np.zeros(a.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    return S


def angles_to_rotation(ang: np.ndarray, dang_dp: np.ndarray,
                       dang_dtau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R = R_Z(kappa) R_Y(phi) R_X(omega) of angles (N, 3) and its derivatives w.r.t. the
    attitude parameters (N, 3, 3, n) and time (N, 3, 3), by the chain rule."""
    R, dR_dang = rotation_zyx_with_derivatives(ang[:, 0], ang[:, 1], ang[:, 2])
    n = R.shape[0]
    flat = dR_dang.reshape(n, 9, 3)
    return (R, (flat @ dang_dp).reshape(n, 3, 3, dang_dp.shape[2]),
            (flat @ dang_dtau[:, :, None]).reshape(n, 3, 3))


def position_rotation(trajectory: KeplerTrajectory | PolynomialTrajectory,
                      attitude: KappaPolynomialAttitude, p_traj: np.ndarray,
                      p_att: np.ndarray, tau: np.ndarray, traj_role: str, att_role: str) -> Exterior:
    """Position-rotation model (the calibration paper (Rodrigues, "Aspectos teóricos da
    calibração geométrica em órbita de sensores remotos imageadores lineares do tipo
    pushbroom") Eq. 20-22): X_S(tau) from the trajectory model,
    R(tau) from the attitude angles."""
    XS, dXS_dp, dXS_dtau = trajectory.evaluate(p_traj, tau)
    ang, dang_dp, dang_dtau = attitude.evaluate(p_att, tau)
    R, dR_dp, dR_dtau = angles_to_rotation(ang, dang_dp, dang_dtau)
    return Exterior(XS, R, dXS_dtau, dR_dtau, {traj_role: (dXS_dp, None), att_role: (None, dR_dp)})
