"""Command line.

    pbcal run JOB [--out DIR] [--force] [--history DB | --no-history] [-q|-v]
    pbcal simulate prism|prism-calibration|strip|pleiades|jitter --out DIR [--chips] [--seed S] [--view V] [--model M] [--distribution D]
    pbcal analyze JOB --out DIR [--sigma-px S] [--force] [--json]
    pbcal report RESULT_DIR
    pbcal history SENSOR [--history DB] [--against RUN] [--alpha A] [--plot FILE.png] [--json]
    pbcal history [--list-sensors] [--history DB] [--json]
    pbcal experiments prism|calibration|preanalysis|blunders|consistency|bands --out DIR [--force] ...
    pbcal orient prism ...
    pbcal locate METADATA | RESULT_DIR --image ID  ROW COL HEIGHT [--inverse] [--json]
    pbcal export RESULT_DIR --image ID --rpc PREFIX [--heights MIN MAX] [--force]
    pbcal measure CHIPS.csv -o OBSERVATIONS.csv [--method M] [--line-gsd-ratio K] [--saturation DN]
    pbcal experiments targets -o DIR [--n N] [--seed S] [--force]

Errors are told apart by their type (main): every ValueError (the validation errors
JobError, FileError, HistoryError, SingularDesignError, UnknownParameterError, a
ModelDomainError of the initial values, a ChipError of a bad chip image, ...) and OSError is bad input, exit code 2; an
OptimizationError is a failed solve, 3; any other exception (KeyError, TypeError,
IndexError, AttributeError, a plain RuntimeError, ...) is a bug, not the input's fault:
exit code 4 with one line `pbcal: internal error: <type>: <message> (please report this;
rerun with PBCAL_DEBUG=1 for the traceback)`; with PBCAL_DEBUG set (not "" or "0") the
traceback is printed before it. KeyboardInterrupt and SystemExit pass through.

Exit codes: 0 success, 2 bad input (a job, a file, an argument, an unwritable output, an
output pbcal will not replace; the message names the file, the key or line and the problem;
nothing is written), 3 the solve failed (nothing is written, nothing is stored in the
history). Progress (LM iterations: cost, lambda, time) goes to stderr only (graphs.output.progress);
-q silences it, -v adds details. Every command that writes a folder takes --out/-o DIR.
Output folders follow scenarios.outputs: written whole with a manifest, replaced only with
--force and only when pbcal wrote them, one writer at a time.
"""

import argparse
import contextlib
import json
import os
import sys
import time

from pbcal import __version__
from pbcal.factors.platforms import POSITION_ROTATION, models_of
from pbcal.scenarios.sensors import VIEWS

from pbcal.scenarios.outputs import atomic_folder, hold_output

from .experiments import band_runs, jitter_runs, uncertainty_runs
from .products import locate
from .experiments.commands import REGISTERED_EXPERIMENTS, register as register_experiments
from .adjustment.optimizer import OptimizationError
from .output.progress import Progress

EXIT_INPUT, EXIT_SOLVE, EXIT_INTERNAL = 2, 3, 4


def _say(args, text, verbose_only=False):
    if not getattr(args, "quiet", False) and (not verbose_only or getattr(args, "verbose", False)):
        print(text, file=sys.stderr, flush=True)


def cmd_run(args):
    """Validate the job file, solve it by its kind, write the result folder, record a
    calibration run in the history."""
    from .adjustment.adjusted import solve_adjustment
    from .adjustment.assembler import assemble
    from .history.store import priors_note, run_history, write_and_record
    from .jobs import JobError, load_job
    from .output.job_report import verdict
    from .output.results import write_result_folder

    loaded = load_job(args.job, output=args.out, history=args.history)
    inputs = [loaded.path, *loaded.files, args.history, loaded.history.get("database"),
              (loaded.priors or {}).get("database")]
    hold_output(args, loaded.output, "run", protect=inputs)        # refused or locked until the command returns
    _say(args, f"job {loaded.path}: {loaded.kind}, sensor {loaded.sensor}, {len(loaded.image_ids)} image(s), "
         f"{len(loaded.ground_ids)} ground points; hash {loaded.job_hash[:12]}", verbose_only=True)
    db = run_history(loaded, args.no_history)          # the history, checked before the solve
    if loaded.priors:
        _say(args, priors_note(loaded.priors))
        _say(args, f"prior parameters: {', '.join(loaded.priors['used'])}", verbose_only=True)
    t0 = time.perf_counter()
    with Progress(None, "LM iterations", "it", quiet=args.quiet) as bar:
        def progress(it):
            bar.step(f"iteration {it.iteration:3d}  cost {it.error:.6g}  lambda {it.lambda_:.1e}  {it.seconds:.2f} s")

        try:
            result = solve_adjustment(assemble(loaded.adjustment), loaded.lm, progress)
        except OptimizationError:
            raise
        except ValueError as exc:
            if isinstance(exc, JobError):
                raise
            raise JobError(loaded.path, None, exc.args[0] if exc.args else str(exc)) from None
    seconds = time.perf_counter() - t0
    doc, rid = write_and_record(db, loaded.sensor, lambda: write_result_folder(
        loaded.output, loaded, result, seconds, overwrite=args.force), loaded.output,
        on_reserved=lambda r: loaded.history.update(run_id=r))
    st = doc["statistics"]
    _say(args, f"solved in {seconds:.2f} s, {len(result.iterations)} iterations: sigma0^2 {st['sigma0_sq']:.4f}, "
         f"chi-square {verdict(st['chi2_pass'])}; wrote {loaded.output}")
    if db is not None:
        for note in db.notes:
            _say(args, f"history: {note}")
        _say(args, f"recorded as run {rid} of {loaded.sensor} in {db.path}")
    return 0


def cmd_simulate(args):
    """Write a complete job (job.toml, its CSV files, truth.json) of a built-in scenario."""
    from .jobs import SIMULATED_JOBS

    if args.scenario not in SIMULATED_JOBS:
        raise ValueError(f"unknown scenario {args.scenario!r}; scenarios: {', '.join(SIMULATED_JOBS)}")
    if args.seed < 0:
        raise ValueError(f"--seed must be non-negative, got {args.seed}")
    given = [f"--{k}" for k in ("view", "model", "distribution") if getattr(args, k) is not None]
    if given and args.scenario != "prism":
        raise ValueError(f"{', '.join(given)} apply to the prism scenario only, not to {args.scenario}")
    if args.chips and args.scenario != "prism-calibration":
        raise ValueError(f"--chips applies to the prism-calibration scenario only, not to {args.scenario}")
    prism = {"view": args.view or "nadir", "model": args.model or "K1", "distribution": args.distribution or 1}
    if args.chips:
        prism["chips"] = True
    out = os.path.abspath(args.out)
    hold_output(args, out, "simulate")
    with atomic_folder(out, "simulate", args.force, detail=args.scenario) as tmp:
        SIMULATED_JOBS[args.scenario](tmp, args.seed, **prism)
    if args.chips:
        _say(args, f"wrote {out}: job.toml, ground.csv, chips/, chips.csv and truth.json; measure the chips, then run "
             f"the job: pbcal measure {out}/chips.csv -o {out}/measured.csv && pbcal run {out}/job.toml")
    else:
        _say(args, f"wrote {out}: job.toml, its files and truth.json; run it with: pbcal run {out}/job.toml")
    return 0


def cmd_analyze(args):
    """Pre-analysis of a job (graphs.analysis.job_analysis): DIR/analysis.json and analysis.md."""
    from .analysis.job_analysis import analyze, predicted_adjustment, write_analysis
    from .jobs import load_job

    if args.sigma_px is not None and not 1e-3 <= args.sigma_px <= 100.0:
        raise ValueError(f"--sigma-px must lie in [0.001, 100] px, got {args.sigma_px}")
    loaded = load_job(args.job, plan=True)
    out = os.path.abspath(args.out)
    hold_output(args, out, "analyze", protect=[loaded.path, *loaded.files])
    if args.sigma_px is not None and not loaded.planned:
        raise ValueError(f"{loaded.path}: --sigma-px is the sigma of planned measurements; this job has "
                         f"[[observations]], whose own sigmas are used")
    if loaded.planned and args.sigma_px is None:
        raise ValueError(f"{loaded.path}: the job has no [[observations]]: give the pixel sigma of the planned "
                         f"measurements (--sigma-px)")
    predicted = loaded.planned or args.predict
    adj = (predicted_adjustment(loaded.adjustment, args.sigma_px, loaded.planned) if predicted
           else loaded.adjustment)
    doc = {"job_file": os.path.abspath(loaded.path), "job_hash_sha256": loaded.job_hash, "kind": loaded.kind,
           "observations_from": ("planned: predicted from the metadata" if loaded.planned else
                                 "the job's, surveyed points predicted from the metadata" if predicted else
                                 "the job's, as measured"), **analyze(adj)}
    with atomic_folder(out, "analyze", args.force, protect=[loaded.path, *loaded.files]) as tmp:
        write_analysis(tmp, doc, loaded.path)
    if args.json:
        print(json.dumps(doc, indent=1, allow_nan=False))
    _say(args, f"wrote {out}/analysis.json and analysis.md" + ("" if doc["estimable"] else
                                                              f"; NOT ESTIMABLE: {doc['singular']}"))
    return 0


def cmd_report(args):
    from .output.results import render_reports
    render_reports(args.result_dir)
    _say(args, f"wrote {args.result_dir}/report.md and report.html")
    return 0


def cmd_history(args):
    from .history.store import History, compare, history_text
    if not 0 < args.alpha < 1:
        raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
    db = History(args.history)
    if args.sensor is None or args.list_sensors:
        if args.against is not None or args.plot:
            raise ValueError("--against and --plot need a SENSOR")
        return _list_sensors(args, db)
    runs = db.runs(args.sensor)
    if not runs:
        db.get_run(args.sensor)                     # raises with the sensors that exist
    new = runs[-1]
    old = rows = None
    if args.against is not None:
        old = db.get_run(args.sensor, args.against)     # raises with the runs that exist
        if old["id"] == new["id"]:
            raise ValueError(f"--against {args.against} is the latest run of {args.sensor} itself"
                             + ("" if len(runs) > 1 else " (its only run): there is nothing to compare it with"))
    elif len(runs) > 1:
        old = runs[-2]
    if old is not None:
        rows = compare(old, new, args.alpha)
    if args.plot:
        from .history.plot import history_figure
        names = [n for n in new["parameters"]]
        history_figure(runs, names, args.plot)
        _say(args, f"wrote {args.plot}: {len(names)} parameter panel(s) of {args.sensor}, estimate ± 2 sigma "
                   f"(unscaled) over {len(runs)} run(s), in the report's display units")
    if args.json:
        print(json.dumps({"sensor": args.sensor, "database": db.path, "pending": len(db.pending()),
                          "runs": [{k: r[k] for k in ("id", "utc", "job_name", "job_hash", "result_dir", "sigma0_sq",
                                                      "n_obs", "redundancy", "parameters", "values")} for r in runs],
                          "latest": new["id"], "against": old["id"] if old else None, "alpha": args.alpha,
                          "comparison": rows}, indent=1))
    else:
        print(history_text(args.sensor, runs, rows, old, new, args.alpha, database=db.path,
                           pending=db.pending()), end="")
    return 0


def _list_sensors(args, db):
    """`pbcal history` without a sensor, or with --list-sensors: the database and its sensors."""
    exists = os.path.lexists(db.path)
    sensors, pending = (db.sensors(), db.pending()) if exists else ({}, [])
    if args.json:
        print(json.dumps({"database": db.path, "exists": exists, "sensors": sensors, "pending": len(pending)},
                         indent=1))
        return 0
    lines = [f"History database: {db.path}" + ("" if exists else " (does not exist yet: no run recorded there)"),
             f"{len(sensors)} sensor(s)" + (":" if sensors else "")]
    lines += [f"  {name}: {n} run(s)" for name, n in sensors.items()]
    if pending:
        lines.append(f"{len(pending)} pending record(s) of runs in progress or interrupted (ids "
                     f"{', '.join(str(p[0]) for p in pending)}); the next run recording here settles them")
    print("\n".join(lines))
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
    r.add_argument("--out", "-o", metavar="DIR", help="result folder (default: the job's [output] folder)")
    r.add_argument("--force", action="store_true", help="replace an existing result folder that pbcal wrote")
    r.add_argument("--history", help="history database (default: the job's, $PBCAL_HISTORY or "
                   "$XDG_DATA_HOME/pbcal/history.sqlite)")
    r.add_argument("--no-history", action="store_true", help="do not record this calibration run")
    _verbosity(r)
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("simulate", help="write a complete job with its files and truth.json from a built-in scenario",
                       description="prism: a single-image orientation job on the simulated PRISM scene; "
                       "prism-calibration: a calibration job on the simulated calibration field (with --chips: its "
                       "observations to be measured by pbcal measure on the image chips of its signalised targets, "
                       "chips/ and chips.csv); strip: the "
                       "PRISM triplet strip (six images, three cameras, one orbit arc, tie points); pleiades: "
                       "the real Pleiades 2018 product with simulated control (attitude bias, drift and "
                       "focal-plane scale injected); jitter: a strip job of the staggered PRISM-like focal plane with "
                       "a 6.5 Hz attitude jitter seen through the CCD overlaps, its [images.jitter] the design of "
                       "pbcal experiments jitter. truth.json holds the true value of every parameter (jitter: the "
                       "knots and the camera; the K1 platform has no exact truth).")
    s.add_argument("scenario", help="prism, prism-calibration, strip, pleiades or jitter")
    s.add_argument("--out", "-o", metavar="DIR", required=True, help="job folder to write")
    s.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    s.add_argument("--view", choices=VIEWS, help="prism: view (default nadir)")
    s.add_argument("--model", choices=list(models_of(POSITION_ROTATION)), help="prism: platform model (default K1)")
    s.add_argument("--distribution", type=int, choices=(1, 2),
                   help="prism: 1: 14 GCP + 9 checkpoints (default); 2: 9 GCP + 14 checkpoints")
    s.add_argument("--chips", action="store_true", help="prism-calibration: image chips of the targets (chips/, "
                   "chips.csv) instead of observations; the job reads measured.csv, written by pbcal measure")
    s.add_argument("--force", action="store_true", help="replace an existing job folder that pbcal wrote")
    _verbosity(s)
    s.set_defaults(func=cmd_simulate)

    a = sub.add_parser("analyze", help="pre-analysis of a job: expected sigmas, estimability, correlations, "
                       "minimal detectable blunders",
                       description="Assemble the job as `pbcal run` would, linearised at its initial (metadata) "
                       "state, and write DIR/analysis.json and analysis.md: "
                       "the expected (unscaled) sigma of every parameter and ground point, estimability, "
                       "correlations and the minimal detectable blunder of every observation. Without "
                       "[[observations]] every surveyed point predicted inside an image is observed there with "
                       "--sigma-px; with them, their positions are used (--predict: predicted from the metadata).")
    a.add_argument("job", help="job file (.toml or .json)")
    a.add_argument("--out", "-o", metavar="DIR", required=True, help="folder for analysis.json and analysis.md")
    a.add_argument("--sigma-px", type=float, help="pixel sigma of the planned measurements (needed by jobs "
                   "without observation files)")
    a.add_argument("--predict", action="store_true", help="with observation files: predict the surveyed points' "
                   "image positions from the metadata instead of using the measured ones")
    a.add_argument("--force", action="store_true", help="replace an existing analysis folder written by pbcal")
    a.add_argument("--json", action="store_true", help="also print the analysis document (the content of "
                   "analysis.json) to stdout")
    _verbosity(a)
    a.set_defaults(func=cmd_analyze)

    rp = sub.add_parser("report", help="re-render report.md and report.html of a result folder from its files")
    rp.add_argument("result_dir", help="result folder of pbcal run")
    _verbosity(rp)
    rp.set_defaults(func=cmd_report)

    h = sub.add_parser("history", help="calibration runs of a sensor, the latest compared with an earlier one",
                       description="List the recorded calibration runs of SENSOR and compare the latest with an "
                       "earlier run (default: the one before) parameter by parameter: z = difference / combined "
                       "sigma, significant at family-wise level alpha (Bonferroni).")
    h.add_argument("sensor", nargs="?", help="sensor name, e.g. prism-nadir (without it: the database and "
                   "its sensors)")
    h.add_argument("--list-sensors", action="store_true", help="list the database path and its sensors")
    h.add_argument("--history", help="history database (default $PBCAL_HISTORY or $XDG_DATA_HOME/pbcal/history.sqlite)")
    h.add_argument("--against", type=int, help="run id to compare the latest run with (default: the previous run)")
    h.add_argument("--alpha", type=float, default=0.05, help="family-wise significance level (default 0.05)")
    h.add_argument("--plot", help="write the parameters over the runs to this PNG file")
    h.add_argument("--json", action="store_true", help="print JSON instead of a table")
    h.set_defaults(func=cmd_history)


EPILOG = f"""\
output:
  every command that writes a folder takes -o/--out DIR; an existing folder is replaced only
  with --force and only when pbcal wrote it. Progress goes to stderr (a bar on a terminal,
  one line per step otherwise) and never into a file; -q silences it.

exit codes:
  0  success
  {EXIT_INPUT}  bad input: a job, a file, an argument, an unwritable output, an output pbcal will
     not replace (one line names the file, the key or line and the problem; nothing written)
  {EXIT_SOLVE}  the solve failed (nothing written, nothing recorded in the history)
  {EXIT_INTERNAL}  internal error: a bug in pbcal, not in the input (PBCAL_DEBUG=1 adds the traceback)

'pbcal COMMAND --help' describes each command."""


def build_parser():
    p = argparse.ArgumentParser(prog="pbcal", description="Pushbroom sensor orientation and calibration "
                                "on GTSAM factor graphs.", epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"pbcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    register_experiments(sub)
    add_service_commands(sub)
    locate.register(sub)
    from .products.export import register as register_export      # pbcal export (graphs/products/export.py)
    register_export(sub)
    from .jobs.targets import register as register_measure  # pbcal measure (graphs/jobs/targets.py)
    register_measure(sub)
    return p


def experiments_parser():
    """`pbcal experiments blunders|consistency|bands|jitter|targets` (graphs.experiments.uncertainty_runs.register,
    graphs.experiments.band_runs.register, graphs.experiments.jitter_runs.register, graphs.experiments.targets.register)."""
    from .experiments.targets import register as register_targets
    p = argparse.ArgumentParser(prog="pbcal experiments", description="Uncertainty, band-alignment and jitter "
                                "experiments on the simulated scenes; target measurement on simulated chips.")
    sub = p.add_subparsers(dest="scenario", required=True)
    uncertainty_runs.register(sub)
    band_runs.register(sub)
    jitter_runs.register(sub)
    register_targets(sub)
    return p


def _heights_values(argv):
    """argv of ``pbcal export`` with the two values after --heights kept as values even when
    they are negative numbers in exponent form (-1e3), which argparse takes for options: such
    a value gets a leading space, which float() ignores."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--heights":
            out += ["--heights", *(f" {v}" if locate.NUMBER.match(v) else v for v in argv[i + 1:i + 3])]
            i += 3
            continue
        out.append(argv[i])
        i += 1
    return out


def parse_args(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) >= 2 and argv[0] == "experiments" and argv[1] in REGISTERED_EXPERIMENTS:
        return experiments_parser().parse_args(argv[1:])
    if argv and argv[0] == "locate":
        argv = locate.negative_values(argv)
    if argv and argv[0] == "export":
        argv = _heights_values(argv)
    return build_parser().parse_args(argv)


def _one_line(exc):
    """The message of an error on one line (a key or file name from the input may hold line breaks)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(exc))


def main(argv=None):
    """Run the command of `argv`; its return code, or the exit code of the exception it
    raised (module docstring: 2 bad input, 3 solve failed, 4 internal error)."""
    args = parse_args(argv)
    try:
        with contextlib.ExitStack() as held:            # outputs reserved by the command (hold_output)
            args.hold = held.enter_context
            return args.func(args)
    except ValueError as exc:
        print(f"pbcal: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        print(f"pbcal: error: cannot write the output: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except OptimizationError as exc:
        print(f"pbcal: solve failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SOLVE
    except Exception as exc:                       # a bug: not the user's fault
        if os.environ.get("PBCAL_DEBUG", "") not in ("", "0"):
            import traceback
            traceback.print_exc()
        print(f"pbcal: internal error: {type(exc).__name__}: {_one_line(exc)} (please report this; rerun with "
              f"PBCAL_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
