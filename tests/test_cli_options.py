"""The command line's shape: every option has a help text, one output option name (-o/--out)
across commands, the exit codes in the top-level --help, the --json outputs of locate,
analyze and history, `history --against` refusals, `orient -q` still printing its report,
and the progress display (graphs.output.progress: a bar on a terminal, lines otherwise, nothing
with -q)."""

import argparse
import io
import json
import math
import re
import subprocess
import sys

import pytest

from pbcal.graphs import cli
from pbcal.graphs.cli import build_parser, experiments_parser, main
from pbcal.graphs.output.progress import Progress


def _parsers(parser, path="pbcal"):
    """(path, parser) of `parser` and of every sub-command below it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{path} {name}")


def all_parsers():
    yield from _parsers(build_parser())
    yield from _parsers(experiments_parser(), "pbcal experiments")


def test_every_option_and_argument_has_help():
    missing = [f"{path}: {'/'.join(a.option_strings) or a.dest}"
               for path, p in all_parsers() for a in p._actions
               if not isinstance(a, argparse._SubParsersAction)
               and (not a.help or a.help == argparse.SUPPRESS)]
    assert not missing, "options without a help text: " + "; ".join(missing)


def test_every_output_folder_option_is_dash_o_out():
    out_commands = []
    for path, p in all_parsers():
        strings = {s for a in p._actions for s in a.option_strings}
        assert "--output" not in strings, path
        assert ("-o" in strings) == ("--out" in strings), path          # -o is --out, nothing else
        if "--out" in strings:
            (action,) = [a for a in p._actions if "--out" in a.option_strings]
            assert set(action.option_strings) == {"-o", "--out"}, path
            out_commands.append(path)
    assert {"pbcal run", "pbcal simulate", "pbcal analyze", "pbcal experiments", "pbcal orient",
            "pbcal experiments blunders", "pbcal experiments consistency"} <= set(out_commands)


def test_top_level_help_lists_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    codes = dict(re.findall(r"^  (\d)  (\S.*)$", text, flags=re.M))
    assert set(codes) == {"0", str(cli.EXIT_INPUT), str(cli.EXIT_SOLVE), str(cli.EXIT_INTERNAL)}
    assert codes[str(cli.EXIT_INPUT)].startswith("bad input")
    assert codes[str(cli.EXIT_SOLVE)].startswith("the solve failed")
    assert codes[str(cli.EXIT_INTERNAL)].startswith("internal error")


def test_locate_is_labelled_and_json(capsys):
    from realdata import PLEIADES
    assert main(["locate", str(PLEIADES[0]), "100", "200", "180"]) == 0
    text = capsys.readouterr().out
    m = re.fullmatch(r"lon_deg=(-?\d+\.\d{10}) lat_deg=(-?\d+\.\d{10})\n", text)
    assert m, text
    assert main(["locate", str(PLEIADES[0]), "100", "200", "180", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["direction"] == "image-to-ground" and (doc["row"], doc["col"], doc["height_m"]) == (100, 200, 180)
    assert (doc["lon_deg"], doc["lat_deg"]) == pytest.approx((float(m[1]), float(m[2])), abs=1e-10)
    assert main(["locate", str(PLEIADES[0]), "--inverse", m[1], m[2], "180"]) == 0
    row, col = map(float, re.fullmatch(r"row=(\S+) col=(\S+)\n", capsys.readouterr().out).groups())
    assert (row, col) == pytest.approx((100, 200), abs=1e-3)


@pytest.fixture(scope="module")
def calibration_run(simulated_job, tmp_path_factory):
    """A simulated calibration job, solved once and recorded in a fresh history."""
    base = tmp_path_factory.mktemp("cal")
    simulated_job.copy("prism-calibration", base / "job")
    assert main(["run", str(base / "job" / "job.toml"), "--history", str(base / "h.sqlite"), "-q"]) == 0
    return base


def test_history_against_a_missing_or_the_only_run_is_refused(calibration_run, capsys):
    db = str(calibration_run / "h.sqlite")
    capsys.readouterr()
    assert main(["history", "prism-nadir", "--history", db, "--against", "999"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "pbcal: error: sensor 'prism-nadir' has no run 999" in captured.err
    assert "(runs: 1)" in captured.err
    assert main(["history", "prism-nadir", "--history", db, "--against", "1"]) == 2
    assert "is the latest run of prism-nadir itself (its only run)" in capsys.readouterr().err
    assert main(["history", "prism-nadir", "--history", db, "--json"]) == 0     # one run, no comparison
    doc = json.loads(capsys.readouterr().out)
    assert doc["latest"] == 1 and doc["against"] is None and doc["comparison"] is None


def test_analyze_json_is_the_analysis_document(calibration_run, capsys):
    out = calibration_run / "analysis"
    capsys.readouterr()
    assert main(["analyze", str(calibration_run / "job" / "job.toml"), "-o", str(out), "--json", "-q"]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads((out / "analysis.json").read_text(encoding="utf-8"))
    assert printed == written and printed["estimable"] is True and printed["redundancy"] > 0


def test_orient_quiet_still_prints_the_report(capsys):
    assert main(["orient", "prism", "-q"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "chi" in captured.out.lower() and "K1" in captured.out


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_is_a_bar_on_a_terminal_lines_elsewhere_and_nothing_when_quiet():
    tty, log, quiet = _Terminal(), io.StringIO(), _Terminal()
    for stream, q in ((tty, False), (log, False), (quiet, True)):
        with Progress(3, "seeds", "seed", quiet=q, stream=stream) as bar:
            for k in range(3):
                bar.step(f"seed {k} done")
    assert log.getvalue() == "seed 0 done\nseed 1 done\nseed 2 done\n"
    assert quiet.getvalue() == ""
    drawn = tty.getvalue()
    assert "seeds" in drawn and "3/3" in drawn and "seed 2 done" in drawn and "\r" in drawn


def test_run_progress_goes_to_stderr_only(calibration_run, capsys):
    """Without -q (stderr not a terminal here): one line per LM iteration on stderr, nothing on
    stdout, and no progress text in any file of the result folder."""
    out = calibration_run / "loud"
    capsys.readouterr()
    assert main(["run", str(calibration_run / "job" / "job.toml"), "-o", str(out), "--no-history"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and re.search(r"^iteration   1  cost ", captured.err, flags=re.M)
    for f in out.iterdir():
        if f.suffix in (".md", ".json", ".csv", ".html"):
            assert "iteration   1  cost" not in f.read_text(encoding="utf-8"), f


def test_the_parsers_names_are_the_registries():
    """cli.parser writes the choices of heavy modules' registries out (building the parser
    imports none of them): they must be those registries."""
    from pbcal.factors.platforms import POSITION_ROTATION, models_of
    from pbcal.graphs.cli import parser
    from pbcal.graphs.experiments.jitter_runs import CASES
    from pbcal.graphs.jobs.schema import KINDS
    from pbcal.graphs.products.export import HEIGHT_MARGIN_FRACTION, HEIGHT_MARGIN_M
    from pbcal.scenarios.prism_conditions import CONDITIONS
    from pbcal.scenarios.sensors import VIEWS
    assert parser.VIEWS == VIEWS and parser.PLATFORM_MODELS == models_of(POSITION_ROTATION)
    assert parser.CONDITIONS == tuple(CONDITIONS) and parser.JITTER_CASES == tuple(CASES)
    assert parser.HEIGHT_MARGIN == (HEIGHT_MARGIN_M, HEIGHT_MARGIN_FRACTION)
    assert tuple(parser.JOB_KINDS) == KINDS
    experiments = next(a for a in parser.experiments_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert tuple(experiments.choices) == parser.REGISTERED_EXPERIMENTS


HEAVY = ("gtsam", "numpy", "scipy", "pyproj", "matplotlib", "pbcal.graphs.experiments", "pbcal.graphs.adjustment",
         "pbcal.graphs.output")


def _imported(*argv):
    """The modules a `python -m pbcal.graphs.cli ARGV` process has imported when it exits."""
    code = ("import sys, runpy\nsys.argv = ['pbcal', *sys.argv[1:]]\ntry:\n"
            "    runpy.run_module('pbcal.graphs.cli', run_name='__main__')\nexcept SystemExit:\n    pass\n"
            "print('\\n'.join(sys.modules), file=sys.stderr)\n")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=300)
    return set(r.stderr.split())


LIGHT = ("pbcal.graphs.output", "pbcal.graphs.output.messages")     # its (empty) package and the one-line messages


def _heavy(modules, allowed=()):
    """The modules of HEAVY (but not of `allowed`, nor LIGHT) among `modules`."""
    return sorted(m for m in modules for h in HEAVY if h not in allowed and m not in LIGHT
                  and (m == h or m.startswith(h + ".")))


def test_help_imports_nothing_heavy():
    for argv in (["--help"], ["run", "--help"], ["experiments", "jitter", "--help"], ["orient", "--help"]):
        assert _heavy(_imported(*argv)) == [], argv


def test_locate_imports_the_product_model_only():
    from realdata import PLEIADES
    modules = _imported("locate", str(PLEIADES[0]), "1000", "2000", "-1e2")
    assert "pbcal.graphs.products.locate" in modules
    assert _heavy(modules, allowed=("numpy", "pyproj")) == []


def test_negative_numbers_are_values_and_strings_stay_as_given():
    """Every negative number float() reads is a value (argparse alone takes -1e3 and -inf for
    options), and a value that merely looks like one is passed on unchanged (a folder -5)."""
    from pbcal.graphs.cli.parser import parse_args
    for text, value in (("-1e3", -1000.0), ("-0.5", -0.5), ("-.5", -0.5), ("-1_000", -1000.0), ("-inf", -math.inf),
                        ("-Infinity", -math.inf)):
        assert parse_args(["locate", "P.XML", "1", "2", text]).values[2] == value
    a = parse_args(["simulate", "prism", "-o", "-5", "--seed", "3"])
    assert a.out == "-5" and a.seed == 3
    a = parse_args(["export", "r", "--image", "-2", "--rpc", "-3", "--heights", "-100", "-1e2"])
    assert (a.image, a.rpc, a.heights) == ("-2", "-3", [-100.0, -100.0])


def test_a_usage_error_is_one_line_naming_the_command(capsys):
    from pbcal.graphs.cli import main
    for argv, line in ((["locate", "P.XML", "1000", "2000", "abc"],
                        "pbcal: error: locate: argument ROW COL HEIGHT: invalid float value: 'abc'\n"),
                       (["experiments", "jitter", "--seeds", "x", "-o", "d"],
                        "pbcal: error: experiments jitter: argument --seeds: invalid int value: 'x'\n")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and capsys.readouterr().err == line
