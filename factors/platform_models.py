"""The eight position-rotation platform models of the PRISM paper (Rodrigues, Mitishita &
Ferreira, "Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma")
(section 5.1, Table 2).

| model      | trajectory                  | attitude                | object frame |
|------------|-----------------------------|-------------------------|--------------|
| K1, K2     | Kepler (two-body), ECEF     | omega, phi, kappa, d1(, d2) | ECEF     |
| J2-1, J2-2 | Kepler + J2, ECEF           | omega, phi, kappa, d1(, d2) | ECEF     |
| ON1, ON2   | 2nd-order polynomial        | kappa, a4(, b4); omega, phi fixed | local geodetic |
| P1, P2     | 2nd-order polynomial        | omega, phi, kappa, a4(, b4) | local geodetic |

ON1/ON2 fix omega and phi by absolute constraints at the nominal view (0 for nadir,
the view tilt for an inclined camera). Local geodetic frame: topocentric E, N, U with
origin at the mean of the GCPs (the PRISM paper section 5.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .attitude import KappaPolynomialAttitude
from .exterior import Exterior, position_rotation
from .trajectory import KeplerTrajectory, PolynomialTrajectory

ECEF, LOCAL = "ecef", "local"
TRAJECTORY, ATTITUDE = "trajectory", "attitude"


@dataclass(frozen=True)
class PlatformModel:
    name: str
    trajectory: KeplerTrajectory | PolynomialTrajectory
    attitude: KappaPolynomialAttitude
    frame: str                      # ECEF or LOCAL
    fixed_attitude: tuple[str, ...] = ()   # attitude parameters held at their nominal values

    @property
    def blocks(self) -> dict[str, tuple[str, ...]]:
        """Parameter layout of the platform: role -> parameter names."""
        return {TRAJECTORY: self.trajectory.names, ATTITUDE: self.attitude.names}

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        return position_rotation(self.trajectory, self.attitude, state[TRAJECTORY], state[ATTITUDE], tau,
                                 TRAJECTORY, ATTITUDE)


def _pr(name: str, trajectory: KeplerTrajectory | PolynomialTrajectory, degree: int, frame: str,
        rate_names: tuple[str, ...], fixed: tuple[str, ...] = ()) -> PlatformModel:
    return PlatformModel(name, trajectory, KappaPolynomialAttitude(degree, rate_names), frame, fixed)


PLATFORM_MODELS: dict[str, PlatformModel] = {
    "K1": _pr("K1", KeplerTrajectory(j2=False), 1, ECEF, ("d1",)),
    "K2": _pr("K2", KeplerTrajectory(j2=False), 2, ECEF, ("d1", "d2")),
    "J2-1": _pr("J2-1", KeplerTrajectory(j2=True), 1, ECEF, ("d1",)),
    "J2-2": _pr("J2-2", KeplerTrajectory(j2=True), 2, ECEF, ("d1", "d2")),
    "ON1": _pr("ON1", PolynomialTrajectory(), 1, LOCAL, ("a4",), ("omega", "phi")),
    "ON2": _pr("ON2", PolynomialTrajectory(), 2, LOCAL, ("a4", "b4"), ("omega", "phi")),
    "P1": _pr("P1", PolynomialTrajectory(), 1, LOCAL, ("a4",)),
    "P2": _pr("P2", PolynomialTrajectory(), 2, LOCAL, ("a4", "b4")),
}
