"""Command line: ``pbcal experiments prism|calibration`` and ``pbcal orient prism``.

Exit codes: 0 success, 2 bad input or an unwritable --out (the message names the problem),
3 the solve failed.
"""

import argparse
import sys
import time

from pbcal import __version__
from pbcal.factors.platform_models import PLATFORM_MODELS
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.sensors import VIEWS

from pbcal.scenarios.calibration_field import simulate_calibration_field

from .calibration_runs import run_calibration_seeds, transfer_test, truth_of
from .experiments import VIEW_ORDER, run_experiments, scene_job, summarize
from .optimizer import OptimizationError
from .orientation import orient_image
from .report import orientation_markdown, write_calibration_experiments, write_experiments, write_orientation

EXIT_INPUT, EXIT_SOLVE = 2, 3
EXPERIMENTS = ("prism", "calibration")


def _scenario(name, known=("prism",)):
    if name not in known:
        raise ValueError(f"unknown scenario {name!r}; built-in scenarios: {', '.join(known)}")
    return name


def cmd_experiments(args):
    _scenario(args.scenario, EXPERIMENTS)
    if args.scenario == "calibration":
        return cmd_calibration_experiments(args)
    if args.seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {args.seeds}")
    if args.first_seed < 0:
        raise ValueError(f"--first-seed must be non-negative, got {args.first_seed}")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    t0 = time.perf_counter()

    def progress(row):
        if not args.quiet:
            print(f"seed {row['seed']} exp {row['experiment']:2d} {row['view']:8s} D{row['distribution']} "
                  f"{row['model']:5s} chi2 {row['chi2']:7.3f}/{row['chi2_critical']:.2f} "
                  f"RMSE X_L {row['rmse_XL_m']:.2f} m Y_L {row['rmse_YL_m']:.2f} m", file=sys.stderr)

    rows = run_experiments(seeds=seeds, progress=progress)
    write_experiments(args.out, rows, summarize(rows))
    if not args.quiet:
        print(f"{len(rows)} orientations in {time.perf_counter() - t0:.1f} s; wrote {args.out}/experiments.md "
              f"and experiments.csv")
    return 0


def cmd_calibration_experiments(args):
    """The simulated calibration field over seeds: calibration.csv (one row per camera
    parameter), the report of the first seed's run and the transfer test."""
    if args.seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {args.seeds}")
    if args.first_seed < 0:
        raise ValueError(f"--first-seed must be non-negative, got {args.first_seed}")
    t0 = time.perf_counter()
    first = {}

    def progress(seed, res):
        first.setdefault("result", (seed, res))
        if not args.quiet:
            print(f"seed {seed}: sigma0^2 {res.sigma0_sq:.4f} chi2 {'pass' if res.chi2.passed else 'FAIL'} "
                  f"{len(res.iterations)} iterations", file=sys.stderr)

    rows = run_calibration_seeds(range(args.first_seed, args.first_seed + args.seeds), progress=progress)
    seed, res = first["result"]
    fld = simulate_calibration_field(seed)
    b = res.blocks
    calibrated = (b["interior"].values, [b[f"ccd{i}"].values for i in range(fld.camera.layout.n_ccd)],
                  b["mounting"].values)
    transfer = transfer_test(fld, calibrated, seed)
    write_calibration_experiments(args.out, rows, res, truth_of(fld), transfer)
    if not args.quiet:
        print(f"{args.seeds} calibration run(s) in {time.perf_counter() - t0:.1f} s; wrote {args.out}/calibration.csv, "
              f"calibration.md and calibration_report.json/.md")
    return 0


def cmd_orient(args):
    _scenario(args.scenario)
    if args.seed < 0:
        raise ValueError(f"--seed must be non-negative, got {args.seed}")
    scene = simulate_prism_scene(args.seed)
    job = scene_job(scene, args.view, args.model, args.distribution)

    def progress(it):
        if args.verbose:
            print(f"iteration {it.iteration:3d} error {it.error:.6g} lambda {it.lambda_:.1e} "
                  f"t {it.seconds:.3f} s", file=sys.stderr)

    result = orient_image(job, progress=progress)
    if args.out:
        write_orientation(args.out, result)
    if not args.quiet:
        print(orientation_markdown(result))
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="pbcal", description="Pushbroom sensor orientation and calibration "
                                "on GTSAM factor graphs.")
    p.add_argument("--version", action="version", version=f"pbcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("experiments", help="run a built-in simulated experiment: 'prism' (seed 1's matrix: "
                       "8 models x 2 GCP distributions x 2 views) or 'calibration' (seed 2's calibration "
                       "field over seeds)")
    e.add_argument("scenario", help="prism or calibration")
    e.add_argument("--out", required=True, help="output folder (prism: experiments.md, experiments.csv; "
                   "calibration: calibration.csv, calibration.md, calibration_report.json/.md)")
    e.add_argument("--seeds", type=int, default=1, help="number of noise seeds (default 1)")
    e.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    e.set_defaults(func=cmd_experiments)

    o = sub.add_parser("orient", help="orient one image of a built-in scenario and print its report")
    o.add_argument("scenario", help="built-in scenario: prism")
    o.add_argument("--view", choices=VIEWS, default="nadir")
    o.add_argument("--model", choices=list(PLATFORM_MODELS), default="K1")
    o.add_argument("--distribution", type=int, choices=(1, 2), default=1,
                   help="1: 14 GCP + 9 checkpoints; 2: 9 GCP + 14 checkpoints")
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--out", help="folder for result.json and report.md")
    g = o.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true")
    g.add_argument("-v", "--verbose", action="store_true", help="print every LM iteration")
    o.set_defaults(func=cmd_orient)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, KeyError) as exc:
        print(f"pbcal: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        print(f"pbcal: error: cannot write the output: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OptimizationError as exc:
        print(f"pbcal: solve failed: {exc}", file=sys.stderr)
        return EXIT_SOLVE


if __name__ == "__main__":
    sys.exit(main())
