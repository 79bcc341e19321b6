"""Scale of the jitter correction: a whole staggered PRISM-like scene (scenarios.jitter)
with knots every --knot-lines lines, i.e. thousands of attitude variables, solved by the
one assembler; prints the time of each phase (simulation, assembly with the design check,
rank check (structured or dense), LM loop, the rest of solve_adjustment: the covariance of
every non-point block, statistics, checkpoints)
and the dominant one, as wall and CPU time (the CPU time is the honest figure on a shared
machine). Phases are timed by wrapping package attributes inside this process.

    python bench/jitter_scale.py [--lines 64000] [--knot-lines 100] [--tie-every 10]
"""

import argparse
import time

import numpy as np

import pbcal.graphs.adjustment.solve as solve_module
from pbcal.factors.jitter import AttitudeSpline, GaussMarkovPSD, JitterSeries, parallax_pairs
from pbcal.graphs.adjustment.result import solve_adjustment
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.experiments.jitter_runs import AXES, PRIOR_SIGMA_PX, jitter_adjustment, misregistration
from pbcal.scenarios.jitter import IFOV, simulate_jitter_scene, sinusoid

TIMES = {}


CPU = {}


def timed(module, name, label):
    f = getattr(module, name)

    def wrapper(*a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return f(*a, **k)
        finally:
            TIMES[label] = TIMES.get(label, 0.0) + time.perf_counter() - t0
            CPU[label] = CPU.get(label, 0.0) + time.process_time() - c0
    setattr(module, name, wrapper)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=64000, help="scene lines (64000: four PRISM scenes, 23.7 s)")
    ap.add_argument("--knot-lines", type=float, default=100.0, help="knot spacing in lines")
    ap.add_argument("--tie-every", type=int, default=10)
    a = ap.parse_args()
    for name, label in (("check_rank", "rank check"), ("check_rank_structured", "rank check"),
                        ("levenberg_marquardt", "LM loop")):
        timed(solve_module, name, label)
    t0 = time.perf_counter()
    scene = simulate_jitter_scene(sinusoid(6.5, (0.6, 0.4, 0.0), (30.0, 75.0, 0.0)), 0, n_lines=a.lines,
                                  tie_every=a.tie_every)
    TIMES["simulation"] = time.perf_counter() - t0
    cam = scene.camera
    spacing = a.knot_lines * cam.line_period
    tau = np.asarray(scene.obs["L"], dtype=float) * cam.line_period
    rows, _ = parallax_pairs(scene.obs["ids"], tau)
    tau = tau[rows]
    spline = AttitudeSpline.covering(tau.min(), tau.max(), spacing)
    psd = GaussMarkovPSD.with_sigma(PRIOR_SIGMA_PX * IFOV, min(8.0, 0.5 / spacing))   # PRISM's band, or the knots'

    series = JitterSeries(spline, spline.blocks(AXES), psd)
    t0, c0 = time.perf_counter(), time.process_time()
    asm = assemble(jitter_adjustment(scene, series))
    TIMES["assembly"], CPU["assembly"] = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve_adjustment(asm)
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    solve_phases = ("rank check", "LM loop")
    TIMES["rest of solve_adjustment"] = total - sum(TIMES.get(k, 0.0) for k in solve_phases)
    CPU["rest of solve_adjustment"] = cpu - sum(CPU.get(k, 0.0) for k in solve_phases)
    CPU.setdefault("simulation", float("nan"))
    n_obs = len(scene.obs["ids"])
    print(f"scene: {a.lines} lines, {n_obs} observations ({rows.shape[0]} parallax pairs), {spline.n_knots} knots "
          f"every {spline.spacing * 1e3:.2f} ms ({a.knot_lines:g} lines), {len(res.parameter_ids)} non-point "
          f"unknowns ({2 * spline.n_knots} attitude), {len(asm.point_keys)} points")
    print(f"  sigma0^2 {res.sigma0_sq:.3f}, {len(res.iterations)} iterations, misregistration after "
          f"{misregistration(scene, res.models['nadir'], res.states['nadir']):.3f} px")
    print(f"  {'phase':26s} {'wall':>8s}   {'CPU (this process, all threads)':s}")
    for k, v in sorted(TIMES.items(), key=lambda kv: -kv[1]):
        print(f"  {k:26s} {v:8.2f} s {CPU.get(k, float('nan')):8.2f} s")
    phase = max((k for k in CPU if k != "simulation"), key=CPU.get)
    print(f"  total (assembly + solve): wall {TIMES['assembly'] + total:.2f} s, CPU {CPU['assembly'] + cpu:.2f} s; "
          f"dominant phase (CPU): {phase}")


if __name__ == "__main__":
    main()
