"""Memory profile of one bench/scale.py run: the resident set at the boundaries of its phases,
the largest resident set inside each phase, and (--trace) the Python heap's biggest holders
at the end of each phase, in bytes per observation (issue 25: the memory of a large run).

    python bench/memory.py [--run block-10m] [--scale 0.1] [--trace] [--top 12] [--json FILE]

The run is bench/scale.py's (`--run`: its names, `--scale`: block-10m's tie points): the
simulation (scenario and job), `strip_adjustment`, `assemble` split into validation
(check_ground, validate_measurements, check_in_scene), tie points (initial_tie_points) and the
graph (the rest of assemble), the solve step as scale.py calls it (its first linearisation,
the rank check, the LM iterations with their linearisations, the final one), the non-point
covariance blocks and the point covariances. A thread samples the resident set
(/proc/self/statm) every --interval seconds and keeps the largest per phase (the phase then
running, innermost); the peak over the process is getrusage's ru_maxrss. At the end, what
the run still holds (the job, the batches, the point table, the assembled problem, the
structured system, the solve step's maps) by holder and attribute, each object counted once
(deep_size), in bytes per observation.

--trace runs the whole run under tracemalloc (tens of times slower: strip sizes; numpy
reports its arrays to it): at the end of each phase the traced heap's total and its biggest allocation
sites (file:line of the allocation still held, summed) are printed, so that what a phase
leaves behind is named. Heap and resident set differ by the allocator's free lists and the
non-Python memory (GTSAM's Values, the compiled kernels).
"""

import argparse
import json
import os
import resource
import sys
import threading
import time
import tracemalloc
from contextlib import contextmanager

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from scale import RUNS, _job  # noqa: E402  (bench/scale.py's scenarios, in this directory)

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes():
    """The resident set of this process now [bytes]."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def peak_bytes():
    """The largest resident set of this process so far [bytes] (ru_maxrss)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class Profile:
    """Phases entered and left (a stack): the resident set at each boundary, the largest one
    sampled while each phase was the innermost, and the traced heap's holders at each end."""

    def __init__(self, interval, trace, top):
        self.interval, self.trace, self.top = interval, trace, top
        self.stack = []
        self.rows = {}                      # phase -> its row, in the order first entered
        self.max_in = {}                    # phase -> largest sampled resident set
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self):
        while not self._stop.wait(self.interval):
            if self.stack:
                name = self.stack[-1]
                self.max_in[name] = max(self.max_in.get(name, 0), rss_bytes())

    def start(self):
        """Start sampling (and tracing: the holders are then counted from here, after the
        imports and the kernels' load, which the caller does first)."""
        if self.trace:
            tracemalloc.start()
            self.base = tracemalloc.take_snapshot()
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join()

    @contextmanager
    def phase(self, name, snapshot=True):
        """Run the block as phase `name`; a phase entered again (a wrapped function called per
        image) keeps its first start, its last end and the largest resident set of all its
        calls. `snapshot`: with --trace, the heap's holders at its end (not per call)."""
        start = rss_bytes()
        row = self.rows.setdefault(name, dict(phase=name, depth=len(self.stack), start=start, max=start))
        self.stack.append(name)
        try:
            yield
        finally:
            self.stack.pop()
            row.update(end=rss_bytes(), max=max(row["max"], self.max_in.pop(name, 0), start), peak=peak_bytes())
            if self.trace and snapshot:
                snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
                stats = snap.compare_to(self.base, "lineno")
                row["heap"] = sum(s.size_diff for s in stats)
                stats.sort(key=lambda s: -s.size_diff)
                row["holders"] = [(f"{s.traceback[0].filename}:{s.traceback[0].lineno}", s.size_diff, s.count_diff)
                                  for s in stats[:self.top]]

    def wrap(self, owner, attr, name):
        """Replace owner.attr by a version run inside phase `name` (this process only)."""
        fn = getattr(owner, attr)

        def wrapped(*args, **kwargs):
            with self.phase(name, snapshot=False):
                return fn(*args, **kwargs)
        setattr(owner, attr, wrapped)


def deep_size(obj, seen, depth=6):
    """Bytes of `obj` and of what it holds that `seen` (ids) does not hold yet: numpy arrays by
    their own buffers (a view counts its base once), containers and project objects (their
    __dict__, __slots__-free) by getsizeof plus their items; modules, classes, functions and
    GTSAM objects count 0 (shared, or not Python memory)."""
    import numpy as np
    if id(obj) in seen or depth < 0 or isinstance(obj, (type, type(sys), type(deep_size))):
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if base is not obj:
            return deep_size(base, seen, depth)
        return sys.getsizeof(obj) if obj.flags.owndata else obj.nbytes + sys.getsizeof(obj)
    size = sys.getsizeof(obj)
    if isinstance(obj, dict):
        return size + sum(deep_size(k, seen, depth - 1) + deep_size(v, seen, depth - 1) for k, v in obj.items())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return size + sum(deep_size(v, seen, depth - 1) for v in obj)
    if type(obj).__module__.startswith(("gtsam", "numba")):
        return 0
    if hasattr(obj, "__dict__"):
        return size + deep_size(vars(obj), seen, depth - 1)
    return size


def holders(job, asm, sv):
    """[(holder, bytes)] of what the run holds at its end, each object counted once, by the
    first holder in this order: the job's measurements, the rest of the job, the batches' own
    attributes (by name), their ArcImages groups, the point table, the assembled problem's
    other per-point parts, the structured solve, the solve step's names and dimensions."""
    seen = set()
    out = []
    for im in job.images:          # the job's measurements per attribute
        for attr, v in vars(im.measurements).items():
            out.append((f"job measurements.{attr}", deep_size(v, seen)))
    out.append(("job (the rest)", deep_size(job, seen)))
    for _, b, sel in asm.batches:
        out.append(("batch rows (Assembled.batches[2])", deep_size(sel, seen)))
        for attr, v in vars(b).items():
            if attr not in ("model", "table", "group", "blocks", "family_blocks", "knot_blocks"):
                out.append((f"ImageObservations.{attr}", deep_size(v, seen)))
    for _, b, _ in asm.batches:
        if b.group is not None:
            out.append(("ArcImages (rows of its members)", deep_size(b.group._rows, seen)))
    table = asm.batches[0][1].table
    out.append(("PointTable", deep_size(vars(table), seen)))
    for attr in ("point_keys", "tie_ids", "values", "variables", "block_ids"):
        out.append((f"Assembled.{attr}", deep_size(getattr(asm, attr), seen)))
    if asm.schur:
        for attr, v in vars(asm.schur).items():
            if attr not in ("batches", "priors", "dims", "graph_at", "robust"):
                out.append((f"PointSchur.{attr}", deep_size(v, seen)))
        system = sv.result.system
        for attr, v in vars(system).items():
            out.append((f"SchurSystem.{attr}", deep_size(v, seen)))
    out.append(("Solved.names_by_key", deep_size(sv.names_by_key, seen)))
    out.append(("Solved.dims", deep_size(sv.dims, seen)))
    total = {}
    for name, size in out:
        total[name] = total.get(name, 0) + size
    return sorted(total.items(), key=lambda kv: -kv[1])


def run(name, scale, prof):
    """bench/scale.py's run of `name` under the profile's phases -> the number of observations."""
    from pbcal.factors import compiled_model
    from pbcal.graphs.adjustment import assembler, reduced, schur, schur_kernels  # noqa: F401  (imported before the trace)
    from pbcal.graphs.adjustment import solve as solve_module
    from pbcal.graphs.builders.strip import strip_adjustment
    compiled_model.prepare()
    prof.start()
    for attr in ("check_ground", "validate_measurements", "check_in_scene"):
        prof.wrap(assembler, attr, "validation")
    prof.wrap(assembler, "initial_tie_points", "tie_points")
    prof.wrap(solve_module, "check_rank_structured", "rank_check")
    prof.wrap(solve_module, "levenberg_marquardt", "lm")
    prof.wrap(schur.SchurSystem, "covariance_blocks", "nonpoint_covariance")
    with prof.phase("simulation"):
        job = _job(name, scale)
    n_obs = sum(len(im.measurements.point_ids) for im in job.images)
    with prof.phase("adjustment"):
        adj = strip_adjustment(job)
    with prof.phase("assemble"):
        asm = assembler.assemble(adj)
    del adj
    calls = []

    def linearisation(values):
        calls.append(None)
        with prof.phase(f"linearisation {len(calls)}"):
            return asm.schur.linearize(values)
    with prof.phase("solve"):
        sv = solve_module.solve(None, asm.values, asm.variables, asm.point_keys, asm.adjustment.what,
                                asm.nonpoint_keys, error=asm.error, linearize=asm.linearize,
                                diagonal=asm.hessian_diagonal, system=linearisation)
    system = sv.result.system
    system.covariance_blocks()
    with prof.phase("point_covariance"):
        system.point_covariances(list(asm.point_keys.values()), asm.nonpoint_keys)
    peak = peak_bytes()                   # the run's, before the count of what it holds (which allocates)
    return n_obs, peak, holders(job, asm, sv)


def report(rows, n_obs, top, held):
    """The phase table (MB and B/obs) and, when traced, each phase's biggest holders."""
    print(f"{'phase':28s} {'RSS start':>10s} {'end':>8s} {'max in':>8s} {'peak':>8s}   MB; "
          f"end and max in B/obs ({n_obs:,} observations)")
    for r in rows:
        name = "  " * r["depth"] + r["phase"]
        print(f"{name:28s} {r['start'] / 2**20:10.0f} {r['end'] / 2**20:8.0f} {r['max'] / 2**20:8.0f} "
              f"{r['peak'] / 2**20:8.0f}   {r['end'] / n_obs:7.0f} {r['max'] / n_obs:7.0f}")
    print(f"\nheld at the end of the run (objects counted once, by the first holder; 'B/obs' / {n_obs:,}):")
    for name, size in held:
        if size >= n_obs:
            print(f"  {size / n_obs:8.1f} B/obs {size / 2**20:8.1f} MB  {name}")
    for r in rows:
        if "heap" not in r:
            continue
        print(f"\nafter {r['phase']}: traced heap {r['heap'] / 2**20:.0f} MB ({r['heap'] / n_obs:.0f} B/obs) more than "
              f"before the simulation; the top {top} allocation sites of it:")
        for site, size, count in r["holders"]:
            print(f"  {size / n_obs:8.1f} B/obs {size / 2**20:8.1f} MB {count:9d} blocks  {site}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", choices=RUNS, default="block-10m", help="bench/scale.py's run (default block-10m)")
    ap.add_argument("--scale", type=float, default=0.1, help="block-10m's tie points times this (default 0.1)")
    ap.add_argument("--trace", action="store_true", help="tracemalloc: the biggest holders at each phase's end")
    ap.add_argument("--top", type=int, default=12, help="holders listed per phase with --trace (default 12)")
    ap.add_argument("--interval", type=float, default=0.05, help="resident-set sampling interval [s] (default 0.05)")
    ap.add_argument("--json", help="write the phase rows and the observation count to this file")
    a = ap.parse_args(argv)
    if not 0.0 < a.scale <= 1.0:
        ap.error(f"--scale must be in (0, 1], got {a.scale:g}")
    prof = Profile(a.interval, a.trace, a.top)
    t = time.perf_counter()
    n_obs, peak, held = run(a.run, a.scale, prof)
    prof.stop()
    rows = list(prof.rows.values())
    report(rows, n_obs, a.top, held)
    print(f"\npeak RSS {peak / 2**20:.0f} MB ({peak / n_obs:.0f} B/obs) before the count of what the run holds, "
          f"{time.perf_counter() - t:.0f} s wall")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(run=a.run, scale=a.scale, n_obs=n_obs, peak=peak, rows=rows, held=held), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
