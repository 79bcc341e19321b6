"""History integrity (issue 11, "History integrity"; issue 10 item 5): priors come from the
database the run uses and the run names it; the history is checked before the solve; the
schema has a version, a migration from the unversioned layout, and a foreign database is
refused by name; `pbcal history` says where it reads; priors carry the run's full covariance;
result folder and record cannot disagree, and interrupted runs are settled by the next one.

Every database is an explicit path under tmp_path; XDG_DATA_HOME points into tmp_path and
PBCAL_HISTORY is unset, so the user's own history is never touched. Two real solves; the
other runs reuse the first solve's result (calibrate replaced) where only the bookkeeping
around the solve is under test."""

import json
import os
import shutil
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

import pbcal.graphs.adjustment.result as adjusted_module
import pbcal.graphs.output.result_folder as results_module
from pbcal.graphs.cli import main
from pbcal.graphs.history.store import SCHEMA_VERSION, History, HistoryError
from pbcal.graphs.jobs import JobError, load_job

SENSOR = "prism-nadir"
# the layout of the history before schema versioning (pbcal up to this change)
SCHEMA_V1 = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, sensor TEXT NOT NULL, utc TEXT NOT NULL,
    job_name TEXT, job_hash TEXT, result_dir TEXT, sigma0_sq REAL, n_obs INTEGER, redundancy INTEGER,
    parameters TEXT NOT NULL, covariance TEXT NOT NULL, fixed TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS estimates (
    run_id INTEGER NOT NULL REFERENCES runs(id), name TEXT NOT NULL, mode TEXT NOT NULL, value REAL NOT NULL,
    sigma REAL, PRIMARY KEY (run_id, name));
"""


@pytest.fixture(autouse=True)
def private_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("PBCAL_HISTORY", raising=False)
    yield
    assert not (tmp_path / "xdg").exists()          # nothing went to the default history


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def rows(db, sql="SELECT id, status FROM runs ORDER BY id"):
    with sqlite3.connect(db) as con:
        return con.execute(sql).fetchall()


@pytest.fixture(scope="module")
def first(simulated_job, tmp_path_factory):
    """A simulated calibration job and one real run of it recorded in a.sqlite: (base, job,
    database, results document, the solve's result)."""
    base = tmp_path_factory.mktemp("integrity")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_DATA_HOME", str(base / "xdg"))
        mp.delenv("PBCAL_HISTORY", raising=False)
        simulated_job.copy("prism-calibration", base / "job")
        solved = {}
        real = adjusted_module.solve_adjustment

        def keep(*a, **k):
            solved["result"] = real(*a, **k)
            return solved["result"]
        mp.setattr(adjusted_module, "solve_adjustment", keep)
        db = base / "a.sqlite"
        assert main(["run", str(base / "job" / "job.toml"), "-o", str(base / "r1"), "--history", str(db), "-q"]) == 0
    assert not (base / "xdg").exists()
    doc = json.loads((base / "r1" / "results.json").read_text())
    return base, base / "job" / "job.toml", db, doc, solved["result"]


@pytest.fixture
def solved(first, monkeypatch):
    """The solve returns the first run's result: the CLI runs without solving again."""
    monkeypatch.setattr(adjusted_module, "solve_adjustment", lambda asm, lm=None, progress=None: first[4])
    return first


@pytest.fixture
def no_solve(monkeypatch):
    """The solve must not be reached."""
    def fail(*a, **k):
        raise AssertionError("the solve ran although the history is unusable")
    monkeypatch.setattr(adjusted_module, "solve_adjustment", fail)


def with_priors(first, tmp_path, extra=""):
    _, job, _, _, _ = first
    folder = tmp_path / "job"
    shutil.copytree(job.parent, folder)
    (folder / "job.toml").write_text(job.read_text() + '\n[priors]\nfrom_history = "latest"\n' + extra)
    return folder / "job.toml"


def copy_db(first, tmp_path, name="a.sqlite"):
    dst = tmp_path / name
    shutil.copy(first[2], dst)
    return dst


# ------------------------------------------------------------------ priors from the run's database

def test_first_run_names_its_database_and_run(first):
    _, _, db, doc, _ = first
    assert doc["run"]["history"] == {"database": str(db), "run_id": 1}
    assert doc["run"]["priors"] is None
    assert rows(db) == [(1, "complete")]


def test_priors_come_from_the_history_given_on_the_command_line(first, tmp_path, capsys, monkeypatch):
    """Before: [priors] ignored --history and took the priors from the default database,
    then recorded the run in the other one."""
    db = copy_db(first, tmp_path)
    default = History().path                                  # $XDG_DATA_HOME/pbcal/history.sqlite
    os.makedirs(os.path.dirname(default))
    other = History(default)
    other.record(dict(first[3], run=dict(first[3]["run"], job_name="unrelated")), "/elsewhere")
    other.record(dict(first[3], run=dict(first[3]["run"], job_name="unrelated")), "/elsewhere")
    before_default = open(default, "rb").read()
    job = with_priors(first, tmp_path)
    code, _, err = run(["run", job, "-o", tmp_path / "r", "--history", db], capsys)
    assert code == 0, err
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    prev = History(db).get_run(SENSOR, 1)
    assert res["run"]["priors"]["database"] == str(db)
    assert res["run"]["priors"]["run"] == 1 and res["run"]["priors"]["utc"] == prev["utc"]
    assert len(res["run"]["priors"]["used"]) == 24
    assert res["run"]["history"] == {"database": str(db), "run_id": 2}
    assert f"priors from history run 1 ({prev['utc']}) in {db}" in err
    assert f"recorded as run 2 of {SENSOR} in {db}" in err
    assert [r["id"] for r in History(db).runs(SENSOR)] == [1, 2]
    assert open(default, "rb").read() == before_default                 # the default one untouched
    shutil.rmtree(tmp_path / "xdg")


def test_database_precedence(first, tmp_path, monkeypatch):
    """--history, then the job's [priors] / [history] database, then $PBCAL_HISTORY, then the
    default; priors and record use the same one. --history and a [priors] database that are
    not the same file are refused, naming both (issue 24, item 6; before: --history won)."""
    job = with_priors(first, tmp_path, 'database = "b.sqlite"\n')         # relative to the job's folder
    a = copy_db(first, job.parent, "a.sqlite")
    b = copy_db(first, job.parent, "b.sqlite")
    with pytest.raises(JobError, match=f"priors.database: {b} is not the run's history database {a} \\(--history\\)"):
        load_job(job, history=str(a))
    assert load_job(job, history=str(b)).priors["database"] == load_job(job, history=str(b)).history["database"] == str(b)
    loaded = load_job(job)
    assert loaded.priors["database"] == loaded.history["database"] == str(b)
    text = job.read_text().replace('database = "b.sqlite"\n', "")
    job.write_text(text + '\n[history]\ndatabase = "a.sqlite"\n')
    assert load_job(job).priors["database"] == str(a)
    job.write_text(text)
    monkeypatch.setenv("PBCAL_HISTORY", str(b))
    assert load_job(job).priors["database"] == str(b)
    monkeypatch.delenv("PBCAL_HISTORY")
    with pytest.raises(JobError, match="no calibration history at .*xdg/pbcal/history.sqlite"):
        load_job(job)
    job.write_text(text.replace('from_history = "latest"\n', 'from_history = "latest"\ndatabase = "b.sqlite"\n')
                   + '\n[history]\ndatabase = "a.sqlite"\n')
    with pytest.raises(JobError, match="priors.database: .*b.sqlite is not the run's history database"):
        load_job(job)


def test_joint_prior_description_has_the_full_covariance(first, tmp_path):
    db = copy_db(first, tmp_path)
    job = with_priors(first, tmp_path, 'parameters = ["ccd2.b0", "interior.df", "mounting.bX"]\n')
    loaded = load_job(job, history=str(db))
    joint = loaded.priors["joint"]
    rec = History(db).get_run(SENSOR, 1)
    assert joint["names"] == loaded.priors["used"]
    assert sorted(joint["names"]) == ["ccd2.b0", "interior.df", "mounting.bX"]
    idx = [rec["parameters"].index(n) for n in joint["names"]]
    assert np.allclose(joint["covariance"], rec["covariance"][np.ix_(idx, idx)], rtol=1e-12, atol=0)
    assert joint["mean"] == [rec["values"][i] for i in idx]
    C = np.array(joint["covariance"])
    assert np.max(np.abs(C - np.diag(np.diag(C))) / np.sqrt(np.outer(np.diag(C), np.diag(C)))) > 0.01  # correlated
    b = loaded.job.ccds[2]                                 # blocks still weighted with the marginal sigma
    i = b.names.index("b0")
    assert b.modes[i] == "weighted" and b.sigmas[i] == pytest.approx(rec["estimate"]("ccd2.b0")[1])


# ------------------------------------------------------------------ checked before the solve

def refused_before_solve(argv, out, capsys, *messages):
    code, _, err = run(argv, capsys)
    assert code == 2, err
    assert err.startswith("pbcal: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for m in messages:
        assert m in err, err
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")] == []
    return err


def test_corrupt_history_refused_before_solve(first, tmp_path, capsys, no_solve):
    db = tmp_path / "corrupt.sqlite"
    db.write_bytes(b"this is not an SQLite database\n" * 100)
    refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", db], tmp_path / "r", capsys,
                         str(db), "is not a pbcal history: not a readable SQLite database")
    assert db.read_bytes() == b"this is not an SQLite database\n" * 100


def test_damaged_sqlite_history_refused_before_solve(first, tmp_path, capsys, no_solve):
    db = copy_db(first, tmp_path)
    data = bytearray(db.read_bytes())
    data[len(data) // 2:] = b"\xff" * (len(data) - len(data) // 2)        # valid header, damaged pages
    db.write_bytes(bytes(data))
    refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", db], tmp_path / "r", capsys, str(db))


def test_folder_as_history_refused_before_solve(first, tmp_path, capsys, no_solve):
    (tmp_path / "dir").mkdir()
    refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", tmp_path / "dir"], tmp_path / "r",
                         capsys, "is a folder, not a history database file")
    assert list((tmp_path / "dir").iterdir()) == []


def test_unreachable_history_refused_before_solve(first, tmp_path, capsys, no_solve):
    (tmp_path / "file.txt").write_text("x")
    db = tmp_path / "file.txt" / "sub" / "h.sqlite"
    refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", db], tmp_path / "r", capsys,
                         f"cannot create the history {db}", "is not a folder")
    assert (tmp_path / "file.txt").read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_history_refused_before_solve(first, tmp_path, capsys, no_solve):
    db = copy_db(first, tmp_path)
    os.chmod(db, 0o444)
    refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", db], tmp_path / "r", capsys,
                         "is not writable")


def test_job_history_database_checked_before_solve(first, tmp_path, capsys, no_solve):
    folder = tmp_path / "job"
    shutil.copytree(first[1].parent, folder)
    (folder / "h.sqlite").mkdir()
    (folder / "job.toml").write_text(first[1].read_text() + '\n[history]\ndatabase = "h.sqlite"\n')
    refused_before_solve(["run", folder / "job.toml", "-o", tmp_path / "r"], tmp_path / "r", capsys,
                         f"{folder / 'h.sqlite'} is a folder")


# ------------------------------------------------------------------ schema: version, migration, foreign

def foreign(tmp_path):
    db = tmp_path / "foreign.sqlite"
    with sqlite3.connect(db) as con:
        con.execute("CREATE TABLE runs (runner TEXT, km REAL, date TEXT)")
        con.execute("INSERT INTO runs VALUES ('ann', 10.5, '2024-01-01')")
    return db


def test_foreign_runs_table_refused_by_run(first, tmp_path, capsys, no_solve):
    db = foreign(tmp_path)
    before = db.read_bytes()
    refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", db], tmp_path / "r", capsys,
                         f"{db} is not a pbcal history (table runs has columns runner, km, date")
    assert db.read_bytes() == before


@pytest.mark.parametrize("argv", [["history", SENSOR], ["history"], ["history", "--list-sensors", "--json"],
                                  ["history", SENSOR, "--json"]])
def test_foreign_runs_table_refused_by_history(tmp_path, capsys, argv):
    db = foreign(tmp_path)
    before = db.read_bytes()
    code, out, err = run(argv + ["--history", db], capsys)
    assert code == 2 and out == ""
    assert err == f"pbcal: error: {db} is not a pbcal history (table runs has columns runner, km, date; " \
                  f"a pbcal history version 1 has id, sensor, utc, job_name, job_hash, result_dir, sigma0_sq, " \
                  f"n_obs, redundancy, parameters, covariance, fixed)\n"
    assert db.read_bytes() == before


def test_foreign_tables_and_newer_schema_refused(first, tmp_path, capsys):
    db = tmp_path / "other.sqlite"
    with sqlite3.connect(db) as con:
        con.execute("CREATE TABLE photos (id INTEGER)")
    code, _, err = run(["history", "--history", db], capsys)
    assert code == 2 and "is not a pbcal history (it has no runs table; tables: photos)" in err
    newer = copy_db(first, tmp_path)
    with sqlite3.connect(newer) as con:
        con.execute("UPDATE pbcal_meta SET value = '99' WHERE key = 'schema_version'")
    code, _, err = run(["history", SENSOR, "--history", newer], capsys)
    assert code == 2 and f"has history schema version 99, written by a newer pbcal (this one reads versions " \
                         f"up to {SCHEMA_VERSION})" in err


def test_schema_version_is_recorded(first):
    with sqlite3.connect(first[2]) as con:
        version = con.execute("SELECT value FROM pbcal_meta WHERE key = 'schema_version'").fetchone()
        assert version == (str(SCHEMA_VERSION),)
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)


def old_database(first, path):
    """A history written by pbcal before schema versioning, holding the first run."""
    doc = first[3]
    names = [n for n in doc["parameters"] if n.startswith(("interior.", "ccd", "mounting."))]
    idx = [doc["parameters"].index(n) for n in names]
    cov = np.asarray(doc["covariance_unscaled"])[np.ix_(idx, idx)]
    with sqlite3.connect(path) as con:
        con.executescript(SCHEMA_V1)
        cur = con.execute("INSERT INTO runs (sensor, utc, job_name, job_hash, result_dir, sigma0_sq, n_obs, "
                          "redundancy, parameters, covariance, fixed) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                          (SENSOR, "2025-01-01T00:00:00+00:00", "old", "h", "/old", 1.0, 10, 5, json.dumps(names),
                           json.dumps(cov.tolist()), json.dumps({"ccd1.a0": 0.0})))
        con.executemany("INSERT INTO estimates VALUES (?, ?, ?, ?, ?)",
                        [(cur.lastrowid, k, e["mode"], e["value"], e["sigma"]) for k, e in doc["estimates"].items()
                         if k.startswith(("interior.", "ccd", "mounting."))])
    return path


def test_unversioned_history_is_read_and_migrated(solved, tmp_path, capsys):
    db = old_database(solved, tmp_path / "old.sqlite")
    before = db.read_bytes()
    code, out, err = run(["history", SENSOR, "--history", db], capsys)
    assert code == 0, err
    assert "Calibration history of prism-nadir: 1 run(s)" in out and "old" in out
    assert db.read_bytes() == before                         # reading does not migrate
    job = with_priors(solved, tmp_path)
    code, _, err = run(["run", job, "-o", tmp_path / "r", "--history", db, "-q"], capsys)
    assert code == 0, err
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT value FROM pbcal_meta WHERE key = 'schema_version'").fetchone() == (
            str(SCHEMA_VERSION),)
        assert con.execute("SELECT id, job_name, status FROM runs ORDER BY id").fetchall() == [
            (1, "old", "complete"), (2, "prism-calibration-seed0", "complete")]
        old = con.execute("SELECT name, kind, owner, ccd, band FROM estimates WHERE run_id = 1").fetchall()
        assert ("ccd2.b0", "ccd", None, 2, None) in old and ("interior.K1", "interior", None, None, None) in old
        assert {k for _, k, *_ in old} == {"interior", "ccd", "mounting"}     # the migration's kinds, from labels
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    assert res["run"]["priors"]["run"] == 1 and res["run"]["priors"]["utc"] == "2025-01-01T00:00:00+00:00"


# ------------------------------------------------------------------ pbcal history says where it reads

def test_history_names_its_database(first, tmp_path, capsys):
    db = first[2]
    code, out, err = run(["history", SENSOR, "--history", db], capsys)
    assert code == 0, err
    assert out.splitlines()[0] == f"History database: {db}"
    code, out, err = run(["history", "--history", db], capsys)
    assert code == 0, err
    assert out == f"History database: {db}\n1 sensor(s):\n  prism-nadir: 1 run(s)\n"
    code, out2, _ = run(["history", "--list-sensors", "--history", db], capsys)
    assert out2 == out
    code, out, _ = run(["history", "--json", "--history", db], capsys)
    assert json.loads(out) == {"database": str(db), "exists": True, "sensors": {SENSOR: 1}, "pending": 0}


def test_history_without_sensor_uses_the_environment(first, tmp_path, capsys, monkeypatch):
    db = copy_db(first, tmp_path)
    monkeypatch.setenv("PBCAL_HISTORY", str(db))
    code, out, _ = run(["history"], capsys)
    assert code == 0 and out.startswith(f"History database: {db}\n")
    monkeypatch.delenv("PBCAL_HISTORY")
    code, out, err = run(["history"], capsys)
    default = tmp_path / "xdg" / "pbcal" / "history.sqlite"
    assert code == 0 and out == f"History database: {default} (does not exist yet: no run recorded there)\n" \
                                f"0 sensor(s)\n", err
    code, _, err = run(["history", SENSOR], capsys)
    assert code == 2 and f"no calibration history at {default}" in err


# ------------------------------------------------------------------ result folder and record agree

def test_record_failure_removes_the_result_folder(solved, tmp_path, capsys, monkeypatch):
    db = copy_db(solved, tmp_path)

    def broken(self, run_id, doc):
        raise HistoryError(f"history {self.path}: database or disk is full")
    monkeypatch.setattr(History, "complete", broken)
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r", "--history", db, "-q"], capsys)
    assert code == 2
    assert err == (f"pbcal: error: the result folder {tmp_path / 'r'} was written but recording it in the history "
                   f"failed (history {db}: database or disk is full); the result folder was removed\n")
    assert not (tmp_path / "r").exists()
    assert rows(db) == [(1, "complete")]                                     # no pending row left


def test_result_folder_failure_records_nothing(solved, tmp_path, capsys, monkeypatch):
    db = copy_db(solved, tmp_path)

    def broken(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(results_module, "write_result_folder", broken)
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r", "--history", db, "-q"], capsys)
    assert code == 2 and "cannot write the output" in err and "No space left" in err
    assert rows(db) == [(1, "complete")]
    assert not (tmp_path / "r").exists()


def dead_pid():
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(p.stdout)


def test_pending_row_of_a_killed_run_is_not_listed_and_cleaned(solved, tmp_path, capsys):
    db = copy_db(solved, tmp_path)
    with sqlite3.connect(db) as con:                 # a run killed before its result folder appeared
        con.execute("INSERT INTO runs (sensor, utc, result_dir, parameters, covariance, fixed, status, pid, host) "
                    "VALUES (?, '2026-01-01T00:00:00+00:00', ?, '[]', '[]', '{}', 'pending', ?, ?)",
                    (SENSOR, str(tmp_path / "never"), dead_pid(), os.uname().nodename))
    code, out, err = run(["history", SENSOR, "--history", db], capsys)
    assert code == 0, err
    assert "Calibration history of prism-nadir: 1 run(s)" in out
    assert "(1 pending record(s) of runs in progress or interrupted not listed: ids 2)" in out
    code, out, _ = run(["history", SENSOR, "--history", db, "--json"], capsys)
    assert [r["id"] for r in json.loads(out)["runs"]] == [1] and json.loads(out)["pending"] == 1
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r", "--history", db], capsys)
    assert code == 0, err
    assert "history: removed the pending record 2 of an interrupted run" in err
    assert rows(db) == [(1, "complete"), (3, "complete")]
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)


def test_run_killed_after_writing_its_folder_is_recorded_next_time(solved, tmp_path, capsys):
    db = copy_db(solved, tmp_path)
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r2", "--history", db, "-q"], capsys)
    assert code == 0, err
    with sqlite3.connect(db) as con:                 # as if killed between the folder and the record
        con.execute("DELETE FROM estimates WHERE run_id = 2")
        con.execute("UPDATE runs SET status = 'pending', pid = ?, parameters = '[]' WHERE id = 2", (dead_pid(),))
    assert [r["id"] for r in History(db).runs(SENSOR)] == [1]
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r3", "--history", db], capsys)
    assert code == 0, err
    assert f"history: run 2 had been interrupted after writing {tmp_path / 'r2'}; recorded it" in err
    runs = History(db).runs(SENSOR)
    assert [r["id"] for r in runs] == [1, 2, 3]
    assert runs[1]["result_dir"] == str(tmp_path / "r2") and len(runs[1]["parameters"]) == 24
    for r in runs[1:]:                               # every recorded run has its result folder naming it
        res = json.loads(open(os.path.join(r["result_dir"], "results.json")).read())
        assert res["run"]["history"] == {"database": str(db), "run_id": r["id"]}


def test_no_history_run_names_no_database(solved, tmp_path, capsys):
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r", "--no-history", "-q"], capsys)
    assert code == 0, err
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    assert res["run"]["history"] == {"database": None, "run_id": None}


# ------------------------------------------------------------------ killed runs

@pytest.mark.slow
def test_killed_runs_leave_a_consistent_history(first, tmp_path, capsys):
    """SIGKILL at pseudo-random times during `pbcal run` (separate processes): afterwards the
    history passes PRAGMA integrity_check, has no complete record without its result folder,
    and the next run settles every pending record (records or removes it, and says so)."""
    db = copy_db(first, tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "PBCAL_HISTORY"}
    env["XDG_DATA_HOME"] = str(tmp_path / "xdg-sub")
    rng = np.random.default_rng(20261215)
    for k, delay in enumerate(rng.uniform(1.0, 8.0, 5)):
        p = subprocess.Popen([sys.executable, "-m", "pbcal.graphs.cli", "run", str(first[1]), "-o",
                              str(tmp_path / f"r{k}"), "--history", str(db), "-q"], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            p.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        with sqlite3.connect(db) as con:
            assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        for r in History(db).runs(SENSOR):           # complete records only
            assert os.path.isfile(os.path.join(r["result_dir"], "results.json")), r["id"]
        for k2 in range(k + 1):                      # a result folder is complete or absent
            folder = tmp_path / f"r{k2}"
            assert not folder.exists() or (folder / "report.html").is_file()
    pending = [r[0] for r in rows(db) if r[1] == "pending"]
    code, _, err = run(["run", first[1], "-o", tmp_path / "final", "--history", db], capsys)
    assert code == 0, err
    for rid in pending:
        assert f"run {rid} had been interrupted" in err or f"removed the pending record {rid} " in err
    assert all(status == "complete" for _, status in rows(db))
    for r in History(db).runs(SENSOR)[1:]:
        res = json.loads(open(os.path.join(r["result_dir"], "results.json")).read())
        assert res["run"]["history"] == {"database": str(db), "run_id": r["id"]}
    shutil.rmtree(tmp_path / "xdg-sub", ignore_errors=True)


def test_transaction_of_a_killed_process_is_rolled_back(first, tmp_path, capsys):
    """A process killed inside a write transaction leaves a hot journal: the history is
    still read and checked (SQLite rolls the transaction back), not refused as damaged."""
    db = copy_db(first, tmp_path)
    subprocess.run([sys.executable, "-c", f"""
import os, sqlite3
con = sqlite3.connect({str(db)!r}, isolation_level=None)
con.execute("PRAGMA cache_size = 1")
con.execute("BEGIN IMMEDIATE")
con.executemany("INSERT INTO estimates (run_id, name, mode, value, sigma) VALUES (1, ?, 'free', 0.0, 1.0)", [(f"x{{i}}" * 50,) for i in range(3000)])
os._exit(9)
"""], check=False)
    assert os.path.exists(f"{db}-journal")
    code, out, err = run(["history", SENSOR, "--history", db], capsys)
    assert code == 0, err
    assert "Calibration history of prism-nadir: 1 run(s)" in out
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert con.execute("SELECT COUNT(*) FROM estimates WHERE name LIKE 'x%'").fetchone() == (0,)


def test_empty_database_file(first, tmp_path, capsys):
    db = tmp_path / "empty.sqlite"
    db.write_bytes(b"")
    code, out, err = run(["history", "--history", db], capsys)
    assert code == 0 and out == f"History database: {db}\n0 sensor(s)\n", err
    code, _, err = run(["history", SENSOR, "--history", db], capsys)
    assert code == 2 and f"no calibration run of sensor 'prism-nadir' in {db}" in err


def test_joint_prior_description_builds_the_factor_on_the_variables(first, tmp_path):
    """How the assembler consumes apply_priors' description: entries from the Variables'
    labels and blocks, one factor with the run's covariance; at the prior mean its error is
    zero and its whitened Jacobian reproduces the covariance (J^T J = C^-1)."""
    import gtsam

    from pbcal.graphs.adjustment.assembler import assemble
    from pbcal.graphs.adjustment.joint_prior import joint_prior_entries, joint_prior_factor
    db = copy_db(first, tmp_path)
    loaded = load_job(with_priors(first, tmp_path), history=str(db))
    joint = loaded.priors["joint"]
    var = assemble(loaded.adjustment).variables
    entries = joint_prior_entries(joint["names"], var.labels, var.blocks)
    f = joint_prior_factor(entries, joint["mean"], joint["covariance"])
    values = gtsam.Values()
    for k, b in var.blocks.items():
        values.insert(k, b.variable_vector())        # the weighted values are the prior means
    assert f.error(values) == pytest.approx(0.0, abs=1e-12)
    J, _ = f.linearize(values).jacobian()
    cols = np.flatnonzero(np.any(J != 0, axis=0))
    assert len(cols) == len(joint["names"])
    info = J[:, cols].T @ J[:, cols]
    C = np.array(joint["covariance"])
    # columns are ordered by key, then index: map them back to the description's order
    order = []
    offset = 0
    for k in f.keys():
        for r, (kk, i) in enumerate(entries):
            if kk == k:
                order.append((offset + i, r))
        offset += var.blocks[k].n_variables
    perm = [r for _, r in sorted(order)]
    Cp = C[np.ix_(perm, perm)]
    s = np.sqrt(np.diag(Cp))
    assert np.allclose(np.linalg.inv(info) / np.outer(s, s), Cp / np.outer(s, s), rtol=0, atol=1e-6)


# ------------------------------------------------------------------ a server history (PostgreSQL, tests/postgres.py)

def test_server_history_unreachable_refused_before_solve(first, tmp_path, capsys, no_solve):
    from postgres import PASSWORD
    url = f"postgresql://pbcal:{PASSWORD}@127.0.0.1:1/pbcal"
    err = refused_before_solve(["run", first[1], "-o", tmp_path / "r", "--history", url], tmp_path / "r", capsys,
                               "history postgresql+psycopg://pbcal:***@127.0.0.1:1/pbcal: ", "Connection refused")
    assert PASSWORD not in err


def test_run_recorded_in_a_server_history_then_recovered(solved, postgres_url, tmp_path, capsys):
    """`pbcal run --history URL`: the run is recorded, results.json names the database with its
    password masked, and a run killed between its folder and its record is completed from that
    folder by the next run (the pending -> folder -> complete of the SQLite history)."""
    from postgres import PASSWORD, fresh_database
    import sqlalchemy as sa
    url = fresh_database(postgres_url)
    name = History(url).name
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r1", "--history", url], capsys)
    assert code == 0, err
    assert f"recorded as run 1 of {SENSOR} in {name}" in err and PASSWORD not in err
    res = (tmp_path / "r1" / "results.json").read_text()
    assert json.loads(res)["run"]["history"] == {"database": name, "run_id": 1} and PASSWORD not in res
    assert PASSWORD not in (tmp_path / "r1" / "report.html").read_text()
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r2", "--history", url, "-q"], capsys)
    assert code == 0, err
    engine = sa.create_engine(url, poolclass=sa.pool.NullPool)
    with engine.begin() as con:                      # as if killed between the folder and the record
        con.exec_driver_sql("DELETE FROM estimates WHERE run_id = 2")
        con.execute(sa.text("UPDATE runs SET status = 'pending', pid = :pid, parameters = '[]' WHERE id = 2"),
                    dict(pid=dead_pid()))
    engine.dispose()
    assert [r["id"] for r in History(url).runs(SENSOR)] == [1]
    code, _, err = run(["run", solved[1], "-o", tmp_path / "r3", "--history", url], capsys)
    assert code == 0, err
    assert f"history: run 2 had been interrupted after writing {tmp_path / 'r2'}; recorded it" in err
    runs = History(url).runs(SENSOR)
    assert [r["id"] for r in runs] == [1, 2, 3] and len(runs[1]["parameters"]) == 24
    code, out, err = run(["history", SENSOR, "--history", url, "--against", 1, "--json"], capsys)
    assert code == 0, err
    d = json.loads(out)
    assert d["latest"] == 3 and d["against"] == 1 and d["database"] == name
    assert not any(r["significant"] for r in d["comparison"])     # the same solve three times
