"""Command line.

    pbcal run JOB [--out DIR] [--force] [--history DB | --no-history] [-q|-v]
    pbcal simulate prism|prism-calibration|strip|pleiades|jitter --out DIR [--chips] [--seed S] [--view V] [--model M] [--distribution D]
    pbcal analyze JOB --out DIR [--sigma-px S] [--force] [--json]
    pbcal report RESULT_DIR
    pbcal history SENSOR [--history DB] [--against RUN] [--alpha A] [--plot FILE.png] [--json]
    pbcal history [--list-sensors] [--history DB] [--json]
    pbcal experiments prism|calibration|preanalysis|blunders|consistency|bands --out DIR [--force] ...
    pbcal orient prism ...
    pbcal locate METADATA | RESULT_DIR --image ID  (--column C --line L | --lon LON --lat LAT) --height H [--json]
    pbcal locate METADATA | RESULT_DIR --image ID  --points FILE.csv -o OUT.csv [--force]
    pbcal export RESULT_DIR --image ID --rpc PREFIX [--heights MIN MAX] [--force]
    pbcal measure CHIPS.csv -o OBSERVATIONS.csv [--force] [--method M] [--line-gsd-ratio K] [--saturation DN]
    pbcal experiments targets -o DIR [--n N] [--seed S] [--force]

Errors are told apart by their type (main): every ValueError (the validation errors
JobError, FileError, HistoryError, SingularDesignError, UnknownParameterError, a
ModelDomainError of the initial values, a ChipError of a bad chip image, ...) and OSError is bad input, exit code 2; an
OptimizationError is a failed solve, 3; any other exception (KeyError, TypeError,
IndexError, AttributeError, a plain RuntimeError, ...) is a bug, not the input's fault:
exit code 4 with one line `pbcal: internal error: <type>: <message> (please report this;
rerun with PBCAL_DEBUG=1 for the traceback)`; with PBCAL_DEBUG set (not "" or "0") the
traceback is printed before it. Memory exhaustion is not a bug: a MemoryError, or an
ImportError of a shared library the system could not map (ENOMEM under ``ulimit -v``), is
one line `pbcal: error: out of memory ...`, exit code 2. SystemExit passes through.

Signals: Ctrl-C (SIGINT, KeyboardInterrupt) and SIGTERM (a handler installed for the command
raises Terminated) unwind the command the same way: its output lock, temporary folder and
pending history row are removed (the context managers of scenarios.outputs and
history.store.write_and_record), then one line `pbcal: interrupted (SIGINT|SIGTERM) ...`,
exit code 130 (128 + 2) or 143 (128 + 15). After a SIGTERM, further SIGINT and SIGTERM are
ignored until the clean-up is done.

Exit codes: 0 success, 2 bad input (a job, a file, an argument, an unwritable output, an
output pbcal will not replace; the message names the file, the key or line and the problem;
nothing is written), 3 the solve failed (nothing is written, nothing is stored in the
history). Progress (LM iterations: cost, lambda, time) goes to stderr only (graphs.output.progress);
-q silences it, -v adds details. Every command that writes a folder takes --out/-o DIR.
Output folders follow scenarios.outputs: written whole with a manifest, replaced only with
--force and only when pbcal wrote them, one writer at a time.

The package: cli.parser holds every argument (building it imports nothing heavy), the
handlers live in cli.commands (service and product commands) and cli.experiments; main
imports a command's handler module only when that command runs. A negative number is a
value wherever it stands (-1e3 as a HEIGHT), in every command (parser.Parser).
"""

import argparse
import contextlib
import importlib
import os
import signal
import sys
from collections.abc import Callable, Sequence

from ..output.messages import one_line
from .environment import check_environment
from .parser import EXIT_INPUT, EXIT_INTERNAL, EXIT_SOLVE, build_parser, experiments_parser, parse_args

_CLEAN_UP = "an output not completed was discarded (its lock, temporary folder and pending history row removed)"

__all__ = ["EXIT_INPUT", "EXIT_INTERNAL", "EXIT_SOLVE", "build_parser", "experiments_parser", "main", "parse_args"]


def _handler(name: str) -> Callable[[argparse.Namespace], int]:
    """The handler "module.function" of this package (cli.parser's ``handler``), imported now."""
    module, function = name.split(".")
    return getattr(importlib.import_module(f"{__name__}.{module}"), function)


class Terminated(BaseException):
    """SIGTERM arrived: raised where the command is, so that it unwinds as on Ctrl-C."""


def _terminate(signum: int, frame: object) -> None:
    """The SIGTERM handler of a command: ignore further SIGINT and SIGTERM (the clean-up
    must finish), raise Terminated."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise Terminated()


def _out_of_memory(exc: BaseException) -> bool:
    """`exc` says that memory ran out: a MemoryError, or an ImportError of a shared library
    that could not be mapped (the dynamic loader's ENOMEM)."""
    text = str(exc)
    return isinstance(exc, MemoryError) or (isinstance(exc, ImportError) and (
        "failed to map segment" in text or "cannot allocate memory" in text.lower()))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command of `argv`; its return code, or the exit code of the exception it
    raised (module docstring: 2 bad input, 3 solve failed, 4 internal error, 130 SIGINT,
    143 SIGTERM)."""
    try:
        args = parse_args(argv)
    except KeyboardInterrupt:                           # Ctrl-C before the command started: nothing to clean
        print("pbcal: interrupted (SIGINT) before the command started", file=sys.stderr)
        return 130
    previous = {s: h for s in (signal.SIGTERM, signal.SIGINT) if (h := signal.getsignal(s)) is not None}
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except ValueError:                                  # not the main thread: signals stay as they are
        previous = {}
    try:
        return _run(args)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _run(args: argparse.Namespace) -> int:
    """The command's handler called, its exception turned into an exit code (main)."""
    try:
        check_environment()
        with contextlib.ExitStack() as held:            # outputs reserved by the command (hold_output)
            args.hold = held.enter_context
            return _handler(args.handler)(args)
    except (KeyboardInterrupt, Terminated) as exc:
        name, code = ("SIGINT", 130) if isinstance(exc, KeyboardInterrupt) else ("SIGTERM", 143)
        print(f"pbcal: interrupted ({name}): {_CLEAN_UP}", file=sys.stderr)
        return code
    except ValueError as exc:
        print(f"pbcal: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        print(f"pbcal: error: cannot write the output: {one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except Exception as exc:
        if _out_of_memory(exc):
            detail = f": {one_line(exc)}" if str(exc) else ""
            print(f"pbcal: error: out of memory ({type(exc).__name__}{detail}); "
                  f"free memory or raise the limit (ulimit -v) and run it again; nothing was written",
                  file=sys.stderr)
            return EXIT_INPUT
        from ..adjustment.optimizer import OptimizationError     # imported only when a command failed
        if isinstance(exc, OptimizationError):
            print(f"pbcal: solve failed: {one_line(exc)}", file=sys.stderr)
            return EXIT_SOLVE
        if os.environ.get("PBCAL_DEBUG", "") not in ("", "0"):     # a bug: not the user's fault
            import traceback
            traceback.print_exc()
        print(f"pbcal: internal error: {type(exc).__name__}: {one_line(exc)} (please report this; rerun with "
              f"PBCAL_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL
