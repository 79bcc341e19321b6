"""Platform trajectory models X_S(tau), tau = t - t_first_line [s], with Jacobians.

Each model has a parameter layout (``names``) and ``evaluate(p, tau)`` returning the
position (N, 3), d position / d p (N, 3, n_p) and d position / d tau (N, 3).

Kepler / J2 models (the PRISM paper (Rodrigues, Mitishita & Ferreira, "Orientação de imagens
PRISM-ALOS utilizando diferentes modelos de plataforma") Eq. 18, 19, 21; K1, K2, J2-1, J2-2),
in ECEF. Uniformly
accelerated motion with the acceleration evaluated once at the first line:
    X_S(tau) = X0 + u tau + 1/2 a tau^2,
    a = g(X0) - 2 Omega x u - Omega x (Omega x X0),  Omega = (0, 0, omega_E),
with g two-body (K) or two-body + J2 (J2) gravity (factors.gravity). Differences from the
printed equations, on purpose (docs/models.md): the PRISM paper Eq. 19 applies the 1/2 only to the
gravity term and Eq. 21 to none; Eq. 19/21 write +2 Omega u_x in the Y component (the
Coriolis term is -2 Omega u_x); Eq. 21 uses (1 - 5 Z^2/r^2) in the Z component of J2
(the exact form has 3 - 5 Z^2/r^2).

Polynomial model (the PRISM paper Eq. 16-17; ON1, ON2, P1, P2), in the object frame of the model:
    X_S = X0 + a1 tau + b1 tau^2,  Y_S = Y0 + a2 tau + b2 tau^2,  Z_S = Z0 + a3 tau + b3 tau^2.
The PRISM paper Eq. 17 writes the polynomial in the line L; pbcal uses tau = L dt (seconds), which
is the same model with the coefficients scaled by dt and dt^2 (a_k per line = a_k dt) and
keeps the normal equations well conditioned.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .gravity import FRAME_ACC_DV, FRAME_ACC_DX, frame_acceleration, gravity, gravity_gradient


class KeplerTrajectory:
    """Uniformly accelerated motion with two-body (j2=False) or two-body + J2 acceleration."""

    names = ("X0", "Y0", "Z0", "ux", "uy", "uz")
    units = ("m", "m", "m", "m/s", "m/s", "m/s")

    def __init__(self, j2: bool) -> None:
        self.j2 = bool(j2)

    def initial(self, X: npt.ArrayLike, V: npt.ArrayLike, A: npt.ArrayLike) -> np.ndarray:
        """Parameters from a state (X, V) at the first line (A unused: it follows from X, V)."""
        return np.concatenate([X, V])

    def translate(self, p: npt.ArrayLike, dX: npt.ArrayLike) -> np.ndarray:
        """Parameters of the same motion shifted by dX (initial-value helper)."""
        q = np.array(p, dtype=float)
        q[:3] += dX
        return q

    def acceleration(self, p: np.ndarray) -> np.ndarray:
        """Acceleration (3,) at the first line: gravity and the apparent accelerations at X0, u."""
        X0, u = p[:3], p[3:6]
        return gravity(X0, self.j2) + frame_acceleration(X0, u)

    def state(self, p: np.ndarray, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                 np.ndarray, np.ndarray, np.ndarray]:
        """Orbit-attitude form (the calibration paper (Rodrigues, "Aspectos teóricos da
        calibração geométrica em órbita de sensores remotos imageadores lineares do tipo
        pushbroom") Eq. 32): X(tau) as evaluate, V(tau) = u + a tau.
        Returns X, V, dX/dp, dV/dp (N, 3, 6), dX/dtau, dV/dtau (N, 3)."""
        tau = np.asarray(tau, dtype=float)
        X, JX, dX = self.evaluate(p, tau)
        a = self.acceleration(p)
        V = p[3:6] + tau[:, None] * a
        JV = np.empty_like(JX)
        JV[:, :, :3] = tau[:, None, None] * (gravity_gradient(p[:3], self.j2) + FRAME_ACC_DX)
        JV[:, :, 3:] = np.eye(3) + tau[:, None, None] * FRAME_ACC_DV
        return X, V, JX, JV, dX, np.broadcast_to(a, X.shape).copy()

    def motion(self, p: np.ndarray, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """X, V, dX/dtau, dV/dtau (N, 3 each): state() without the Jacobians."""
        X, V, _, _, dX, dV = self.state(p, tau)
        return X, V, dX, dV

    def evaluate(self, p: np.ndarray, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)
        X0, u = p[:3], p[3:6]
        a = self.acceleration(p)
        h = 0.5 * tau[:, None, None] ** 2
        X = X0 + tau[:, None] * u + 0.5 * tau[:, None] ** 2 * a
        J = np.empty(tau.shape + (3, 6))
        J[:, :, :3] = np.eye(3) + h * (gravity_gradient(X0, self.j2) + FRAME_ACC_DX)
        J[:, :, 3:] = tau[:, None, None] * np.eye(3) + h * FRAME_ACC_DV
        dX_dtau = u + tau[:, None] * a
        return X, J, dX_dtau


class PolynomialTrajectory:
    """Second-order polynomial per coordinate, parameters ordered as in the PRISM paper Table 2."""

    names = ("X0", "a1", "b1", "Y0", "a2", "b2", "Z0", "a3", "b3")
    units = ("m", "m/s", "m/s2") * 3

    def initial(self, X: npt.ArrayLike, V: npt.ArrayLike, A: npt.ArrayLike) -> np.ndarray:
        """Coefficients of the Taylor expansion X + V tau + A tau^2 / 2 at the first line."""
        return np.stack([X, V, 0.5 * np.asarray(A)], -1).reshape(9)

    def translate(self, p: npt.ArrayLike, dX: npt.ArrayLike) -> np.ndarray:
        """Coefficients of the same motion shifted by dX (initial-value helper)."""
        q = np.array(p, dtype=float)
        q[[0, 3, 6]] += dX
        return q

    def evaluate(self, p: npt.ArrayLike, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)
        c = np.asarray(p, dtype=float).reshape(3, 3)        # rows: axis; cols: 1, tau, tau^2
        basis = np.stack([np.ones_like(tau), tau, tau**2], -1)  # (N, 3)
        X = basis @ c.T
        J = np.zeros(tau.shape + (3, 9))
        for k in range(3):
            J[:, k, 3 * k:3 * k + 3] = basis
        dX_dtau = c[:, 1] + 2.0 * tau[:, None] * c[:, 2]
        return X, J, dX_dtau


class OAPolynomialTrajectory:
    """Orbit-attitude polynomial model of the calibration paper Eq. 29: position and velocity, each a
    2nd-order polynomial in tau per coordinate. Eq. 29's velocity coefficients are meant to
    be computed from orbit data beforehand and held fixed (Marcato Junior et al. 2011)."""

    names = PolynomialTrajectory.names + ("VX0", "a4", "b4", "VY0", "a5", "b5", "VZ0", "a6", "b6")
    units = PolynomialTrajectory.units + ("m/s", "m/s2", "m/s3") * 3

    def __init__(self) -> None:
        self._poly = PolynomialTrajectory()

    def initial(self, X: npt.ArrayLike, V: npt.ArrayLike, A: npt.ArrayLike) -> np.ndarray:
        """Taylor coefficients of position and velocity at the first line (no jerk)."""
        return np.concatenate([self._poly.initial(X, V, A), self._poly.initial(V, A, np.zeros(3))])

    def translate(self, p: npt.ArrayLike, dX: npt.ArrayLike) -> np.ndarray:
        q = np.array(p, dtype=float)
        q[:9] = self._poly.translate(q[:9], dX)
        return q

    def state(self, p: np.ndarray, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                 np.ndarray, np.ndarray, np.ndarray]:
        X, JXp, dX = self._poly.evaluate(p[:9], tau)
        V, JVp, dV = self._poly.evaluate(p[9:], tau)
        n = X.shape[0]
        JX = np.concatenate([JXp, np.zeros((n, 3, 9))], axis=2)
        JV = np.concatenate([np.zeros((n, 3, 9)), JVp], axis=2)
        return X, V, JX, JV, dX, dV

    def motion(self, p: np.ndarray, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """X, V, dX/dtau, dV/dtau (N, 3 each): state() without the Jacobians."""
        X, _, dX = self._poly.evaluate(p[:9], tau)
        V, _, dV = self._poly.evaluate(p[9:], tau)
        return X, V, dX, dV
