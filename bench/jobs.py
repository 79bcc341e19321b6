"""Wall time of every built-in example job through `pbcal run`, and what dominates it.

For each scenario of `pbcal simulate` (prism, prism-calibration, strip, pleiades) the job is
written to a temporary folder, then `pbcal run` is executed in-process under cProfile; the
table gives the run's wall time and the cumulative time of its phases:

    load      load_job: parse, read and validate the files, build the Adjustment
    assemble  graphs.adjustment.assembler.assemble (tie-point intersection, factors, priors)
    rank      estimability.check_rank (points eliminated by GTSAM's partial QR, dense SVD)
    lm        optimizer.levenberg_marquardt (linearize, eliminate, error)
    cov       covariance.joint_covariance (QR Bayes tree)
    checks    checkpoint intersections (graphs.adjustment.checkpoints)
    write     results.write_result_folder (results.json, CSVs, report.md, report.html with plots)

Run: .venv/bin/python bench/jobs.py [--scenarios prism strip ...] [--repeat N]
Timings are printed, never asserted (tests do not time anything).
"""

import argparse
import cProfile
import os
import pstats
import tempfile
import time

from pbcal.graphs.cli import main

PHASES = {"load": ("job_load.py", "load_job"), "assemble": ("adjustment.py", "assemble"),
          "rank": ("estimability.py", "check_rank"), "lm": ("optimizer.py", "levenberg_marquardt"),
          "cov": ("covariance.py", "joint_covariance"), "checks": ("checkpoints.py", "evaluate_checkpoints"),
          "write": ("results.py", "write_result_folder")}
SCENARIOS = ("prism", "prism-calibration", "strip", "pleiades")


def _cumulative(stats, file, func):
    return sum(v[3] for (f, _, name), v in stats.stats.items() if f.endswith(file) and name == func)


def bench(scenario, repeat=1):
    with tempfile.TemporaryDirectory() as tmp:
        job = os.path.join(tmp, "job")
        assert main(["simulate", scenario, "-o", job, "-q"]) == 0
        best = None
        for k in range(repeat):
            out = os.path.join(tmp, f"result{k}")
            prof = cProfile.Profile()
            t0 = time.perf_counter()
            prof.enable()
            code = main(["run", os.path.join(job, "job.toml"), "-o", out, "-q", "--no-history"])
            prof.disable()
            wall = time.perf_counter() - t0
            assert code == 0, f"{scenario}: exit {code}"
            st = pstats.Stats(prof)
            row = {"wall": wall, **{p: _cumulative(st, *where) for p, where in PHASES.items()}}
            best = row if best is None or wall < best["wall"] else best
        return best


def main_(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    ap.add_argument("--repeat", type=int, default=1, help="runs per scenario; the fastest is reported")
    a = ap.parse_args(argv)
    cols = ["wall", *PHASES]
    print(f"{'scenario':18s}" + "".join(f"{c:>9s}" for c in cols) + "   (seconds; profiled, so ~10-30 % slower)")
    for s in a.scenarios:
        r = bench(s, a.repeat)
        print(f"{s:18s}" + "".join(f"{r[c]:9.2f}" for c in cols))


if __name__ == "__main__":
    main_()
