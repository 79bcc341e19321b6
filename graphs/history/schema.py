"""The schema of the calibration history (graphs.history.store): its versions, the migrations
between them, and the check that a database is a pbcal history.

Schema versions (table pbcal_meta, key schema_version): 1 is the layout before versioning
(tables runs and estimates, no pbcal_meta), 2 adds the run's status (pending | complete) and
the pid and host of the process that reserved it, 3 keeps each estimate's identity beside its
label (kind, owner, ccd, band: graphs.adjustment.keys.BlockId; the estimates of older runs get
theirs from their label, keys.parse_label, with owner NULL where the label shows none). A
database is created at version 1 and migrated step by step (MIGRATIONS) inside the caller's
transaction; a newer version, a
damaged file, or an SQLite database with other tables (a foreign `runs` table, or one without its
primary key) is refused by
name (HistoryError).
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Callable

from ..adjustment.keys import parse_label

SCHEMA_VERSION = 3
PENDING, COMPLETE = "pending", "complete"
RUN_COLUMNS_V1 = ("id", "sensor", "utc", "job_name", "job_hash", "result_dir", "sigma0_sq", "n_obs", "redundancy",
                  "parameters", "covariance", "fixed")
RUN_COLUMNS = RUN_COLUMNS_V1 + ("status", "pid", "host")
ESTIMATE_COLUMNS_V1 = ("run_id", "name", "mode", "value", "sigma")
IDENTITY_COLUMNS = ("kind", "owner", "ccd", "band")             # keys.BlockId.identity
ESTIMATE_COLUMNS = ESTIMATE_COLUMNS_V1 + IDENTITY_COLUMNS
PRIMARY_KEYS = {"runs": ("id",), "estimates": ("run_id", "name")}      # of every version
SCHEMA_V1 = """
CREATE TABLE runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    sensor TEXT NOT NULL,
    utc TEXT NOT NULL,
    job_name TEXT, job_hash TEXT, result_dir TEXT,
    sigma0_sq REAL, n_obs INTEGER, redundancy INTEGER,
    parameters TEXT NOT NULL,      -- JSON list of the estimated camera parameters
    covariance TEXT NOT NULL,      -- JSON matrix (unscaled), order of parameters
    fixed TEXT NOT NULL            -- JSON {name: value} of the camera parameters held fixed
);
CREATE TABLE estimates (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    name TEXT NOT NULL, mode TEXT NOT NULL, value REAL NOT NULL, sigma REAL,
    PRIMARY KEY (run_id, name)
);
"""


class HistoryError(ValueError):
    pass


def _add_status(con: sqlite3.Connection) -> None:
    script(con, """
CREATE TABLE pbcal_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
ALTER TABLE runs ADD COLUMN status TEXT NOT NULL DEFAULT 'complete';   -- pending | complete
ALTER TABLE runs ADD COLUMN pid INTEGER;                               -- process that reserved the row
ALTER TABLE runs ADD COLUMN host TEXT;
""")


def _add_identity(con: sqlite3.Connection) -> None:
    """The identity columns of the estimates, filled from the labels of the runs before them."""
    script(con, """
ALTER TABLE estimates ADD COLUMN kind TEXT;       -- keys.BlockId.kind: interior, ccd, mounting
ALTER TABLE estimates ADD COLUMN owner TEXT;      -- camera name (NULL: not known from an older label)
ALTER TABLE estimates ADD COLUMN ccd INTEGER;     -- CCD index of a per-CCD block
ALTER TABLE estimates ADD COLUMN band TEXT;       -- band name of a band-alignment block
""")
    for rid, name in con.execute("SELECT run_id, name FROM estimates").fetchall():
        try:
            p = parse_label(name)
        except ValueError as exc:
            raise HistoryError(f"run {rid}: {exc}") from None
        con.execute("UPDATE estimates SET kind = ?, owner = ?, ccd = ?, band = ? WHERE run_id = ? AND name = ?",
                    (p.kind, p.owner, p.ccd, p.band, rid, name))


MIGRATIONS: dict[int, Callable[[sqlite3.Connection], None]] = {1: _add_status, 2: _add_identity}      # version -> what turns it into version + 1


def _columns(con: sqlite3.Connection, table: str) -> tuple[str, ...]:
    return tuple(r[1] for r in con.execute(f"PRAGMA table_info({table})"))


def locked(exc: BaseException) -> bool:
    """Whether an SQLite error says that another connection holds the database (SQLITE_BUSY,
    SQLITE_LOCKED), as opposed to a damaged or foreign file."""
    code = getattr(exc, "sqlite_errorcode", None)
    return (isinstance(exc, sqlite3.OperationalError) and code is not None
            and code & 0xFF in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED))


def _primary_key(con: sqlite3.Connection, table: str) -> tuple[str, ...]:
    """The columns of the primary key of `table`, in key order."""
    return tuple(r[1] for r in sorted((r for r in con.execute(f"PRAGMA table_info({table})") if r[5]),
                                      key=lambda r: r[5]))


def script(con: sqlite3.Connection, sql: str) -> None:
    """Run the statements of `sql` inside the open transaction (executescript would commit it)."""
    for statement in sql.split(";"):
        if statement.strip():
            con.execute(statement)


def layout(con: sqlite3.Connection, path: str) -> int:
    """The schema version of an open database: 0 for an empty one; HistoryError for a
    damaged file or a database that is not a pbcal history."""
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        check = con.execute("PRAGMA quick_check").fetchall()
    except sqlite3.DatabaseError as exc:
        if locked(exc):
            raise                              # held by another process: the caller says so (History._fail)
        raise HistoryError(f"{path} is not a pbcal history: not a readable SQLite database "
                           f"(damaged, or another kind of file: {exc})") from None
    if check != [("ok",)]:
        raise HistoryError(f"{path} is damaged (SQLite integrity check: "
                           f"{'; '.join(str(r[0]) for r in check[:3])})")
    tables.discard("sqlite_sequence")
    if not tables:
        return 0
    if "pbcal_meta" in tables:
        row = con.execute("SELECT value FROM pbcal_meta WHERE key = 'schema_version'").fetchone()
        try:
            version = int(row[0])
        except (TypeError, ValueError):
            raise HistoryError(f"{path} is not a pbcal history (table pbcal_meta has no valid "
                               f"schema_version)") from None
        if version > SCHEMA_VERSION:
            raise HistoryError(f"{path} has history schema version {version}, written by a newer pbcal "
                               f"(this one reads versions up to {SCHEMA_VERSION})")
    else:
        version = 1
    if "runs" not in tables:
        raise HistoryError(f"{path} is not a pbcal history (it has no runs table; tables: "
                           f"{', '.join(sorted(tables))})")
    runs = RUN_COLUMNS if version >= 2 else RUN_COLUMNS_V1
    estimates = ESTIMATE_COLUMNS if version >= 3 else ESTIMATE_COLUMNS_V1
    for table, cols in (("runs", runs), ("estimates", estimates)):
        have = _columns(con, table)
        if set(have) != set(cols):
            raise HistoryError(f"{path} is not a pbcal history (table {table} has columns "
                               f"{', '.join(have) if have else 'none: it is missing'}; a pbcal history "
                               f"version {version} has {', '.join(cols)})")
        key = _primary_key(con, table)
        if key != PRIMARY_KEYS[table]:           # runs without it: reserve() gets no run id, after the solve
            raise HistoryError(f"{path} is not a pbcal history (table {table} has no primary key "
                               f"{', '.join(PRIMARY_KEYS[table])}; its primary key: {', '.join(key) or 'none'})")
    extra = tables - {"runs", "estimates", "pbcal_meta"}
    if extra:
        raise HistoryError(f"{path} is not a pbcal history (foreign tables: {', '.join(sorted(extra))})")
    return version


def check_creatable(path: str) -> None:
    """A missing database file can be created: its nearest existing ancestor is a
    writable folder."""
    parent = os.path.dirname(path)
    while not os.path.exists(parent):
        up = os.path.dirname(parent)
        if up == parent:
            break
        parent = up
    if not os.path.isdir(parent):
        raise HistoryError(f"cannot create the history {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise HistoryError(f"cannot create the history {path}: folder {parent} is not writable")


def migrate(con: sqlite3.Connection, path: str) -> int:
    """Create (empty database) or migrate the open database to SCHEMA_VERSION inside the
    open transaction of `con`."""
    version = layout(con, path)
    if version == 0:
        script(con, SCHEMA_V1)
        version = 1
    while version < SCHEMA_VERSION:
        MIGRATIONS[version](con)
        version += 1
        con.execute("INSERT OR REPLACE INTO pbcal_meta (key, value) VALUES ('schema_version', ?)", (str(version),))
    return version
