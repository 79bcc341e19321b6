"""Every argument of the command line: ``build_parser`` (pbcal and its commands),
``experiments_parser`` (``pbcal experiments blunders|consistency|points|bands|jitter|targets|ventoux``) and
``parse_args``, the one entry that picks the parser (``pbcal locate`` read intermixed, its
positional values allowed after an option); every parser is a ``Parser`` (negative
numbers are values, a usage error is one line).

Building a parser imports nothing heavy (no gtsam, numpy, scipy, pyproj, matplotlib, no
experiment): each command names its handler as ``"module.function"`` of this package
(``handler`` in the parsed arguments), imported by main only when the command runs. The
choices and figures the help states whose home modules are heavy are written here, and
tests/test_cli_options.py checks them against those modules.
"""

import argparse
import re
import sys
from collections.abc import Sequence
from typing import Any, NoReturn, cast

from pbcal import __version__

EXIT_INPUT, EXIT_SOLVE, EXIT_INTERNAL = 2, 3, 4

# the names of heavy modules' registries (checked against them by tests/test_cli_options.py)
VIEWS = ("nadir", "backward")                                                 # scenarios.sensors.VIEWS
PLATFORM_MODELS = ("K1", "K2", "J2-1", "J2-2", "ON1", "ON2", "P1", "P2")       # factors.platforms, position-rotation
CONDITIONS = ("paper", "ideal")                                               # scenarios.prism_conditions.CONDITIONS
JITTER_CASES = ("prism-6.5hz", "sine-3hz", "sine-10hz", "random-4-8hz", "bands-aster-1.5hz", "bands-prism-6.5hz",
                "bands-prism-6.5hz-free-alignment", "sine-16hz-above-nyquist", "sine-27hz-blind")  # jitter_runs.CASES
HEIGHT_MARGIN = (200.0, 0.25)        # products.export.HEIGHT_MARGIN_M, HEIGHT_MARGIN_FRACTION
JOB_KINDS = {"orientation": "one image", "calibration": "one camera, orbit-attitude images, recorded in the "
             "calibration history", "strip": "any cameras, orbit arcs and images, tie points"}  # jobs.schema.KINDS
REGISTERED_EXPERIMENTS = ("blunders", "consistency", "points", "bands", "jitter", "targets", "ventoux")   # experiments_parser's commands

PIXEL_HELP = ("pixels in the product's own convention, integers at pixel centres: Pleiades, SPOT 5, "
              "SPOT 6/7 (DIMAP) 1-based; DigitalGlobe ISD XML and RPB text 0-based")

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
  130, 143  interrupted by Ctrl-C (SIGINT), by SIGTERM: an output not completed is discarded

'pbcal COMMAND --help' describes each command."""

# a negative number as float() reads it: -5, -0.5, -.5, -1e3, -1_000, -inf, -Infinity, -nan
NEGATIVE_NUMBER = re.compile(r"^-(\d[\d_]*\.?[\d_]*|\.\d[\d_]*)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """argparse with the two rules of every pbcal command: a negative number (NEGATIVE_NUMBER)
    is a value wherever it stands (argparse's own rule knows -5 and -0.5 but takes -1e3 or
    -inf for an option), and a usage error is one line on stderr (the command's usage is
    under --help). Sub-command parsers are of this class too (add_subparsers uses the
    parent's class)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)            # type: ignore[arg-type]
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        command = self.prog.removeprefix("pbcal").strip()           # "orient", "experiments jitter", ...
        self.exit(EXIT_INPUT, f"pbcal: error: {command + ': ' if command else ''}{message}\n")


def count(text: str) -> int:
    """An argument that counts something: a whole number >= 1."""
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def _command(sub: "argparse._SubParsersAction[Parser]", name: str, handler: str, **kw: Any) -> argparse.ArgumentParser:
    """A sub-command whose handler is ``handler`` ("module.function" of pbcal.graphs.cli)."""
    p = sub.add_parser(name, **kw)
    p.set_defaults(handler=handler)
    return p


def _verbosity(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    g.add_argument("-v", "--verbose", action="store_true", help="more details on stderr")


MAX_SEEDS = 10_000        # seeds of one experiment: each is at least one adjustment (seconds), 10000 take hours


def _seeds(p: argparse.ArgumentParser, default: int, what: str = "number of noise seeds") -> None:
    p.add_argument("--seeds", type=int, default=default, help=f"{what}, at most {MAX_SEEDS} (default {default})")
    p.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")


def _force(p: argparse.ArgumentParser, what: str = "an existing output folder that pbcal wrote") -> None:
    p.add_argument("--force", action="count", default=0,
                   help=f"replace {what} (given twice: even when a file in it changed since pbcal wrote it)")


LOCATE: dict[str, Any] = dict(
    help="geolocate a pixel of a real product or of a solved image (or find the pixel of a "
    "ground point), one point or a file of points",
    usage="pbcal locate METADATA [--image ID] (--column C --line L --height H | --lon LON --lat LAT "
    "--height H | --points FILE -o OUT.csv [--force] | ROW COL HEIGHT [--inverse]) [--json]",
    description="Print 'lon_deg=LON lat_deg=LAT' (WGS84/ITRF degrees) of the pixel (--column, --line) "
    "at ellipsoidal --height [m], or 'row=LINE col=COLUMN' (pixels) of the ground point (--lon, --lat, "
    "--height) (--json: one JSON object); with --points, every point of a CSV file (header column, "
    "line, height_m: to ground; or lon_deg, lat_deg, height_m: to pixels; optional point_id) into "
    "OUT.csv (point_id, column, line, lon_deg, lat_deg, height_m), the product read once. Through the "
    "rigorous model of the product's metadata (RPB text: its RPC), or with a result folder and --image "
    "ID through the solved model of that image. The product is recognised by content. Pixel "
    "conventions: " + PIXEL_HELP + "; a solved image: its product's, simulated sensors pbcal's "
    "0-based. The positional form ROW COL HEIGHT (ROW is the line, COL the column; with --inverse "
    "LON LAT HEIGHT) is kept for scripts written before the named options.")


def _locate_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of pbcal locate (parse_args reads them intermixed: the positional values
    may follow an option, as in ``locate P.XML --inverse LON LAT HEIGHT``)."""
    p.add_argument("metadata", metavar="METADATA", help="product metadata: Pleiades/SPOT DIMAP XML, DigitalGlobe "
                   "ISD XML, or RPB text; or a result folder of pbcal run (with --image)")
    p.add_argument("values", metavar="ROW COL HEIGHT", nargs="*", type=float,
                   help="the positional form: ROW (the line) COL (the column) HEIGHT, or with --inverse LON LAT "
                   "HEIGHT; the same as --line ROW --column COL --height HEIGHT (or --lon, --lat, --height)")
    p.add_argument("--column", type=float, metavar="C", help="pixel column (" + PIXEL_HELP + ")")
    p.add_argument("--line", type=float, metavar="L", help="pixel line (row), in the same convention")
    p.add_argument("--lon", type=float, metavar="LON", help="ground point longitude [deg]: ground to image")
    p.add_argument("--lat", type=float, metavar="LAT", help="ground point latitude [deg]: ground to image")
    p.add_argument("--height", type=float, metavar="H", help="ellipsoidal height [m] of the point")
    p.add_argument("--points", metavar="FILE", help="CSV of points: header column,line,height_m (to ground) or "
                   "lon_deg,lat_deg,height_m (to pixels), optional point_id; needs -o")
    p.add_argument("-o", "--out", metavar="OUT.csv", help="with --points: the CSV to write (point_id, column, line, "
                   "lon_deg, lat_deg, height_m; must not exist, unless --force)")
    p.add_argument("--force", action="store_true", help="with --points: replace an OUT.csv that pbcal locate wrote")
    p.add_argument("--inverse", action="store_true", help="the positional form only: the values are LON LAT HEIGHT "
                   "(ground to image)")
    p.add_argument("--image", metavar="ID", help="with a result folder: the image whose solved model to use")
    p.add_argument("--json", action="store_true", help="one point: print one JSON object: direction (image-to-ground "
                   "or ground-to-image), row, col (px), lon_deg, lat_deg (deg), height_m (m)")
    return p


def add_service_commands(sub: "argparse._SubParsersAction[Parser]") -> None:
    """run, simulate, analyze, report, history."""
    r = _command(sub, "run", "commands.cmd_run", help="validate and run a job file (TOML or JSON) by its kind: "
                 + ", ".join(JOB_KINDS),
                 description="Validate the job file and every file it names, solve it by its kind ("
                 + "; ".join(f"{k}: {v}" for k, v in JOB_KINDS.items()) + "), write the result folder atomically "
                 "(results.json, residuals.csv, checkpoints.csv, report.md, report.html and the plots as PNG "
                 "files) and record a calibration run in the history.")
    r.add_argument("job", help="job file (.toml or .json)")
    r.add_argument("--out", "-o", metavar="DIR", help="result folder (default: the job's [output] folder)")
    _force(r, "an existing result folder that pbcal wrote")
    r.add_argument("--history", help="history database: an SQLite file, or a postgresql://USER:PASSWORD@HOST:PORT/DB "
                   "URL (default: the job's, $PBCAL_HISTORY_URL, $PBCAL_HISTORY or $XDG_DATA_HOME/pbcal/history.sqlite)")
    r.add_argument("--no-history", action="store_true", help="do not record this calibration run")
    r.add_argument("--progress", choices=("text", "json"), default="text",
                   help="how the LM iterations are shown on stderr: text (default; a bar on a terminal, else one line "
                   "each), or json: one JSON object per line, {iteration, cost, lambda, seconds} (iteration 0: the "
                   "initial cost), for a program that follows the run (pbcal serve); -q silences text only")
    _verbosity(r)

    s = _command(sub, "simulate", "commands.cmd_simulate",
                 help="write a complete job with its files and truth.json from a built-in scenario",
                 description="prism: a single-image orientation job on the simulated PRISM scene; "
                 "prism-calibration: a calibration job on the simulated calibration field (with --chips: its "
                 "observations to be measured by pbcal measure on the image chips of its signalised targets, "
                 "chips/ and chips.csv); strip: the "
                 "PRISM triplet strip (six images, three cameras, one orbit arc, tie points); pleiades: "
                 "the real Pleiades 2018 product with simulated control (attitude bias, drift and "
                 "focal-plane scale injected); jitter: a strip job of the staggered PRISM-like focal plane with "
                 "a 6.5 Hz attitude jitter seen through the CCD overlaps, its [images.jitter] the design of "
                 "pbcal experiments jitter. truth.json holds the true value of every parameter (jitter: the "
                 "knots and the camera; the K1 platform has no exact truth); ventoux: the real Pleiades pair over "
                 "Mont Ventoux (CNES shareloc data shipped with pbcal: two crops, their RPCs, the right one with a "
                 "60-line bias, SRTM and EGM96), a strip job with [dem] and [matching] whose observations pbcal "
                 "match writes (truth.json: the injected bias).")
    s.add_argument("scenario", help="prism, prism-calibration, strip, pleiades, jitter or ventoux")
    s.add_argument("--out", "-o", metavar="DIR", required=True, help="job folder to write")
    s.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    s.add_argument("--view", choices=VIEWS, help="prism: view (default nadir)")
    s.add_argument("--model", choices=PLATFORM_MODELS, help="prism: platform model (default K1)")
    s.add_argument("--distribution", type=int, choices=(1, 2),
                   help="prism: 1: 14 GCP + 9 checkpoints (default); 2: 9 GCP + 14 checkpoints")
    s.add_argument("--chips", action="store_true", help="prism-calibration: image chips of the targets (chips/, "
                   "chips.csv) instead of observations; the job reads measured.csv, written by pbcal measure")
    _force(s, "an existing job folder that pbcal wrote")
    _verbosity(s)

    a = _command(sub, "analyze", "commands.cmd_analyze",
                 help="pre-analysis of a job: expected sigmas, estimability, correlations, "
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
    _force(a, "an existing analysis folder written by pbcal")
    a.add_argument("--json", action="store_true", help="also print the analysis document (the content of "
                   "analysis.json) to stdout")
    _verbosity(a)

    rp = _command(sub, "report", "commands.cmd_report",
                  help="re-render report.md and report.html of a result folder from its files")
    rp.add_argument("result_dir", help="result folder of pbcal run")
    _verbosity(rp)

    h = _command(sub, "history", "commands.cmd_history",
                 help="calibration runs of a sensor, the latest compared with an earlier one",
                 description="List the recorded calibration runs of SENSOR and compare the latest with an "
                 "earlier run (default: the one before) parameter by parameter: z = difference / combined "
                 "sigma, significant at family-wise level alpha (Bonferroni).")
    h.add_argument("sensor", nargs="?", help="sensor name, e.g. prism-nadir (without it: the database and "
                   "its sensors)")
    h.add_argument("--list-sensors", action="store_true", help="list the database path and its sensors")
    h.add_argument("--history", help="history database: an SQLite file, or a postgresql:// URL (default "
                   "$PBCAL_HISTORY_URL, $PBCAL_HISTORY or $XDG_DATA_HOME/pbcal/history.sqlite)")
    h.add_argument("--against", type=int, help="run id to compare the latest run with (default: the previous run)")
    h.add_argument("--alpha", type=float, default=0.05, help="family-wise significance level (default 0.05)")
    h.add_argument("--plot", metavar="FILE", help="write the parameters over the runs to FILE, in the format its "
                   "suffix names (.png, .pdf or .svg; must not exist, unless --force)")
    h.add_argument("--force", action="store_true", help="with --plot: replace a plot file of that format")
    h.add_argument("--json", action="store_true", help="print JSON instead of a table")


def add_experiment_commands(sub: "argparse._SubParsersAction[Parser]") -> None:
    """experiments (prism, calibration, preanalysis) and orient."""
    e = _command(sub, "experiments", "experiments.cmd_experiments",
                 help="run a built-in simulated experiment: 'prism' (the PRISM paper's matrix: "
                 "8 models x 2 GCP distributions x 2 views), 'calibration' (the calibration paper's calibration "
                 "field over seeds), 'preanalysis' (expected-precision studies), 'blunders' or "
                 "'consistency' (see pbcal experiments blunders --help), 'bands' (band alignment, see pbcal "
                 "experiments bands --help), 'jitter' (attitude jitter from band and CCD parallax, see pbcal "
                 "experiments jitter --help), 'targets' (target measurement on simulated chips, see pbcal "
                 "experiments targets --help), 'ventoux' (the real Pleiades pair, see pbcal experiments ventoux "
                 "--help)")
    e.add_argument("scenario", help="prism, calibration, preanalysis, blunders, consistency, bands, jitter, targets "
                   "or ventoux")
    e.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder (prism: experiments.md, experiments.csv; "
                   "calibration: calibration.csv, calibration.md, calibration_report.json/.md)")
    e.add_argument("--conditions", choices=CONDITIONS, default="paper",
                   help="prism: simulation conditions. 'paper' (default): the PRISM paper's noise, a paper-like "
                   "GCP layout, ALOS attitude and a J2+J3+J4 orbit, with the paper's published values, findings "
                   "and a one-factor sensitivity table; 'ideal': 1 px noise, well-spread GCPs (the earlier scene)")
    _force(e)
    _seeds(e, 1)
    e.add_argument("-q", "--quiet", action="store_true", help="no progress or summary on stderr/stdout")

    o = _command(sub, "orient", "experiments.cmd_orient",
                 help="orient one image of a built-in scenario and print its report",
                 description="Write the job of pbcal simulate prism (job.toml, its files, truth.json) with these "
                 "options, solve it as pbcal run does into its result folder (results.json, residuals.csv, "
                 "checkpoints.csv, report.md, report.html) and print report.md. With --out DIR the job is kept in "
                 "DIR/job and the result folder in DIR/result; without it both go to a temporary folder.")
    o.add_argument("scenario", help="built-in scenario: prism")
    o.add_argument("--view", choices=VIEWS, default="nadir", help="PRISM view (default nadir)")
    o.add_argument("--model", choices=PLATFORM_MODELS, default="K1",
                   help="position-rotation platform model (default K1)")
    o.add_argument("--distribution", type=int, choices=(1, 2), default=1,
                   help="1: 14 GCP + 9 checkpoints (default); 2: 9 GCP + 14 checkpoints")
    o.add_argument("--seed", type=int, default=0, help="noise seed of the simulated scene (default 0)")
    o.add_argument("--out", "-o", metavar="DIR", help="keep the job in DIR and its result folder in DIR/result")
    _force(o)
    g = o.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="no progress or chatter on stderr (the report is "
                   "still printed)")
    g.add_argument("-v", "--verbose", action="store_true", help="more details on stderr")


def add_team_commands(sub: "argparse._SubParsersAction[Parser]") -> None:
    """serve (and its tokens), submit, status, fetch: the calibration service (cli.service)."""
    data_help = "the service's folder: tokens.json, jobs.sqlite, jobs/ (default $PBCAL_SERVICE_DATA or ./pbcal-service)"
    v = _command(sub, "serve", "service.cmd_serve", help="serve the calibration service: an HTTP API under /api/ and a "
                 "dashboard under /, jobs run on Dask",
                 usage="pbcal serve [--host 127.0.0.1] [--port N] [--history URL] [--scheduler ADDR | --workers N] "
                 "[--data DIR]\n       pbcal serve token add NAME --role viewer|submitter|admin [--data DIR]\n       pbcal serve stop [--data DIR]",
                 description="Serve submitted jobs: each is validated as pbcal run validates it (HTTP 422 with the "
                 "same message), queued, run by pbcal run on a Dask worker (a LocalCluster of --workers processes, or "
                 "the scheduler --scheduler), its calibration recorded in the history --history. Every request "
                 "needs a token (pbcal serve token add). Stops on SIGINT or SIGTERM; a restarted server takes up "
                 "the jobs it left.")
    v.add_argument("--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1: this machine only)")
    v.add_argument("--port", type=int, default=8470, help="TCP port (default 8470)")
    v.add_argument("--history", help="the history every calibration is recorded in: an SQLite file or a "
                   "postgresql:// URL (default $PBCAL_HISTORY_URL, else DATA/history.sqlite)")
    g = v.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDR", help="an existing Dask scheduler (tcp://HOST:PORT) whose workers "
                   "see --data at the same path")
    g.add_argument("--workers", type=count, help="processes of the local Dask cluster (default 2)")
    v.add_argument("--data", metavar="DIR", help=data_help)
    v.add_argument("--max-upload-mb", type=count, default=512, help="largest job archive accepted, MiB (default 512)")
    vs = cast("argparse._SubParsersAction[Parser]", v.add_subparsers(dest="serve_action", metavar="token|stop"))
    t = vs.add_parser("token", help="manage the API tokens of the service")
    ts: "argparse._SubParsersAction[Parser]" = t.add_subparsers(dest="token_action", required=True)
    ta = _command(ts, "add", "service.cmd_token", help="make a token for a user: printed once, on stdout, stored hashed")
    ta.add_argument("name", metavar="NAME", help="the user (letters, digits, _ . @ -)")
    ta.add_argument("--role", required=True, choices=("viewer", "submitter", "admin"),   # service.tokens.ROLES
                    help="viewer: read; submitter: also submit jobs; admin: also manage tokens")
    tr = _command(ts, "remove", "service.cmd_token", help="remove a user's token")
    tr.add_argument("name", metavar="NAME", help="the user whose token to remove")
    tl = _command(ts, "list", "service.cmd_token", help="list the users and their roles (never the tokens)")
    sp = _command(vs, "stop", "service.cmd_stop", help="stop the server of a data folder (SIGTERM) and wait until it "
                  "has stopped")
    for p in (ta, tr, tl, sp):
        p.add_argument("--data", metavar="DIR", help=data_help)

    def client(p: argparse.ArgumentParser) -> None:
        p.add_argument("--server", metavar="URL", help="the service, http://HOST:PORT (default $PBCAL_SERVER)")
        p.add_argument("--token", help="the API token (default $PBCAL_TOKEN)")

    s = _command(sub, "submit", "service.cmd_submit", help="send a job to a pbcal service; prints the job id",
                 description="Send the job file's folder as an archive to the service, which validates it as pbcal "
                 "run does (its error, if any, is printed as pbcal run would print it) and queues it. Prints the "
                 "job id on stdout.")
    s.add_argument("job", help="job file (job.toml or job.json); its folder is sent")
    client(s)
    s.add_argument("--wait-server", type=float, default=0.0, metavar="SECONDS", help="wait up to this long for the "
                   "server to accept connections (a server just started; default 0: refused at once)")
    st = _command(sub, "status", "service.cmd_status", help="the state of a job on a pbcal service")
    st.add_argument("id", type=int, help="job id (pbcal submit)")
    client(st)
    st.add_argument("--json", action="store_true", help="print the status document: state (queued, running, done or "
                    "failed), attempt, progress {iteration, cost, lambda, seconds}, message, run_id, files")
    st.add_argument("--wait", type=float, metavar="SECONDS", help="poll until the job is done or failed, at most "
                    "this long")
    f = _command(sub, "fetch", "service.cmd_fetch", help="fetch the result folder of a done job")
    f.add_argument("id", type=int, help="job id")
    client(f)
    f.add_argument("-o", "--out", metavar="DIR", required=True, help="folder to write the result into")
    _force(f, "an existing folder that pbcal fetch wrote")


def add_product_commands(sub: "argparse._SubParsersAction[Parser]") -> None:
    """locate, export, measure, match."""
    _locate_arguments(_command(sub, "locate", "commands.cmd_locate", **LOCATE))

    x = _command(sub, "export", "commands.cmd_export",
                 help="write the solved model of an image as an RPC00B model (PREFIX.RPB and DIMAP PREFIX.XML)",
                 description="Fit an RPC00B model to the solved rigorous model of image ID of a result folder and "
                 "write it as PREFIX.RPB (RPB text, 0-based pixel centres, readable by GDAL) and PREFIX.XML (DIMAP "
                 "Global_RFM with the direct and inverse models, 1-based pixel centres); print the fit error "
                 "(max and RMS in pixels over a check grid) and the heights it holds for.")
    x.add_argument("result_dir", metavar="RESULT_DIR", help="result folder of pbcal run")
    x.add_argument("--image", required=True, metavar="ID", help="the image to export")
    x.add_argument("--rpc", required=True, metavar="PREFIX", help="write PREFIX.RPB and PREFIX.XML")
    x.add_argument("--heights", nargs=2, type=float, metavar=("MIN", "MAX"),
                   help="ellipsoidal height range [m] of the RPC (default: the heights of the ground points "
                   f"observed in the image widened by max({HEIGHT_MARGIN[0]:g} m, "
                   f"{HEIGHT_MARGIN[1]:g} x their range))")
    x.add_argument("--force", action="store_true", help="replace the PREFIX.RPB / PREFIX.XML of an earlier pbcal export "
                   "(never a vendor's, never an input)")
    x.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")

    m = _command(sub, "measure", "commands.cmd_measure",
                 help="measure signalised targets on image chips and write a job's observation file",
                 description="Measure the target of every chip of a chip list (ellipse fit for circles, "
                 "intersection of fitted lines for crosses and L targets, or the weighted centroid) with its "
                 "sigma propagated from the fit, and write the observation CSV a job reads (point_id, image_id, "
                 "ccd, column, line, sigma_px). Chips whose target cannot be measured are reported and left "
                 "out; a bad chip file stops the command and nothing is written.")
    m.add_argument("chips", help="chip list CSV: chip,point_id,image_id,ccd,column,line,chip_column,chip_line,"
                   "target,size_px,width_px (chip paths relative to the list)")
    m.add_argument("-o", "--out", required=True, help="observation CSV to write (must not exist, unless --force)")
    m.add_argument("--force", action="store_true", help="replace an existing observation CSV that pbcal measure wrote")
    m.add_argument("--method", choices=("centroid", "ellipse", "lines"),
                   help="measurement method for every chip (default: ellipse for circles, lines for crosses and L)")
    m.add_argument("--line-gsd-ratio", type=float, default=1.0,
                   help="ground sampling of a line over that of a column (along-track over across-track GSD); "
                   "scales the line sigma into the job's focal-plane pixels (default 1)")
    m.add_argument("--saturation", type=float, help="saturation level in DN (default: 255 for 8-bit, 65535 for "
                   "16-bit chips, none for float chips)")
    m.add_argument("-q", "--quiet", action="store_true", help="no summary on stderr (left-out chips are still reported)")

    mt = _command(sub, "match", "commands.cmd_match",
                  help="match tie points between the images of a job and write its observation file",
                  description="For every pair of the job's images that the models predict to overlap over its "
                  "[dem], detect SIFT features, predict each feature of one image in the other through model -> "
                  "DEM -> model, match it inside the search window ([matching] window_px), refine it by "
                  "least-squares matching, reject outliers by their epipolar residual (MAD), chain the matches "
                  "of all pairs into tracks and write the observation CSV the job reads (point_id, image_id, ccd, "
                  "column, line, sigma_px in product pixels, 0-based; then sigma_column_px, sigma_line_px, "
                  "correlation, ncc). Each image names its pixels with image = \"FILE\" in [[images]].")
    mt.add_argument("job", help="job file (.toml or .json) with [dem], the images' pixels and optional [matching]")
    mt.add_argument("-o", "--out", required=True, help="observation CSV to write (must not exist)")
    mt.add_argument("-q", "--quiet", action="store_true", help="no progress or per-pair summary on stderr")


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``pbcal`` and its commands."""
    p = Parser(prog="pbcal", description="Pushbroom sensor orientation and calibration "
                                "on GTSAM factor graphs.", epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"pbcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    add_experiment_commands(sub)
    add_service_commands(sub)
    add_product_commands(sub)
    add_team_commands(sub)
    return p


def experiments_parser() -> argparse.ArgumentParser:
    """The parser of ``pbcal experiments blunders|consistency|points|bands|jitter|targets|ventoux``."""
    p = Parser(prog="pbcal experiments", description="Uncertainty, band-alignment and jitter "
                                "experiments on the simulated scenes; target measurement on simulated chips; the real "
                                "Ventoux Pleiades pair.")
    sub = p.add_subparsers(dest="scenario", required=True)

    b = _command(sub, "blunders", "experiments.cmd_blunders",
                 help="blunder detection on the calibration field (DIR/blunders.csv)",
                 description="Per seed and blunder size class: 5 % of the calibration field's image "
                 "observations get a blunder; checkpoint RMSE without, with and after data snooping, "
                 "blunders detected and false alarms (DIR/blunders.csv).")
    b.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder (blunders.csv)")
    _force(b)
    _seeds(b, 1)
    b.add_argument("-q", "--quiet", action="store_true", help="no progress or summary (failed trials are still "
                   "reported on stderr)")

    c = _command(sub, "consistency", "experiments.cmd_consistency",
                 help="Monte-Carlo NEES per block (DIR/consistency.csv)",
                 description="Monte-Carlo consistency of the calibration field: over seeds, the "
                 "normalised estimation error squared (NEES) of every parameter block against its "
                 "99 % band (DIR/consistency.csv).")
    c.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder (consistency.csv)")
    _force(c)
    _seeds(c, 100, "number of Monte-Carlo seeds; the 99 %% band of the mean NEES narrows with them (1: the band of "
           "one trial's NEES)")
    c.add_argument("--workers", type=count, default=None, help="local processes, at least 1 (default: all cores)")
    c.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:port)")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")

    pt = _command(sub, "points", "experiments.cmd_points",
                  help="the point sigmas of points.csv against the truth over seeds of the simulated strip "
                  "(DIR/points.md, point_seeds.csv)",
                  description="Over seeds of the simulated strip: every point of points.csv (GCPs and tie "
                  "points) against its true position, z^2 = e' C^-1 e (3 expected) and per axis, with the 99 %% "
                  "band of independent points and the band from the seed-to-seed spread (DIR/points.md, "
                  "point_seeds.csv).")
    pt.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder (points.md, point_seeds.csv)")
    _force(pt)
    _seeds(pt, 20, "number of seeds, at least 2 (the spread of the per-seed means)")
    pt.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")

    bd = _command(sub, "bands", "experiments.cmd_bands",
                  help="band-alignment calibration of the simulated PAN + 4-band camera "
                  "over seeds (DIR/bands.csv, registration.csv, bands.md)")
    bd.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder")
    _force(bd)
    _seeds(bd, 50, "number of noise seeds, at least 2 (the standard deviation of the normalised errors over them)")
    bd.add_argument("--camera", choices=("fixed", "joint"), default="fixed",
                    help="PAN interior, CCDs and mounting fixed at their calibrated values (ABE alone, default) "
                    "or estimated jointly with the band alignment")
    bd.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")

    j = _command(sub, "jitter", "experiments.cmd_jitter",
                 help="jitter recovered from staggered-CCD and band parallax on the "
                 "simulated PRISM-like pushbroom (DIR/jitter.csv, jitter_<case>.png)")
    j.add_argument("--out", "-o", metavar="DIR", required=True, help="output folder")
    _force(j)
    _seeds(j, 5, "number of noise seeds per case")
    j.add_argument("--cases", help=f"comma-separated cases (default all: {', '.join(JITTER_CASES)})")
    j.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")

    t = _command(sub, "targets", "experiments.cmd_targets",
                 help="target measurement methods on simulated chips (DIR/targets.csv, targets.md)",
                 description="Measure simulated chips of known truth with every method (centroid, ellipse, "
                 "lines) per SNR (10, 20, 50, 100) and target size; write bias, RMS and the mean reported "
                 "sigma per row to DIR/targets.csv and targets.md.")
    t.add_argument("-o", "--out", required=True, help="output folder (targets.csv, targets.md)")
    t.add_argument("--n", type=int, default=200, help="chips per method x SNR x size (default 200)")
    t.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    _force(t)
    t.add_argument("-q", "--quiet", action="store_true", help="no progress output")

    v = _command(sub, "ventoux", "experiments.cmd_ventoux",
                 help="the real Pleiades pair over Mont Ventoux matched and adjusted (DIR/ventoux.csv, ventoux.md, "
                 "ventoux.png)",
                 description="Write the job of pbcal simulate ventoux (the real shareloc Pleiades crops, RPCs, "
                 "SRTM, EGM96), match it (pbcal match), then: the free intersection of the unbiased pair against "
                 "SRTM, the 60-line bias of right_image_bias.geom recovered with SRTM height priors and no GCP, "
                 "the same adjustment of the unbiased pair, epipolar residuals before and after; DIR/ventoux.csv "
                 "(quantity,value), ventoux.md (with the targets), ventoux.png (tie points and residuals) and the "
                 "jobs with their files in DIR/job/.")
    v.add_argument("-o", "--out", required=True, help="output folder")
    _force(v)
    v.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    return p


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The parsed command line `argv` (default: sys.argv[1:]), negative numbers kept as values
    (Parser); ``experiments blunders|consistency|bands|jitter|targets|ventoux`` by experiments_parser."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) >= 2 and argv[0] == "experiments" and argv[1] in REGISTERED_EXPERIMENTS:
        return experiments_parser().parse_args(argv[1:])
    if argv and argv[0] == "locate":            # its positional values may follow an option: read intermixed
        p = _locate_arguments(Parser(prog="pbcal locate", **{k: v for k, v in LOCATE.items() if k != "help"}))
        p.set_defaults(handler="commands.cmd_locate")
        return p.parse_intermixed_args(argv[1:])
    return build_parser().parse_args(argv)
