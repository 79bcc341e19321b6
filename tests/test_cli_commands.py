"""The commands' behaviour a user meets (issue 23, item 10, and `run --help`): every job kind
named in `pbcal run --help`, `run --force` into a result folder the history recorded
saying which earlier run it supersedes, `experiments targets` showing i/N progress through
graphs.output.progress like the other experiments, and `--seeds` refused below 2 only where a
spread over seeds is computed, with one line saying why."""

import csv
import io
import json
import sys

import pytest
from scipy import stats

from pbcal.graphs.cli import main
from pbcal.graphs.cli.parser import JOB_KINDS


def test_run_help_names_every_job_kind(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert JOB_KINDS and all(f"{k}:" in text for k in JOB_KINDS)
    with pytest.raises(SystemExit):
        main(["--help"])
    top = " ".join(capsys.readouterr().out.split())
    assert "by its kind: " + ", ".join(JOB_KINDS) in top


def test_run_force_into_a_recorded_folder_names_the_superseded_run(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism-calibration", tmp_path / "cal")
    db = str(tmp_path / "h.sqlite")
    assert main(["run", str(job / "job.toml"), "--history", db, "-q"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["run", str(job / "job.toml"), "--history", db, "-q", "--force"]) == 0
    err = capsys.readouterr().err
    doc = json.loads((job / "result" / "results.json").read_text())
    assert doc["run"]["history"]["run_id"] == 2
    assert err == (f"pbcal: warning: history run(s) 1 recorded {job / 'result'} as their result folder, which now "
                   f"holds run 2's files: their results are superseded (their estimates stay in the history)\n")
    assert main(["run", str(job / "job.toml"), "--history", db, "-q", "--force"]) == 0
    assert "history run(s) 1, 2 recorded" in capsys.readouterr().err
    assert main(["run", str(job / "job.toml"), "--history", db, "-q", "--force", "-o", str(tmp_path / "other")]) == 0
    assert "warning" not in capsys.readouterr().err                        # a new folder supersedes nothing


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_experiments_targets_shows_i_of_n_on_a_terminal_and_lines_in_a_log(tmp_path, monkeypatch):
    from pbcal.graphs.experiments import targets as te
    monkeypatch.setattr(te, "CASES", (("lines", "cross", (28,)),))
    monkeypatch.setattr(te, "SNRS", (50, 100))
    assert te.n_rows() == 2
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(["experiments", "targets", "-o", str(tmp_path / "t"), "--n", "10"]) == 0
    drawn = tty.getvalue()
    assert "target rows" in drawn and "0/2" in drawn and "2/2" in drawn and "\r" in drawn      # i/N, redrawn
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    assert main(["experiments", "targets", "-o", str(tmp_path / "t"), "--n", "10", "--force"]) == 0
    lines = log.getvalue().splitlines()
    assert [ln.split(":")[0] for ln in lines[:2]] == ["lines    cross  size   28 SNR  50", "lines    cross  size   28 SNR 100"]
    quiet = _Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    assert main(["experiments", "targets", "-o", str(tmp_path / "t"), "--n", "10", "--force", "-q"]) == 0
    assert quiet.getvalue() == ""


def test_one_seed_where_it_means_something_and_one_line_why_not(tmp_path, capsys):
    """consistency: one seed is a single trial's NEES against chi2(d)'s 99 % band (accepted);
    bands: its standard deviation of the normalised errors needs two (refused, saying so)."""
    assert main(["experiments", "consistency", "--seeds", "1", "--workers", "1", "-o", str(tmp_path / "c"), "-q"]) == 0
    rows = list(csv.DictReader((tmp_path / "c" / "consistency.csv").open()))
    assert rows and all(r["seeds"] == "1" for r in rows)
    for r in rows:
        assert (float(r["lower"]), float(r["upper"])) == pytest.approx(stats.chi2.ppf([0.005, 0.995], int(r["dof"])))
    capsys.readouterr()
    assert main(["experiments", "bands", "--seeds", "1", "-o", str(tmp_path / "b"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err == ("pbcal: error: --seeds must be at least 2 (bands.csv gives the standard deviation of the normalised "
                   "errors over the seeds, which one seed does not have), got 1\n")
    assert not (tmp_path / "b").exists()


def test_the_initial_cost_is_shown_before_the_first_iteration():
    """Progress.step(text, n=0) (pbcal run's initial cost) is drawn at once on a terminal and
    counts no step; in a log it is a line like the others."""
    from pbcal.graphs.output.progress import Progress
    tty, log = _Terminal(), io.StringIO()
    for stream in (tty, log):
        with Progress(None, "LM iterations", "it", stream=stream) as bar:
            bar.step("initial cost 20546.2", n=0)
            if stream is tty:
                assert "initial cost 20546.2" in tty.getvalue() and " 0it" in tty.getvalue()
            bar.step("iteration   1  cost 3503.79")
    assert log.getvalue() == "initial cost 20546.2\niteration   1  cost 3503.79\n"
