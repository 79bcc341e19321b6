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
def calibration(tmp_path_factory):
    """A simulated calibration job, run once and recorded in history h1.sqlite."""
    base = tmp_path_factory.mktemp("hostile")
    assert main(["simulate", "prism-calibration", "-o", str(base / "cal"), "-q"]) == 0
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
