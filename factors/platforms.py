"""The platform protocol and the one registry of platform models.

A platform composes the exterior orientation of an image from its parameter blocks:

    name            model name, e.g. "K1", "OA-J2"
    frame           ECEF or LOCAL (the object frame its trajectory is written in)
    blocks          {role: parameter names} of the blocks it reads from the state
    fixed_attitude  attitude parameters held at their nominal values (absolute constraints)
    trajectory      the trajectory model (``initial(X, V, A)``, ``translate``), when it has one
    exterior(state, tau) -> factors.exterior.Exterior: X_S, R, their time derivatives and
                    their Jacobians per block

Registered models, by family:

- position-rotation (Rodrigues, Mitishita & Ferreira, "Orientação de imagens PRISM-ALOS
  utilizando diferentes modelos de plataforma", section 5.1): K1, K2, J2-1, J2-2 (ECEF),
  ON1, ON2, P1, P2 (local geodetic frame) -- factors.platform_models;
- orbit-attitude (the calibration paper, Eq. 23-33): OA-P, OA-K, OA-J2 --
  factors.orbit_attitude.

Platforms built from data rather than by name (a view of a propagated orbit arc, a vendor
product's ephemeris and attitude with correction blocks) follow the same protocol and are
made by their own constructors (scenarios.triplet.arc_platform, factors.ephemeris).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np

from .exterior import Exterior
from .orbit_attitude import OA_MODELS
from .platform_models import PLATFORM_MODELS

POSITION_ROTATION, ORBIT_ATTITUDE = "position-rotation", "orbit-attitude"


class Platform(Protocol):
    """The platform protocol (module docstring): what the sensor model, the assembler and the
    readers use of a platform. Read-only attributes, so a frozen dataclass, a class attribute
    and a property all follow it. Not part of it, read with getattr where a platform may have
    them: ``trajectory`` (models with a trajectory), ``takes_need`` (True when ``exterior``
    takes ``need=``, {role: column indices}, and restricts its Jacobians to those columns) and
    ``motion(state, tau)`` (the exterior with its time derivatives and no parameter Jacobian:
    sensor_model.ImageModel.motion)."""

    @property
    def name(self) -> str: ...

    @property
    def frame(self) -> str: ...

    @property
    def blocks(self) -> Mapping[str, tuple[str, ...]]: ...

    @property
    def fixed_attitude(self) -> tuple[str, ...]: ...

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        """X_S, R, their time derivatives and Jacobians per block role at times tau (N,) [s]."""
        ...


# name -> (family, factory)
PLATFORMS: dict[str, tuple[str, Callable[[], Platform]]] = {**{n: (POSITION_ROTATION, (lambda m=m: m)) for n, m in PLATFORM_MODELS.items()},
             **{n: (ORBIT_ATTITUDE, f) for n, f in OA_MODELS.items()}}


def platform(name: str) -> Platform:
    """A new instance of the registered platform model `name`."""
    try:
        return PLATFORMS[name][1]()
    except KeyError:
        raise ValueError(f"unknown platform model {name!r}; known models: {', '.join(PLATFORMS)}") from None


def family(name: str) -> str:
    """POSITION_ROTATION or ORBIT_ATTITUDE for a registered model name."""
    platform(name)
    return PLATFORMS[name][0]


def models_of(fam: str) -> tuple[str, ...]:
    """Names of the registered models of one family, in registry order."""
    return tuple(n for n, (f, _) in PLATFORMS.items() if f == fam)
