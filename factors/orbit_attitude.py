"""Orbit-attitude (OA) platform models (the calibration paper (Rodrigues, "Aspectos teóricos da
calibração geométrica em órbita de sensores remotos imageadores lineares do tipo pushbroom")
Eq. 23-33).

Camera to ECEF and perspective centre at time tau:
    R   = R_O(X, V) R_P^O(roll, pitch, yaw) R_C^P(bX, bY, bZ)
    X_C = X + R_O R_P^O d                                  (d = lever arm, platform frame)
which is Eq. 28 solved for the projection: (x, y, -f) ~ R^T (X_j - X_C). R_O is the
orbital frame of the state vector (orbital_frame, Eq. 25), R_P^O = R_Z(yaw) R_Y(pitch)
R_X(roll) (Eq. 24 as its text defines it: roll, pitch, yaw about x, y, z; the printed
equation pairs roll with R_Z and yaw with R_X), R_C^P the boresight rotation (Eq. 23).

Trajectories with position and velocity (``state``): the polynomial model of Eq. 29
(OA-P; velocity terms to be fixed from orbit data) and the UCL Kepler OA model of Eq. 32
with the physics of docs/models.md (OA-K two-body, OA-J2 with J2; X = X0 + V0 t + a t^2 / 2,
V = V0 + a t, a evaluated at the first line -- Eq. 32 applies the 1/2 to the gravity term
only and writes +2 omega V_x in the Y component).
Blocks: TRAJECTORY, ATTITUDE (RPYPolynomialAttitude), MOUNTING (factors.mounting).
"""

import numpy as np

from .attitude import RPYPolynomialAttitude
from .exterior import Exterior, angles_to_rotation
from .mounting import MOUNTING, NAMES as MOUNTING_NAMES, boresight
from .orbital_frame import orbital_frame
from .platform_models import ATTITUDE, ECEF, TRAJECTORY
from .trajectory import KeplerTrajectory, OAPolynomialTrajectory


class OrbitAttitudePlatform:
    frame = ECEF
    fixed_attitude = ()

    def __init__(self, name, trajectory, attitude=None):
        self.name = name
        self.trajectory = trajectory
        self.attitude = attitude or RPYPolynomialAttitude()

    @property
    def blocks(self):
        return {TRAJECTORY: self.trajectory.names, ATTITUDE: self.attitude.names, MOUNTING: MOUNTING_NAMES}

    def exterior(self, state, tau):
        tau = np.asarray(tau, dtype=float)
        X, V, JX, JV, dX, dV = self.trajectory.state(state[TRAJECTORY], tau)
        RO, dRO_dX, dRO_dV = orbital_frame(X, V)
        ang, Jang, dang = self.attitude.evaluate(state[ATTITUDE], tau)
        RPO, dRPO_dp, dRPO_dtau = angles_to_rotation(ang, Jang, dang)
        pM = np.asarray(state[MOUNTING], dtype=float)
        RCP, dRCP_db = boresight(pM)
        d = pM[3:]
        A = RO @ RPO
        B = RPO @ RCP
        Pd = RPO @ d                                                   # (N, 3)
        R = A @ RCP
        XS = X + A @ d
        # trajectory: through X and through the orbital frame
        dRO_dp = chain(dRO_dX, JX) + chain(dRO_dV, JV)                 # (N, 3, 3, n_T)
        dR_T = right_multiply(dRO_dp, B)
        dXS_T = JX + np.einsum("nijp,nj->nip", dRO_dp, Pd, optimize=False)
        # attitude
        dR_A = right_multiply(left_multiply(RO, dRPO_dp), RCP)
        dXS_A = RO @ np.einsum("njkp,k->njp", dRPO_dp, d)
        # mounting: boresight rotates, lever arm shifts
        n = X.shape[0]
        dR_M = np.concatenate([(A.reshape(n * 3, 3) @ dRCP_db.reshape(3, 9)).reshape(n, 3, 3, 3),
                               np.zeros((n, 3, 3, 3))], axis=3)
        dXS_M = np.concatenate([np.zeros((n, 3, 3)), A], axis=2)
        # time
        dRO_dtau = chain(dRO_dX, dX[:, :, None])[..., 0] + chain(dRO_dV, dV[:, :, None])[..., 0]
        dR_dtau = dRO_dtau @ B + RO @ dRPO_dtau @ RCP
        dXS_dtau = dX + np.einsum("nij,nj->ni", dRO_dtau, Pd) + np.einsum("nij,nj->ni", RO, dRPO_dtau @ d)
        return Exterior(XS, R, dXS_dtau, dR_dtau,
                        {TRAJECTORY: (dXS_T, dR_T), ATTITUDE: (dXS_A, dR_A), MOUNTING: (dXS_M, dR_M)})


def chain(dT, J):
    """(N, 3, 3, k) derivative chained with (N, k, p): (N, 3, 3, p), as batched matmul."""
    n, k = dT.shape[0], dT.shape[3]
    return (dT.reshape(n, 9, k) @ J).reshape(n, 3, 3, J.shape[2])


def right_multiply(dT, M):
    """(dT_p @ M) for every parameter p: dT (N, 3, 3, p), M (N, 3, 3) or (3, 3)."""
    Mb = M[:, None] if M.ndim == 3 else M
    return np.moveaxis(np.moveaxis(dT, 3, 1) @ Mb, 1, 3)


def left_multiply(M, dT):
    """(M @ dT_p) for every parameter p: M (N, 3, 3), dT (N, 3, 3, p)."""
    return np.moveaxis(M[:, None] @ np.moveaxis(dT, 3, 1), 1, 3)


OA_MODELS = {
    "OA-P": lambda: OrbitAttitudePlatform("OA-P", OAPolynomialTrajectory()),
    "OA-K": lambda: OrbitAttitudePlatform("OA-K", KeplerTrajectory(j2=False)),
    "OA-J2": lambda: OrbitAttitudePlatform("OA-J2", KeplerTrajectory(j2=True)),
}


def oa_platform(name):
    """An orbit-attitude platform model: OA-P (Eq. 29), OA-K / OA-J2 (Eq. 32)."""
    try:
        return OA_MODELS[name]()
    except KeyError:
        raise ValueError(f"unknown orbit-attitude model {name!r}; known: {', '.join(OA_MODELS)}") from None
