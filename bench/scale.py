"""Scale benchmark: strips of 10, 40 and 160 images, an ISIS-class block and a block of about
10 million observations, each solved with the non-point covariances a report reads and the
covariance of every ground point.

Runs (each in its own subprocess, so that its peak RSS is its own, under a memory cap):
- strip-10, strip-40, strip-160: the simulated PRISM triplet (scenarios.triplet) along one
  pass, nadir scenes 0..n-1 50 % apart, forward scenes 0..n-2, backward 1..n-1 (10, 40, 160
  images), 10,000, 32,000 and 128,000 tie points (about 45k, 180k, 720k observations), the rich GCP
  set, one shared orbit arc, attitude weighted, interior free (bench/strip.py's problem at
  three sizes);
- isis-block: the size of the USGS ISIS jigsaw Kaguya TC network (375 images, 26,296 points,
  127,782 measures): scenarios.block, 5 overlapping parallel passes of 25 triplet scenes
  (375 images), each pass on its own orbit arc, tie points shared by neighbouring passes;
- block-10m (only on request: --only block-10m): scenarios.block.large_block, 14 passes of 56
  triplet scenes (2,352 images, ~14,200 non-point unknowns) at the strip runs' tie-point
  density, ~10 M observations of ~1.8 M points; `--scale F` scales its tie points (the same
  images and non-point unknowns, observations ~ F).
Totals: build (strip_adjustment + assemble: validation, tie-point intersection, graph), solve
(rank check + the LM loop + the final linearisation: graphs.adjustment.solve.solve, as every
job runs it; its joint covariance of all non-point keys is made only when asked for),
covariance (non-point: SchurSystem.covariance_blocks, every key's block and the blocks of the
pairs of keys S couples, from the selected inverse of graphs.adjustment.reduced, the full S^-1
not made; and every point's 3x3 covariance, unscaled, from the same selected inverse), total =
build + solve + covariance; the simulation is not in the total, nor the load of the compiled
model's kernels before it (`kernel_load_s`: numba's import and its disk cache, once per
process; 15 s more when the cache is cold).
Phase table (`breakdown` in the JSON): the package functions of each phase are wrapped in the
run's process only (Timer) and timed exclusive of the phases they call; the LM iterations
give their own evaluate / linearise / eliminate times (optimizer.Iteration).

A run that exceeds the memory cap (RLIMIT_AS, --memory-cap-gb) or the CPU cap (RLIMIT_CPU,
--cpu-cap-min) stops cleanly: its line names the phase that stopped it, the JSON has
status "stopped", stopped_in and the phases finished so far.

    python bench/scale.py [--json FILE] [--only NAME ...] [--scale F] [--memory-cap-gb G] [--cpu-cap-min M]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from contextlib import contextmanager

RUNS = ["strip-10", "strip-40", "strip-160", "isis-block", "block-10m"]
DEFAULT_RUNS = RUNS[:4]                               # block-10m: minutes and GBs, on request only
TIE_POINTS = {10: 10000, 40: 32000, 160: 128000}     # ~2400 per nadir scene: 45k, 180k, 720k observations
# phase -> its rows in the table, in order (Timer names; the LM iterations from optimizer.Iteration)
TABLE = {"build": ["simulation", "validation", "tie_points", "graph"],
         "solve": ["rank_check", "lm_iterations", "final_linearisation", "other"],
         "covariance": ["nonpoint", "points"]}


class Timer:
    """Exclusive wall time per phase name: a phase entered inside another (a wrapped package
    function called by a wrapped one) is not counted in the outer one. Each phase entered is
    written to `progress` (a file), so that a run killed by a cap can name the phase."""

    def __init__(self, progress):
        self.progress = progress
        self.seconds = defaultdict(float)
        self.calls = defaultdict(list)        # phase -> inclusive seconds of each call
        self._stack = []                      # [name, start, seconds of nested phases]
        self.failed_in = None                 # the innermost phase an exception left

    @contextmanager
    def phase(self, name):
        with open(self.progress, "w") as f:
            f.write(name)
        self._stack.append([name, time.perf_counter(), 0.0])
        try:
            yield
        except BaseException:
            self.failed_in = self.failed_in or name
            raise
        finally:
            _, t0, nested = self._stack.pop()
            dt = time.perf_counter() - t0
            self.seconds[name] += dt - nested
            self.calls[name].append(dt)
            if self._stack:
                self._stack[-1][2] += dt
                with open(self.progress, "w") as f:
                    f.write(self._stack[-1][0])

    def timed(self, name, fn):
        def wrapped(*args, **kwargs):
            with self.phase(name):
                return fn(*args, **kwargs)
        return wrapped

    def wrap(self, owner, attr, name):
        """Replace owner.attr (a module function or a class method) by its timed version."""
        setattr(owner, attr, self.timed(name, getattr(owner, attr)))


def _strip_job(n_images):
    from pbcal.graphs.builders.strip import triplet_job
    from pbcal.scenarios.triplet import simulate_triplet_strip
    n = (n_images + 2) // 3                              # nadir scenes; forward and backward n - 1 each
    scenes = {"nadir": n, "forward": list(range(0, n - 1)), "backward": list(range(1, n))}
    strip = simulate_triplet_strip(seed=0, n_points=TIE_POINTS[n_images], spacing=0.5, scenes_of_view=scenes)
    return triplet_job(strip, "rich", "shared", interior="free")


def _job(name, scale):
    from pbcal.graphs.builders.strip import block_job
    from pbcal.scenarios.block import large_block, simulate_block
    if name == "isis-block":
        return block_job(simulate_block(seed=0))
    if name == "block-10m":
        return block_job(large_block(scale))
    return _strip_job(int(name.split("-")[1]))


def _instrument(timer):
    """Wrap the package functions of the phases (this process only)."""
    from pbcal.graphs.adjustment import assembler, schur, solve
    for attr in ("check_ground", "validate_measurements", "check_in_scene"):
        timer.wrap(assembler, attr, "validation")
    for attr in ("initial_tie_points", "surface_tie_points"):
        timer.wrap(assembler, attr, "tie_points")
    for attr in ("check_rank", "check_rank_structured"):
        timer.wrap(solve, attr, "rank_check")
    timer.wrap(solve, "levenberg_marquardt", "lm")
    timer.wrap(schur.SchurSystem, "covariance_blocks", "nonpoint")


def run(name, scale, timer, r, out):
    """One run in this process: its figures into `r`, written to `out` after each total (so
    that a run stopped by a cap keeps what it finished)."""
    from pbcal.graphs.adjustment import schur
    from pbcal.graphs.adjustment.assembler import assemble
    from pbcal.graphs.adjustment.solve import solve
    from pbcal.graphs.builders.strip import strip_adjustment
    _instrument(timer)

    def save(**fields):
        r.update(fields, breakdown=_breakdown(timer), peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
        with open(out, "w") as f:
            json.dump(r, f)

    from pbcal.factors import compiled_model
    t = time.perf_counter()
    compiled_model.prepare()          # numba's import and the model kernels' cache load: once per process
    kernel_load_s = time.perf_counter() - t
    with timer.phase("simulation"):
        job = _job(name, scale)
    save(n_images=len(job.images), simulate_s=timer.seconds["simulation"], kernel_load_s=kernel_load_s)
    t = time.perf_counter()
    with timer.phase("validation"):
        adj = strip_adjustment(job)
    with timer.phase("graph"):
        asm = assemble(adj)
    t_build = time.perf_counter() - t
    save(n_points=len(asm.point_keys), n_obs=asm.n_rows // 2, build_s=t_build, structured=bool(asm.schur))
    linearisation = timer.timed("linearisation", asm.schur.linearize if asm.schur else asm.linearize)
    t = time.perf_counter()
    with timer.phase("solve"):
        if asm.schur:
            sv = solve(None, asm.values, asm.variables, asm.point_keys, asm.adjustment.what, asm.nonpoint_keys,
                       error=asm.error, linearize=asm.linearize, diagonal=asm.hessian_diagonal, system=linearisation)
        else:
            sv = solve(None, asm.values, asm.variables, asm.point_keys, asm.adjustment.what, asm.nonpoint_keys,
                       error=asm.error, linearize=linearisation, diagonal=asm.hessian_diagonal)
    t_solve = time.perf_counter() - t
    its = sv.result.iterations
    save(n_unknowns=int(sv.n_unknowns), n_nonpoint_unknowns=int(sum(sv.dims[k] for k in sv.keys)), solve_s=t_solve,
         iterations=len(its), final_cost=float(sv.result.error),
         phases=[dict(linearize_s=i.linearize_s, solve_s=i.solve_s, error_s=i.error_s, inner=i.inner) for i in its])
    t = time.perf_counter()
    system = sv.result.system
    if isinstance(system, schur.SchurSystem):     # the blocks and their couplings (selected inverse)
        system.covariance_blocks()
    else:
        with timer.phase("nonpoint"):
            system.covariance(sv.keys)
    with timer.phase("points"):
        P = system.point_covariances(list(asm.point_keys.values()), asm.nonpoint_keys)
    t_cov = time.perf_counter() - t
    save(status="ok", covariance_s=t_cov, total_s=t_build + t_solve + t_cov,
         point_covariances=bool(P.shape == (len(asm.point_keys), 3, 3)))


def _breakdown(timer):
    """{total: {row: seconds}} of the phase table (TABLE) from the timer: the rank check is its
    check plus the first linearisation (solve's, which LM reuses), the final linearisation is
    the last one, the iterations' own linearisations are in lm_iterations."""
    s, lin = timer.seconds, timer.calls["linearisation"]
    rank = s["rank_check"] + (lin[0] if lin else 0.0)
    final = lin[-1] if len(lin) > 1 else 0.0
    lm = s["lm"] + sum(lin[1:-1])
    return {"build": dict(simulation=s["simulation"], validation=s["validation"], tie_points=s["tie_points"],
                          graph=s["graph"]),
            "solve": dict(rank_check=rank, lm_iterations=lm, final_linearisation=final,
                          other=s["solve"]),           # ordering, names, what solve does around them
            "covariance": dict(nonpoint=s["nonpoint"], points=s["points"])}


def _child(name, scale, out, memory_cap_gb, cpu_cap_min):
    """The --run process: the caps, then the run; a MemoryError ends it cleanly with the phase."""
    if memory_cap_gb:
        cap = int(memory_cap_gb * 2 ** 30)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    if cpu_cap_min:
        cap = int(cpu_cap_min * 60)
        resource.setrlimit(resource.RLIMIT_CPU, (cap, cap + 5))
    timer = Timer(out + ".phase")
    r = dict(name=name, scale=scale if name == "block-10m" else 1.0, status="running")
    try:
        run(name, scale, timer, r, out)
    except MemoryError:
        r.update(status="stopped", stopped_in=timer.failed_in, error=f"MemoryError under the {memory_cap_gb:g} GB cap",
                 breakdown=_breakdown(timer), peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
        with open(out, "w") as f:
            json.dump(r, f)
    return 0


def _table(r):
    """The phase table of a run, one line per total."""
    lines = []
    for total, rows in TABLE.items():
        b = r.get("breakdown", {}).get(total, {})
        lines.append(f"    {total:10s} " + ", ".join(f"{row} {b.get(row, 0.0):.2f}" for row in rows) + " s")
    for i, p in enumerate(r.get("phases", []), 1):
        lines.append(f"      iteration {i}: evaluate {p['error_s']:.3f} s, linearise {p['linearize_s']:.3f} s, "
                     f"eliminate {p['solve_s']:.3f} s, inner {p['inner']}")
    return "\n".join(lines)


def _stopped(name, out, rc, a):
    """The figures of a run that did not finish: as far as its JSON went, the phase it was in."""
    r = dict(name=name, status="running")
    if os.path.exists(out):
        with open(out) as f:
            r = json.load(f)
    if r.get("status") == "running":                   # killed (CPU cap, a signal) before it could say so
        phase = open(out + ".phase").read() if os.path.exists(out + ".phase") else "start"
        r.update(status="stopped", stopped_in=phase, error=f"exit status {rc} (CPU cap {a.cpu_cap_min or 'none'} min, "
                                                             f"memory cap {a.memory_cap_gb:g} GB)")
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write {'runs': [...]} to this file")
    ap.add_argument("--only", nargs="+", choices=RUNS, help=f"run only these (default: {' '.join(DEFAULT_RUNS)})")
    ap.add_argument("--scale", type=float, default=1.0, help="block-10m's tie points times this, in (0, 1] (default 1)")
    ap.add_argument("--memory-cap-gb", type=float, default=12.0, help="address-space cap of each run (default 12 GB)")
    ap.add_argument("--cpu-cap-min", type=float, default=0.0, help="CPU-time cap of each run [min] (default none)")
    ap.add_argument("--run", choices=RUNS, help=argparse.SUPPRESS)     # one run, in this process
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if not 0.0 < a.scale <= 1.0:
        ap.error(f"--scale must be in (0, 1], got {a.scale:g}")
    if a.run:
        return _child(a.run, a.scale, a.out, a.memory_cap_gb, a.cpu_cap_min)
    runs = []
    print(f"{'run':11s} {'images':>6s} {'points':>7s} {'obs':>8s} {'unknowns':>8s} {'build':>7s} {'solve':>7s} "
          f"{'cov':>7s} {'total':>7s} {'us/obs':>6s} {'RSS MB':>7s} {'its':>3s} {'final cost':>12s}")
    for name in a.only or DEFAULT_RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "run.json")
            p = subprocess.run([sys.executable, __file__, "--run", name, "--out", out, "--scale", str(a.scale),
                                "--memory-cap-gb", str(a.memory_cap_gb), "--cpu-cap-min", str(a.cpu_cap_min)])
            r = _stopped(name, out, p.returncode, a) if p.returncode else None
            if r is None:
                with open(out) as f:
                    r = json.load(f)
        runs.append(r)
        if r["status"] == "ok":
            print(f"{r['name']:11s} {r['n_images']:6d} {r['n_points']:7d} {r['n_obs']:8d} {r['n_unknowns']:8d} "
                  f"{r['build_s']:7.2f} {r['solve_s']:7.2f} {r['covariance_s']:7.2f} {r['total_s']:7.2f} "
                  f"{1e6 * r['total_s'] / r['n_obs']:6.1f} {r['peak_rss_mb']:7.0f} {r['iterations']:3d} "
                  f"{r['final_cost']:12.3f}", flush=True)
        else:
            print(f"{r['name']:11s} stopped in phase {r['stopped_in']} ({r['error']}); "
                  f"peak RSS {r.get('peak_rss_mb', float('nan')):.0f} MB, n_obs {r.get('n_obs', '?')}", flush=True)
        print(_table(r), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"runs": runs}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
