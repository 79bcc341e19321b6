"""Issue 11, kill test: `pbcal run` of a calibration job is SIGKILLed at random moments, 20
times. After every kill no result folder is partial (each is absent or complete with a valid
manifest), the history passes PRAGMA integrity_check and every run it records has its
complete result folder; the next run (an uninterrupted one right after any kill that left
something behind, and one at the end) cleans up the leftovers and says so. A run touches only its own target's leftovers, so
the lock a killed run left on another target stays (a pbcal lock of a dead process) until
that target's next run takes it over; the runs at the end leave no lock at all.

Runs alternate between a new result folder per run and replacing one folder with --force,
so both the first write and the replacement are interrupted. The kill moments are drawn
from the duration of one uninterrupted run (nothing here asserts a duration)."""

import os
import random
import re
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from pbcal.scenarios.manifest import verify_manifest

pytestmark = pytest.mark.slow                   # 21 runs of a calibration job, 20 of them SIGKILLed

N_KILLS = 20
LEFTOVER = re.compile(r"^\..+\.(tmp|old)-[a-z0-9_]{8}$")


def command(job, out, history, force):
    return [sys.executable, "-m", "pbcal", "run", str(job / "job.toml"), "-o", str(out), "--history", str(history),
            "-q", *(["--force"] if force else [])]


def recorded_result_dirs(history):
    con = sqlite3.connect(history)
    try:
        assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        return [r[0] for r in con.execute("SELECT result_dir FROM runs WHERE status = 'complete'")]   # a run's record
    finally:
        con.close()


def check_after_kill(job, history):
    for p in job.iterdir():
        if p.is_dir() and not p.name.startswith("."):               # a result folder: complete
            assert verify_manifest(p) == [], p
    if history.exists():
        for d in recorded_result_dirs(history):
            assert os.path.isdir(d) and verify_manifest(d) == [], d


def run_cleans_up(job, out, history):
    """An uninterrupted run after a kill: exit 0, every leftover removed and reported."""
    leftovers = sorted(p for p in job.iterdir() if LEFTOVER.match(p.name))
    r = subprocess.run(command(job, out, history, True), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for p in leftovers:
        assert not p.exists() and f"pbcal: note: removed {p}, left by an interrupted run" in r.stderr
    hidden = [p for p in job.iterdir() if p.name.startswith(".") and p.name != ".pbcal-manifest.json"]
    assert f".{out.name}.lock" not in [p.name for p in hidden]          # its own lock released and removed
    for p in hidden:      # a killed run's lock of another target, left for that target's next run to take over
        assert re.fullmatch(r"\.(result|r\d\d)\.lock", p.name) and p.read_text().startswith("pbcal "), p
        assert not os.path.exists(f"/proc/{int(p.read_text().split()[1])}"), p      # its process is gone
    check_after_kill(job, history)
    return leftovers


def test_sigkill_during_calibration_runs(simulated_job, tmp_path):
    job = simulated_job.copy("prism-calibration", tmp_path / "D")
    history = job / "h.sqlite"
    t0 = time.monotonic()
    first = subprocess.run(command(job, job / "result", history, False), capture_output=True, text=True)
    duration = time.monotonic() - t0
    assert first.returncode == 0, first.stderr
    assert len(recorded_result_dirs(history)) == 1

    rng = random.Random(11)
    outcomes = []
    for i in range(N_KILLS):
        force = i % 2 == 1
        out = job / "result" if force else job / f"r{i:02d}"
        p = subprocess.Popen(command(job, out, history, force), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.0, 1.1) * duration)
        p.send_signal(signal.SIGKILL)
        outcomes.append(p.wait())
        check_after_kill(job, history)
        if any(LEFTOVER.match(q.name) for q in job.iterdir()):       # killed while writing
            run_cleans_up(job, out, history)
    assert set(outcomes) <= {0, -signal.SIGKILL} and -signal.SIGKILL in outcomes
    for lock in [p for p in job.iterdir() if re.fullmatch(r"\.r\d\d\.lock", p.name)]:
        run_cleans_up(job, job / lock.name[1:-5], history)       # each target's next run takes its lock over
    run_cleans_up(job, job / "result", history)
    assert [p.name for p in job.iterdir() if p.name.startswith(".")] == [".pbcal-manifest.json"]   # no locks
    assert len(recorded_result_dirs(history)) >= 2
