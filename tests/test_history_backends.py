"""The calibration history on both back ends, SQLite (a file) and PostgreSQL (a real server of
this session, tests/postgres.py): record and compare runs (`pbcal history --against`),
migration of an unversioned history and refusal of a foreign or newer schema, recovery of the
pending rows of killed runs, concurrent writers (10 processes x 20 runs into each back end at
once), and one clear line, password masked, for a URL that cannot be used.

The runs are tiny results documents recorded through History.record (no solve): what is
tested here is the store, which the solves of tests/test_history.py and
tests/test_history_integrity.py exercise on SQLite.
"""

import json
import multiprocessing
import os
import subprocess
import sys

import pytest
import sqlalchemy as sa

from pbcal.graphs.cli import main
from pbcal.graphs.history.schema import DIALECT_TYPES, SCHEMA_V1, SCHEMA_VERSION, masked
from pbcal.graphs.history.store import History, HistoryError, compare
from postgres import PASSWORD, fresh_database

SENSOR = "tiny"
SIGMA = 1e-6                # sigma of both estimated parameters (rad)
PROCESSES, RUNS_EACH = 10, 20


def tiny_doc(k, b0=0.0):
    """A results document of calibration run `k`: ccd2.a0 and ccd2.b0 estimated (b0 = `b0`),
    ccd1.a0 fixed (the datum)."""
    def est(mode, value, sigma, ccd):
        return {"kind": "ccd", "mode": mode, "value": value, "sigma": sigma, "owner": None, "ccd": ccd, "band": None}
    return {"run": {"sensor": SENSOR, "utc": f"2026-01-01T00:00:{k % 60:02d}+00:00", "job_name": f"tiny{k}",
                    "job_hash_sha256": f"{k:064x}"},
            "statistics": {"sigma0_sq": 1.0 + k / 100, "n_obs": 10, "redundancy": 4},
            "parameters": ["ccd2.a0", "ccd2.b0"],
            "covariance_unscaled": [[SIGMA ** 2, 0.0], [0.0, SIGMA ** 2]],
            "estimates": {"ccd2.a0": est("free", 1e-7 * (k % 3), SIGMA, 2), "ccd2.b0": est("free", b0, SIGMA, 2),
                          "ccd1.a0": est("fixed", 0.0, None, 1)}}


@pytest.fixture(params=["sqlite", "postgresql"])
def locator(request, tmp_path):
    """A new, empty history: an SQLite file path, or a database of its own on the session's
    PostgreSQL server (URL)."""
    if request.param == "sqlite":
        return str(tmp_path / "history.sqlite")
    return fresh_database(request.getfixturevalue("postgres_url"))


def raw(loc):
    """An SQLAlchemy engine on the history's database, for what the tests do behind its back."""
    return sa.create_engine(loc if "://" in loc else f"sqlite:///{loc}", poolclass=sa.pool.NullPool)


def dialect(loc):
    return "postgresql" if "://" in loc else "sqlite"


def cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_runs_are_recorded_and_compared(locator, capsys):
    h = History(locator)
    ids = [h.record(tiny_doc(0)), h.record(tiny_doc(1)), h.record(tiny_doc(2, b0=10 * SIGMA))]
    assert ids == [1, 2, 3]
    runs = h.runs(SENSOR)
    assert [r["job_name"] for r in runs] == ["tiny0", "tiny1", "tiny2"]
    assert runs[2]["estimate"]("ccd2.b0") == (10 * SIGMA, SIGMA)
    assert runs[0]["fixed"] == {"ccd1.a0": 0.0} and runs[0]["identity"]["ccd2.b0"]["ccd"] == 2
    code, out, err = cli(["history", SENSOR, "--history", locator, "--json"], capsys)
    assert code == 0, err
    d = json.loads(out)
    assert d["latest"] == 3 and d["against"] == 2 and d["pending"] == 0
    assert {r["name"]: r["significant"] for r in d["comparison"]} == {"ccd2.a0": False, "ccd2.b0": True}
    code, out, err = cli(["history", SENSOR, "--history", locator, "--against", 1], capsys)
    assert code == 0, err
    assert "Run 3 against run 1" in out and "Significant changes: ccd2.b0" in out
    assert PASSWORD not in out + err
    assert f"History database: {History(locator).name}" in out
    code, out, err = cli(["history", "--history", locator, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out) == {"database": History(locator).name, "exists": True, "sensors": {SENSOR: 3},
                               "pending": 0}


def test_server_history_from_the_environment(postgres_url, capsys, monkeypatch):
    url = fresh_database(postgres_url)
    monkeypatch.setenv("PBCAL_HISTORY_URL", url)
    monkeypatch.setenv("PBCAL_HISTORY", "/nonexistent/history.sqlite")       # the URL comes first
    assert History().path == url and History().name == masked(url)
    History().record(tiny_doc(0))
    code, out, err = cli(["history", SENSOR, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["database"] == masked(url) and "***" in masked(url) and PASSWORD not in out


def test_unversioned_history_is_read_then_migrated_on_first_write(locator):
    engine = raw(locator)
    with engine.begin() as con:
        for statement in SCHEMA_V1.format(**DIALECT_TYPES[dialect(locator)]).split(";"):
            if statement.strip():
                con.exec_driver_sql(statement)
        con.execute(sa.text("INSERT INTO runs (sensor, utc, job_name, parameters, covariance, fixed) VALUES "
                            "(:s, '2025-01-01T00:00:00+00:00', 'old', '[\"ccd2.b0\"]', :cov, '{}')"),
                    dict(s=SENSOR, cov=json.dumps([[SIGMA ** 2]])))
        con.execute(sa.text("INSERT INTO estimates (run_id, name, mode, value, sigma) VALUES "
                            "(1, 'ccd2.b0', 'free', 0.0, :s)"), dict(s=SIGMA))
    h = History(locator)
    assert h.check() == 1
    assert [r["job_name"] for r in h.runs(SENSOR)] == ["old"]
    assert h.check() == 1                               # reading does not migrate
    assert h.record(tiny_doc(1, b0=SIGMA)) == 2
    assert h.check() == SCHEMA_VERSION
    with engine.connect() as con:
        assert con.execute(sa.text("SELECT kind, ccd FROM estimates WHERE run_id = 1")).fetchall() == [("ccd", 2)]
    rows = compare(*h.runs(SENSOR))
    assert [r["name"] for r in rows] == ["ccd2.b0"] and rows[0]["z"] == pytest.approx(1 / 2 ** 0.5)
    engine.dispose()


def test_foreign_and_newer_schemas_are_refused(locator, capsys):
    engine = raw(locator)
    with engine.begin() as con:
        con.exec_driver_sql("CREATE TABLE runs (id INTEGER PRIMARY KEY, what TEXT)")
    with pytest.raises(HistoryError, match="is not a pbcal history .table runs has columns id, what"):
        History(locator).record(tiny_doc(0))
    code, _, err = cli(["history", SENSOR, "--history", locator], capsys)
    assert code == 2 and "is not a pbcal history" in err and PASSWORD not in err
    with engine.begin() as con:
        con.exec_driver_sql("DROP TABLE runs")
    History(locator).record(tiny_doc(0))
    with engine.begin() as con:
        con.exec_driver_sql("UPDATE pbcal_meta SET value = '99' WHERE key = 'schema_version'")
    with pytest.raises(HistoryError, match="schema version 99, written by a newer pbcal"):
        History(locator).check(write=True)
    with engine.begin() as con:
        con.exec_driver_sql("UPDATE pbcal_meta SET value = '3' WHERE key = 'schema_version'")
        con.exec_driver_sql("CREATE TABLE notes (x INTEGER)")
    with pytest.raises(HistoryError, match="foreign tables: notes"):
        History(locator).runs(SENSOR)
    engine.dispose()


def dead_pid():
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(p.stdout)


def test_pending_rows_of_killed_runs_are_settled(locator, tmp_path):
    h = History(locator)
    h.record(tiny_doc(0))
    written, lost = tmp_path / "written", tmp_path / "lost"
    pid, host = dead_pid(), os.uname().nodename
    with raw(locator).begin() as con:                  # two runs killed: one after writing its folder
        for folder in (written, lost):
            con.execute(sa.text("INSERT INTO runs (sensor, utc, result_dir, parameters, covariance, fixed, status, "
                                "pid, host) VALUES (:s, '2026-01-01T00:00:00+00:00', :d, '[]', '[]', '{}', "
                                "'pending', :pid, :host)"), dict(s=SENSOR, d=str(folder), pid=pid, host=host))
    assert [p[0] for p in h.pending()] == [2, 3] and len(h.runs(SENSOR)) == 1
    written.mkdir()
    doc = tiny_doc(1) | {"run": tiny_doc(1)["run"] | {"history": {"database": h.name, "run_id": 2}}}
    (written / "results.json").write_text(json.dumps(doc))
    assert h.record(tiny_doc(2)) == 4
    assert len(h.notes) == 2
    assert h.notes[0].startswith(f"run 2 had been interrupted after writing {written}")
    assert h.notes[1].startswith("removed the pending record 3 of an interrupted run")
    assert [r["id"] for r in h.runs(SENSOR)] == [1, 2, 4] and h.pending() == []


def _record_many(locator, worker, queue):
    """One engineer's process: RUNS_EACH runs recorded one after the other; their ids to `queue`."""
    h = History(locator)
    queue.put((worker, [h.record(tiny_doc(worker * RUNS_EACH + k)) for k in range(RUNS_EACH)]))


@pytest.mark.slow                         # 400 records from 20 processes; the records themselves: the tests above
def test_concurrent_writers_on_both_back_ends(postgres_url, tmp_path):
    """10 processes per back end, all 20 at once, each recording 20 runs: every run lands, complete,
    with an id of its own, and the drift comparison reads them all."""
    histories = [str(tmp_path / "history.sqlite"), fresh_database(postgres_url)]
    for loc in histories:
        History(loc).check(write=True)
    ctx = multiprocessing.get_context("fork")
    queues = {loc: ctx.Queue() for loc in histories}
    procs = [ctx.Process(target=_record_many, args=(loc, w, queues[loc])) for w in range(PROCESSES) for loc in histories]
    for p in procs:
        p.start()
    got = {loc: dict(queues[loc].get(timeout=120) for _ in range(PROCESSES)) for loc in histories}
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    for loc in histories:
        h = History(loc)
        ids = [i for w in range(PROCESSES) for i in got[loc][w]]
        runs = h.runs(SENSOR)
        assert len(ids) == len(set(ids)) == PROCESSES * RUNS_EACH
        assert sorted(ids) == [r["id"] for r in runs]
        assert h.pending() == []
        by_id = {r["id"]: r for r in runs}
        for w in range(PROCESSES):                     # each process's runs hold its own documents
            assert [by_id[i]["job_name"] for i in got[loc][w]] == [f"tiny{w * RUNS_EACH + k}" for k in range(RUNS_EACH)]
        assert all(len(compare(a, b)) == 2 for a, b in zip(runs, runs[1:]))


@pytest.mark.parametrize("case", ["unreachable", "wrong password", "no such database", "bad url"])
def test_unusable_server_history_is_one_line(postgres_url, case, capsys):
    url = {"unreachable": f"postgresql://pbcal:{PASSWORD}@127.0.0.1:1/pbcal",
           "wrong password": postgres_url.replace(PASSWORD, "not-the-password"),
           "no such database": postgres_url.rsplit("/", 1)[0] + "/nosuchdb",
           "bad url": f"postgresql://pbcal:{PASSWORD}@127.0.0.1:notaport/pbcal"}[case]
    for argv in (["history", SENSOR, "--history", url], ["history", "--history", url]):
        code, out, err = cli(argv, capsys)
        assert code == 2 and out == ""
        assert err.count("\n") == 1 and err.startswith("pbcal: error: history ")
        assert f"history {History(url).name}: " in err and "***@127.0.0.1:" in err
        assert PASSWORD not in err and "not-the-password" not in err and "Traceback" not in err


def test_a_job_files_history_url_is_a_server_history(postgres_url, tmp_path):
    """[history] database = "postgresql://..." names the server database, not a file beside the job."""
    from pbcal.graphs.experiments.simulate import SIMULATED_JOBS
    from pbcal.graphs.jobs import load_job
    url = fresh_database(postgres_url)
    SIMULATED_JOBS["prism-calibration"](str(tmp_path), 0)
    job = tmp_path / "job.toml"
    job.write_text(job.read_text() + f'\n[history]\ndatabase = "{url}"\n')
    assert load_job(str(job)).history["database"] == History(url).path
