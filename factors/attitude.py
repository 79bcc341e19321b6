"""Attitude of the position-rotation models: omega, phi constant, kappa(tau) polynomial.

Seed 1 Eq. 19-20 and Table 2: omega = omega_0, phi = phi_0,
kappa = kappa_0 + d1 tau (+ d2 tau^2), tau = t - t_first_line [s]. The ON/P models name
the kappa coefficients a4, b4 (seed 1 Eq. 17, 23); the model is the same.
``evaluate(p, tau)`` returns the angles (N, 3) = (omega, phi, kappa) in radians,
d angles / d p (N, 3, n_p) and d angles / d tau (N, 3).
"""

import numpy as np


class KappaPolynomialAttitude:
    def __init__(self, degree, rate_names):
        if degree not in (1, 2) or len(rate_names) != degree:
            raise ValueError("kappa polynomial: degree 1 or 2 with one name per rate term")
        self.degree = degree
        self.names = ("omega", "phi", "kappa") + tuple(rate_names)
        self.units = ("rad", "rad", "rad", "rad/s", "rad/s2")[: 3 + degree]

    def initial(self, omega, phi, kappa):
        """Parameters of a constant attitude (rates zero)."""
        return np.concatenate([[omega, phi, kappa], np.zeros(self.degree)])

    def evaluate(self, p, tau):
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
