"""Zonal gravity beyond J2: the J3 and J4 terms of the geopotential, with their gradient.

    U_n(X) = -(GM / r) J_n (a_e / r)^n P_n(sin phi),   g_n = grad U_n,   G_n = d g_n / d X

(P_n the Legendre polynomial, sin phi = Z / r, a_e and GM of factors.constants; J3, J4
EGM96). With P_n(s) = sum_k a_k s^k, s = Z / r, each U_n is a sum of monomials
c Z^k q^(-m) in q = |X|^2 (m = (n + 1 + k) / 2); U is evaluated as F(q, Z) with its
partial derivatives and assembled by the chain rule (dq/dX = 2 X). Used by the orbit-arc
propagator (factors.orbit_arc) when j3_j4 is set.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
from numpy.polynomial import legendre

from .constants import A_E, GM, J3, J4

ZONALS_J3_J4 = {3: J3, 4: J4}


_ZONAL_TERMS: dict[tuple[tuple[int, float], ...], tuple[tuple[float, int, float], ...]] = {}


def _zonal_terms(coefficients: Mapping[int, float]) -> tuple[tuple[float, int, float], ...]:
    """The monomials of the zonal terms {n: J_n}, built once per set of coefficients."""
    key = tuple(sorted(coefficients.items()))
    terms = _ZONAL_TERMS.get(key)
    if terms is None:
        terms = _ZONAL_TERMS[key] = _make_zonal_terms(key)
    return terms


def _make_zonal_terms(coefficients: tuple[tuple[int, float], ...]) -> tuple[tuple[float, int, float], ...]:
    """Monomials c Z^k q^(-m), q = |X|^2, of the zonal potential
    U_n = -GM J_n a_e^n P_n(Z / r) / r^(n + 1)  (sign of docs/models.md: U = GM/r [1 - sum J_n ...])."""
    terms: list[tuple[float, int, float]] = []
    for n, Jn in coefficients:
        a = legendre.leg2poly([0.0] * n + [1.0])        # P_n(s) = sum_k a_k s^k
        for k, ak in enumerate(a):
            if ak != 0.0:
                terms.append((float(-GM * Jn * A_E**n * ak), k, 0.5 * (n + 1 + k)))
    return tuple(terms)


def _zonal_partials(X: npt.ArrayLike, coefficients: Mapping[int, float]) -> tuple[np.ndarray, ...]:
    """U = F(q, Z), q = |X|^2: F_q, F_Z, F_qq, F_qZ, F_ZZ at X (..., 3) (named Fq, Fz, ...)."""
    X = np.asarray(X, dtype=float)
    q = np.sum(X * X, axis=-1)
    z = X[..., 2]
    Fq = Fz = Fqq = Fqz = Fzz = 0.0
    for c, k, m in _zonal_terms(coefficients):
        zk = c * z**k
        qm = q ** (-m)
        Fq = Fq - m * zk * qm / q
        Fqq = Fqq + m * (m + 1) * zk * qm / (q * q)
        if k >= 1:
            zk1 = c * k * z ** (k - 1)
            Fz = Fz + zk1 * qm
            Fqz = Fqz - m * zk1 * qm / q
        if k >= 2:
            Fzz = Fzz + c * k * (k - 1) * z ** (k - 2) * qm
    b = np.broadcast_to
    shape = q.shape
    return tuple(b(np.asarray(f, dtype=float), shape) for f in (Fq, Fz, Fqq, Fqz, Fzz))


def _assemble(X: np.ndarray, Fq: np.ndarray, Fz: np.ndarray, Fqq: np.ndarray, Fqz: np.ndarray, Fzz: np.ndarray,
              *, acc: bool, grad: bool) -> list[np.ndarray]:
    out = []
    if acc:
        a = 2.0 * Fq[..., None] * X
        a[..., 2] += Fz
        out.append(a)
    if grad:
        e = lambda f: np.asarray(f)[..., None, None]   # noqa: E731
        G = 2.0 * e(Fq) * np.eye(3) + 4.0 * e(Fqq) * (X[..., :, None] * X[..., None, :])
        cross = e(2.0 * Fqz) * X[..., :, None]
        G[..., :, 2] += cross[..., :, 0]
        G[..., 2, :] += cross[..., :, 0]
        G[..., 2, 2] += Fzz
        out.append(G)
    return out


def zonal_gravity(X: npt.ArrayLike, coefficients: Mapping[int, float] = ZONALS_J3_J4) -> np.ndarray:
    """Acceleration (..., 3) of the zonal terms {n: J_n} at ECEF positions X (..., 3):
    a = grad U = 2 F_q X + F_z e_z  for U = F(|X|^2, z)."""
    X = np.asarray(X, dtype=float)
    return _assemble(X, *_zonal_partials(X, coefficients), acc=True, grad=False)[0]


def zonal_gravity_gradient(X: npt.ArrayLike, coefficients: Mapping[int, float] = ZONALS_J3_J4) -> np.ndarray:
    """d zonal_gravity / d X (..., 3, 3) (symmetric):
    2 F_q I + 4 F_qq X X^T + 2 F_qz (X e_z^T + e_z X^T) + F_zz e_z e_z^T."""
    X = np.asarray(X, dtype=float)
    return _assemble(X, *_zonal_partials(X, coefficients), acc=False, grad=True)[0]


def zonal_gravity_and_gradient(X: npt.ArrayLike,
                               coefficients: Mapping[int, float] = ZONALS_J3_J4) -> tuple[np.ndarray, ...]:
    """(zonal_gravity, zonal_gravity_gradient) at X, sharing the work."""
    X = np.asarray(X, dtype=float)
    return tuple(_assemble(X, *_zonal_partials(X, coefficients), acc=True, grad=True))


