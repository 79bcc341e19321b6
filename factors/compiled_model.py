"""The compiled model evaluation: ImageModel residuals and Jacobians in numba kernels.

sensor_model.ImageModel._residuals hands an evaluation here when `applies(model)`: the
orbit-attitude platform (factors.orbit_attitude.OrbitAttitudePlatform with the roll, pitch,
yaw polynomials of factors.attitude.RPYPolynomialAttitude and any of its trajectories: a
shared orbit arc (factors.orbit_arc.ArcOATrajectory, its interpolation of state and
state-transition matrix compiled too), the Kepler / J2 or polynomial trajectories (state and
Jacobian from their numpy code)) with the focal-plane interior orientation
(factors.interior.InteriorModel, any CCD layout, staggered included). The result is that of
the numpy path (the same equations, tests/test_compiled_model.py compares every block to
1e-12); other platforms and interiors (position-rotation models, jitter, a further band's
interior, vendor products) take the numpy path unchanged. The images of one camera on one
orbit arc are evaluated together, in one kernel call per Values (`arc_residuals`,
factors.collinearity_factor.ArcImages): the fixed cost of a call is paid once per arc and
camera, not per image.

The switch: `ENABLED` (module-level; False when the environment variable PBCAL_NUMPY is 1
at import) selects the numpy path for everything (docs/architecture.md).

numba is imported on the first compiled evaluation, never at the import of pbcal (the
kernels, factors.model_kernels, are compiled then and cached on disk). Before that import,
NUMBA_CACHE_DIR is set, when unset, to $XDG_CACHE_HOME/pbcal/numba (~/.cache/pbcal/numba),
so that numba never tries to write into a read-only package folder.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .attitude import RPYPolynomialAttitude
from .domain import ModelDomainError
from .exterior import Need
from .interior import CCD, INTERIOR, MAX_DELTA, InteriorModel
from .mounting import MOUNTING
from .orbit_arc import ArcOATrajectory
from .orbit_attitude import OrbitAttitudePlatform
from .platform_models import ATTITUDE, TRAJECTORY

ENABLED = os.environ.get("PBCAL_NUMPY", "") != "1"

_kernels: ModuleType | None = None


def user_cache() -> None:
    """numba's disk cache in $XDG_CACHE_HOME/pbcal/numba (~/.cache/pbcal/numba) unless
    NUMBA_CACHE_DIR is set: called before numba is imported by any of pbcal's kernels (these
    and graphs.adjustment.schur_kernels), so that numba never tries a read-only package folder."""
    if not os.environ.get("NUMBA_CACHE_DIR"):
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        os.environ["NUMBA_CACHE_DIR"] = str(Path(base) / "pbcal" / "numba")


def kernels() -> ModuleType:
    """factors.model_kernels, imported (numba with it) on first use, the disk cache of numba
    in a user folder unless NUMBA_CACHE_DIR is set."""
    global _kernels
    if _kernels is None:
        user_cache()
        from . import model_kernels
        _kernels = model_kernels
    return _kernels


def prepare() -> None:
    """Import numba and load (from its disk cache) or compile every kernel now, by a call on
    empty inputs: the fixed cost of the first compiled evaluation of a process (import, LLVM
    set-up, cache load), for a caller that times the evaluations after it (bench/strip.py)."""
    k = kernels()
    e1, e2, e3 = np.empty(0), np.empty((0, 2)), np.empty((0, 2, 0))
    e6, none = np.empty((0, 6)), np.zeros(0, dtype=np.int64)
    k.arc_states(np.empty((0, 6, 21)), np.zeros(2), e1, e6, np.empty((0, 6, 6)))
    k.oa_rows(e6, np.empty((0, 6, 6)), e1, np.zeros(1, dtype=np.int64), np.empty((0, 9)), e6, np.empty((0, 3)), 1.0,
              none, e1, e1, e1, 1, 1.0, np.empty((0, 10)), np.empty((0, 1, 7)), MAX_DELTA,
              none, none, none, none, none, e2, np.empty((0, 2, 3)), e3, e3, e3, e3, e3)


class _Model(Protocol):
    """What this module reads of a sensor_model.ImageModel (which imports this module)."""

    @property
    def platform(self) -> object: ...

    @property
    def interior(self) -> object: ...


def covers(model: _Model) -> bool:
    """True when the kernels can evaluate this model (module docstring)."""
    platform = model.platform
    return (type(platform) is OrbitAttitudePlatform and type(platform.attitude) is RPYPolynomialAttitude
            and type(model.interior) is InteriorModel)


def applies(model: _Model) -> bool:
    """True when an evaluation of this model takes the compiled path: ENABLED and covers."""
    return ENABLED and covers(model)


def _columns(need: Need | None, role: str, size: int) -> np.ndarray:
    """The columns of `role` to differentiate (sensor_model.ImageModel._residuals `need`)."""
    idx = None if need is None else need.get(role)
    return np.arange(size) if idx is None else np.asarray(idx, dtype=np.int64)


def _table(states: Sequence[Mapping[str, np.ndarray]], role: str) -> np.ndarray:
    """The full vectors of `role` of several images stacked (n_img, ...), float64, contiguous."""
    return np.ascontiguousarray(np.stack([np.asarray(st[role], dtype=float) for st in states]))


Evaluation = tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]


def residuals(model: _Model, state: Mapping[str, np.ndarray], tau: np.ndarray, ccd: npt.ArrayLike,
              C: npt.ArrayLike, X: npt.ArrayLike, need: Need | None) -> Evaluation:
    """ImageModel._residuals of a covered model (covers) at line times tau: residuals (N, 2),
    the point Jacobian (N, 2, 3) and the Jacobians {TRAJECTORY, ATTITUDE, MOUNTING, INTERIOR,
    CCD: (N, 2, n)}, each in its `need` columns (a role given no column is absent).
    ModelDomainError as the numpy path: a point behind the camera, a CCD bending angle
    outside the model's range, a time outside an orbit arc's span."""
    platform = model.platform
    assert isinstance(platform, OrbitAttitudePlatform)
    traj = platform.trajectory
    n = tau.shape[0]
    if isinstance(traj, ArcOATrajectory):
        view = traj.view
        t = view.propagator.check_times(tau, view.t_start, view.t_end, view.offset, "tau")
        return arc_residuals(model, [state], t, tau, np.array([0, n]), ccd, C, X, need)
    Xo, Vo, JX, JV, _, _ = traj.state(np.asarray(state[TRAJECTORY], dtype=float), tau)
    S, STM = np.concatenate([Xo, Vo], axis=1), np.ascontiguousarray(np.concatenate([JX, JV], axis=1))
    return _rows(model, lambda i0, i1: (S[i0:i1], STM[i0:i1]), STM.shape[2], [state], tau, np.array([0, n]),
                 ccd, C, X, need)


def arc_residuals(model: _Model, states: Sequence[Mapping[str, np.ndarray]], t: np.ndarray, tau: np.ndarray,
                  starts: np.ndarray, ccd: npt.ArrayLike, C: npt.ArrayLike, X: npt.ArrayLike,
                  need: Need | None) -> Evaluation:
    """`residuals` of the observations of several images of one camera on one orbit arc
    (the platform of `model`, ArcOATrajectory, whose propagator they share), with one
    trajectory state (states[0][TRAJECTORY]): image k has the observations
    starts[k]:starts[k + 1], its parameters in states[k]; observation i is at line time
    tau[i] and arc time t[i] (within its image's span, checked by the caller)."""
    platform = model.platform
    assert isinstance(platform, OrbitAttitudePlatform) and isinstance(platform.trajectory, ArcOATrajectory)
    sol = platform.trajectory.view.propagator.solution(states[0][TRAJECTORY])
    m = min(CHUNK, t.shape[0])
    S, STM = np.empty((m, 6)), np.empty((m, 6, 6))

    def states_at(i0: int, i1: int) -> tuple[np.ndarray, np.ndarray]:
        kernels().arc_states(sol.coef, sol.nodes, t[i0:i1], S[:i1 - i0], STM[:i1 - i0])
        return S[:i1 - i0], STM[:i1 - i0]
    return _rows(model, states_at, 6, states, tau, starts, ccd, C, X, need)


CHUNK = 4096      # observations per kernel call: the states and STMs of a chunk stay in the cache


def _rows(model: _Model, states_at: Callable[[int, int], tuple[np.ndarray, np.ndarray]], n_T: int,
          states: Sequence[Mapping[str, np.ndarray]], tau: np.ndarray, starts: np.ndarray, ccd: npt.ArrayLike,
          C: npt.ArrayLike, X: npt.ArrayLike, need: Need | None) -> Evaluation:
    """The kernel model_kernels.oa_rows on chunks of CHUNK observations, at the states S (n, 6)
    and STMs (n, 6, n_T) of rows i0:i1 given by states_at(i0, i1) -> residuals."""
    interior = model.interior
    assert isinstance(interior, InteriorModel)
    k = kernels()
    n = tau.shape[0]
    layout = interior.camera.layout
    cols = {role: _columns(need, role, size) for role, size in
            ((TRAJECTORY, n_T), (ATTITUDE, 9), (MOUNTING, 6), (INTERIOR, 10), (CCD, 7))}
    r, J_X = np.empty((n, 2)), np.empty((n, 2, 3))
    J = {role: np.empty((n, 2, c.size)) for role, c in cols.items()}
    tables = (_table(states, ATTITUDE), _table(states, MOUNTING), _table(states, INTERIOR), _table(states, CCD))
    X, ccd, C = np.asarray(X, dtype=float), np.asarray(ccd, dtype=np.int64), np.asarray(C, dtype=float)
    first_column = np.asarray(layout.first_column, dtype=float)
    first_detector = np.asarray(layout.first_detector, dtype=float)
    status = 0
    for i0 in range(0, n, CHUNK):
        i1 = min(n, i0 + CHUNK)
        S, STM = states_at(i0, i1)
        status |= k.oa_rows(S, STM, tau[i0:i1], np.clip(starts - i0, 0, i1 - i0), tables[0], tables[1], X[i0:i1],
                            interior.focal_length, ccd[i0:i1], C[i0:i1], first_column, first_detector,
                            layout.n_detectors, layout.pixel_size, tables[2], tables[3], MAX_DELTA,
                            cols[TRAJECTORY], cols[ATTITUDE], cols[MOUNTING], cols[INTERIOR], cols[CCD],
                            r[i0:i1], J_X[i0:i1], *(Jr[i0:i1] for Jr in J.values()))
    if status & k.BEHIND_CAMERA:
        raise ModelDomainError("ground point behind the camera (check the initial orientation)")
    if status & k.BENDING_RANGE:
        raise ModelDomainError(f"CCD bending angle above {MAX_DELTA} rad: outside the model's range")
    return r, J_X, {role: Jr for role, Jr in J.items() if Jr.shape[2]}
