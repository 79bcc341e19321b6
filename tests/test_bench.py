"""The benchmarks in bench/ still run against the package (a smoke run each, at a small
size): they wrap package functions by name to time phases, so a refactoring that renames
one breaks them silently otherwise. Nothing here is timed; the figures are the benches'
own, on full sizes (bench/README.md)."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# bench file -> (small-size arguments, a piece of its output that shows it measured something)
SMOKE = {
    "jitter_scale.py": (["--lines", "4000", "--knot-lines", "60"], "dominant phase"),
    "jitter_worldview.py": ([], "misregistration RMS"),
    "orbit_arc.py": (["--n-obs", "1000", "--repeat", "1"], "state_with_stm"),
    "read_observations.py": (["--rows", "2000"], "load_job"),
    "reduced.py": (["--images", "40", "--passes", "4", "--repeat", "1"], "synthetic sparse n="),
    "calibration.py": (["--repeat", "1"], "check_rank"),
    "cli_startup.py": (["--repeat", "1"], "pbcal locate"),
    "evaluate.py": (["--only", "strip-10", "--n-points", "300", "--repeat", "1"], "point read"),
    "jobs.py": (["--repeat", "1", "--scenarios", "prism"], "prism"),
    "memory.py": (["--run", "strip-10"], "ImageObservations.point_keys"),
    "single_image.py": (["--quick"], "run_experiments(seeds=[0])"),
    "serve.py": (["concurrency", "--processes", "2", "--runs", "3"], "drift test over 5 of 5 consecutive pairs"),
}


HEAVY = {"jobs.py", "memory.py", "single_image.py"}          # seconds each: the slow tier


@pytest.mark.parametrize("bench", [pytest.param(b, marks=pytest.mark.slow) if b in HEAVY else b for b in sorted(SMOKE)])
def test_bench_runs(bench, tmp_path):
    args, expect = SMOKE[bench]
    r = subprocess.run([sys.executable, os.path.join(ROOT, "bench", bench), *args], cwd=ROOT, capture_output=True,
                       text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert expect in r.stdout, r.stdout[-2000:]


def test_every_bench_has_a_smoke_run():
    benches = {f for f in os.listdir(os.path.join(ROOT, "bench")) if f.endswith(".py")}
    # scale.py runs each size in a subprocess of minutes (its smallest run below), ceres_peer.py needs
    # the [bench] extra (pyceres), strip.py (with floors.py) and results_unchanged.py have their own runs below
    assert benches - set(SMOKE) == {"scale.py", "ceres_peer.py", "floors.py", "strip.py", "results_unchanged.py"}


@pytest.mark.slow
def test_results_unchanged_finds_the_same_numbers(tmp_path):
    """bench/results_unchanged.py: the numbers it keeps of one job are found again by a second
    run of the same version (exit 0, nothing moved), and an edited kept number is reported."""
    bench = os.path.join(ROOT, "bench", "results_unchanged.py")
    kept = tmp_path / "kept"
    r = subprocess.run([sys.executable, bench, "--save", str(kept), "--only", "prism-K1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([sys.executable, bench, "--against", str(kept), "--only", "prism-K1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "moved 0" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
    numbers = json.loads((kept / "prism-K1.json").read_text())
    key = next(k for k in numbers if k.startswith("/estimates/") and k.endswith("/value") and numbers[k])
    numbers[key] *= 1 + 1e-6
    (kept / "prism-K1.json").write_text(json.dumps(numbers))
    r = subprocess.run([sys.executable, bench, "--against", str(kept), "--only", "prism-K1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 1 and key in r.stdout, r.stdout[-2000:]


def test_strip_solvers_reach_one_solution(tmp_path):
    """bench/strip.py at a small size (300 tie points, without pyceres): pbcal, the numpy and
    compiled floors and scipy all converge at the common stopping rule and reach pbcal's
    solution (points to 1 mm, non-point parameters to 1e-3 of their standard deviations), and
    the compiled floor's linearisation equals the numpy floor's to 1e-12 relative."""
    out = tmp_path / "strip.json"
    r = subprocess.run([sys.executable, os.path.join(ROOT, "bench", "strip.py"), "--n-points", "300", "--skip-pyceres",
                        "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "pbcal total" in r.stdout, r.stdout[-2000:]
    d = json.loads(out.read_text())
    assert d["pbcal_converged"] and d["tolerance"] == 1e-10
    assert d["floor_linearisation_difference"] < 1e-12
    assert set(d["agreement"]) == {"floor", "compiled_floor", "scipy"}
    for solver, a in d["agreement"].items():
        assert a["converged"], solver
        assert a["points_m"] < 1e-3 and a["nonpoint_sd"] < 1e-3, (solver, a)


@pytest.mark.slow
def test_scale_run_writes_every_field(tmp_path):
    """bench/scale.py at its smallest run (strip-10): every JSON field, the phase table's rows
    adding up to the totals; a run stopped by the CPU cap says so, with the phase it was in."""
    sys.path.insert(0, os.path.join(ROOT, "bench"))
    import scale
    out = tmp_path / "scale.json"
    r = subprocess.run([sys.executable, os.path.join(ROOT, "bench", "scale.py"), "--only", "strip-10", "--json", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    run = json.loads(out.read_text())["runs"][0]
    fields = {"name", "scale", "status", "n_images", "n_points", "n_obs", "n_unknowns", "n_nonpoint_unknowns",
              "simulate_s", "kernel_load_s", "build_s", "solve_s", "covariance_s", "total_s", "iterations", "final_cost", "structured",
              "point_covariances", "phases", "breakdown", "peak_rss_mb"}
    assert fields <= set(run), fields - set(run)
    assert run["status"] == "ok" and run["point_covariances"] and run["n_obs"] > 40000
    b = run["breakdown"]
    assert {k: set(v) for k, v in b.items()} == {k: set(v) for k, v in scale.TABLE.items()}
    assert abs(sum(b["build"].values()) - b["build"]["simulation"] - run["build_s"]) < 0.05 * run["build_s"]
    assert abs(sum(b["solve"].values()) - run["solve_s"]) < 0.05 * run["solve_s"]
    assert abs(sum(b["covariance"].values()) - run["covariance_s"]) < 0.05 * run["covariance_s"] + 0.01
    assert len(run["phases"]) == run["iterations"] and all(p["error_s"] > 0 for p in run["phases"])
    assert "rank_check" in r.stdout and "iteration 1: evaluate" in r.stdout
    r = subprocess.run([sys.executable, os.path.join(ROOT, "bench", "scale.py"), "--only", "strip-10", "--json", str(out),
                        "--cpu-cap-min", "0.04"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    run = json.loads(out.read_text())["runs"][0]
    # where 2.4 s of CPU end depends on the machine: any phase of the table (or the start)
    phases = {"start", "linearisation", "lm", "solve"} | {name for part in scale.TABLE.values() for name in part}
    assert run["status"] == "stopped" and run["stopped_in"] in phases, run["stopped_in"]
    assert f"stopped in phase {run['stopped_in']}" in r.stdout
