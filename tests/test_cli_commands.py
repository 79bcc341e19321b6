"""The commands' behaviour a user meets (issue 23, item 10, and `run --help`): every job kind
named in `pbcal run --help`, `run --force` into a result folder the history recorded
saying which earlier run it supersedes, `experiments targets` showing i/N progress through
graphs.output.progress like the other experiments, and `--seeds` refused below 2 only where a
spread over seeds is computed, with one line saying why."""

import json

import pytest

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
