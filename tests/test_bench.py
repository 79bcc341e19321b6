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
    "calibration.py": (["--repeat", "1"], "check_rank"),
    "cli_startup.py": (["--repeat", "1"], "pbcal locate"),
    "evaluate.py": (["--only", "strip-10", "--n-points", "300", "--repeat", "1"], "point read"),
    "jobs.py": (["--repeat", "1", "--scenarios", "prism"], "prism"),
    "single_image.py": (["--quick"], "run_experiments(seeds=[0])"),
}


HEAVY = {"jobs.py", "single_image.py"}          # seconds each: the slow tier


@pytest.mark.parametrize("bench", [pytest.param(b, marks=pytest.mark.slow) if b in HEAVY else b for b in sorted(SMOKE)])
def test_bench_runs(bench, tmp_path):
    args, expect = SMOKE[bench]
    r = subprocess.run([sys.executable, os.path.join(ROOT, "bench", bench), *args], cwd=ROOT, capture_output=True,
                       text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert expect in r.stdout, r.stdout[-2000:]


def test_every_bench_has_a_smoke_run():
    benches = {f for f in os.listdir(os.path.join(ROOT, "bench")) if f.endswith(".py")}
    # scale.py runs each size in a subprocess of minutes, ceres_peer.py needs the [bench] extra (pyceres),
    # strip.py (with floors.py) has its own run below
    assert benches - set(SMOKE) == {"scale.py", "ceres_peer.py", "floors.py", "strip.py"}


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
