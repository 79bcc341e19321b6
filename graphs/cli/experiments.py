"""The handlers of the experiment commands (their arguments: cli.parser): ``pbcal experiments
prism|calibration|preanalysis`` (the studies of the two papers on the built-in simulated
scenes), ``pbcal orient prism`` (one orientation of the simulated PRISM scene as a job run, its report printed),
``pbcal experiments blunders|consistency`` (graphs.experiments.uncertainty_runs), ``bands``
(graphs.experiments.band_runs), ``jitter`` (graphs.experiments.jitter_runs), ``targets``
(graphs.experiments.targets) and ``ventoux`` (graphs.experiments.ventoux, the real pair). Imported only when one of them runs. Outputs follow
scenarios.outputs.
"""

import argparse
import base64
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.mounting import MOUNTING
from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.files import csv_text
from pbcal.scenarios.outputs import atomic_folder, hold_output
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.prism_conditions import PAPER, conditions

from ..experiments import band_runs, jitter_runs, point_sigmas, preanalysis_studies, uncertainty_runs
from ..experiments import targets as target_runs
from ..experiments.jitter_findings import jitter_markdown
from ..experiments.calibration_runs import run_calibration_seeds, transfer_test, truth_of, write_calibration_experiments
from ..experiments.prism import MODELS, VIEW_ORDER, run_experiments, scene_job, summarize, write_experiments
from ..experiments.prism_findings import sensitivity_orientations, study_markdown
from ..adjustment.keys import block_label
from ..builders.calibration import CalibrationResult
from ..output.progress import Progress
from ..output.summaries import markdown_table
from .parser import MAX_SEEDS, REGISTERED_EXPERIMENTS

EXPERIMENTS = ("prism", "calibration", "preanalysis")
N_EXPERIMENTS = len(MODELS) * 2 * len(VIEW_ORDER)          # the PRISM matrix: models x GCP distributions x views


def seed_range(seeds: int, first_seed: int, minimum: int = 1, why: str = "") -> range:
    """The seeds of an experiment over seeds: range(first_seed, first_seed + seeds) (the
    options --first-seed and --seeds), refused (ValueError, exit code 2) when `seeds` <
    `minimum` (`why`: the reason, for the message) or > MAX_SEEDS, or `first_seed` is
    negative."""
    if seeds < minimum:
        raise ValueError(f"--seeds must be at least {minimum}{f' ({why})' if why else ''}, got {seeds}")
    if seeds > MAX_SEEDS:
        raise ValueError(f"--seeds must lie in [{minimum}, {MAX_SEEDS}], got {seeds}")
    if first_seed < 0:
        raise ValueError(f"--first-seed must be non-negative, got {first_seed}")
    return range(first_seed, first_seed + seeds)


def _scenario(name: str, known: Sequence[str] = ("prism",)) -> str:
    if name not in known:
        raise ValueError(f"unknown scenario {name!r}; built-in scenarios: {', '.join(known)}")
    return name


def cmd_experiments(args: argparse.Namespace) -> int:
    if args.scenario not in EXPERIMENTS:
        _scenario(args.scenario, EXPERIMENTS + REGISTERED_EXPERIMENTS)
    if args.scenario == "calibration":
        return cmd_calibration_experiments(args)
    if args.scenario == "preanalysis":
        return cmd_preanalysis_studies(args)
    seeds = seed_range(args.seeds, args.first_seed)
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()

    cond = conditions(args.conditions)
    total = len(seeds) * N_EXPERIMENTS + (sensitivity_orientations(len(seeds)) if cond is PAPER else 0)
    with Progress(total, "orientations", "orientation", quiet=args.quiet) as bar:
        def progress(row: dict[str, Any]) -> None:
            bar.step(f"seed {row['seed']} exp {row['experiment']:2d} {row['view']:8s} D{row['distribution']} "
                     f"{row['model']:5s} chi2 {row['chi2']:7.3f}/{row['chi2_critical']:.2f} "
                     f"RMSE X_L {row['rmse_XL_m']:.2f} m Y_L {row['rmse_YL_m']:.2f} m")

        rows = run_experiments(seeds=seeds, progress=progress, conditions=cond)
        study = study_markdown(rows, cond, list(seeds), progress)
    with atomic_folder(args.out, "experiments", args.force, detail="prism") as tmp:
        write_experiments(tmp, rows, summarize(rows), cond.describe(), study)
    if not args.quiet:
        print(f"{len(rows)} orientations in {time.perf_counter() - t0:.1f} s; wrote {args.out}/experiments.md "
              f"and experiments.csv")
    return 0


def cmd_preanalysis_studies(args: argparse.Namespace) -> int:
    """Pre-analysis studies (graphs.experiments.preanalysis_studies): expected precision against the number and
    layout of GCPs (PRISM, ON1 and K1) and the estimability of interior sets with one and two
    view directions (calibration field); DIR/preanalysis_gcp.csv, preanalysis_interior.csv
    and preanalysis.md."""
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()
    gcp = [r for model in ("ON1", "K1") for r in preanalysis_studies.gcp_study(model)]
    gcp_cols = ("model", "layout", "n_gcp", "mean_ground_sigma_m", "max_ground_sigma_m")
    gcp = [{c: r.get(c, "") for c in gcp_cols} for r in gcp]
    inter = preanalysis_studies.interior_study()
    int_cols = ("passes", "interior", "estimable", "max_correlation", "between")
    inter = [{c: r[c] for c in int_cols} for r in inter]
    md = ["# Pre-analysis studies\n",
          "Expected (unscaled) precision from the design alone, linearised at the nominal state.\n",
          "## Horizontal ground sigma at all 23 PRISM points vs GCP number and layout\n",
          markdown_table(gcp, gcp_cols),
          "\n## Interior parameter sets on the calibration field (1 or 2 passes)\n",
          markdown_table(inter, int_cols)]
    with atomic_folder(args.out, "experiments", args.force, detail="preanalysis") as tmp:
        atomic_write_text(os.path.join(tmp, "preanalysis_gcp.csv"), csv_text(gcp, gcp_cols))
        atomic_write_text(os.path.join(tmp, "preanalysis_interior.csv"), csv_text(inter, int_cols))
        atomic_write_text(os.path.join(tmp, "preanalysis.md"), "\n".join(md))
    if not args.quiet:
        print(f"pre-analysis studies in {time.perf_counter() - t0:.1f} s; wrote {args.out}/preanalysis.md")
    return 0


def cmd_calibration_experiments(args: argparse.Namespace) -> int:
    """The simulated calibration field over seeds: calibration.csv (one row per camera
    parameter), the report of the first seed's run and the transfer test."""
    seed_range(args.seeds, args.first_seed)
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()
    first: dict[str, Any] = {}

    with Progress(args.seeds, "calibrations", "seed", quiet=args.quiet) as bar:
        def progress(seed: int, res: CalibrationResult) -> None:
            first.setdefault("result", (seed, res))
            bar.step(f"seed {seed}: sigma0^2 {res.sigma0_sq:.4f} chi2 {'pass' if res.chi2.passed else 'FAIL'} "
                     f"{len(res.iterations)} iterations")

        rows = run_calibration_seeds(range(args.first_seed, args.first_seed + args.seeds), progress=progress)
    seed, res = first["result"]
    fld = simulate_calibration_field(seed)
    def block(kind: str, ccd: int | None = None) -> np.ndarray:     # one camera: its labels show no owner
        return res.blocks[block_label(kind, None, False, ccd)].values
    calibrated = (block(INTERIOR), [block(CCD, i) for i in range(fld.camera.layout.n_ccd)], block(MOUNTING))
    transfer = transfer_test(fld, calibrated, seed)
    with atomic_folder(args.out, "experiments", args.force, detail="calibration") as tmp:
        write_calibration_experiments(tmp, rows, res, truth_of(fld), transfer)
    if not args.quiet:
        print(f"{args.seeds} calibration run(s) in {time.perf_counter() - t0:.1f} s; wrote {args.out}/calibration.csv, "
              f"calibration.md and calibration_report.json/.md")
    return 0


def cmd_orient(args: argparse.Namespace) -> int:
    """Orient one image of the simulated PRISM scene as a job run: the job that ``pbcal simulate
    prism`` writes, solved by ``pbcal run`` into its result folder; with --out DIR they are kept
    as DIR/job and DIR/result, otherwise written to a temporary folder. DIR is a pbcal folder of
    kind orient under the rules of every output (scenarios.outputs: new or empty, or an orient
    folder with nothing but what pbcal wrote, replaced with --force; never the current or home
    folder; locked while written), given its manifest once both are written. Prints the result
    folder's report.md (-q silences chatter, not the report)."""
    from pbcal.scenarios.manifest import write_manifest
    from .commands import cmd_run
    from ..experiments.simulate import SIMULATED_JOBS

    _scenario(args.scenario)
    if args.seed < 0:
        raise ValueError(f"--seed must be non-negative, got {args.seed}")
    with tempfile.TemporaryDirectory(prefix="pbcal-orient-") as scratch:
        base = os.path.abspath(args.out) if args.out else scratch
        if args.out:
            hold_output(args, base, "orient")       # refused, or locked until the command returns
        folder, result = os.path.join(base, "job"), os.path.join(base, "result")
        with atomic_folder(folder, "simulate", args.force, detail=args.scenario) as tmp:   # locked while written
            job = SIMULATED_JOBS[args.scenario](tmp, args.seed, view=args.view, model=args.model,
                                                distribution=args.distribution)
        cmd_run(argparse.Namespace(job=os.path.join(folder, os.path.relpath(job, tmp)), out=result, force=args.force,
                                   history=None, no_history=True, quiet=args.quiet, verbose=args.verbose))
        if args.out:
            write_manifest(base, "orient", args.scenario)
        with open(os.path.join(result, "report.md"), encoding="utf-8") as f:
            print(f.read(), end="")
    return 0


def cmd_blunders(args: argparse.Namespace) -> int:
    seeds = seed_range(args.seeds, args.first_seed)
    hold_output(args, args.out, "experiments")
    with Progress(len(seeds) * len(uncertainty_runs.SIZES_PX), "blunder trials", "trial", quiet=args.quiet) as bar:
        def progress(t: dict[str, Any]) -> None:
            if "failed" in t:                   # a warning: shown even with -q
                print(f"seed {t['seed']} {t['size_px']:4.0f} px: failed: {t['failed']}", file=sys.stderr, flush=True)
            bar.step(f"seed {t['seed']} {t['size_px']:4.0f} px: " + ("failed" if "failed" in t else
                     f"detected {t['detected']}/{t['injected']}, false alarms {t['false_alarms']}, RMSE clean "
                     f"{t['rmse_clean_m']:.3f} blunders {t['rmse_blunders_m']:.3f} after {t['rmse_after_m']:.3f} m"))

        trials = uncertainty_runs.run_blunders(seeds, progress=progress)
    with atomic_folder(args.out, "experiments", args.force, detail="blunders") as tmp:
        path = os.path.join(args.out, os.path.basename(uncertainty_runs.write_blunders(tmp, trials)))
    if not args.quiet:
        print(f"wrote {path}")
    return 0


def cmd_consistency(args: argparse.Namespace) -> int:
    seeds = seed_range(args.seeds, args.first_seed)      # one seed: the band of a single trial's NEES, chi2(d)
    hold_output(args, args.out, "experiments")
    rows = uncertainty_runs.run_consistency(seeds, workers=getattr(args, "workers", None), scheduler=getattr(args, "scheduler", None),
                           progress=not args.quiet)
    with atomic_folder(args.out, "experiments", args.force, detail="consistency") as tmp:
        path = os.path.join(args.out, os.path.basename(uncertainty_runs.write_consistency(tmp, rows)))
    if not args.quiet:
        for r in rows:
            print(f"{r['block']:12s} dof {r['dof']:3d} mean NEES {r['mean_nees']:8.3f} "
                  f"band [{r['lower']:.3f}, {r['upper']:.3f}] {'inside' if r['inside'] else 'OUTSIDE'}")
        print(f"wrote {path}")
    return 0


def cmd_points(args: argparse.Namespace) -> int:
    """`pbcal experiments points -o DIR`: points.md and point_seeds.csv (experiments.point_sigmas)."""
    seeds = seed_range(args.seeds, args.first_seed, 2, why="the band of the mean comes from the spread of the "
                       "per-seed means")
    hold_output(args, args.out, "experiments")
    with Progress(len(seeds), "strip runs", "seed", quiet=args.quiet) as bar:
        study = point_sigmas.point_sigma_study(seeds, progress=lambda r: bar.step(
            f"seed {r['seed']}: mean z2 {r['mean_z2']:.3f} over {r['n_points']} points"))
    text = point_sigmas.study_text(study)
    with atomic_folder(args.out, "experiments", args.force, detail="points") as tmp:
        atomic_write_text(os.path.join(tmp, "points.md"), text)
        atomic_write_text(os.path.join(tmp, "point_seeds.csv"), csv_text(study["per_seed"], point_sigmas.SEED_COLUMNS))
    if not args.quiet:
        print(text, end="")
        print(f"wrote {os.path.join(args.out, 'points.md')} and point_seeds.csv")
    return 0


def cmd_bands(args: argparse.Namespace) -> int:
    """`pbcal experiments bands -o DIR`: bands.csv, registration.csv and bands.md."""
    seeds = seed_range(args.seeds, args.first_seed, 2, why="bands.csv gives the standard deviation of the "
                       "normalised errors over the seeds, which one seed does not have")
    hold_output(args, args.out, "experiments")
    config = band_runs.BandConfig(camera=args.camera)
    t0 = time.perf_counter()

    with Progress(args.seeds, "band-alignment runs", "seed", quiet=args.quiet) as bar:
        def progress(seed: int, res: CalibrationResult) -> None:
            bar.step(f"seed {seed}: sigma0^2 {res.sigma0_sq:.4f} chi2 {'pass' if res.chi2.passed else 'FAIL'} "
                     f"{len(res.iterations)} iterations")
        rows, reg = band_runs.run_band_seeds(seeds, config, progress)
    with atomic_folder(args.out, "experiments", args.force, detail="bands") as tmp:
        atomic_write_text(os.path.join(tmp, "bands.csv"), csv_text(rows, band_runs.BANDS_COLUMNS))
        atomic_write_text(os.path.join(tmp, "registration.csv"), csv_text(reg, band_runs.REGISTRATION_COLUMNS))
        atomic_write_text(os.path.join(tmp, "bands.md"), band_runs.band_markdown(rows, reg, config))
    if not args.quiet:
        print(f"{args.seeds} band-alignment run(s) in {time.perf_counter() - t0:.1f} s; wrote {args.out}/bands.csv, "
              f"registration.csv and bands.md")
    return 0


def cmd_jitter(args: argparse.Namespace) -> int:
    seeds = seed_range(args.seeds, args.first_seed)
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()
    cases = list(jitter_runs.CASES) if args.cases is None else [c.strip() for c in args.cases.split(",")]
    unknown = [c or "(empty)" for c in cases if c not in jitter_runs.CASES]
    if unknown:
        raise ValueError(f"unknown jitter case(s) {', '.join(unknown)}; cases: {', '.join(jitter_runs.CASES)}")
    rows = []
    with Progress(len(cases) * len(seeds), "jitter runs", "run", quiet=args.quiet) as bar:
        for name in cases:
            rows.append(jitter_runs.run_case(name, seeds, progress=bar.step))
    with atomic_folder(args.out, "experiments", args.force, detail="jitter") as tmp:
        atomic_write_text(os.path.join(tmp, "jitter.csv"), csv_text(rows, jitter_runs.COLUMNS))
        atomic_write_text(os.path.join(tmp, "jitter.md"), jitter_markdown(rows, time.perf_counter() - t0))
        for r in rows:
            if "png" in r:
                with open(os.path.join(tmp, f"jitter_{r['case']}.png"), "wb") as f:
                    f.write(base64.b64decode(r["png"]))
    if not args.quiet:
        print(f"wrote {os.path.join(args.out, 'jitter.csv')}, jitter.md and the figures "
              f"({time.perf_counter() - t0:.0f} s)")
    return 0


def cmd_targets(args: argparse.Namespace) -> int:
    if not 10 <= args.n <= 100_000:
        raise ValueError(f"--n must lie in [10, 100000], got {args.n}")
    if args.seed < 0:
        raise ValueError(f"--seed must be non-negative, got {args.seed}")
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()

    with Progress(target_runs.n_rows(), "target rows", "row", quiet=args.quiet) as bar:
        def progress(r: dict[str, Any]) -> None:
            bar.step(f"{r['method']:8s} {r['target']:6s} size {r['size_px']:4g} SNR {r['snr']:3d}: bias "
                     f"{r['bias_px']:.4f} rms {r['rms_px']:.4f} sigma {r['mean_sigma_px']:.4f} ratio {r['ratio']:.3f} "
                     f"{r['meets']}")

        rows = target_runs.target_experiments(args.n, args.seed, progress)
    with atomic_folder(args.out, "experiments", args.force, detail="targets") as tmp:
        atomic_write_text(os.path.join(tmp, "targets.csv"), csv_text(rows, target_runs.COLUMNS))
        atomic_write_text(os.path.join(tmp, "targets.md"), target_runs.targets_markdown(rows, args.n, args.seed))
    if not args.quiet:
        print(f"{len(rows)} rows in {time.perf_counter() - t0:.1f} s; wrote {args.out}/targets.csv and targets.md",
              file=sys.stderr)
    return 0


def cmd_ventoux(args: argparse.Namespace) -> int:
    """The real Ventoux pair (graphs.experiments.ventoux): DIR/ventoux.csv, ventoux.md, ventoux.png, job/."""
    from ..experiments.ventoux import TARGETS, ventoux_study

    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()
    with atomic_folder(args.out, "experiments", args.force, detail="ventoux") as tmp:
        with Progress(6, "ventoux", "step", quiet=args.quiet) as bar:
            study = ventoux_study(os.path.join(tmp, "job"), bar.step)
        atomic_write_text(os.path.join(tmp, "ventoux.csv"), study.csv())
        atomic_write_text(os.path.join(tmp, "ventoux.md"), study.markdown)
        with open(os.path.join(tmp, "ventoux.png"), "wb") as f:
            f.write(base64.b64decode(study.png))
    if not args.quiet:
        for k, v in study.quantities.items():
            met = "" if k not in TARGETS else f"  (target {TARGETS[k][0]}: {'met' if TARGETS[k][1](study.quantities) else 'NOT met'})"
            print(f"{k} = {v:.4g}{met}", file=sys.stderr)
        print(f"{time.perf_counter() - t0:.1f} s; wrote {args.out}/ventoux.csv, ventoux.md, ventoux.png", file=sys.stderr)
    return 0
