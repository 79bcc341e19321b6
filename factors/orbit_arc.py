"""Orbit-arc trajectory: one ECEF state at an epoch, propagated numerically, shared by images.

Images of a strip that share one orbit share one variable, the ECEF state
p = (X0, Y0, Z0, VX0, VY0, VZ0) at an epoch t = 0 (seconds). The position at any arc time t
follows from the equations of motion in the rotating Earth-fixed frame (docs/models.md)

    dX/dt = V,   dV/dt = a(X, V) = g(X) + FRAME_ACC_DX X + FRAME_ACC_DV V,

g two-body + J2 (exact form, factors.gravity.gravity; two-body only with j2=False), optionally
+ J3 + J4 (factors.zonal_gravity). The frame term is factors.gravity.frame_acceleration, which is
linear in (X, V) and therefore equal to FRAME_ACC_DX X + FRAME_ACC_DV V (tested). The
Jacobian is the state-transition matrix Phi(t) = d state(t) / d p from the variational equations

    dPhi/dt = [[0, I], [G(X) + FRAME_ACC_DX, FRAME_ACC_DV]] Phi,   Phi(0) = I,

G = factors.gravity.gravity_gradient (+ the J3/J4 gradient); d position / d p = Phi[:3].

Numerics (measured with bench/orbit_arc.py and tests/test_orbit_arc.py, ALOS-like orbit):
- state and Phi (the 6 x 7 matrix [state | Phi], 42 equations) are integrated together with
  fixed-step explicit Runge-Kutta of order 8 (the 12-stage Dormand-Prince 8(5,3) tableau of
  DOP853, as in scipy.integrate, embedded below), steps <= max_step (30 s) on a grid from the
  epoch to both ends of the arc. Fixed steps make the propagation a smooth function of p, and
  since an explicit RK scheme commutes with differentiation, the Phi carried along is the
  exact derivative of the computed positions (no step-size control to differ between p and
  p + dp);
- between grid nodes, each of the 21 values [X | Phi_X] is a quintic Hermite interpolant of
  its value, rate ([V | Phi_V]) and second rate ([a | d a/d p], from the equations above) at the
  two nodes. Interpolation is linear in the node data, so d X/d p stays the exact derivative
  of the returned X, and d X/d tau is the derivative of the same interpolant (the velocity to
  ~1e-8 m/s). Position error over a 120 s arc: ~2e-7 m (interpolation at 30 s nodes; the RK8
  nodes themselves agree with an rtol 1e-13 DOP853 reference to its own ~1e-7 m level).

Sharing: an OrbitArcPropagator covers the whole arc [t_start, t_end] and caches the
integration of the last few p, keyed on the exact bytes of p (float64), so every image view
(OrbitArcTrajectory, one per image, with its own offset = t_first_line - epoch) over the same
variable triggers one integration per p, whichever view asks first:

    arc = OrbitArcPropagator(t_start, t_end)                 # the strip's orbit variable
    views = [arc.trajectory(offset=t0_k, t_start=t0_k - 1, t_end=t0_k + T_k + 1) for ...]
    X, dX_dp, dX_dtau = views[k].evaluate(p, tau)             # tau from image k's first line

A view validates tau against its own span [t_start, t_end] (arc time, with TIME_SLACK = 1 ns
for rounding in offset + tau); pad the span for the line searches of ground-to-image.
Constructing OrbitArcTrajectory without `propagator` makes a private propagator for a single
image.

J3, J4 are EGM96 values (factors.constants; from the same ALOS-like state, 120 s later: J3 moves the position by 0.19 m, J4 by
0.11 m, both together by 0.17 m). The simulator
(scenarios.orbit) uses two-body + J2, hence j3_j4=False by default.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np
import numpy.typing as npt

from .constants import J3, J4
from .domain import ModelDomainError
from .gravity import FRAME_ACC_DV, FRAME_ACC_DX, gravity, gravity_gradient
from .zonal_gravity import ZONALS_J3_J4, zonal_gravity, zonal_gravity_and_gradient, zonal_gravity_gradient

__all__ = ["J3", "J4", "ZONALS_J3_J4", "OrbitArcPropagator", "OrbitArcTrajectory", "ArcOATrajectory",
           "zonal_gravity", "zonal_gravity_gradient", "zonal_gravity_and_gradient"]
TIME_SLACK = 1e-9         # [s] times this far outside a span are accepted (rounding of offset + tau)


# --------------------------------------------------------------------------- RK8 tableau
# Dormand & Prince (1980) 8th-order 12-stage weights of DOP853 (Hairer, Norsett, Wanner, Solving
# ODE I), the values of scipy.integrate._ivp.dop853_coefficients (A[:12, :12], B), nonzeros only.
# The equations of motion are autonomous in ECEF, so the nodes C are not needed.
_DOP853_A_ROWS = (
    (),
    ((0, 0.05260015195876773),),
    ((0, 0.0197250569845379), (1, 0.0591751709536137)),
    ((0, 0.02958758547680685), (2, 0.08876275643042054)),
    ((0, 0.2413651341592667), (2, -0.8845494793282861), (3, 0.924834003261792)),
    ((0, 0.037037037037037035), (3, 0.17082860872947386), (4, 0.12546768756682242)),
    ((0, 0.037109375), (3, 0.17025221101954405), (4, 0.06021653898045596), (5, -0.017578125)),
    ((0, 0.03709200011850479), (3, 0.17038392571223998), (4, 0.10726203044637328),
     (5, -0.015319437748624402), (6, 0.008273789163814023)),
    ((0, 0.6241109587160757), (3, -3.3608926294469414), (4, -0.868219346841726),
     (5, 27.59209969944671), (6, 20.154067550477894), (7, -43.48988418106996)),
    ((0, 0.47766253643826434), (3, -2.4881146199716677), (4, -0.590290826836843),
     (5, 21.230051448181193), (6, 15.279233632882423), (7, -33.28821096898486),
     (8, -0.020331201708508627)),
    ((0, -0.9371424300859873), (3, 5.186372428844064), (4, 1.0914373489967295),
     (5, -8.149787010746927), (6, -18.52006565999696), (7, 22.739487099350505),
     (8, 2.4936055526796523), (9, -3.0467644718982196)),
    ((0, 2.273310147516538), (3, -10.53449546673725), (4, -2.0008720582248625),
     (5, -17.9589318631188), (6, 27.94888452941996), (7, -2.8589982771350235),
     (8, -8.87285693353063), (9, 12.360567175794303), (10, 0.6433927460157636)),
)
_DOP853_B = (0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003,
             -5.801203960010585, 0.3111643669578199, -0.1521609496625161, 0.20136540080403034,
             0.04471061572777259)


def _finite_float(x: float, what: str) -> float:
    x = float(x)
    if not np.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x}")
    return x


# --------------------------------------------------------------------------- solution
class _ArcSolution:
    """State + STM of one p on the node grid, as quintic Hermite pieces per node interval.

    coef[j] (6, 21): coefficients of s^0..s^5, s = (t - nodes[j]) / h[j] in [0, 1], of the 21
    values [X | Phi_X] (3 x 7, row-major) on interval j."""

    _X_COLUMNS = [0, 7, 14]                      # X, Y, Z among the 21 values

    def __init__(self, nodes: np.ndarray, Y: np.ndarray, dY: np.ndarray) -> None:
        self.nodes = nodes                       # (K,)
        self.h = np.diff(nodes)                  # (K-1,)
        hh = self.h[:, None, None]
        y0, y1 = Y[:-1, :3], Y[1:, :3]           # [X | Phi_X]
        d0, d1 = hh * Y[:-1, 3:], hh * Y[1:, 3:]   # h [V | Phi_V]
        q0, q1 = hh**2 * dY[:-1, 3:], hh**2 * dY[1:, 3:]   # h^2 [a | da/dp]
        D = y1 - y0 - d0 - 0.5 * q0
        E = d1 - d0 - q0
        F = q1 - q0
        c = np.stack([y0, d0, 0.5 * q0, 10 * D - 4 * E + 0.5 * F, -15 * D + 7 * E - F,
                      6 * D - 3 * E + 0.5 * F], axis=1)
        self.coef = c.reshape(len(self.h), 6, 21)
        k = np.arange(6.0)[:, None]
        self.dcoef = np.ascontiguousarray(self.coef[:, 1:] * k[1:])               # d/ds
        self.ddcoef_X = np.ascontiguousarray((self.coef[:, 2:] * (k[2:] * k[1:5]))[:, :, self._X_COLUMNS])
        self.coef_X = np.ascontiguousarray(self.coef[:, :, self._X_COLUMNS])
        self.node_states = Y                     # (K, 6, 7) [state | Phi] at the nodes

    def interpolate(self, t: np.ndarray, n_deriv: int, stm_rates: bool = True,
                    stm: bool = True) -> list[np.ndarray]:
        """[X | Phi_X] (N, 3, 7) and its first n_deriv (0-2) time derivatives at times t (N,):
        the first (N, 3, 7), or (N, 3) (velocity only) with stm_rates=False; the second (N, 3)
        (acceleration only). stm=False: no STM at all, X (N, 3) and its derivatives (N, 3).

        Per node interval j, [powers of s] (n_j, 6) @ coef[j] (6, 21): one matrix product per
        interval on contiguous rows (times grouped by interval, unless they come sorted)."""
        nodes, h = self.nodes, self.h
        i = np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, len(h) - 1)
        order = None
        if i.size > 1 and np.any(i[1:] < i[:-1]):
            order = np.argsort(i.astype(np.int32), kind="stable")
            i, t = i[order], t[order]
        s = (t - nodes[i]) / h[i]
        S = np.empty((s.size, 6))                 # powers s^0 .. s^5
        S[:, 0] = 1.0
        S[:, 1] = s
        for m in range(2, 6):
            S[:, m] = S[:, m - 1] * s
        cols = slice(None) if stm_rates and stm else self._X_COLUMNS
        polys = [(self.coef if stm else self.coef_X, S), (self.dcoef[:, :, cols], S[:, :5]), (self.ddcoef_X, S[:, :4])]
        polys = polys[:n_deriv + 1]
        out = [np.empty((s.size, c.shape[2])) for c, _ in polys]
        ends = np.cumsum(np.bincount(i, minlength=len(h)))
        for j in np.flatnonzero(np.diff(ends, prepend=0)):
            rows = slice(ends[j - 1] if j else 0, ends[j])
            for o, (c, Sd) in zip(out, polys):
                np.matmul(Sd[rows], c[j], out=o[rows])
        if n_deriv >= 1:
            scale = 1.0 / h[i]
            out[1] *= scale[:, None]
            if n_deriv >= 2:
                out[2] *= (scale * scale)[:, None]
        if order is not None:
            for k, o in enumerate(out):
                out[k] = np.empty_like(o)
                out[k][order] = o
        return [o.reshape(s.size, 3, -1) if o.shape[1] == 21 else o for o in out]


# --------------------------------------------------------------------------- propagator
class OrbitArcPropagator:
    """Propagation of the epoch state p over the arc [t_start, t_end] (s from the epoch), with
    its state-transition matrix, cached for the last `cache_size` p (exact bytes of p).

    `n_integrations` counts the integrations done (cache misses)."""

    names = ("X0", "Y0", "Z0", "VX0", "VY0", "VZ0")
    units = ("m",) * 3 + ("m/s",) * 3
    _A_ROWS, _B = _DOP853_A_ROWS, _DOP853_B    # RK tableau (a subclass may swap it: bench)

    def __init__(self, t_start: float, t_end: float, j2: bool = True, j3_j4: bool = False, max_step: float = 30.0,
                 cache_size: int = 4) -> None:
        self.t_start = _finite_float(t_start, "t_start")
        self.t_end = _finite_float(t_end, "t_end")
        if not self.t_start < self.t_end:
            raise ValueError(f"empty orbit arc span [{self.t_start}, {self.t_end}] s")
        self.max_step = _finite_float(max_step, "max_step")
        if self.max_step <= 0:
            raise ValueError(f"max_step must be positive, got {self.max_step}")
        if int(cache_size) < 1:
            raise ValueError(f"cache_size must be at least 1, got {cache_size}")
        if j3_j4 and not j2:
            raise ValueError("j3_j4 needs j2=True")
        self.j2, self.j3_j4 = bool(j2), bool(j3_j4)
        self.cache_size = int(cache_size)
        self.n_integrations = 0
        self._cache: OrderedDict[bytes, _ArcSolution] = OrderedDict()
        self._nodes = self._grid(self.t_start, self.t_end, self.max_step)

    @staticmethod
    def _grid(t_start: float, t_end: float, max_step: float) -> np.ndarray:
        """Node times: uniform steps <= max_step from the epoch 0 to t_end and to t_start."""
        def side(t: float) -> np.ndarray:
            if t == 0.0:
                return np.zeros(1)
            return np.linspace(0.0, t, int(np.ceil(abs(t) / max_step)) + 1)
        back = side(min(t_start, 0.0))[::-1]
        fwd = side(max(t_end, 0.0))
        return np.concatenate([back[:-1], fwd])

    def __repr__(self) -> str:
        return (f"OrbitArcPropagator([{self.t_start}, {self.t_end}] s, j2={self.j2}, "
                f"j3_j4={self.j3_j4}, max_step={self.max_step})")

    # ---- equations of motion
    def acceleration(self, X: npt.ArrayLike, V: npt.ArrayLike) -> np.ndarray:
        """Total acceleration in the rotating ECEF frame, X and V (..., 3)."""
        X = np.asarray(X, dtype=float)
        V = np.asarray(V, dtype=float)
        a = gravity(X, self.j2) + X @ FRAME_ACC_DX.T + V @ FRAME_ACC_DV.T
        if self.j3_j4:
            a = a + zonal_gravity(X)
        return a

    def _rhs(self, Y: np.ndarray) -> np.ndarray:
        """d/dt of Y = [state | Phi] (6, 7): the equations of motion and the variational ones."""
        X = Y[:3, 0]
        G = gravity_gradient(X, self.j2) + FRAME_ACC_DX
        g = gravity(X, self.j2)
        if self.j3_j4:
            g34, G34 = zonal_gravity_and_gradient(X)
            G = G + G34
            g = g + g34
        dY = np.empty((6, 7))
        dY[:3] = Y[3:]
        dY[3:] = FRAME_ACC_DV @ Y[3:]
        dY[3:, 1:] += G @ Y[:3, 1:]
        dY[3:, 0] += g + FRAME_ACC_DX @ X
        return dY

    def _rk_steps(self, Y: np.ndarray, times: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Fixed-step RK from times[0] through `times`; [state | Phi] and its rate at each."""
        Ys, dYs = [Y], []
        K: list[Any] = [None] * len(self._A_ROWS)        # stage rates, each set before it is read
        for h in np.diff(times):
            for i, row in enumerate(self._A_ROWS):
                Yi = Y
                for j, a in row:
                    Yi = Yi + (h * a) * K[j]
                K[i] = self._rhs(Yi)
            dYs.append(K[0])
            step = 0.0
            for b, k in zip(self._B, K):
                if b != 0.0:
                    step = step + b * k
            Y = Y + h * step
            Ys.append(Y)
        dYs.append(self._rhs(Y))
        return Ys, dYs

    def _integrate(self, p: np.ndarray) -> _ArcSolution:
        Y0 = np.zeros((6, 7))
        Y0[:, 0] = p
        Y0[:, 1:] = np.eye(6)
        nodes = self._nodes
        i0 = int(np.flatnonzero(nodes == 0.0)[0])
        with np.errstate(all="ignore"):          # a hopeless p: reported below
            Yf, dYf = self._rk_steps(Y0, nodes[i0:])
            Yb, dYb = self._rk_steps(Y0, nodes[i0::-1])
        Y = np.array(Yb[::-1][:-1] + Yf)
        dY = np.array(dYb[::-1][:-1] + dYf)
        if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(dY))):
            raise ModelDomainError(f"orbit propagation of state {p} gave non-finite values")
        self.n_integrations += 1
        return _ArcSolution(nodes, Y, dY)

    def check_state(self, p: npt.ArrayLike) -> np.ndarray:
        """p as a float64 (6,) array; ValueError unless it is 6 finite numbers."""
        q = np.array(p, dtype=float)
        if q.shape != (6,):
            raise ValueError(f"orbit arc state must have 6 elements {self.names}, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"orbit arc state must be finite, got {q}")
        return q

    def solution(self, p: npt.ArrayLike) -> _ArcSolution:
        """The integration for p: from the cache (exact bytes of p) or done now.
        ValueError unless p is 6 finite numbers; ModelDomainError when the propagation of
        p gives non-finite values (e.g. a state inside the Earth)."""
        q = self.check_state(p)
        key = q.tobytes()
        sol = self._cache.get(key)
        if sol is None:
            sol = self._integrate(q)
            self._cache[key] = sol
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return sol

    def clear_cache(self) -> None:
        self._cache.clear()

    def check_times(self, t: npt.ArrayLike, t_start: float | None = None, t_end: float | None = None,
                    offset: float = 0.0, name: str = "t") -> np.ndarray:
        """t (1-D float array, `name` = t - offset) within [t_start, t_end] (arc time);
        ModelDomainError (a ValueError) naming the span otherwise; ValueError if t is not
        1-D or not finite."""
        lo = self.t_start if t_start is None else t_start
        hi = self.t_end if t_end is None else t_end
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"{name} must be a scalar or 1-D, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"{name} must be finite")
        arc_t = t + offset if offset else t
        if t.size and (arc_t.min() < lo - TIME_SLACK or arc_t.max() > hi + TIME_SLACK):
            where = f"[{lo}, {hi}] s of arc time" + (
                f" (tau in [{lo - offset}, {hi - offset}] s, offset {offset} s)" if name == "tau" else "")
            raise ModelDomainError(f"{name} outside the orbit arc span {where}: "
                             f"got {name} in [{t.min()}, {t.max()}] s")
        return arc_t

    # ---- evaluation at arc times t
    def position(self, p: npt.ArrayLike, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X (N, 3), d X / d p (N, 3, 6) (STM position rows), d X / d t (N, 3) at arc times t."""
        t = self.check_times(t)
        P, dX = self.solution(p).interpolate(t, 1, stm_rates=False)
        return P[:, :, 0], P[:, :, 1:], dX

    def state(self, p: npt.ArrayLike, t: npt.ArrayLike) -> np.ndarray:
        """ECEF state (N, 6) at arc times t."""
        t = self.check_times(t)
        P, dX = self.solution(p).interpolate(t, 1, stm_rates=False)
        return np.concatenate([P[:, :, 0], dX], axis=1)

    def state_with_stm(self, p: npt.ArrayLike, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """state (N, 6), STM d state / d p (N, 6, 6), d state / d t (N, 6) at arc times t."""
        t = self.check_times(t)
        P, dP, ddP = self.solution(p).interpolate(t, 2)
        s = np.concatenate([P[:, :, 0], dP[:, :, 0]], axis=1)
        stm = np.concatenate([P[:, :, 1:], dP[:, :, 1:]], axis=1)
        return s, stm, np.concatenate([dP[:, :, 0], ddP], axis=1)

    def motion(self, p: npt.ArrayLike, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X, V = d X / d t, a = d V / d t (N, 3 each) at arc times t, without the STM (the
        time derivatives of state_with_stm alone)."""
        t = self.check_times(t)
        X, V, a = self.solution(p).interpolate(t, 2, stm=False)
        return X, V, a

    def epoch_state(self, state: npt.ArrayLike, t: float) -> np.ndarray:
        """The epoch state p whose orbit passes through ECEF `state` (6,) at arc time t
        (state only, fixed RK8 steps <= max_step from t back to 0): initial values from
        an image's metadata at its first line."""
        s = self.check_state(state)
        t = _finite_float(t, "t")
        if t == 0.0:
            return s
        Y = np.zeros((6, 7))
        Y[:, 0] = s
        times = np.linspace(t, 0.0, int(np.ceil(abs(t) / self.max_step)) + 1)
        return self._rk_steps(Y, times)[0][-1][:, 0].copy()

    def trajectory(self, offset: float = 0.0, t_start: float | None = None,
                   t_end: float | None = None) -> OrbitArcTrajectory:
        """An image view on this arc: tau from the image's first line, t = offset + tau,
        valid over [t_start, t_end] (default: the whole arc)."""
        return OrbitArcTrajectory(self.t_start if t_start is None else t_start,
                                  self.t_end if t_end is None else t_end,
                                  offset, j2=self.j2, j3_j4=self.j3_j4, propagator=self)


# --------------------------------------------------------------------------- image view
class OrbitArcTrajectory:
    """Trajectory model of one image on a shared orbit arc (same interface as
    factors.trajectory.KeplerTrajectory): parameters = the arc's epoch state, tau = seconds
    from the image's first line, arc time t = offset + tau, valid for t in [t_start, t_end].

    With `propagator` (an OrbitArcPropagator covering [t_start, t_end] with the same force
    model), the view shares its cached integrations; otherwise it makes its own with
    j2, j3_j4, max_step."""

    names = OrbitArcPropagator.names
    units = OrbitArcPropagator.units

    def __init__(self, t_start: float, t_end: float, offset: float = 0.0, j2: bool = True, j3_j4: bool = False,
                 max_step: float = 30.0, propagator: OrbitArcPropagator | None = None) -> None:
        self.t_start = _finite_float(t_start, "t_start")
        self.t_end = _finite_float(t_end, "t_end")
        self.offset = _finite_float(offset, "offset")
        if propagator is None:
            propagator = OrbitArcPropagator(self.t_start, self.t_end, j2, j3_j4, max_step)
        else:
            if not self.t_start < self.t_end:
                raise ValueError(f"empty orbit arc span [{self.t_start}, {self.t_end}] s")
            if self.t_start < propagator.t_start or self.t_end > propagator.t_end:
                raise ValueError(f"view span [{self.t_start}, {self.t_end}] s is not inside the "
                                 f"propagator's arc [{propagator.t_start}, {propagator.t_end}] s")
            if (bool(j2), bool(j3_j4)) != (propagator.j2, propagator.j3_j4):
                raise ValueError(f"force model j2={j2}, j3_j4={j3_j4} differs from the propagator's "
                                 f"j2={propagator.j2}, j3_j4={propagator.j3_j4}")
        self.propagator = propagator
        self.j2, self.j3_j4 = propagator.j2, propagator.j3_j4

    def __repr__(self) -> str:
        return (f"OrbitArcTrajectory(offset={self.offset} s, [{self.t_start}, {self.t_end}] s, "
                f"{self.propagator!r})")

    def initial(self, X: npt.ArrayLike, V: npt.ArrayLike, A: npt.ArrayLike) -> np.ndarray:
        """Parameters from a state (X, V) at the epoch (A unused: it follows from X, V).
        For a state at this image's first line use propagator.epoch_state."""
        return self.propagator.check_state(np.concatenate([np.ravel(X), np.ravel(V)]))

    def translate(self, p: npt.ArrayLike, dX: npt.ArrayLike) -> np.ndarray:
        """Parameters of the same motion shifted by dX (initial-value helper)."""
        q = np.array(p, dtype=float)
        q[:3] += dX
        return q

    def evaluate(self, p: npt.ArrayLike, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X (N, 3), d X / d p (N, 3, 6) = STM position rows, d X / d tau (N, 3) = velocity."""
        t = self.propagator.check_times(tau, self.t_start, self.t_end, self.offset, "tau")
        P, dX = self.propagator.solution(p).interpolate(t, 1, stm_rates=False)
        return P[:, :, 0], P[:, :, 1:], dX

    def state(self, p: npt.ArrayLike, t: npt.ArrayLike) -> np.ndarray:
        """ECEF state (N, 6) at arc times t (seconds from the epoch, not tau)."""
        t = self.propagator.check_times(t, self.t_start, self.t_end)
        return self.propagator.state(p, t)

    def state_with_stm(self, p: npt.ArrayLike, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """state (N, 6), d state / d p (N, 6, 6), d state / d t (N, 6) at arc times t."""
        t = self.propagator.check_times(t, self.t_start, self.t_end)
        return self.propagator.state_with_stm(p, t)


class ArcOATrajectory:
    """An OrbitArcTrajectory (one image's view of a shared orbit arc) with the `state`
    interface of the orbit-attitude trajectories (factors.orbit_attitude):
        state(p, tau) -> X, V (N, 3), dX/dp, dV/dp (N, 3, 6) (STM rows), dX/dtau = V, dV/dtau = a.
    Parameters: the arc's epoch state p (X0, Y0, Z0, VX0, VY0, VZ0), tau from the image's first
    line."""

    def __init__(self, view: OrbitArcTrajectory) -> None:
        self.view = view
        self.names, self.units = view.names, view.units

    def initial(self, X: npt.ArrayLike, V: npt.ArrayLike, A: npt.ArrayLike) -> np.ndarray:
        return self.view.initial(X, V, A)

    def translate(self, p: npt.ArrayLike, dX: npt.ArrayLike) -> np.ndarray:
        return self.view.translate(p, dX)

    def evaluate(self, p: npt.ArrayLike, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.view.evaluate(p, tau)

    def state(self, p: npt.ArrayLike, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                               np.ndarray, np.ndarray, np.ndarray]:
        v = self.view
        t = v.propagator.check_times(tau, v.t_start, v.t_end, v.offset, "tau")
        s, stm, ds = v.propagator.state_with_stm(p, t)
        return s[:, :3], s[:, 3:], stm[:, :3], stm[:, 3:], ds[:, :3], ds[:, 3:]

    def motion(self, p: npt.ArrayLike, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """X, V, dX/dtau = V, dV/dtau = a (N, 3 each): state() without the Jacobians."""
        v = self.view
        X, V, a = v.propagator.motion(p, v.propagator.check_times(tau, v.t_start, v.t_end, v.offset, "tau"))
        return X, V, V, a
