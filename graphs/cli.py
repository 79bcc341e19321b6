"""Command line.

    pbcal run JOB [-o DIR] [--force] [--history DB | --no-history] [-q|-v]
    pbcal simulate prism|prism-calibration -o DIR [--seed S] [--view V] [--model M] [--distribution D]
    pbcal report RESULT_DIR
    pbcal history SENSOR [--history DB] [--against RUN] [--alpha A] [--plot FILE.png] [--json]
    pbcal experiments prism|calibration --out DIR ...
    pbcal orient prism ...

Exit codes: 0 success, 2 bad input (a job, a file, an argument, an unwritable output; the
message names the file, the key or line and the problem; nothing is written), 3 the solve
failed (nothing is written, nothing is stored in the history). Progress (LM iterations:
cost, lambda, time) goes to stderr; -q silences it, -v adds details.
"""

import argparse
import json
import os
import sys
import time

from pbcal import __version__
from pbcal.factors.platform_models import PLATFORM_MODELS
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.sensors import VIEWS

from pbcal.scenarios.atomic import atomic_folder
from pbcal.scenarios.calibration_field import simulate_calibration_field

from . import locate, uncertainty_runs
from .calibration_runs import run_calibration_seeds, transfer_test, truth_of
from .experiments import run_experiments, scene_job, summarize
from .optimizer import OptimizationError
from .orientation import orient_image
from .report import orientation_markdown, write_calibration_experiments, write_experiments, write_orientation

EXIT_INPUT, EXIT_SOLVE = 2, 3
EXPERIMENTS = ("prism", "calibration", "preanalysis")
REGISTERED_EXPERIMENTS = ("blunders", "consistency")       # graphs.uncertainty_runs.register


def _scenario(name, known=("prism",)):
    if name not in known:
        raise ValueError(f"unknown scenario {name!r}; built-in scenarios: {', '.join(known)}")
    return name


def cmd_experiments(args):
    if args.scenario not in EXPERIMENTS:
        _scenario(args.scenario, EXPERIMENTS + REGISTERED_EXPERIMENTS)
    if args.scenario == "calibration":
        return cmd_calibration_experiments(args)
    if args.scenario == "preanalysis":
        return cmd_preanalysis_studies(args)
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


def cmd_preanalysis_studies(args):
    """Pre-analysis studies (graphs.preanalysis): expected precision against the number and
    layout of GCPs (PRISM, ON1 and K1) and the estimability of interior sets with one and two
    view directions (calibration field); DIR/preanalysis_gcp.csv, preanalysis_interior.csv
    and preanalysis.md."""
    from .preanalysis import gcp_study, interior_study
    from .report import atomic_write_text, csv_text, markdown_table
    t0 = time.perf_counter()
    gcp = [r for model in ("ON1", "K1") for r in gcp_study(model)]
    gcp_cols = ("model", "layout", "n_gcp", "mean_ground_sigma_m", "max_ground_sigma_m")
    gcp = [{c: r.get(c, "") for c in gcp_cols} for r in gcp]
    inter = interior_study()
    int_cols = ("passes", "interior", "estimable", "max_correlation", "between")
    inter = [{c: r[c] for c in int_cols} for r in inter]
    atomic_write_text(os.path.join(args.out, "preanalysis_gcp.csv"), csv_text(gcp, gcp_cols))
    atomic_write_text(os.path.join(args.out, "preanalysis_interior.csv"), csv_text(inter, int_cols))
    md = ["# Pre-analysis studies\n",
          "Expected (unscaled) precision from the design alone, linearised at the nominal state.\n",
          "## Horizontal ground sigma at all 23 PRISM points vs GCP number and layout\n",
          markdown_table(gcp, gcp_cols),
          "\n## Interior parameter sets on the calibration field (1 or 2 passes)\n",
          markdown_table(inter, int_cols)]
    atomic_write_text(os.path.join(args.out, "preanalysis.md"), "\n".join(md))
    if not args.quiet:
        print(f"pre-analysis studies in {time.perf_counter() - t0:.1f} s; wrote {args.out}/preanalysis.md")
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


SIMULATE_SCENARIOS = ("prism", "prism-calibration")


def _say(args, text, verbose_only=False):
    if not getattr(args, "quiet", False) and (not verbose_only or getattr(args, "verbose", False)):
        print(text, file=sys.stderr, flush=True)


def cmd_run(args):
    """Validate the job file, solve it by its kind, write the result folder, record a
    calibration run in the history."""
    from .calibration import calibrate
    from .history import History
    from .jobfile import JobError, load_job
    from .results import write_result_folder

    loaded = load_job(args.job, output=args.output)
    if os.path.exists(loaded.output) and not args.force:
        raise ValueError(f"result folder {loaded.output} exists (use --force to replace it)")
    _say(args, f"job {loaded.path}: {loaded.kind}, sensor {loaded.sensor}, {len(loaded.image_ids)} image(s), "
         f"{len(loaded.ground_ids)} ground points; hash {loaded.job_hash[:12]}", verbose_only=True)
    if loaded.priors:
        _say(args, f"priors from history run {loaded.priors['run']}: {', '.join(loaded.priors['used'])}",
             verbose_only=True)
    t0 = time.perf_counter()

    def progress(it):
        _say(args, f"iteration {it.iteration:3d}  cost {it.error:.6g}  lambda {it.lambda_:.1e}  {it.seconds:.2f} s")

    solve = {"orientation": orient_image, "calibration": calibrate}[loaded.kind]     # kind -> solver
    try:
        result = solve(loaded.job, lm=loaded.lm, progress=progress)
    except OptimizationError:
        raise
    except (ValueError, KeyError) as exc:
        if isinstance(exc, JobError):
            raise
        raise ValueError(f"{loaded.path}: {exc.args[0] if exc.args else exc}") from None
    seconds = time.perf_counter() - t0
    doc = write_result_folder(loaded.output, loaded, result, seconds, overwrite=args.force)
    st = doc["statistics"]
    _say(args, f"solved in {seconds:.2f} s, {len(result.iterations)} iterations: sigma0^2 {st['sigma0_sq']:.4f}, "
         f"chi-square {'pass' if st['chi2_pass'] else 'FAIL'}; wrote {loaded.output}")
    if loaded.kind == "calibration" and loaded.history["record"] and not args.no_history:
        db = History(args.history or loaded.history["database"])
        rid = db.record(doc, os.path.abspath(loaded.output))
        _say(args, f"recorded as run {rid} of {loaded.sensor} in {db.path}")
    return 0


def cmd_simulate(args):
    """Write a complete job (job.toml, observations.csv, ground.csv) of a built-in scenario."""
    from .calibration_runs import field_job
    from .jobfile import write_calibration_job, write_orientation_job

    if args.scenario not in SIMULATE_SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; scenarios: {', '.join(SIMULATE_SCENARIOS)}")
    if args.seed < 0:
        raise ValueError(f"--seed must be non-negative, got {args.seed}")
    out = os.path.abspath(args.output)
    if os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)) and not args.force:
        raise ValueError(f"{out} exists and is not empty (use --force to replace it)")
    with atomic_folder(out) as tmp:
        if args.scenario == "prism":
            scene = simulate_prism_scene(args.seed)
            job = scene_job(scene, args.view, args.model, args.distribution)
            write_orientation_job(tmp, job, args.view, f"prism-{args.view}-{args.model}-seed{args.seed}")
        else:
            fld = simulate_calibration_field(args.seed)
            write_calibration_job(tmp, field_job(fld), f"prism-calibration-seed{args.seed}")
    _say(args, f"wrote {out}/job.toml, observations.csv, ground.csv; run it with: pbcal run {out}/job.toml")
    return 0


def cmd_report(args):
    from .results import render_reports
    render_reports(args.result_dir)
    _say(args, f"wrote {args.result_dir}/report.md and report.html")
    return 0


def cmd_history(args):
    from .history import History, compare, history_text
    if not 0 < args.alpha < 1:
        raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
    db = History(args.history)
    runs = db.runs(args.sensor)
    if not runs:
        db.get_run(args.sensor)                     # raises with the sensors that exist
    new = runs[-1]
    old = rows = None
    if len(runs) > 1:
        old = db.get_run(args.sensor, args.against) if args.against is not None else runs[-2]
        if old["id"] == new["id"]:
            raise ValueError(f"--against {args.against} is the latest run itself")
        rows = compare(old, new, args.alpha)
    if args.plot:
        from .plots import history_figure
        names = [n for n in new["parameters"]]
        history_figure(runs, names, args.plot)
    if args.json:
        print(json.dumps({"sensor": args.sensor, "database": db.path,
                          "runs": [{k: r[k] for k in ("id", "utc", "job_name", "job_hash", "result_dir", "sigma0_sq",
                                                      "n_obs", "redundancy", "parameters", "values")} for r in runs],
                          "latest": new["id"], "against": old["id"] if old else None, "alpha": args.alpha,
                          "comparison": rows}, indent=1))
    else:
        print(history_text(args.sensor, runs, rows, old, new, args.alpha), end="")
    return 0


def _verbosity(p):
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    g.add_argument("-v", "--verbose", action="store_true", help="more details on stderr")


def add_service_commands(sub):
    """run, simulate, report, history."""
    r = sub.add_parser("run", help="validate and run a job file (TOML or JSON) by its kind",
                       description="Validate the job file and every file it names, solve it (orientation or "
                       "calibration), write the result folder atomically (results.json, residuals.csv, "
                       "checkpoints.csv, report.md, report.html) and record a calibration run in the history.")
    r.add_argument("job", help="job file (.toml or .json)")
    r.add_argument("-o", "--output", help="result folder (default: the job's [output] folder)")
    r.add_argument("--force", action="store_true", help="replace an existing result folder")
    r.add_argument("--history", help="history database (default: the job's, $PBCAL_HISTORY or "
                   "$XDG_DATA_HOME/pbcal/history.sqlite)")
    r.add_argument("--no-history", action="store_true", help="do not record this calibration run")
    _verbosity(r)
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("simulate", help="write a complete job with its files from a built-in scenario",
                       description="prism: a single-image orientation job on the simulated PRISM scene; "
                       "prism-calibration: a calibration job on the simulated calibration field.")
    s.add_argument("scenario", help="prism or prism-calibration")
    s.add_argument("-o", "--output", required=True, help="job folder to write")
    s.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    s.add_argument("--view", choices=VIEWS, default="nadir", help="prism: view (default nadir)")
    s.add_argument("--model", choices=list(PLATFORM_MODELS), default="K1", help="prism: platform model")
    s.add_argument("--distribution", type=int, choices=(1, 2), default=1,
                   help="prism: 1: 14 GCP + 9 checkpoints; 2: 9 GCP + 14 checkpoints")
    s.add_argument("--force", action="store_true", help="replace a non-empty folder")
    _verbosity(s)
    s.set_defaults(func=cmd_simulate)

    rp = sub.add_parser("report", help="re-render report.md and report.html of a result folder from its files")
    rp.add_argument("result_dir")
    _verbosity(rp)
    rp.set_defaults(func=cmd_report)

    h = sub.add_parser("history", help="calibration runs of a sensor, the latest compared with an earlier one",
                       description="List the recorded calibration runs of SENSOR and compare the latest with an "
                       "earlier run (default: the one before) parameter by parameter: z = difference / combined "
                       "sigma, significant at family-wise level alpha (Bonferroni).")
    h.add_argument("sensor", help="sensor name, e.g. prism-nadir")
    h.add_argument("--history", help="history database (default $PBCAL_HISTORY or $XDG_DATA_HOME/pbcal/history.sqlite)")
    h.add_argument("--against", type=int, help="run id to compare the latest run with (default: the previous run)")
    h.add_argument("--alpha", type=float, default=0.05, help="family-wise significance level (default 0.05)")
    h.add_argument("--plot", help="write the parameters over the runs to this PNG file")
    h.add_argument("--json", action="store_true", help="print JSON instead of a table")
    h.set_defaults(func=cmd_history)


def build_parser():
    p = argparse.ArgumentParser(prog="pbcal", description="Pushbroom sensor orientation and calibration "
                                "on GTSAM factor graphs.")
    p.add_argument("--version", action="version", version=f"pbcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("experiments", help="run a built-in simulated experiment: 'prism' (seed 1's matrix: "
                       "8 models x 2 GCP distributions x 2 views), 'calibration' (seed 2's calibration "
                       "field over seeds), 'preanalysis' (expected-precision studies), 'blunders' or "
                       "'consistency' (see pbcal experiments blunders --help)")
    e.add_argument("scenario", help="prism, calibration, preanalysis, blunders or consistency")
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
    add_service_commands(sub)
    locate.register(sub)
    return p


def experiments_parser():
    """`pbcal experiments blunders|consistency` (graphs.uncertainty_runs.register)."""
    p = argparse.ArgumentParser(prog="pbcal experiments", description="Uncertainty experiments on the "
                                "simulated calibration field.")
    uncertainty_runs.register(p.add_subparsers(dest="scenario", required=True))
    return p


def parse_args(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) >= 2 and argv[0] == "experiments" and argv[1] in REGISTERED_EXPERIMENTS:
        return experiments_parser().parse_args(argv[1:])
    if argv and argv[0] == "locate":
        argv = locate.negative_values(argv)
    return build_parser().parse_args(argv)


def _one_line(exc):
    """The message of an error on one line (a key or file name from the input may hold line breaks)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(exc))


def main(argv=None):
    args = parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, KeyError) as exc:
        print(f"pbcal: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        print(f"pbcal: error: cannot write the output: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except OptimizationError as exc:
        print(f"pbcal: solve failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SOLVE


if __name__ == "__main__":
    sys.exit(main())
