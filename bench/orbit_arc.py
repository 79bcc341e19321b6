"""Benchmark of the orbit-arc propagator (factors/orbit_arc.py); prints numbers, asserts nothing.

    python bench/orbit_arc.py [--arc 120] [--n-obs 45000] [--repeat 7] [--blas-threads N]

For an ALOS-like state (scenarios.orbit.alos_like_state(-22.1, -51.4)) over [0, arc] s, each
method integrates state + STM (42 equations) once and evaluates positions + d X / d p at
n-obs random times (+ d X / d t):

  rk8-30      the chosen method: fixed-step RK8 (DOP853 tableau), steps <= 30 s, quintic
              Hermite interpolation of [X | Phi_X] from [V | Phi_V], [a | da/dp] at the nodes
  rk8-20/60   the same with steps <= 20 s / 60 s
  rk8-30-j34  the chosen method with the J3, J4 zonal terms
  rk4-5       fixed-step classical RK4, steps <= 5 s, the same Hermite interpolation
  ivp-dop853  scipy solve_ivp DOP853 (adaptive, rtol 1e-12, atol 1e-9 on all 42 components)
              with its dense output (sol.sol(t)) for the evaluation

Times are medians of --repeat runs (time.perf_counter). Errors: max |X - X_ref| at 241 times,
against (a) solve_ivp DOP853 rtol 1e-13 atol 1e-8 (the test's reference; its own error is
~3e-7 m), and (b) rk8 with steps <= 2 s (self-convergence); STM: max relative difference of
d X / d p to the rk8-2 STM (per column, scaled by the column's largest entry).
"""

import os
import sys

if __name__ == "__main__" and "--blas-threads" in sys.argv:   # must precede the numpy import
    _n = sys.argv[sys.argv.index("--blas-threads") + 1]
    for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_v] = _n

import argparse
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

import pbcal  # noqa: F401  (BLAS thread default)
from pbcal.factors.gravity import frame_acceleration, gravity
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.scenarios.orbit import alos_like_state


class RK4Propagator(OrbitArcPropagator):
    """The propagator with the classical 4-stage RK4 tableau instead of RK8."""
    _A_ROWS = ((), ((0, 0.5),), ((1, 0.5),), ((2, 1.0),))
    _B = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


class IvpDop853:
    """Adaptive scipy DOP853 on the same 42 equations, dense output for the evaluation."""

    def __init__(self, t_start, t_end, rtol=1e-12, atol=1e-9):
        self._rhs = OrbitArcPropagator(t_start, t_end)._rhs
        self.t_end, self.rtol, self.atol = t_end, rtol, atol
        self.n_integrations = 0

    def solution(self, p):
        Y0 = np.zeros((6, 7))
        Y0[:, 0] = p
        Y0[:, 1:] = np.eye(6)
        sol = solve_ivp(lambda _t, y: self._rhs(y.reshape(6, 7)).ravel(), (0.0, self.t_end), Y0.ravel(),
                        method="DOP853", rtol=self.rtol, atol=self.atol, dense_output=True)
        self.n_integrations += 1
        self.nfev = sol.nfev
        return sol.sol

    def position(self, p, t, sol=None):
        Y = (sol or self.solution(p))(t).T.reshape(-1, 6, 7)
        return Y[:, :3, 0], Y[:, :3, 1:], Y[:, 3:, 0]


def median_time(f, repeat):
    f()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def ms(t):
    return f"{t[0] * 1e3:6.2f} ({t[1] * 1e3:5.2f})"



def reference(s0, t):
    def rhs(_t, y):
        return np.concatenate([y[3:], gravity(y[:3]) + frame_acceleration(y[:3], y[3:])])
    return solve_ivp(rhs, (0.0, t[-1]), s0, method="DOP853", rtol=1e-13, atol=1e-8, t_eval=t).y.T


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arc", type=float, default=120.0, help="arc length [s] (default 120)")
    ap.add_argument("--n-obs", type=int, default=45000, help="observation times (default 45000)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--blas-threads", type=int, default=None)
    args = ap.parse_args()
    T = args.arc
    s0 = alos_like_state(-22.1, -51.4)
    t_obs = np.random.default_rng(0).uniform(0.0, T, args.n_obs)
    t_chk = np.linspace(0.0, T, 241)
    ref = reference(s0, t_chk)
    fine = OrbitArcPropagator(0.0, T, max_step=2.0)
    X_fine, J_fine, _ = fine.position(s0, t_chk)
    X_fine_j34 = OrbitArcPropagator(0.0, T, max_step=2.0, j3_j4=True).position(s0, t_chk)[0]

    methods = {
        "rk8-30": OrbitArcPropagator(0.0, T),
        "rk8-20": OrbitArcPropagator(0.0, T, max_step=20.0),
        "rk8-60": OrbitArcPropagator(0.0, T, max_step=60.0),
        "rk8-30-j34": OrbitArcPropagator(0.0, T, j3_j4=True),
        "rk4-5": RK4Propagator(0.0, T, max_step=5.0),
        "ivp-dop853": IvpDop853(0.0, T),
    }
    print(f"orbit arc benchmark: ALOS-like state, arc [0, {T:g}] s, {args.n_obs} observation times, "
          f"median of {args.repeat}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    print("times in ms: median (min)")
    print(f"{'method':<12} {'integrate':>14} {'evaluate':>14} {'err vs ivp':>11} {'err vs rk8-2':>12} "
          f"{'STM rel':>9}  notes")
    for name, m in methods.items():
        t_int = median_time(lambda: m._integrate(s0) if hasattr(m, "_integrate") else m.solution(s0), args.repeat)
        if isinstance(m, IvpDop853):
            sol = m.solution(s0)
            t_eval = median_time(lambda: m.position(s0, t_obs, sol), args.repeat)
            X, J, _ = m.position(s0, t_chk, sol)
            note = f"{m.nfev} RHS evaluations (adaptive)"
        else:
            m.solution(s0)                                     # cached from here on
            t_eval = median_time(lambda: m.position(s0, t_obs), args.repeat)
            X, J, _ = m.position(s0, t_chk)
            n_steps = len(m._nodes) - 1
            note = f"{n_steps} steps x {len(m._A_ROWS)} stages"
        if name.endswith("j34"):
            err_ref, err_fine = float("nan"), np.max(np.abs(X - X_fine_j34))
            note += "; errors vs rk8-2 with J3/J4"
        else:
            err_ref, err_fine = np.max(np.abs(X - ref[:, :3])), np.max(np.abs(X - X_fine))
        scale = np.max(np.abs(J_fine), axis=(0, 1), keepdims=True)
        stm = np.max(np.abs(J - J_fine) / scale) if not name.endswith("j34") else float("nan")
        print(f"{name:<12} {ms(t_int)} {ms(t_eval)} {err_ref:9.1e} m {err_fine:10.1e} m "
              f"{stm:9.1e}  {note}")

    chosen = methods["rk8-30"]
    view = chosen.trajectory(offset=10.0, t_start=0.0, t_end=T)
    tau = t_obs - 10.0
    srt = np.sort(t_obs)
    one = median_time(lambda: view.evaluate(s0, [1.0]), 50)
    t_view = median_time(lambda: view.evaluate(s0, tau), args.repeat)
    print(f"rk8-30, cached p, {args.n_obs} times: view.evaluate {ms(t_view)}"
          f", sorted times {ms(median_time(lambda: chosen.position(s0, srt), args.repeat))}"
          f", state_with_stm {ms(median_time(lambda: chosen.state_with_stm(s0, t_obs), args.repeat))}"
          f"; view.evaluate of 1 time {one[0] * 1e6:.0f} us")


if __name__ == "__main__":
    main()
