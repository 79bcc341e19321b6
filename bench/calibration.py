"""Benchmark: one calibration run on the simulated field (printed, never asserted).

    python bench/calibration.py [--repeat 5] [--json FILE]

Times the field simulation, the job building, the solve (design checks, rank check, LM,
covariance) and reports the share of the phases from cProfile.
"""

import argparse
import cProfile
import json
import pstats
import statistics
import time

import pbcal  # noqa: F401  (BLAS thread default before numpy)
from pbcal.graphs.builders import calibration as cal
from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.scenarios.calibration_field import simulate_calibration_field


def timed(fn, repeat):
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        value = fn()
        out.append(time.perf_counter() - t)
    return statistics.median(out), value


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json")
    a = ap.parse_args()
    t_sim, fld = timed(lambda: simulate_calibration_field(0), a.repeat)
    t_job, job = timed(lambda: field_job(fld), a.repeat)
    t_run, res = timed(lambda: cal.calibrate(job), a.repeat)
    n_obs = res.n_obs
    print(f"calibration field: {len(fld.point_ids)} points, {len(fld.passes)} passes, {n_obs} observations, "
          f"{len(res.parameter_names)} non-point parameters")
    print(f"  simulate field     {t_sim * 1e3:8.1f} ms (median of {a.repeat})")
    print(f"  build job          {t_job * 1e3:8.1f} ms")
    print(f"  calibrate          {t_run * 1e3:8.1f} ms  ({len(res.iterations)} LM iterations)")
    prof = cProfile.Profile()
    prof.enable()
    cal.calibrate(job)
    prof.disable()
    st = pstats.Stats(prof)
    phases = {}
    for (file, _, name), (_, _, _, cum, _) in st.stats.items():
        if name in ("check_rank", "levenberg_marquardt", "joint_covariance", "evaluate_checkpoints",
                    "check_gcps_in_scene", "_tie_points"):
            phases[name] = phases.get(name, 0.0) + cum
    total = sum(v for (_, _, n), (_, _, _, v, _) in st.stats.items() if n == "calibrate")
    print("  phases (cProfile, cumulative):")
    for k, v in sorted(phases.items(), key=lambda kv: -kv[1]):
        print(f"    {k:22s} {v * 1e3:8.1f} ms  {100 * v / total:5.1f} %")
    figures = dict(n_obs=n_obs, n_parameters=len(res.parameter_names), simulate_s=t_sim, build_s=t_job,
                   calibrate_s=t_run, iterations=len(res.iterations), phases_s=phases)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(figures, f, indent=2)


if __name__ == "__main__":
    main()
