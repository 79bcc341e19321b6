"""Issue 24, items 6-10 and 12 and SIGTERM: a hostile user's inputs and signals get one line
naming the file or key, and the right exit code (graphs.cli: 2 bad input, 130 SIGINT, 143
SIGTERM), never a traceback, a hang, a silently substituted database or a report of
damaged results.

Each case was first run against the code before the fix and seen to fail there."""

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from pbcal.graphs.cli import main
from pbcal.graphs.jobs import JobError, load_job


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def calibration(simulated_job, tmp_path_factory):
    """A simulated calibration job (the session's `pbcal simulate prism-calibration`), run
    once and recorded in history h1.sqlite."""
    base = tmp_path_factory.mktemp("hostile")
    simulated_job.copy("prism-calibration", base / "cal")
    assert main(["run", str(base / "cal" / "job.toml"), "--history", str(base / "h1.sqlite"), "-q"]) == 0
    return base


# ---------------------------------------------------------------------------- item 6

def test_history_option_and_priors_database_must_agree(calibration, tmp_path):
    """--history h2 with a job whose [priors] database is h1: refused, naming both files
    (before: the priors silently came from h2, a copy holding the same runs)."""
    h1, h2 = calibration / "h1.sqlite", tmp_path / "h2.sqlite"
    shutil.copyfile(h1, h2)
    job = calibration / "cal" / "priors_h1.toml"
    text = (calibration / "cal" / "job.toml").read_text()
    job.write_text(text + f'\n[priors]\nfrom_history = "latest"\ndatabase = "{h1}"\n')
    with pytest.raises(JobError) as e:
        load_job(job, history=str(h2))
    assert "priors.database" in str(e.value) and str(h1) in str(e.value) and str(h2) in str(e.value)
    assert load_job(job, history=str(h1)).priors["database"] == str(h1)       # the same file: accepted


# ---------------------------------------------------------------------------- item 8

@pytest.mark.parametrize("name, text", [
    ("deep.toml", 'kind = "calibration"\nx = ' + "[" * 50_000 + "]" * 50_000 + "\n"),
    ("deep.json", "[" * 100_000 + "]" * 100_000),
])
def test_deeply_nested_job_is_bad_input(tmp_path, capsys, name, text):
    """A 50k-level TOML array or a 100k-level JSON job: exit 2 naming the file (before:
    exit 4, RecursionError)."""
    job = tmp_path / name
    job.write_text(text)
    code, _, err = run(["run", job, "--no-history"], capsys)
    assert code == 2 and err.count("\n") == 1 and f"{job}: not a job: arrays or tables nested too deeply" in err


def test_deeply_nested_results_are_refused(simulated_job, tmp_path, capsys):
    """A results.json of 100k levels: pbcal report exits 2 naming it (before: exit 4)."""
    folder = simulated_job.copy("prism", tmp_path / "prism", solved=True) / "result"
    (folder / "results.json").write_text('{"run": ' + "[" * 100_000 + "]" * 100_000 + "}")
    code, _, err = run(["report", folder], capsys)
    assert code == 2 and err.count("\n") == 1 and f"{folder / 'results.json'}: cannot read the result file" in err


# ---------------------------------------------------------------------------- item 11 (main's part)

@pytest.mark.parametrize("exc", [MemoryError(), ImportError(
    "libscipy_openblas.so: failed to map segment from shared object")])
def test_out_of_memory_is_one_line(monkeypatch, tmp_path, capsys, exc):
    """Memory exhausted in a command, or while it imports a shared library (ulimit -v): one
    line `pbcal: error: out of memory`, exit 2 (before: exit 4, an internal error)."""
    import pbcal.graphs.cli as cli

    def exhausted(args):
        raise exc
    monkeypatch.setattr(cli, "_handler", lambda name: exhausted)
    code, _, err = run(["report", tmp_path], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("pbcal: error: out of memory (")


def test_ctrl_c_while_parsing_is_one_line(monkeypatch, capsys):
    """Ctrl-C before the command started (while the arguments are parsed): one line, exit 130."""
    import pbcal.graphs.cli as cli

    def interrupted(argv):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "parse_args", interrupted)
    assert cli.main(["--help"]) == 130
    err = capsys.readouterr().err
    assert err == "pbcal: interrupted (SIGINT) before the command started\n"


def test_other_import_errors_stay_internal(monkeypatch, tmp_path, capsys):
    import pbcal.graphs.cli as cli

    def broken(args):
        raise ImportError("cannot import name 'x' from 'y'")
    monkeypatch.setattr(cli, "_handler", lambda name: broken)
    code, _, err = run(["report", tmp_path], capsys)
    assert code == 4 and "internal error: ImportError" in err


# ---------------------------------------------------------------------------- item 12 and SIGTERM

def pending_rows(history):
    con = sqlite3.connect(history)
    try:
        return con.execute("SELECT id FROM runs WHERE status = 'pending'").fetchall()
    finally:
        con.close()


@pytest.mark.parametrize("signum, code, name", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGINT, 130, "SIGINT")])
def test_signal_mid_write_cleans_up(calibration, tmp_path, signum, code, name):
    """`pbcal run` of a calibration job signalled while it writes its result folder (its
    temporary folder exists, its history row is pending): one line, exit 128 + signal, and
    afterwards no lock, no temporary folder, no result folder and no pending history row
    (before: SIGTERM killed it and left all three until the next run; SIGINT printed a
    20-line traceback)."""
    for attempt in range(5):        # the signal may land after the folder is complete (a fast run): again
        folder = tmp_path / f"job{attempt}"
        shutil.copytree(calibration / "cal", folder, ignore=shutil.ignore_patterns("result", "priors_*"))
        history = tmp_path / f"h{attempt}.sqlite"
        shutil.copyfile(calibration / "h1.sqlite", history)
        out = folder / "interrupted"
        # SIGINT at its default in the child: a shell's background job (`.ci/run &`) inherits it
        # ignored, and Python then installs no KeyboardInterrupt handler
        p = subprocess.Popen([sys.executable, "-m", "pbcal", "run", str(folder / "job.toml"), "-o", str(out),
                              "--history", str(history), "-q"], stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            if any(e.startswith(".interrupted.tmp-") for e in os.listdir(folder)):
                assert pending_rows(history)                    # the row is reserved before the folder is written
                p.send_signal(signum)
                break
            time.sleep(0.002)
        err = p.communicate(timeout=120)[1]
        assert pending_rows(history) == [], (p.returncode, err)
        if p.returncode == 0:       # the run finished before the signal was handled: a complete result, no temporary
            assert (out / "results.json").is_file() and err == "", err
            assert [e for e in os.listdir(folder) if e.startswith(".interrupted")] == []
            continue
        assert p.returncode == code, (p.returncode, err)
        assert err == f"pbcal: interrupted ({name}): an output not completed was discarded (its lock, temporary " \
                      f"folder and pending history row removed)\n"
        assert sorted(e for e in os.listdir(folder) if "interrupted" in e) == []
        return
    pytest.fail(f"{name} never landed while the result folder was written (5 runs)")


def test_main_restores_the_signal_handlers(tmp_path, capsys):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert run(["report", tmp_path], capsys)[0] == 2
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


# ---------------------------------------------------------------------------- item 10

@pytest.mark.parametrize("experiment", ["prism", "calibration", "blunders", "consistency", "jitter", "points", "bands"])
def test_seeds_are_bounded(tmp_path, capsys, experiment):
    """--seeds 1000000000: refused at once, saying the bound, nothing written (before: accepted,
    a run of years)."""
    from pbcal.graphs.cli.parser import MAX_SEEDS
    code, _, err = run(["experiments", experiment, "--out", tmp_path / "x", "--seeds", 1_000_000_000, "-q"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert f", {MAX_SEEDS}], got 1000000000" in err and "--seeds must lie in [" in err
    assert list(tmp_path.iterdir()) == []
    assert run(["experiments", experiment, "--out", tmp_path / "x", "--seeds", MAX_SEEDS + 1, "-q"], capsys)[0] == 2


# ---------------------------------------------------------------------------- item 9

def pbcal(argv, cwd, timeout=60):
    """pbcal in a subprocess (a hang in open() must fail the test, not block it)."""
    return subprocess.run([sys.executable, "-m", "pbcal", *map(str, argv)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("case", ["observations", "ground", "locate", "locate-points", "measure", "report"])
def test_fifo_input_is_refused(simulated_job, tmp_path, case):
    """A FIFO given as an observation or ground file, locate's product or points file, measure's
    chip list, or planted in a result folder: refused by name before open() can block, exit 2
    (before: pbcal blocked for ever in open())."""
    folder = simulated_job.copy("prism", tmp_path / "prism", solved=True)
    fifo = folder / "fifo.csv"
    os.mkfifo(fifo)
    job = folder / "job.toml"
    if case in ("observations", "ground"):
        text = job.read_text()
        name = next(n for n in ('"observations.csv"', '"ground.csv"') if case in n)
        assert name in text
        job.write_text(text.replace(name, '"fifo.csv"'))
        argv = ["run", job, "--no-history", "-q"]
    elif case == "report":
        (folder / "result" / "residuals.csv").unlink()
        os.mkfifo(folder / "result" / "residuals.csv")
        fifo = folder / "result" / "residuals.csv"
        argv = ["report", folder / "result"]
    else:
        argv = {"locate": ["locate", fifo, "--column", 1, "--line", 1, "--height", 0],
                "locate-points": ["locate", folder / "result", "--image", "nadir", "--points", fifo, "-o",
                                  tmp_path / "out.csv"],
                "measure": ["measure", fifo, "-o", tmp_path / "obs.csv"]}[case]
    r = pbcal(argv, tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.endswith(f"{fifo}: is a FIFO (named pipe), not a regular file; pbcal reads its inputs from "
                             f"regular files only\n") and r.stderr.count("\n") == 1, r.stderr


def test_open_input_refuses_devices_and_reads_files(tmp_path):
    from pbcal.scenarios.inputs import NotRegularFile, open_input
    with pytest.raises(NotRegularFile, match="/dev/null: is a character device"):
        open_input("/dev/null")
    with pytest.raises(IsADirectoryError):
        open_input(tmp_path)
    (tmp_path / "a.txt").write_text("x")
    os.symlink(tmp_path / "a.txt", tmp_path / "link")
    with open_input(tmp_path / "link", "r", encoding="utf-8") as f:
        assert f.read() == "x"


# ---------------------------------------------------------------------------- item 7

@pytest.fixture
def prism_result(simulated_job, tmp_path):
    return simulated_job.copy("prism", tmp_path / "prism", solved=True) / "result"


def edit_results(folder, change):
    doc = json.loads((folder / "results.json").read_text())
    change(doc, doc["statistics"])
    (folder / "results.json").write_text(json.dumps(doc))


def test_report_refuses_results_edited_since_pbcal_wrote_them(prism_result, capsys):
    """results.json with sigma0_sq = NaN in a folder whose manifest holds the sha256 pbcal
    wrote: refused, nothing rendered, the manifest left as it was (before: rendered beside
    "chi-square test | pass", and the manifest refreshed over the edited file)."""
    manifest, report = (prism_result / ".pbcal-manifest.json").read_bytes(), (prism_result / "report.md").read_bytes()
    edit_results(prism_result, lambda d, st: st.update(sigma0_sq=float("nan")))
    code, _, err = run(["report", prism_result, "-q"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert f"{prism_result / 'results.json'}: edited or damaged since pbcal wrote it" in err
    assert (prism_result / ".pbcal-manifest.json").read_bytes() == manifest
    assert (prism_result / "report.md").read_bytes() == report


def scale_vtpv(d, st):
    """v'Pv, sigma0^2 and sigma0 scaled together (consistent), the verdict left at pass."""
    st.update(vtpv=st["vtpv"] * 100, sigma0_sq=st["sigma0_sq"] * 100, sigma0=st["sigma0"] * 10)


@pytest.mark.parametrize("change, message", [
    (lambda d, st: st.update(sigma0_sq=float("nan")), "statistics.sigma0_sq is nan, not a finite number"),
    (lambda d, st: st.update(sigma0_sq=float("inf")), "statistics.sigma0_sq is inf, not a finite number"),
    (lambda d, st: st.update(sigma0_sq=123.0), "inconsistent: statistics.sigma0_sq is 123.0 but vtpv / redundancy"),
    (lambda d, st: st.update(chi2_band_95=[1.0, 2.0]), "inconsistent: statistics.chi2_band_95[0] is 1.0"),
    (scale_vtpv, "inconsistent: statistics.chi2_pass is true but vtpv"),
    (lambda d, st: d.update(covariance_unscaled=d["covariance_unscaled"][:-1]),
     "inconsistent: covariance_unscaled has shape"),
])
def test_report_refuses_inconsistent_statistics(prism_result, capsys, change, message):
    """Without a manifest to compare with, the statistics are checked against each other:
    each damage is refused naming results.json and the key (before: all rendered)."""
    (prism_result / ".pbcal-manifest.json").unlink()
    report = (prism_result / "report.md").read_bytes()
    edit_results(prism_result, change)
    code, _, err = run(["report", prism_result, "-q"], capsys)
    assert code == 2 and err.count("\n") == 1 and f"{prism_result / 'results.json'}: " in err and message in err, err
    assert (prism_result / "report.md").read_bytes() == report


def test_report_renders_untouched_results(prism_result, capsys):
    edit_results(prism_result, lambda d, st: None)            # the same content, rewritten: no longer pbcal's bytes
    (prism_result / ".pbcal-manifest.json").unlink()
    assert run(["report", prism_result, "-q"], capsys)[0] == 0
