"""The handlers of the service and product commands (their arguments: cli.parser): run,
simulate, analyze, report, history, locate, export, measure and match. Each imports what its
command needs when it runs, so that ``pbcal locate`` loads the product model and nothing of
the solver, the reports or the experiments.
"""

import argparse
import json
import os
import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..history.store import History


def _say(args: argparse.Namespace, text: str, verbose_only: bool = False) -> None:
    if not getattr(args, "quiet", False) and (not verbose_only or getattr(args, "verbose", False)):
        print(text, file=sys.stderr, flush=True)


def cmd_run(args: argparse.Namespace) -> int:
    """Validate the job file, solve it by its kind, write the result folder, record a
    calibration run in the history."""
    from pbcal.scenarios.outputs import hold_output
    from ..adjustment.result import solve_adjustment
    from ..adjustment.assembler import assemble
    from ..analysis.reliability import FAMILYWISE, data_snooping
    from ..adjustment.optimizer import Iteration, OptimizationError
    from ..history.store import priors_note, run_history, write_and_record
    from ..jobs import JobError, load_job
    from ..output.progress import Progress
    from ..output.job_report import verdict
    from ..output.result_folder import write_result_folder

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
    as_json = getattr(args, "progress", "text") == "json"
    with Progress(None, "LM iterations", "it", quiet=args.quiet or as_json) as bar:
        def progress(it: Iteration) -> None:
            if as_json:                                 # one JSON object per line, for a program (pbcal serve)
                print(json.dumps({"iteration": it.iteration, "cost": it.error, "lambda": it.lambda_,
                                  "seconds": it.seconds}, allow_nan=False), file=sys.stderr, flush=True)
            elif it.iteration == 0:                     # the initial cost, before any step
                bar.step(f"initial cost {it.error:.6g}", n=0)
            else:
                bar.step(f"iteration {it.iteration:3d}  cost {it.error:.6g}  lambda {it.lambda_:.1e}  "
                         f"{it.seconds:.2f} s")

        try:
            snooping = data_snooping(loaded.adjustment, lambda adj: solve_adjustment(
                assemble(adj), loaded.lm, progress), familywise=FAMILYWISE) if loaded.snooping else None
            result = snooping.result if snooping else solve_adjustment(assemble(loaded.adjustment), loaded.lm,
                                                                        progress)
        except OptimizationError:
            raise
        except ValueError as exc:
            if isinstance(exc, JobError):
                raise
            raise JobError(loaded.path, None, exc.args[0] if exc.args else str(exc)) from None
    seconds = time.perf_counter() - t0
    superseded = db.runs_in(loaded.output) if db is not None else []      # run --force into a recorded folder
    doc, rid = write_and_record(db, loaded.sensor, lambda: write_result_folder(
        loaded.output, loaded, result, seconds, overwrite=args.force, snooping=snooping), loaded.output,
        on_reserved=lambda r: loaded.history.update(run_id=r))
    st = doc["statistics"]
    if snooping:
        _say(args, f"data snooping: {snooping.solves} solve(s), removed {len(snooping.rejected)} observation(s)"
             + "".join(f"; {r.point_id} in {r.image_id} (w {r.statistic:.2f})" for r in snooping.rejected))
    _say(args, f"solved in {seconds:.2f} s, {len(result.iterations)} iterations (cost {result.initial_error:.6g} -> "
         f"{result.iterations[-1].error if result.iterations else result.initial_error:.6g}): sigma0^2 "
         f"{st['sigma0_sq']:.4f}, chi-square {verdict(st['chi2_pass'], doc)}; wrote {loaded.output}")
    if db is not None:
        for note in db.notes:
            _say(args, f"history: {note}")
        _say(args, f"recorded as run {rid} of {loaded.sensor} in {db.name}")
    if superseded:                                  # a warning: said even with -q
        print(f"pbcal: warning: history run(s) {', '.join(map(str, superseded))} recorded {loaded.output} as their "
              f"result folder, which now holds run {rid}'s files: their results are superseded (their estimates stay "
              f"in the history)", file=sys.stderr, flush=True)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    """Write a complete job (job.toml, its CSV files, truth.json) of a built-in scenario."""
    from pbcal.scenarios.outputs import atomic_folder, hold_output
    from ..experiments.simulate import SIMULATED_JOBS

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


def cmd_analyze(args: argparse.Namespace) -> int:
    """Pre-analysis of a job (graphs.analysis.job_analysis): DIR/analysis.json and analysis.md."""
    from pbcal.scenarios.outputs import atomic_folder, hold_output
    from ..analysis.job_analysis import analyze, predicted_adjustment, write_analysis
    from ..jobs import load_job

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


def cmd_report(args: argparse.Namespace) -> int:
    from ..output.result_folder import render_reports
    render_reports(args.result_dir)
    _say(args, f"wrote {args.result_dir}/report.md, report.html and the plots' PNG files")
    return 0


def cmd_history(args: argparse.Namespace) -> int:
    from ..history.store import History, history_json, history_text, sensor_history
    if not 0 < args.alpha < 1:
        raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
    db = History(args.history)
    if args.force and not args.plot:
        raise ValueError("history: --force goes with --plot FILE (the only file it writes)")
    if args.plot:                                   # refused before any work; never the database
        from pbcal.scenarios.outputs import check_file_output, write_file_output
        from ..history.plot import history_figure, is_plot_file, plot_format
        fmt = plot_format(args.plot)
        rule = ("pbcal history --plot", lambda p: is_plot_file(p, fmt), args.force, [db.path],
                f"its {fmt.upper()} signature")
        check_file_output(args.plot, *rule)
    if args.sensor is None or args.list_sensors:
        if args.against is not None or args.plot:
            raise ValueError("--against and --plot need a SENSOR")
        return _list_sensors(args, db)
    doc = sensor_history(db, args.sensor, args.against, args.alpha)
    runs, new, old = doc["runs"], doc["latest_run"], doc["against_run"]
    if args.plot:
        names = [n for n in new["parameters"]]
        write_file_output(args.plot, history_figure(runs, names, fmt), *rule)
        _say(args, f"wrote {args.plot}: {len(names)} parameter panel(s) of {args.sensor}, estimate ± 2 sigma "
                   f"(unscaled) over {len(runs)} run(s), in the report's display units")
    if args.json:
        print(json.dumps(history_json(doc), indent=1))
    else:
        print(history_text(args.sensor, runs, doc["comparison"], old, new, args.alpha, database=db.name,
                           pending=doc["pending"]), end="")
    return 0


def _list_sensors(args: argparse.Namespace, db: "History") -> int:
    """`pbcal history` without a sensor, or with --list-sensors: the database and its sensors."""
    exists = db.exists()
    sensors, pending = (db.sensors(), db.pending()) if exists else ({}, [])
    if args.json:
        print(json.dumps({"database": db.name, "exists": exists, "sensors": sensors, "pending": len(pending)},
                         indent=1))
        return 0
    lines = [f"History database: {db.name}" + ("" if exists else " (does not exist yet: no run recorded there)"),
             f"{len(sensors)} sensor(s)" + (":" if sensors else "")]
    lines += [f"  {name}: {n} run(s)" for name, n in sensors.items()]
    if pending:
        lines.append(f"{len(pending)} pending record(s) of runs in progress or interrupted (ids "
                     f"{', '.join(str(p[0]) for p in pending)}); the next run recording here settles them")
    print("\n".join(lines))
    return 0


LOCATE_FORMS = ("give the pixel (--column C --line L --height H), the ground point (--lon LON --lat LAT --height H) "
                "or a file of points (--points FILE -o OUT.csv)")


def _locate_point(args: argparse.Namespace) -> tuple[bool, float, float, float]:
    """(inverse, a, b, height) of one point from the named options or the positional form
    ROW COL HEIGHT (--inverse: LON LAT HEIGHT), given one way only; (row, col) for a pixel,
    (lon, lat) for a ground point."""
    pixel, ground = [args.line, args.column], [args.lon, args.lat]
    named = [v is not None for v in pixel + ground + [args.height]]
    if args.values and any(named):
        raise ValueError("locate: give the point either as ROW COL HEIGHT or with the named options (--column, "
                         "--line, --lon, --lat, --height), not both")
    if args.values:
        if len(args.values) != 3:
            raise ValueError(f"locate: the positional form takes 3 values (ROW COL HEIGHT, or with --inverse LON LAT "
                             f"HEIGHT), got {len(args.values)}; or {LOCATE_FORMS}")
        return args.inverse, *args.values
    inverse = any(v is not None for v in ground)
    if inverse and any(v is not None for v in pixel):
        raise ValueError("locate: --column/--line (a pixel) and --lon/--lat (a ground point) exclude each other")
    if args.inverse and not inverse:
        raise ValueError("locate: --inverse applies to the positional form only; for a ground point give --lon "
                         "LON --lat LAT --height H")
    if not any(named):
        raise ValueError(f"locate: {LOCATE_FORMS}")
    given = ground if inverse else pixel
    missing = [o for o, v in zip(("--lon", "--lat") if inverse else ("--line", "--column"), given) if v is None]
    missing += ["--height"] if args.height is None else []
    if missing:
        raise ValueError(f"locate: missing {', '.join(missing)}; {LOCATE_FORMS}")
    return inverse, given[0], given[1], args.height


def cmd_locate(args: argparse.Namespace) -> int:
    """One point: print the located point labelled with the names of the JSON fields
    (``lon_deg=... lat_deg=...`` or ``row=... col=...``), or with --json one object with the
    pixel, the ground point and the direction; --points: every point of a CSV file into the
    CSV -o (graphs.products.locate.locate_table), nothing written when a row is bad (each
    named on stderr)."""
    if args.points is not None:
        return _locate_points(args)
    if args.out is not None or args.force:
        raise ValueError("locate: -o/--out and --force go with --points FILE (one point is printed)")
    from ..products.locate import locate, locate_inverse
    inverse, a, b, h = _locate_point(args)
    if inverse:
        (row, col), (lon, lat) = (float(v) for v in locate_inverse(args.metadata, a, b, h, args.image)), (a, b)
        text = f"row={row:.6f} col={col:.6f}"
    else:
        (lon, lat), (row, col) = (float(v) for v in locate(args.metadata, a, b, h, args.image)), (a, b)
        text = f"lon_deg={lon:.10f} lat_deg={lat:.10f}"
    if args.json:
        text = json.dumps({"direction": "ground-to-image" if inverse else "image-to-ground",
                           "row": float(row), "col": float(col), "lon_deg": float(lon), "lat_deg": float(lat),
                           "height_m": float(h)}, allow_nan=False)
    print(text)
    return 0


def _locate_points(args: argparse.Namespace) -> int:
    from pbcal.scenarios.files import csv_text
    from pbcal.scenarios.outputs import check_csv_output, write_csv_output
    from ..products.locate import TABLE_COLUMNS, locate_table
    given = [o for o, v in (("ROW COL HEIGHT", args.values), ("--column", args.column), ("--line", args.line),
                            ("--lon", args.lon), ("--lat", args.lat), ("--height", args.height),
                            ("--inverse", args.inverse), ("--json", args.json)) if v]
    if given:
        raise ValueError(f"locate --points: the file gives the points and their direction (its header); drop "
                         f"{', '.join(given)}")
    if args.out is None:
        raise ValueError("locate --points: give -o OUT.csv, the file to write")
    protect = [args.points, args.metadata]
    check_csv_output(args.out, TABLE_COLUMNS, "pbcal locate", args.force, protect)
    rows, bad = locate_table(args.metadata, args.points, args.image)
    if bad:
        for m in bad:
            print(f"pbcal: {m}", file=sys.stderr, flush=True)
        raise ValueError(f"{args.points}: {len(bad)} row(s) cannot be located (listed above); nothing written")
    path = write_csv_output(args.out, csv_text(rows, TABLE_COLUMNS), TABLE_COLUMNS, "pbcal locate", args.force,
                            protect)
    print(f"located {len(rows)} point(s); wrote {path}", file=sys.stderr)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """The RPC00B of a solved image (graphs.products.export) and its fit error, printed."""
    from ..products.export import export_rpc, summary
    if not args.rpc:
        raise ValueError("export: give --rpc PREFIX (the RPC model is the only export so far)")
    ex = export_rpc(args.result_dir, args.image, args.rpc, args.heights, args.force)
    if not args.quiet:
        print(summary(ex))
    return 0


def cmd_measure(args: argparse.Namespace) -> int:
    """The targets of a chip list measured into an observation CSV (graphs.jobs.chip_measurements)."""
    from ..jobs.chip_measurements import measure_chip_list
    done, n, out = measure_chip_list(args.chips, args.out, args.method, args.line_gsd_ratio, args.saturation,
                                     args.force)
    if not args.quiet:
        print(f"measured {done} of {n} chip(s) ({n - done} left out); wrote {out}", file=sys.stderr)
    return 0


def cmd_match(args: argparse.Namespace) -> int:
    """Tie points matched between the job's images into its observation CSV (graphs.jobs.matching)."""
    from ..jobs.load import load_job
    from ..jobs.matching import check_output, images_of, match_job, protected_inputs, write_observations
    from ..output.progress import Progress

    loaded = load_job(args.job, observations=False)
    path = check_output(args.out, protected_inputs(loaded))
    n = len(loaded.image_ids)
    with Progress(n + n * (n - 1) // 2, "matching", "step", quiet=args.quiet) as bar:
        result = match_job(loaded, bar.step)
    write_observations(path, result)
    per_image = ", ".join(f"{k} {v}" for k, v in images_of(result).items())
    measured = sum(1 for c in result.chips if c.measured)
    chips = f", {measured} of {len(result.chips)} reference chips measured" if result.chips else ""
    _say(args, f"{result.n_tracks} tie points{chips} ({per_image} observations; {result.n_dropped} contradictory "
         f"tracks dropped); wrote {path}")
    for s in result.pairs:
        _say(args, s.line())
    for c in result.chips:
        if c.measured and not c.failed:
            _say(args, c.line())
        else:
            print(f"pbcal: {c.line()}", file=sys.stderr, flush=True)          # left out somewhere: said even with --quiet
    return 0
