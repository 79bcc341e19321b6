"""The model evaluation of the solve step, per call: ImageObservations.evaluate of every batch
at a new Values (residuals and the Jacobians in the variable columns, what one LM error
evaluation does), compiled (factors.compiled_model) against numpy (compiled_model.ENABLED
False), on bench/strip.py's problem (strip-10: 45,244 observations, 10 images on one orbit
arc) and bench/scale.py's isis-block (136,741 observations, 375 images, 5 orbit arcs).

Each figure is the minimum over --repeat calls, in CPU time of this process (time.process_time,
less disturbed by other processes on a shared machine) and in wall time, per observation;
the median wall time too, and the load average. The kernels are loaded before the timing
(compiled_model.prepare, its own time printed); `point read` is PointTable.at alone.

    python bench/evaluate.py [--only strip-10 isis-block] [--repeat 8] [--n-points 10000]
Timings are printed, never asserted.
"""

import pbcal  # noqa: F401  (before numpy: one BLAS thread, pbcal/__init__.py)

import argparse
import os
import sys
import time

import gtsam
import numpy as np

from pbcal.factors import compiled_model
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.builders.strip import block_job, strip_adjustment, triplet_job
from pbcal.scenarios.block import simulate_block
from pbcal.scenarios.triplet import simulate_triplet_strip

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from strip import BENCH_SCENES  # noqa: E402

PROBLEMS = ("strip-10", "isis-block")


def problem(name, n_points):
    if name == "strip-10":
        strip = simulate_triplet_strip(seed=0, n_points=n_points, spacing=0.5, scenes_of_view=BENCH_SCENES)
        return assemble(strip_adjustment(triplet_job(strip, "rich", "shared", interior="free")))
    return assemble(strip_adjustment(block_job(simulate_block(seed=0))))


def timed(fn, values, repeat):
    """(CPU, wall) seconds of fn(v) for `repeat` fresh copies v of values (a new Values object
    each time: the batches evaluate again)."""
    out = []
    for v in [gtsam.Values(values) for _ in range(repeat)]:
        c, w = time.process_time(), time.perf_counter()
        fn(v)
        out.append((time.process_time() - c, time.perf_counter() - w))
    return np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=PROBLEMS)
    ap.add_argument("--repeat", type=int, default=8)
    ap.add_argument("--n-points", type=int, default=10000, help="tie points of strip-10 (bench/strip.py's)")
    a = ap.parse_args(argv)
    t = time.perf_counter()
    compiled_model.prepare()
    print(f"compiled_model.prepare (numba import + kernel load or compile): {time.perf_counter() - t:.2f} s")
    for name in a.only or PROBLEMS:
        asm = problem(name, a.n_points)
        batches = [b for _, b, _ in asm.batches]
        n = sum(b.C.size for b in batches)
        groups = len({id(b.group) for b in batches if b.group is not None})
        print(f"{name}: {len(batches)} images, {groups} compiled groups, {n} observations, "
              f"load average {os.getloadavg()[0]:.1f}")

        def evaluate_all(v):
            for b in batches:
                b.evaluate(v)
        for enabled in (True, False):
            compiled_model.ENABLED = enabled
            evaluate_all(gtsam.Values(asm.values))
            r = timed(evaluate_all, asm.values, a.repeat)
            print(f"  {'compiled' if enabled else 'numpy   '}: {1e6 * r[:, 0].min() / n:.3f} us/obs CPU, "
                  f"{1e6 * r[:, 1].min() / n:.3f} us/obs wall (median {1e6 * np.median(r[:, 1]) / n:.3f}); "
                  f"{1e3 * r[:, 1].min():.1f} ms per call")
        compiled_model.ENABLED = True
        r = timed(batches[0].table.at, asm.values, a.repeat)
        print(f"  point read: {1e6 * r[:, 0].min() / n:.3f} us/obs CPU ({1e3 * r[:, 0].min():.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
