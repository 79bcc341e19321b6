"""Scale benchmark: strips of 10, 40 and 160 images and an ISIS-class block, each solved with
the covariance of all non-point blocks and of every ground point.

Runs (each in its own subprocess, so that its peak RSS is its own):
- strip-10, strip-40, strip-160: the simulated PRISM triplet (scenarios.triplet) along one
  pass, nadir scenes 0..n-1 50 % apart, forward scenes 0..n-2, backward 1..n-1 (10, 40, 160
  images), 10,000, 32,000 and 128,000 tie points (about 45k, 180k, 720k observations), the rich GCP
  set, one shared orbit arc, attitude weighted, interior free (bench/strip.py's problem at
  three sizes);
- isis-block: the size of the USGS ISIS jigsaw Kaguya TC network (375 images, 26,296 points,
  127,782 measures): scenarios.block, 5 overlapping parallel passes of 25 triplet scenes
  (375 images), each pass on its own orbit arc, tie points shared by neighbouring passes.
Phases: build (assemble: validation, tie-point intersection, graph), solve (rank check + the
LM loop: graphs.adjustment.solve.solve, as every job runs it), covariance (non-point blocks and every
point, unscaled: the structured system of graphs.adjustment.schur), total = build + solve + covariance.

    python bench/scale.py [--json FILE] [--only NAME ...]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

RUNS = ["strip-10", "strip-40", "strip-160", "isis-block"]
TIE_POINTS = {10: 10000, 40: 32000, 160: 128000}     # ~2400 per nadir scene: 45k, 180k, 720k observations


def _strip_job(n_images):
    from pbcal.graphs.builders.strip import triplet_job
    from pbcal.scenarios.triplet import simulate_triplet_strip
    n = (n_images + 2) // 3                              # nadir scenes; forward and backward n - 1 each
    scenes = {"nadir": n, "forward": list(range(0, n - 1)), "backward": list(range(1, n))}
    strip = simulate_triplet_strip(seed=0, n_points=TIE_POINTS[n_images], spacing=0.5, scenes_of_view=scenes)
    return triplet_job(strip, "rich", "shared", interior="free")


def _block_job():
    from pbcal.graphs.builders.strip import block_job
    from pbcal.scenarios.block import simulate_block
    return block_job(simulate_block(seed=0))


def run(name):
    """One run in this process -> its figures."""
    from pbcal.graphs.adjustment.solve import solve
    from pbcal.graphs.builders.strip import strip_adjustment
    from pbcal.graphs.adjustment.assembler import assemble
    t = time.perf_counter()
    job = _block_job() if name == "isis-block" else _strip_job(int(name.split("-")[1]))
    t_sim = time.perf_counter() - t
    t = time.perf_counter()
    asm = assemble(strip_adjustment(job))
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    sv = solve(None, asm.values, asm.variables, asm.point_keys, asm.adjustment.what, asm.nonpoint_keys,
               error=asm.error, linearize=asm.linearize, diagonal=asm.hessian_diagonal,
               system=asm.schur.linearize if asm.schur else None)
    t_solve = time.perf_counter() - t
    t = time.perf_counter()
    cov = sv.result.system.covariance(asm.nonpoint_keys)
    P = sv.result.system.point_covariances(list(asm.point_keys.values()), asm.nonpoint_keys)
    t_cov = time.perf_counter() - t
    n_unknowns = sv.n_unknowns
    its = sv.result.iterations
    return dict(name=name, n_images=len(job.images), n_points=len(asm.point_keys), n_obs=asm.n_rows // 2,
                n_unknowns=int(n_unknowns), n_nonpoint_unknowns=int(cov.shape[0]), simulate_s=t_sim,
                build_s=t_build, solve_s=t_solve, covariance_s=t_cov, total_s=t_build + t_solve + t_cov,
                iterations=len(its), final_cost=float(sv.result.error), structured=bool(asm.schur),
                point_covariances=bool(P.shape == (len(asm.point_keys), 3, 3)),
                phases=[dict(linearize_s=i.linearize_s, solve_s=i.solve_s, error_s=i.error_s, inner=i.inner)
                        for i in its],
                peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write {'runs': [...]} to this file")
    ap.add_argument("--only", nargs="+", choices=RUNS, help="run only these")
    ap.add_argument("--run", choices=RUNS, help=argparse.SUPPRESS)     # one run, in this process
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.run:
        with open(a.out, "w") as f:
            json.dump(run(a.run), f)
        return 0
    runs = []
    print(f"{'run':11s} {'images':>6s} {'points':>7s} {'obs':>7s} {'unknowns':>8s} {'build':>7s} {'solve':>7s} "
          f"{'cov':>7s} {'total':>7s} {'us/obs':>6s} {'RSS MB':>7s} {'its':>3s} {'final cost':>12s}")
    for name in a.only or RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "run.json")
            subprocess.run([sys.executable, __file__, "--run", name, "--out", out], check=True)
            with open(out) as f:
                r = json.load(f)
        runs.append(r)
        print(f"{r['name']:11s} {r['n_images']:6d} {r['n_points']:7d} {r['n_obs']:7d} {r['n_unknowns']:8d} "
              f"{r['build_s']:7.2f} {r['solve_s']:7.2f} {r['covariance_s']:7.2f} {r['total_s']:7.2f} "
              f"{1e6 * r['total_s'] / r['n_obs']:6.1f} {r['peak_rss_mb']:7.0f} {r['iterations']:3d} "
              f"{r['final_cost']:12.3f}", flush=True)
        for i, p in enumerate(r["phases"], 1):
            print(f"    iteration {i}: linearize {p['linearize_s']:.3f} s, eliminate {p['solve_s']:.3f} s, "
                  f"evaluate {p['error_s']:.3f} s, inner {p['inner']}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"runs": runs}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
