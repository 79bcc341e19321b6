"""Calibration history: every calibration run of a sensor in a database, an SQLite file (the
embedded default) or a PostgreSQL server (graphs.history.schema: both through SQLAlchemy Core).

The database is, in order: the one given (--history / the job's [history] or [priors]
database), $PBCAL_HISTORY_URL, $PBCAL_HISTORY, $XDG_DATA_HOME/pbcal/history.sqlite,
~/.local/share/pbcal/history.sqlite. A URL postgresql://USER:PASSWORD@HOST:PORT/DB names a
server history (History.name, with the password masked, is how messages and results.json name
it); anything else is an SQLite file path. A run stores its camera parameters (interior, per-CCD,
mounting: the blocks shared across campaigns, chosen by the kind results.json keeps beside
each label; image blocks are not kept) with their identity (kind, owner, ccd, band), their
estimates and the unscaled covariance of those that were estimated, sigma0^2, the job hash
and the result folder.

The schema is versioned (graphs.history.schema: version 3; the unversioned layout before it
is version 1). An older database is read as it is and migrated in place on the first
write; a newer version, a damaged file, a folder, or a database with other tables (a
foreign `runs` table) is refused by name (HistoryError), before any solve (History.check).

Result folder and record cannot disagree (write_and_record): the run reserves a *pending*
row (one transaction), writes its result folder atomically (results.json names the
database and the run id), then completes the row with its estimates (one transaction).
A failed folder write removes the pending row; a failed completion removes the folder just
written; either way the run says which step failed. Only complete rows are runs. Pending
rows of a killed run are found by the next run that records in the database: a row whose
result folder exists and names it is completed from that folder's results.json, any other
is removed; both are reported.

Concurrent runs: on PostgreSQL a reservation's id comes from the runs table's identity sequence
(distinct for concurrent writers), each step is one database transaction, and the reservations
(which may migrate the schema and settle pending rows) hold a transaction-scoped advisory lock,
so that two writers never migrate or settle the same rows at once; no update is lost (a
completion updates only its own pending row). On SQLite, the locks of the file: one writer at
a time holds it; a connection waits LOCK_TIMEOUT_S for another process's lock, then the
history is refused as locked (not as damaged), naming the pbcal runs in progress in it (their
pending rows: run id, pid, host) when they can be read.

Comparison of two runs, parameter by parameter, for the parameters estimated in both:
d = x_new - x_old, sigma_d = sqrt(sigma_new^2 + sigma_old^2) (independent campaigns),
z = d / sigma_d, two-sided p-value from the normal distribution; a difference is
significant when p < alpha / m with m the number of parameters compared (Bonferroni: the
family-wise error rate over the comparison is at most alpha). The terminal table quotes the
values in the display units of the run's report (history_displays, graphs.adjustment.units);
--json keeps SI.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import json
import os
import pathlib
import shutil
import socket
import sqlite3
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import sqlalchemy as sa
from scipy import stats
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.pool import NullPool

from ..adjustment.keys import CAMERA_KINDS, parse_label
from ..adjustment.units import camera_parameter_display, sigma_text, value_text
from ..output.result_folder import read_results
from .schema import (COMPLETE, ESTIMATE_COLUMNS, IDENTITY_COLUMNS, PENDING, SCHEMA_VERSION,  # noqa: F401
                     HistoryError, check_creatable, dbapi_error, engine_url, is_url, layout, locked,  # (re-exported)
                     masked, migrate)

if TYPE_CHECKING:
    from ..output.result_folder import SolvedJob

LOCK_TIMEOUT_S = 30.0     # how long a reader or writer waits for another process's lock on the history
ADVISORY_LOCK = 0x7062636C    # PostgreSQL advisory lock key of the reservations ("pbcl")
_ACTIVE: set[tuple[str, int]] = set()     # (database, run id) reserved by this process and not yet completed or discarded


def default_database() -> str:
    for var in ("PBCAL_HISTORY_URL", "PBCAL_HISTORY"):
        if os.environ.get(var):
            return os.environ[var]
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return os.path.join(base, "pbcal", "history.sqlite")


def database_name(locator: str) -> str:
    """How a history locator (a path or a URL) is named in messages and files: a URL with its
    password masked."""
    return masked(locator) if is_url(locator) else locator


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


@functools.cache
def _sqlite_engine(path: str, readonly: bool) -> Engine:
    """The engine of an SQLite history: each connection new (no pool: the file's locks are the
    processes'), read-only unless a hot journal (a transaction of a killed process) must be
    rolled back first, which SQLite does on the first read; a writer's connection is in
    autocommit mode, its transactions explicit (History._begin: BEGIN IMMEDIATE)."""
    def connect() -> sqlite3.Connection:
        if readonly and not os.path.exists(path + "-journal"):
            return sqlite3.connect(pathlib.Path(path).as_uri() + "?mode=ro", uri=True, timeout=LOCK_TIMEOUT_S)
        return sqlite3.connect(path, isolation_level=None, timeout=LOCK_TIMEOUT_S)
    return sa.create_engine("sqlite://", creator=connect, poolclass=NullPool)


@functools.cache
def _server_engine(url: str) -> Engine:
    """The engine of a PostgreSQL history (psycopg 3); no pool, so that forked processes share
    no connection."""
    return sa.create_engine(url, poolclass=NullPool, connect_args={"connect_timeout": 10})


class History:
    """The history database at `path` (default_database() when None): an SQLite file, or a
    PostgreSQL URL."""

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        locator = os.fspath(path or default_database())
        self.url = engine_url(locator) if is_url(locator) else None      # a server history
        self.path = self.url or os.path.abspath(os.path.expanduser(locator))   # the locator (URL with its password)
        self.name = database_name(self.path)     # how messages and results.json name it
        self.notes: list[str] = []          # messages about pending rows cleaned up by the last reservation

    # ------------------------------------------------------------------ opening and checking

    def _fail(self, exc: BaseException) -> HistoryError:
        if locked(exc):
            return HistoryError(f"history {self.path} is locked by another process{self._holders()}; waited "
                                f"{LOCK_TIMEOUT_S:g} s for it: try again when it has finished")
        return HistoryError(f"history {self.name}: {' '.join(str(dbapi_error(exc)).split())}")

    def _holders(self) -> str:
        """Who holds the SQLite database, as far as its pending rows tell (pid, host of the pbcal
        runs in progress: schema version 2 on); "" when they cannot be read (held exclusively)."""
        try:
            con = sqlite3.connect(pathlib.Path(self.path).as_uri() + "?mode=ro", uri=True, timeout=0)
            try:
                rows = con.execute("SELECT id, utc, pid, host FROM runs WHERE status = ? ORDER BY id",
                                   (PENDING,)).fetchall()
            finally:
                con.close()
        except sqlite3.Error:
            return " (it holds the database exclusively: who it is cannot be read)"
        host = socket.gethostname()
        running = [f"run {rid} (pid {pid} on {rhost}, since {utc})" for rid, utc, pid, rhost in rows
                   if rhost != host or (pid is not None and pid != os.getpid() and _alive(pid))]
        return (f" (pbcal runs in progress in it: {', '.join(running)})" if running
                else " (no pbcal run is in progress in it: another program holds it)")

    def check(self, write: bool = False) -> int:
        """Open and check the database without changing it: HistoryError if it is a folder,
        damaged, foreign, of a newer schema, unreachable, or (write) cannot be created or
        written. Returns its schema version (0: empty or not yet created; a server database
        without the history's tables is, for reading, no history)."""
        if self.url is None:
            if os.path.isdir(self.path):
                raise HistoryError(f"history {self.path} is a folder, not a history database file")
            if not os.path.exists(self.path):
                if not write:
                    raise HistoryError(f"no calibration history at {self.path}")
                check_creatable(self.path)
                return 0
            if not os.path.isfile(self.path):
                raise HistoryError(f"history {self.path} is not a regular file")
            if write and not (os.access(self.path, os.R_OK | os.W_OK)
                              and os.access(os.path.dirname(self.path), os.W_OK | os.X_OK)):
                raise HistoryError(f"history {self.path} is not writable (it and its folder must be)")
        con = self._open(readonly=True)
        try:
            version = layout(con, self.name)
        except sa.exc.DBAPIError as exc:          # locked by another process, or the server's error (schema.layout)
            raise self._fail(exc) from None
        finally:
            con.close()
        if self.url is not None and version == 0 and not write:
            raise HistoryError(f"no calibration history at {self.name} (the database has no pbcal tables)")
        return version

    def exists(self) -> bool:
        """Whether the history holds a database: its file exists, or the server database has its tables."""
        if self.url is None:
            return os.path.lexists(self.path)
        return self.check(write=True) > 0

    def _open(self, readonly: bool) -> Connection:
        """A connection (SQLite: read-only when `readonly`, see _sqlite_engine); HistoryError when
        it cannot be opened (an unreachable server, a wrong password: one line, the URL masked)."""
        try:
            engine = _server_engine(self.url) if self.url else _sqlite_engine(self.path, readonly)
        except (sa.exc.ArgumentError, ValueError) as exc:           # create_engine's parse of the URL
            raise HistoryError(f"history {self.name}: not a valid database URL ({exc})") from None
        try:
            return engine.connect()
        except sa.exc.DBAPIError as exc:
            raise self._fail(exc) from None

    @staticmethod
    def _begin(con: Connection, exclusive: bool = False) -> None:
        """Open a write transaction: SQLite's BEGIN IMMEDIATE (one writer at a time); on
        PostgreSQL the driver's own transaction, with `exclusive` also the advisory lock of
        the reservations (module docstring)."""
        if con.dialect.name == "sqlite":
            con.exec_driver_sql("BEGIN IMMEDIATE")
        elif exclusive:
            con.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), dict(key=ADVISORY_LOCK))

    def _connect(self, create: bool = False) -> tuple[Connection, int]:
        """An open, checked connection and the schema version found; with `create` the
        database is created or migrated to SCHEMA_VERSION first (one transaction)."""
        version = self.check(write=create)
        if not create:
            return self._open(readonly=True), version
        if self.url is None:
            os.makedirs(os.path.dirname(self.path), exist_ok=True)
        con = self._open(readonly=False)
        try:
            self._begin(con, exclusive=True)
            version = migrate(con, self.name)
            con.commit()
        except HistoryError:
            con.close()
            raise
        except sa.exc.DBAPIError as exc:
            con.close()
            raise self._fail(exc) from None
        return con, version

    # ------------------------------------------------------------------ writing

    @contextlib.contextmanager
    def _transaction(self, exclusive: bool = False) -> Iterator[Connection]:
        """A write transaction on the created / migrated database: committed when the block
        ends, left uncommitted (rolled back as the connection closes) when it raises; a
        database error is a HistoryError."""
        con, _ = self._connect(create=True)
        try:
            self._begin(con, exclusive)
            yield con
            con.commit()
        except sa.exc.DBAPIError as exc:
            raise self._fail(exc) from None
        finally:
            con.close()

    def reserve(self, sensor: str, job_name: str | None = None, job_hash: str | None = None,
                result_dir: str | None = None) -> int:
        """A pending row for a run about to write its result folder (one transaction);
        returns its run id. Pending rows of killed runs are settled first (self.notes)."""
        with self._transaction(exclusive=True) as con:
            self.notes = self._settle(con)
            rid = int(con.execute(sa.text(
                "INSERT INTO runs (sensor, utc, job_name, job_hash, result_dir, parameters, covariance, fixed, "
                "status, pid, host) VALUES (:sensor, :utc, :job_name, :job_hash, :result_dir, '[]', '[]', '{}', "
                ":status, :pid, :host) RETURNING id"),
                dict(sensor=sensor, utc=_utc_now(), job_name=job_name, job_hash=job_hash, result_dir=result_dir,
                     status=PENDING, pid=os.getpid(), host=socket.gethostname())).scalar_one())
        _ACTIVE.add((self.path, rid))
        return rid

    def complete(self, run_id: int, doc: Mapping[str, Any]) -> None:
        """Store the calibration run of a results document (results.results_document) in the
        pending row `run_id` (one transaction: all or nothing)."""
        with self._transaction() as con:
            self._complete(con, run_id, doc)
        _ACTIVE.discard((self.path, run_id))

    def _complete(self, con: Connection, rid: int, doc: Mapping[str, Any]) -> None:
        est = {k: e for k, e in doc["estimates"].items() if e["kind"] in CAMERA_KINDS}
        names = [n for n in doc["parameters"] if n in est]
        idx = [doc["parameters"].index(n) for n in names]
        full = np.asarray(doc["covariance_unscaled"], dtype=float).reshape(len(doc["parameters"]), -1)
        cov = full[np.ix_(idx, idx)] if idx else np.zeros((0, 0))
        fixed = {k: e["value"] for k, e in est.items() if e["mode"] == "fixed"}
        run, st = doc["run"], doc["statistics"]
        cur = con.execute(sa.text(
            "UPDATE runs SET sensor = :sensor, utc = :utc, job_name = :job_name, job_hash = :job_hash, "
            "sigma0_sq = :sigma0_sq, n_obs = :n_obs, redundancy = :redundancy, parameters = :parameters, "
            "covariance = :covariance, fixed = :fixed, status = :complete WHERE id = :rid AND status = :pending"),
            dict(sensor=run["sensor"], utc=run["utc"], job_name=run["job_name"], job_hash=run["job_hash_sha256"],
                 sigma0_sq=st["sigma0_sq"], n_obs=st["n_obs"], redundancy=st["redundancy"],
                 parameters=json.dumps(names), covariance=json.dumps(cov.tolist()), fixed=json.dumps(fixed),
                 complete=COMPLETE, rid=rid, pending=PENDING))
        if cur.rowcount != 1:
            raise HistoryError(f"history {self.name}: run {rid} is no longer pending (removed by another process?)")
        rows = [dict(zip(ESTIMATE_COLUMNS, (rid, k, e["mode"], e["value"], e["sigma"],
                                            *(e[c] for c in IDENTITY_COLUMNS)))) for k, e in est.items()]
        if rows:
            con.execute(sa.text(f"INSERT INTO estimates ({', '.join(ESTIMATE_COLUMNS)}) VALUES "
                                f"({', '.join(':' + c for c in ESTIMATE_COLUMNS)})"), rows)

    def discard(self, run_id: int) -> None:
        """Remove the pending row `run_id` (its run failed before completing)."""
        _ACTIVE.discard((self.path, run_id))
        con = self._open(readonly=False)
        try:
            self._begin(con)
            con.execute(sa.text("DELETE FROM estimates WHERE run_id = :rid AND run_id IN "
                                "(SELECT id FROM runs WHERE status = :pending)"), dict(rid=run_id, pending=PENDING))
            con.execute(sa.text("DELETE FROM runs WHERE id = :rid AND status = :pending"),
                        dict(rid=run_id, pending=PENDING))
            con.commit()
        finally:
            con.close()

    def record(self, doc: Mapping[str, Any], result_dir: str | None = None) -> int:
        """Store a complete calibration run of a results document; returns its run id."""
        rid = self.reserve(doc["run"]["sensor"], doc["run"]["job_name"], doc["run"]["job_hash_sha256"], result_dir)
        try:
            self.complete(rid, doc)
        except BaseException:
            self.discard(rid)
            raise
        return rid

    def _settle(self, con: Connection) -> list[str]:
        """Pending rows of runs that no longer run (dead process on this host, or older than a
        day from another host): completed from their result folder when it was written and
        names this row, else removed. Returns one message per row settled."""
        host, now = socket.gethostname(), datetime.datetime.now(datetime.timezone.utc)
        notes = []
        for rid, utc, rdir, pid, rhost in con.execute(sa.text(
                "SELECT id, utc, result_dir, pid, host FROM runs WHERE status = :pending ORDER BY id"),
                dict(pending=PENDING)).fetchall():
            if rhost == host:
                if pid == os.getpid() and (self.path, rid) in _ACTIVE:
                    continue
                if pid != os.getpid() and pid is not None and _alive(pid):
                    continue
            else:
                try:
                    age = now - datetime.datetime.fromisoformat(utc)
                except (TypeError, ValueError):
                    age = datetime.timedelta(days=2)
                if age < datetime.timedelta(days=1):
                    continue
            doc = _result_doc(rdir, self.name, rid)
            if doc is not None:
                con.exec_driver_sql("SAVEPOINT settle")
                try:
                    self._complete(con, rid, doc)
                    con.exec_driver_sql("RELEASE SAVEPOINT settle")
                    notes.append(f"run {rid} had been interrupted after writing {rdir}; recorded it from that "
                                 f"folder's results.json")
                    continue
                except (sa.exc.DBAPIError, HistoryError, KeyError, TypeError, ValueError, IndexError):
                    con.exec_driver_sql("ROLLBACK TO SAVEPOINT settle")
                    con.exec_driver_sql("RELEASE SAVEPOINT settle")
            con.execute(sa.text("DELETE FROM estimates WHERE run_id = :rid"), dict(rid=rid))
            con.execute(sa.text("DELETE FROM runs WHERE id = :rid"), dict(rid=rid))
            state = "exists but does not name it" if rdir and os.path.exists(rdir) else "not written"
            notes.append(f"removed the pending record {rid} of an interrupted run ({utc}, result folder "
                         f"{rdir or '?'} {state})")
        return notes

    # ------------------------------------------------------------------ reading

    def _query(self, sql: str, args: Mapping[str, object] | None = None) -> tuple[list[Any], Connection, int]:
        """The rows of `sql` (its {complete}: the condition of complete runs), the open
        connection and the schema version."""
        con, version = self._connect()
        if version == 0:                    # an empty database: no tables yet
            return [], con, version
        try:
            cond = "status = 'complete'" if version >= 2 else "1 = 1"
            return list(con.execute(sa.text(sql.replace("{complete}", cond)), args or {}).fetchall()), con, version
        except sa.exc.DBAPIError as exc:
            con.close()
            raise self._fail(exc) from None

    def runs(self, sensor: str) -> list[dict[str, Any]]:
        """Every complete run of `sensor`, oldest first, as dicts (see get_run)."""
        rows, con, version = self._query("SELECT id, utc, job_name, job_hash, result_dir, sigma0_sq, n_obs, "
                                         "redundancy, parameters, covariance, fixed FROM runs WHERE sensor = :sensor "
                                         "AND {complete} ORDER BY id", dict(sensor=sensor))
        try:
            out = []
            identity = ", ".join(IDENTITY_COLUMNS) if version >= 3 else None
            for r in rows:
                est = con.execute(sa.text(f"SELECT name, mode, value, sigma{', ' + identity if identity else ''} "
                                          f"FROM estimates WHERE run_id = :rid"), dict(rid=r[0])).fetchall()
                out.append(_run(sensor, r, est))
        except sa.exc.DBAPIError as exc:
            raise self._fail(exc) from None
        except (ValueError, TypeError, KeyError) as exc:
            raise HistoryError(f"history {self.name}: damaged run record ({exc})") from None
        finally:
            con.close()
        return out

    def runs_in(self, result_dir: str) -> list[int]:
        """The ids of the complete runs (of any sensor) whose result folder is `result_dir`:
        the runs a new run writing there (run --force) supersedes, their record then naming a
        folder that holds the new run's files."""
        if not self.exists():
            return []
        rows, con, _ = self._query("SELECT id FROM runs WHERE result_dir = :rdir AND {complete} ORDER BY id",
                                   dict(rdir=os.path.abspath(result_dir)))
        con.close()
        return [int(r[0]) for r in rows]

    def sensors(self) -> dict[str, int]:
        """{sensor: number of complete runs}, by name."""
        rows, con, _ = self._query("SELECT sensor, COUNT(*) FROM runs WHERE {complete} GROUP BY sensor "
                                   "ORDER BY sensor")
        con.close()
        return {r[0]: int(r[1]) for r in rows}

    def pending(self) -> list[tuple[int, str, str | None]]:
        """(id, utc, result folder) of the pending rows (runs in progress or interrupted)."""
        con, version = self._connect()
        try:
            if version < 2:
                return []
            return [(int(r[0]), r[1], r[2]) for r in con.execute(sa.text(
                "SELECT id, utc, result_dir FROM runs WHERE status = :pending ORDER BY id"), dict(pending=PENDING))]
        except sa.exc.DBAPIError as exc:
            raise self._fail(exc) from None
        finally:
            con.close()

    def get_run(self, sensor: str, run_id: int | None = None) -> dict[str, Any]:
        """One run of `sensor` (the latest when run_id is None)."""
        runs = self.runs(sensor)
        if not runs:
            known = self.sensors()
            raise HistoryError(f"no calibration run of sensor {sensor!r} in {self.name}"
                               + (f" (sensors there: {', '.join(known)})" if known else ""))
        if run_id is None:
            return runs[-1]
        for r in runs:
            if r["id"] == run_id:
                return r
        raise HistoryError(f"sensor {sensor!r} has no run {run_id} in {self.name} (runs: "
                           f"{', '.join(str(r['id']) for r in runs)})")


def _result_doc(result_dir: str | None, database: str, run_id: int) -> dict[str, Any] | None:
    """The results document of a result folder when it names (database, run_id), else None
    (`database`: History.name, as results.json names it)."""
    try:
        path = os.path.join(result_dir, "results.json")   # type: ignore[arg-type]  # None: the TypeError below
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
        h = doc["run"]["history"]
        if h["run_id"] == run_id and (h["database"] if is_url(database) else os.path.abspath(h["database"])) == database:
            return doc
    except (OSError, TypeError, ValueError, KeyError, RecursionError):
        pass
    return None


def run_history(loaded: SolvedJob, no_history: bool = False) -> History | None:
    """The History a run of `loaded` (graphs.jobs.LoadedJob, read as output.result_folder.SolvedJob)
    records in, checked for writing before the solve (HistoryError), or None when the run is not recorded."""
    if loaded.kind != "calibration" or not loaded.history.get("record") or no_history:
        loaded.history["record"] = False
        return None
    db = History(loaded.history["database"])
    db.check(write=True)
    return db


def priors_note(priors: Mapping[str, Any]) -> str:
    """One line naming the history run the priors came from."""
    return (f"priors from history run {priors['run']} ({priors['utc']}) in {database_name(priors['database'])}: "
            f"{len(priors.get('used') or [])} parameter(s) with their full covariance (one joint prior)")


def write_and_record(history: History | None, sensor: str, write: Callable[[], dict[str, Any]], result_dir: str,
                     on_reserved: Callable[[int], object] | None = None) -> tuple[dict[str, Any], int | None]:
    """Write a run's result folder and record it in `history` so that they cannot disagree
    (module docstring). `write()` writes the folder `result_dir` and returns its results
    document; `on_reserved(run_id)` is called before it (so that results.json can name the
    run). history None: only write(). Returns (document, run id or None). A failure says
    which step failed (HistoryError) and leaves neither a pending row nor, when the record
    failed, the folder just written."""
    if history is None:
        return write(), None
    result_dir = os.path.abspath(result_dir)
    try:
        rid = history.reserve(sensor, result_dir=result_dir)
    except HistoryError as exc:
        raise HistoryError(f"the history record failed before the result folder was written ({exc}); "
                           f"nothing was written") from None
    try:
        if on_reserved is not None:
            on_reserved(rid)
        doc = write()
    except BaseException:
        try:
            history.discard(rid)
        except (sa.exc.DBAPIError, OSError):
            pass                              # left pending: the next run settles it
        raise
    try:
        history.complete(rid, doc)
    except BaseException as exc:              # also Ctrl-C or SIGTERM (cli.Terminated): folder and record agree
        removed = _result_doc(result_dir, history.name, rid) is not None
        if removed:
            shutil.rmtree(result_dir, ignore_errors=True)
        try:
            history.discard(rid)
        except (sa.exc.DBAPIError, OSError):
            pass
        if not isinstance(exc, (HistoryError, sa.exc.DBAPIError, OSError)):
            raise
        raise HistoryError(f"the result folder {result_dir} was written but recording it in the history failed "
                           f"({dbapi_error(exc)}); " + ("the result folder was removed" if removed else "")) from None
    return doc, rid


def _identity(row: Sequence[Any]) -> dict[str, Any]:
    """{kind, owner, ccd, band} of an estimate row; a row of a database before schema 3 (read
    without migrating it) has only its label, taken apart by keys.parse_label."""
    if len(row) > 4:
        return dict(zip(IDENTITY_COLUMNS, row[4:]))
    p = parse_label(row[0])
    return {"kind": p.kind, "owner": p.owner, "ccd": p.ccd, "band": p.band}


def _run(sensor: str, r: Sequence[Any], est: Sequence[Sequence[Any]]) -> dict[str, Any]:
    names = json.loads(r[8])
    cov = np.array(json.loads(r[9]), dtype=float).reshape(len(names), len(names))
    values = {e[0]: e[2] for e in est}
    var = np.diag(cov)
    sig = dict(zip(names, np.sqrt(np.where(var >= 0, var, np.nan))))     # NaN: a damaged variance, no warning

    def estimate(name: str) -> tuple[float, float] | None:
        return (values[name], float(sig[name])) if name in sig else None
    return {"id": r[0], "sensor": sensor, "utc": r[1], "job_name": r[2], "job_hash": r[3], "result_dir": r[4],
            "sigma0_sq": r[5], "n_obs": r[6], "redundancy": r[7], "parameters": names,
            "values": [values[n] for n in names], "covariance": cov, "fixed": json.loads(r[10]),
            "modes": {e[0]: e[1] for e in est}, "identity": {e[0]: _identity(e) for e in est},
            "estimate": estimate}


def compare(old: Mapping[str, Any], new: Mapping[str, Any], alpha: float = 0.05) -> list[dict[str, Any]]:
    """Parameter-by-parameter comparison of two runs (see module docstring): rows of dicts
    name, old, new, difference, sigma, z, p, significant."""
    names = [n for n in new["parameters"] if n in set(old["parameters"])]
    if not names:
        raise HistoryError(f"runs {old['id']} and {new['id']} have no estimated parameter in common")
    limit = alpha / len(names)
    out = []
    for n in names:
        (x0, s0), (x1, s1) = old["estimate"](n), new["estimate"](n)
        s = float(np.hypot(s0, s1))
        z = (x1 - x0) / s
        p = float(2 * stats.norm.sf(abs(z)))
        out.append(dict(name=n, old=x0, new=x1, difference=x1 - x0, sigma=s, z=float(z), p=p,
                        significant=bool(p < limit)))
    return out


def sensor_history(db: History, sensor: str, against: int | None = None, alpha: float = 0.05) -> dict[str, Any]:
    """The runs of `sensor` in `db` and the comparison of its latest run with run `against`
    (default: the run before it; none when the sensor has one run): {sensor, database, pending,
    runs, latest_run, against_run, alpha, comparison} (`compare`'s rows or None). HistoryError
    naming the sensors, or the runs, that exist when `sensor` or `against` is not among them,
    and when `against` is the latest run itself. What ``pbcal history SENSOR`` prints and
    ``pbcal serve`` answers (history_json)."""
    runs = db.runs(sensor)
    if not runs:
        db.get_run(sensor)                          # raises with the sensors that exist
    new = runs[-1]
    old = None
    if against is not None:
        old = db.get_run(sensor, against)           # raises with the runs that exist
        if old["id"] == new["id"]:
            raise HistoryError(f"--against {against} is the latest run of {sensor} itself"
                               + ("" if len(runs) > 1 else " (its only run): there is nothing to compare it with"))
    elif len(runs) > 1:
        old = runs[-2]
    return {"sensor": sensor, "database": db.name, "pending": db.pending(), "runs": runs, "latest_run": new,
            "against_run": old, "alpha": alpha, "comparison": compare(old, new, alpha) if old is not None else None}


HISTORY_RUN_FIELDS = ("id", "utc", "job_name", "job_hash", "result_dir", "sigma0_sq", "n_obs", "redundancy",
                      "parameters", "values")


def history_json(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON form of a `sensor_history` document (``pbcal history --json``, the service's
    /api/sensors/SENSOR/runs): the runs' fields HISTORY_RUN_FIELDS, the ids of the two runs
    compared, SI values."""
    return {"sensor": doc["sensor"], "database": doc["database"], "pending": len(doc["pending"]),
            "runs": [{k: r[k] for k in HISTORY_RUN_FIELDS} for r in doc["runs"]], "latest": doc["latest_run"]["id"],
            "against": doc["against_run"]["id"] if doc["against_run"] else None, "alpha": doc["alpha"],
            "comparison": doc["comparison"]}


def history_displays(runs: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """{name: display unit} of the camera parameters: those of the latest run's results.json
    (its camera's pixel size gives py in ppm) while its folder is readable, else by the kind the
    history keeps (graphs.adjustment.units.camera_parameter_display)."""
    try:
        est = read_results(runs[-1]["result_dir"])["estimates"] if runs and runs[-1]["result_dir"] else {}
    except ValueError:
        est = {}
    kinds = runs[-1]["identity"] if runs else {}
    return {n: est[n]["display"] if n in est else camera_parameter_display(kinds[n]["kind"], parse_label(n).name)
            for n in names}


def comparison_shown(rows: Sequence[Mapping[str, Any]], new: Mapping[str, Any]) -> list[tuple[str, ...]]:
    """(name, unit, old, new, difference, sigma) of each `compare` row as text in the display
    units of run `new`'s report (history_displays): how ``pbcal history`` and the service's
    dashboard show the comparison."""
    shown = history_displays([new], [r["name"] for r in rows])
    out: list[tuple[str, ...]] = []
    for r in rows:
        d = shown[r["name"]]
        f, sf = d["factor"], d["sigma_factor"]
        out.append((str(r["name"]), str(d["unit"]), value_text(r["old"] * f, r["sigma"] * f), value_text(r["new"] * f, r["sigma"] * f),
                    sigma_text(r["difference"] * sf), sigma_text(r["sigma"] * sf)))
    return out


def history_text(sensor: str, runs: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]] | None,
                 old: Mapping[str, Any] | None, new: Mapping[str, Any], alpha: float, database: str | None = None,
                 pending: Sequence[Sequence[Any]] = ()) -> str:
    """Terminal listing of the runs and the comparison (`database`: where they were read)."""
    lines = ([f"History database: {database}"] if database else []) + [
             f"Calibration history of {sensor}: {len(runs)} run(s)"]
    if pending:
        lines.append(f"({len(pending)} pending record(s) of runs in progress or interrupted not listed: ids "
                     f"{', '.join(str(p[0]) for p in pending)})")
    lines += ["",
             f"{'run':>4}  {'utc':25s}  {'job':24s}  {'sigma0^2':>8}  {'obs':>6}  parameters"]
    for r in runs:
        lines.append(f"{r['id']:>4}  {r['utc']:25s}  {str(r['job_name'])[:24]:24s}  {r['sigma0_sq']:8.4f}  "
                     f"{r['n_obs']:>6}  {len(r['parameters'])}")
    if rows is not None:
        lim = stats.norm.isf(alpha / len(rows) / 2)
        lines += ["", f"Run {new['id']} against run {cast(Mapping[str, Any], old)['id']}: z = difference / sqrt(sigma_old^2 + sigma_new^2); "
                  f"significant: p < {alpha:g}/{len(rows)} (|z| > {lim:.2f}); in the units of the run's report "
                  "(--json: SI)", "",
                  f"{'parameter':16s}  {'unit':>7}  {'old':>13}  {'new':>13}  {'difference':>11}  {'sigma':>10}  "
                  f"{'z':>7}  {'p':>9}  significant"]
        for r, (name, unit, x0, x1, diff, sigma) in zip(rows, comparison_shown(rows, new)):
            lines.append(f"{name:16s}  {unit:>7}  {x0:>13}  {x1:>13}  {diff:>11}  {sigma:>10}  {r['z']:7.2f}  "
                         f"{r['p']:9.2e}  {'YES' if r['significant'] else 'no'}")
        sig = [r["name"] for r in rows if r["significant"]]
        lines += ["", f"Significant changes: {', '.join(sig) if sig else 'none'}"]
    return "\n".join(lines) + "\n"
