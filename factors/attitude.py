"""Attitude of the position-rotation models: omega, phi constant, kappa(tau) polynomial.

The PRISM paper, Eq. 19-20 and Table 2: omega = omega_0, phi = phi_0,
kappa = kappa_0 + d1 tau (+ d2 tau^2), tau = t - t_first_line [s]. The ON/P models name
the kappa coefficients a4, b4 (the PRISM paper (Rodrigues, Mitishita & Ferreira, "Orientação de
imagens PRISM-ALOS utilizando diferentes modelos de plataforma") Eq. 17, 23); the model is the
same.
``evaluate(p, tau)`` returns the angles (N, 3) = (omega, phi, kappa) in radians,
d angles / d p (N, 3, n_p) and d angles / d tau (N, 3).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt


class KappaPolynomialAttitude:
    def __init__(self, degree: int, rate_names: Sequence[str]) -> None:
        if degree not in (1, 2) or len(rate_names) != degree:
            raise ValueError("kappa polynomial: degree 1 or 2 with one name per rate term")
        self.degree = degree
        self.names = ("omega", "phi", "kappa") + tuple(rate_names)
        self.units = ("rad", "rad", "rad", "rad/s", "rad/s2")[: 3 + degree]

    def initial(self, omega: float, phi: float, kappa: float) -> np.ndarray:
        """Parameters of a constant attitude (rates zero)."""
        return np.concatenate([[omega, phi, kappa], np.zeros(self.degree)])

    def evaluate(self, p: np.ndarray, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)
        n = tau.shape[0]
        ang = np.empty((n, 3))
        ang[:, 0] = p[0]
        ang[:, 1] = p[1]
        powers = np.stack([tau**k for k in range(self.degree + 1)], -1)  # 1, tau, tau^2
        ang[:, 2] = powers @ p[2:]
        J = np.zeros((n, 3, len(self.names)))
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 2, 2:] = powers
        dk = p[3] + (2.0 * p[4] * tau if self.degree == 2 else 0.0)
        d_tau = np.zeros((n, 3))
        d_tau[:, 2] = dk
        return ang, J, d_tau


class RPYPolynomialAttitude:
    """Platform attitude of the orbit-attitude models: roll, pitch, yaw (rotations about the
    orbital x, y, z axes) as 2nd-order polynomials in tau (the calibration paper (Rodrigues,
    "Aspectos teóricos da calibração geométrica em órbita de sensores remotos imageadores
    lineares do tipo pushbroom") Eq. 29: R0, a7, b7, P0, a8,
    b8, Psi0, a9, b9). Eq. 32's attitude (R = R0, P = P0, Psi = Psi0 + d1 t + d2 t^2) is
    this model with roll1, roll2, pitch1, pitch2 fixed at zero.
    ``evaluate`` returns (roll, pitch, yaw) (N, 3), their Jacobian (N, 3, 9) and rate (N, 3).
    """

    names = ("roll0", "roll1", "roll2", "pitch0", "pitch1", "pitch2", "yaw0", "yaw1", "yaw2")
    units = ("rad", "rad/s", "rad/s2") * 3

    def initial(self, roll: float, pitch: float, yaw: float) -> np.ndarray:
        return np.array([roll, 0.0, 0.0, pitch, 0.0, 0.0, yaw, 0.0, 0.0])

    def evaluate(self, p: npt.ArrayLike, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)
        c = np.asarray(p, dtype=float).reshape(3, 3)
        basis = np.stack([np.ones_like(tau), tau, tau**2], -1)
        ang = basis @ c.T
        J = np.zeros(tau.shape + (3, 9))
        for k in range(3):
            J[:, k, 3 * k:3 * k + 3] = basis
        return ang, J, c[:, 1] + 2.0 * tau[:, None] * c[:, 2]
