"""The experiment commands of the command line: ``pbcal experiments prism|calibration|
preanalysis`` (the studies of the two papers on the built-in simulated scenes) and ``pbcal
orient prism`` (one orientation of the simulated PRISM scene, printed); ``pbcal experiments
blunders|consistency`` are graphs.experiments.uncertainty_runs', ``pbcal experiments bands``
graphs.experiments.band_runs'. Outputs follow scenarios.outputs.
"""

import os
import sys
import time

from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.platforms import POSITION_ROTATION, models_of
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.outputs import atomic_folder, hold_output
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.prism_conditions import CONDITIONS, PAPER, conditions
from pbcal.scenarios.sensors import VIEWS

from .calibration_runs import run_calibration_seeds, transfer_test, truth_of, write_calibration_experiments
from .prism import MODELS, VIEW_ORDER, run_experiments, scene_job, summarize, write_experiments
from .prism_findings import sensitivity_orientations, study_markdown
from ..adjustment.keys import block_label
from ..builders.orientation import orient_image
from ..output.progress import Progress, seed_arguments, seed_range
from ..output.report import orientation_markdown, write_orientation

EXPERIMENTS = ("prism", "calibration", "preanalysis")
# registered by uncertainty_runs, band_runs, jitter_runs and target_experiments
REGISTERED_EXPERIMENTS = ("blunders", "consistency", "bands", "jitter", "targets")
N_EXPERIMENTS = len(MODELS) * 2 * len(VIEW_ORDER)          # the PRISM matrix: models x GCP distributions x views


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
    seeds = seed_range(args)
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()

    cond = conditions(args.conditions)
    total = len(seeds) * N_EXPERIMENTS + (sensitivity_orientations(len(seeds)) if cond is PAPER else 0)
    with Progress(total, "orientations", "orientation", quiet=args.quiet) as bar:
        def progress(row):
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


def cmd_preanalysis_studies(args):
    """Pre-analysis studies (graphs.analysis.preanalysis): expected precision against the number and
    layout of GCPs (PRISM, ON1 and K1) and the estimability of interior sets with one and two
    view directions (calibration field); DIR/preanalysis_gcp.csv, preanalysis_interior.csv
    and preanalysis.md."""
    from pbcal.scenarios.files import csv_text

    from .preanalysis_studies import gcp_study, interior_study
    from ..output.report import atomic_write_text, markdown_table
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()
    gcp = [r for model in ("ON1", "K1") for r in gcp_study(model)]
    gcp_cols = ("model", "layout", "n_gcp", "mean_ground_sigma_m", "max_ground_sigma_m")
    gcp = [{c: r.get(c, "") for c in gcp_cols} for r in gcp]
    inter = interior_study()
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


def cmd_calibration_experiments(args):
    """The simulated calibration field over seeds: calibration.csv (one row per camera
    parameter), the report of the first seed's run and the transfer test."""
    seed_range(args)
    hold_output(args, args.out, "experiments")
    t0 = time.perf_counter()
    first = {}

    with Progress(args.seeds, "calibrations", "seed", quiet=args.quiet) as bar:
        def progress(seed, res):
            first.setdefault("result", (seed, res))
            bar.step(f"seed {seed}: sigma0^2 {res.sigma0_sq:.4f} chi2 {'pass' if res.chi2.passed else 'FAIL'} "
                     f"{len(res.iterations)} iterations")

        rows = run_calibration_seeds(range(args.first_seed, args.first_seed + args.seeds), progress=progress)
    seed, res = first["result"]
    fld = simulate_calibration_field(seed)
    def block(kind, ccd=None):                     # one camera: its labels show no owner
        return res.blocks[block_label(kind, None, False, ccd)].values
    calibrated = (block(INTERIOR), [block(CCD, i) for i in range(fld.camera.layout.n_ccd)], block(MOUNTING))
    transfer = transfer_test(fld, calibrated, seed)
    with atomic_folder(args.out, "experiments", args.force, detail="calibration") as tmp:
        write_calibration_experiments(tmp, rows, res, truth_of(fld), transfer)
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
    print(orientation_markdown(result))             # the report itself: -q silences chatter only
    return 0


def register(sub):
    """The `experiments` and `orient` subcommands."""
    e = sub.add_parser("experiments", help="run a built-in simulated experiment: 'prism' (the PRISM paper's matrix: "
                       "8 models x 2 GCP distributions x 2 views), 'calibration' (the calibration paper's calibration "
                       "field over seeds), 'preanalysis' (expected-precision studies), 'blunders' or "
                       "'consistency' (see pbcal experiments blunders --help), 'bands' (band alignment, see pbcal "
                       "experiments bands --help), 'jitter' (attitude jitter from band and CCD parallax, see pbcal "
                       "experiments jitter --help), 'targets' (target measurement on simulated chips, see pbcal "
                       "experiments targets --help)")
    e.add_argument("scenario", help="prism, calibration, preanalysis, blunders, consistency, bands, jitter or targets")
    e.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder (prism: experiments.md, experiments.csv; "
                   "calibration: calibration.csv, calibration.md, calibration_report.json/.md)")
    e.add_argument("--conditions", choices=list(CONDITIONS), default="paper",
                   help="prism: simulation conditions. 'paper' (default): the PRISM paper's noise, a paper-like "
                   "GCP layout, ALOS attitude and a J2+J3+J4 orbit, with the paper's published values, findings "
                   "and a one-factor sensitivity table; 'ideal': 1 px noise, well-spread GCPs (the earlier scene)")
    e.add_argument("--force", action="store_true", help="replace an existing output folder that pbcal wrote")
    seed_arguments(e, 1)
    e.add_argument("-q", "--quiet", action="store_true", help="no progress or summary on stderr/stdout")
    e.set_defaults(func=cmd_experiments)

    o = sub.add_parser("orient", help="orient one image of a built-in scenario and print its report")
    o.add_argument("scenario", help="built-in scenario: prism")
    o.add_argument("--view", choices=VIEWS, default="nadir", help="PRISM view (default nadir)")
    o.add_argument("--model", choices=list(models_of(POSITION_ROTATION)), default="K1",
                   help="position-rotation platform model (default K1)")
    o.add_argument("--distribution", type=int, choices=(1, 2), default=1,
                   help="1: 14 GCP + 9 checkpoints (default); 2: 9 GCP + 14 checkpoints")
    o.add_argument("--seed", type=int, default=0, help="noise seed of the simulated scene (default 0)")
    o.add_argument("--out", "-o", metavar="DIR", help="also write result.json and report.md to this folder")
    g = o.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="no chatter on stderr (the report is still printed)")
    g.add_argument("-v", "--verbose", action="store_true", help="print every LM iteration on stderr")
    o.set_defaults(func=cmd_orient)
