"""Results unchanged: every job kind of `pbcal simulate` run through `pbcal run`, its numbers kept,
and compared with the numbers of another version of pbcal (issue 25: a faster solver must give
the same estimates and covariances).

    python bench/results_unchanged.py --save DIR        # simulate, run, keep the numbers in DIR
    python bench/results_unchanged.py --against DIR     # the same runs, compared with DIR's numbers

The jobs: `prism` for every platform model (nadir view), `prism-calibration`, `strip`, `jitter`
and `pleiades` (seed 0). Kept per job: every number of results.json (by its path in the file),
and the numeric columns of points.csv and residuals.csv. The comparison prints per job the
largest difference of the estimates in their standard deviations, the largest relative
difference of the standard deviations and of the point sigmas (points.csv), and the largest
relative difference of any number (|a - b| / max(|a|, |b|), over numbers with |a| > 1e-12).
A number that moves by more than the tolerance (default 1e-9) is listed by its path.
"""

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

MODELS = ["K1", "K2", "J2-1", "J2-2", "ON1", "ON2", "P1", "P2"]
JOBS = [("prism-" + m, ["prism", "--model", m]) for m in MODELS] + [
    ("prism-calibration", ["prism-calibration"]), ("strip", ["strip"]), ("jitter", ["jitter"]),
    ("pleiades", ["pleiades"])]


def _numbers(node, path=""):
    """{path: float} of every number in a JSON tree."""
    out = {}
    if isinstance(node, dict):
        for k, v in node.items():
            out.update(_numbers(v, f"{path}/{k}"))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.update(_numbers(v, f"{path}[{i}]"))
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        out[path] = float(node)
    return out


def _csv_numbers(path, key_columns):
    """{file:row key:column: float} of the numeric cells of a CSV file."""
    out = {}
    if not path.exists():
        return out
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = ":".join(row[k] for k in key_columns if k in row)
            for col, cell in row.items():
                try:
                    out[f"{path.name}:{key}:{col}"] = float(cell)
                except (TypeError, ValueError):
                    pass
    return out


def run_job(name, args, work):
    """Simulate and run one job in `work` -> its numbers."""
    folder = work / name
    pbcal = [sys.executable, "-m", "pbcal.graphs.cli"]
    subprocess.run(pbcal + ["simulate"] + args + ["-o", str(folder), "-q"], check=True)
    subprocess.run(pbcal + ["run", str(folder / "job.toml"), "-q", "--no-history"], check=True)
    result = folder / "result"
    nums = _numbers(json.loads((result / "results.json").read_text()))
    nums.update(_csv_numbers(result / "points.csv", ["point_id"]))
    nums.update(_csv_numbers(result / "residuals.csv", ["image_id", "point_id", "band"]))
    return nums


def compare(name, old, new, tol):
    """Print the comparison of one job; return the number of numbers moved beyond `tol`."""
    common = sorted(set(old) & set(new))
    missing = sorted(set(old) ^ set(new))

    def rel(k):
        a, b = old[k], new[k]
        return abs(a - b) / max(abs(a), abs(b)) if max(abs(a), abs(b)) > 1e-12 else 0.0

    # timing figures are not results
    common = [k for k in common if not (k.startswith("/run/") or k.endswith("seconds") or k.endswith("_s"))]
    worst = {k: rel(k) for k in common}
    moved = [k for k in common if worst[k] > tol]
    est = [k for k in common if k.endswith("/value") and k[:-6] + "/sigma" in old]
    d_est = max((abs(old[k] - new[k]) / old[k[:-6] + "/sigma"] for k in est if old[k[:-6] + "/sigma"] > 0),
                default=0.0)
    d_sig = max((worst[k] for k in common if k.endswith("/sigma")), default=0.0)
    d_pt = max((worst[k] for k in common if k.startswith("points.csv") and "sigma" in k), default=0.0)
    print(f"{name:20s} numbers {len(common):7d}  estimates {d_est:8.1e} sd  sigmas {d_sig:8.1e}  "
          f"point sigmas {d_pt:8.1e}  any {max(worst.values(), default=0.0):8.1e}  moved {len(moved)}"
          + (f"  only in one: {len(missing)}" if missing else ""))
    for k in sorted(moved, key=lambda k: -worst[k])[:5]:
        print(f"    {k}: {old[k]!r} -> {new[k]!r}")
    return len(moved)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path, help="keep the numbers of this version in DIR")
    g.add_argument("--against", type=Path, help="compare with the numbers kept in DIR")
    ap.add_argument("--tolerance", type=float, default=1e-9)
    ap.add_argument("--only", nargs="+", help="only these jobs")
    a = ap.parse_args(argv)
    jobs = [(n, args) for n, args in JOBS if not a.only or n in a.only]
    moved = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, args in jobs:
            nums = run_job(name, args, Path(tmp))
            if a.save:
                a.save.mkdir(parents=True, exist_ok=True)
                (a.save / f"{name}.json").write_text(json.dumps(nums))
                print(f"{name}: {len(nums)} numbers kept")
            else:
                old = json.loads((a.against / f"{name}.json").read_text())
                moved += compare(name, old, nums, a.tolerance)
    return 1 if moved else 0


if __name__ == "__main__":
    sys.exit(main())
