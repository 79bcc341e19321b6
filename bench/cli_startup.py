"""Start-up of the command line, as whole processes: `pbcal --help` and one `pbcal locate
PRODUCT ROW COL HEIGHT` on the Pleiades DIMAP product of tests/data/real (a 0.1 ms
computation: the time is the interpreter, the imports and reading the metadata).

Each command is run --repeat times as `python -m pbcal.graphs.cli ...` with the interpreter
running this script; the table gives the minimum and the median wall time. With --imports
the modules that dominate the import time of each command are listed (`python -X
importtime`, cumulative, top 8).

Run: .venv/bin/python bench/cli_startup.py [--repeat 7] [--imports]
Timings are printed, never asserted (tests do not time anything).
"""

import argparse
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRODUCT = os.path.join(ROOT, "tests", "data", "real", "pleiades", "PHRDIMAP_P1BP--2017030824934340CP.XML")
COMMANDS = {"pbcal --help": ["--help"],
            "pbcal locate PRODUCT 1000 2000 180": ["locate", PRODUCT, "1000", "2000", "180"]}


def wall_times(args: list[str], repeat: int) -> list[float]:
    """Wall time [s] of `repeat` runs of `python -m pbcal.graphs.cli ARGS` (each must succeed)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pbcal.graphs.cli", *args], cwd=ROOT, capture_output=True,
                           text=True)
        times.append(time.perf_counter() - t0)
        if r.returncode != 0:
            raise SystemExit(f"pbcal {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()[-500:]}")
    return times


def top_imports(args: list[str], n: int = 8) -> list[tuple[float, str]]:
    """The `n` modules of largest cumulative import time [s] of one run (`-X importtime`)."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "pbcal.graphs.cli", *args], cwd=ROOT,
                       capture_output=True, text=True)
    rows = []
    for line in r.stderr.splitlines():
        if line.startswith("import time:") and "|" in line and "cumulative" not in line:
            _, cumulative, name = line[len("import time:"):].split("|")
            rows.append((int(cumulative) / 1e6, name.rstrip()))
    return sorted(rows, reverse=True)[:n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="runs per command (default 7)")
    ap.add_argument("--imports", action="store_true", help="also list the slowest imports of each command")
    a = ap.parse_args(argv)
    print(f"{'command':40s} {'min':>8s} {'median':>8s}  ({a.repeat} runs, whole processes)")
    for name, args in COMMANDS.items():
        t = wall_times(args, a.repeat)
        print(f"{name:40s} {min(t):7.3f}s {statistics.median(t):7.3f}s")
    if a.imports:
        for name, args in COMMANDS.items():
            print(f"\nslowest imports of {name} (cumulative):")
            for seconds, module in top_imports(args):
                print(f"  {seconds:7.3f} s  {module}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
