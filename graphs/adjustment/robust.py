"""Robust kernels (M-estimators) of an adjustment, on the norm of each observation's whitened
2-D residual (GTSAM's mEstimator, applied per collinearity factor)."""

from __future__ import annotations

from typing import Any, Protocol

import gtsam


class MEstimator(Protocol):
    """What the vectorised evaluation reads of a kernel: the weight w(u) and the loss rho(u) of
    a whitened norm u. GTSAM's mEstimator classes (Huber, Cauchy, Tukey) have both; the type
    information of their base class mEstimator.Base, the type of a kernel here, has neither."""

    def weight(self, error: float) -> float: ...

    def loss(self, error: float) -> float: ...


KERNELS: dict[str, tuple[Any, float]] = {            # name -> (constructor, default tuning constant in sigmas: 95 % efficiency)
    "huber": (gtsam.noiseModel.mEstimator.Huber, 1.345),
    "cauchy": (gtsam.noiseModel.mEstimator.Cauchy, 2.3849),
    "tukey": (gtsam.noiseModel.mEstimator.Tukey, 4.6851),
}


def kernel(name: str, c: float | None = None) -> gtsam.noiseModel.mEstimator.Base:
    """gtsam.noiseModel.mEstimator of `name` (huber, cauchy, tukey) with tuning constant c
    in whitened units (sigmas; default: 95 % asymptotic efficiency under Gaussian noise).
    Weights on the norm u of the whitened 2-D residual: Huber w = min(1, c/u);
    Cauchy w = 1 / (1 + (u/c)^2); Tukey w = (1 - (u/c)^2)^2 for u <= c, else 0."""
    if name not in KERNELS:
        raise ValueError(f"unknown robust kernel {name!r}; choose one of {', '.join(KERNELS)}")
    make, default = KERNELS[name]
    return make.Create(float(default if c is None else c))
