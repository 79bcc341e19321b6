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

from __future__ import annotations

from collections.abc import Callable, Mapping

from typing import TYPE_CHECKING

import numpy as np

from .attitude import RPYPolynomialAttitude
from .exterior import Exterior, Need, Rates, angles_to_rotation, skew
from .mounting import MOUNTING, NAMES as MOUNTING_NAMES, boresight
from .orbital_frame import orbital_frame, orbital_frame_rates
from .platform_models import ATTITUDE, ECEF, TRAJECTORY
from .trajectory import KeplerTrajectory, OAPolynomialTrajectory

if TYPE_CHECKING:
    from .orbit_arc import ArcOATrajectory

    # a trajectory with position and velocity (``state``)
    OATrajectory = KeplerTrajectory | OAPolynomialTrajectory | ArcOATrajectory


class OrbitAttitudePlatform:
    frame = ECEF
    fixed_attitude: tuple[str, ...] = ()

    def __init__(self, name: str, trajectory: OATrajectory, attitude: RPYPolynomialAttitude | None = None) -> None:
        self.name = name
        self.trajectory = trajectory
        self.attitude = attitude or RPYPolynomialAttitude()

    @property
    def blocks(self) -> dict[str, tuple[str, ...]]:
        return {TRAJECTORY: self.trajectory.names, ATTITUDE: self.attitude.names, MOUNTING: MOUNTING_NAMES}

    takes_need = True            # exterior(..., need=) restricts the Jacobians (sensor_model)

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray,
                 need: Need | None = None) -> Exterior:
        """Exterior at times tau. `need`: optional {role: column indices} of the parameters
        to differentiate (sensor_model.residuals); then a role with no column is skipped and
        every role comes as exterior.Rates: camera-frame rotation rates omega (dR/ds =
        R [omega_s]x) and dX_S/ds of a few intermediate variables s, times ds/dp:
        - trajectory, s = the state (X, V): omega = B^T theta_s with B = R_P^O R_C^P and
          theta_s = vee(R_O^T dR_O/ds) (orbital_frame.orbital_frame_rates);
          dX_S/ds = [I, 0] - R_O [R_P^O d]x theta_s; ds/dp = (JX; JV);
        - attitude, s = (roll, pitch, yaw): omega = R_C^P^T eta with the body rates of
          R_Z R_Y R_X, eta = (e_x, R_X^T e_y, R_X^T R_Y^T e_z); dX_S/ds = -A [d]x eta;
        - mounting: omega = vee(R_C^P^T dR_C^P/db) for the boresight, dX_S/d(lever) = A.
        The time derivatives are not computed then (None)."""
        if need is None:
            return self._exterior(state, tau)
        tau = np.asarray(tau, dtype=float)

        def cols(role: str, size: int) -> np.ndarray:
            idx = need.get(role)
            return np.arange(size) if idx is None else np.asarray(idx, dtype=int)

        it = cols(TRAJECTORY, len(self.trajectory.names))
        if it.size:
            X, V, JX, JV, _, _ = self.trajectory.state(state[TRAJECTORY], tau)
        else:                                       # no trajectory column: no dX/dp, dV/dp
            X, V, _, _ = self.trajectory.motion(state[TRAJECTORY], tau)
        RO, theta = orbital_frame_rates(X, V)
        ang = self.attitude.evaluate(state[ATTITUDE], tau)
        RPO = _rotation_zyx(ang[0])
        n = X.shape[0]
        pM = np.asarray(state[MOUNTING], dtype=float)
        RCP, dRCP_db = boresight(pM)
        d = pM[3:]
        A = RO @ RPO
        B = RPO @ RCP
        lever = bool(np.any(d))
        jac: dict[str, tuple[np.ndarray | None, np.ndarray | None] | Rates] = {}
        if it.size:
            dXS = np.zeros((n, 3, 6))
            dXS[:, [0, 1, 2], [0, 1, 2]] = 1.0
            if lever:
                dXS -= RO @ skew(RPO @ d) @ theta
            jac[TRAJECTORY] = Rates(dXS, np.swapaxes(B, 1, 2) @ theta, np.concatenate([JX, JV], axis=1)[:, :, it])
        ia = cols(ATTITUDE, ang[1].shape[2])
        if ia.size:
            eta = _body_rates(ang[0])
            jac[ATTITUDE] = Rates(-A @ skew(d) @ eta if lever else None, RCP.T @ eta, ang[1][:, :, ia])
        im = cols(MOUNTING, 6)
        if im.size:
            w = np.zeros((n, 3, 6))
            w[:, :, :3] = np.stack([_vee(RCP.T @ dRCP_db[:, :, k]) for k in range(3)], axis=1)
            dXS = np.concatenate([np.zeros((n, 3, 3)), A], axis=2)
            jac[MOUNTING] = Rates(dXS[:, :, im], w[:, :, im], None)
        return Exterior(X + A @ d, A @ RCP, None, None, jac)

    def motion(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        """X_S, R and their time derivatives at times tau, no parameter Jacobian (jac empty):
        what the line rate of ground-to-image needs (sensor_model.ImageModel.motion). With
        the orbital-frame rates theta (orbital_frame_rates) and the body rates eta of
        R_P^O (_body_rates),
            dR_O/dtau = R_O [w_O]x,  w_O = theta (dX/dtau; dV/dtau),
            dR_P^O/dtau = R_P^O [w_P]x,  w_P = eta d(roll, pitch, yaw)/dtau,
            dA/dtau = R_O ([w_O]x R_P^O + R_P^O [w_P]x)  (A = R_O R_P^O),
            dR/dtau = dA/dtau R_C^P,  dX_S/dtau = dX/dtau + dA/dtau d
        (the time derivatives of _exterior, the calibration paper Eq. 23-28, without the
        (N, 3, 3, n) parameter derivatives)."""
        tau = np.asarray(tau, dtype=float)
        X, V, dX, dV = self.trajectory.motion(state[TRAJECTORY], tau)
        RO, theta = orbital_frame_rates(X, V)
        ang, _, dang = self.attitude.evaluate(state[ATTITUDE], tau)
        RPO = _rotation_zyx(ang)
        w_O = (theta @ np.concatenate([dX, dV], axis=1)[:, :, None])[:, :, 0]
        w_P = (_body_rates(ang) @ dang[:, :, None])[:, :, 0]
        pM = np.asarray(state[MOUNTING], dtype=float)
        RCP, _ = boresight(pM)
        d = pM[3:]
        A = RO @ RPO
        dA = RO @ (skew(w_O) @ RPO + RPO @ skew(w_P))
        return Exterior(X + A @ d, A @ RCP, dX + dA @ d, dA @ RCP)

    def _exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        """Every Jacobian in full, per parameter (exterior with need=None)."""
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


def _vee(S: np.ndarray) -> np.ndarray:
    """The vector of a skew-symmetric matrix (inverse of _skew)."""
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def _rotation_zyx(ang: np.ndarray) -> np.ndarray:
    """R_Z(a2) R_Y(a1) R_X(a0) (N, 3, 3) of angles (N, 3), in closed form."""
    cw, sw, cp, sp, ck, sk = (f(ang[:, i]) for i in range(3) for f in (np.cos, np.sin))
    R = np.empty((ang.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = ck * cp, ck * sp * sw - sk * cw, ck * sp * cw + sk * sw
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sk * cp, sk * sp * sw + ck * cw, sk * sp * cw - ck * sw
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sw, cp * cw
    return R


def _body_rates(ang: np.ndarray) -> np.ndarray:
    """eta (N, 3, 3): columns vee(R^T dR/d angle) of R = R_Z(a2) R_Y(a1) R_X(a0), i.e.
    e_x, R_X^T e_y, R_X^T R_Y^T e_z."""
    c0, s0, c1, s1 = np.cos(ang[:, 0]), np.sin(ang[:, 0]), np.cos(ang[:, 1]), np.sin(ang[:, 1])
    eta = np.zeros((ang.shape[0], 3, 3))
    eta[:, 0, 0] = 1.0
    eta[:, 1, 1], eta[:, 2, 1] = c0, -s0
    eta[:, 0, 2], eta[:, 1, 2], eta[:, 2, 2] = -s1, s0 * c1, c0 * c1
    return eta


def chain(dT: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(N, 3, 3, k) derivative chained with (N, k, p): (N, 3, 3, p), as batched matmul."""
    n, k = dT.shape[0], dT.shape[3]
    return (dT.reshape(n, 9, k) @ J).reshape(n, 3, 3, J.shape[2])


def right_multiply(dT: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(dT_p @ M) for every parameter p: dT (N, 3, 3, p), M (N, 3, 3) or (3, 3)."""
    Mb = M[:, None] if M.ndim == 3 else M
    return np.moveaxis(np.moveaxis(dT, 3, 1) @ Mb, 1, 3)


def left_multiply(M: np.ndarray, dT: np.ndarray) -> np.ndarray:
    """(M @ dT_p) for every parameter p: M (N, 3, 3), dT (N, 3, 3, p)."""
    return np.moveaxis(M[:, None] @ np.moveaxis(dT, 3, 1), 1, 3)


OA_MODELS: dict[str, Callable[[], OrbitAttitudePlatform]] = {
    "OA-P": lambda: OrbitAttitudePlatform("OA-P", OAPolynomialTrajectory()),
    "OA-K": lambda: OrbitAttitudePlatform("OA-K", KeplerTrajectory(j2=False)),
    "OA-J2": lambda: OrbitAttitudePlatform("OA-J2", KeplerTrajectory(j2=True)),
}
