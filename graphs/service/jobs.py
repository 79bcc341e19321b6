"""The jobs of the calibration service (issue 26): one row per submitted job in the service's
own database, ``jobs.sqlite`` in its data folder (SQLAlchemy 2 Core on SQLite in WAL mode,
like the embedded history), so that a restarted server finds every job where it was.

States: ``queued`` (validated, handed to the Dask scheduler, not yet started by a worker),
``running`` (a worker started ``pbcal run``), ``done`` (the run finished; its result folder is
complete and, for a calibration, its history record too) and ``failed`` (the run refused the
job, its solve failed, or its worker died twice: `message` says which, in ``pbcal run``'s
words). ``done`` and ``failed`` are final.

An *attempt* is one start of ``pbcal run`` for the job, in the folder ``attempt-N`` of the
job (graphs.service.runner). `attempt` is the number of the latest; `worker_failures` counts
the attempts whose Dask worker died under them (a job is retried once after one, and failed
after two); an attempt that a server restart took away does not count.

Only the server process writes this database (the workers report through their attempt
folders), one statement at a time in its own transaction; it is not the history, and it holds
no estimate: the history database (SQLite or PostgreSQL) stays what ``pbcal history`` reads.
"""

from __future__ import annotations

import datetime
import os
import sqlite3
from collections.abc import Mapping
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.pool import NullPool

JOBS_FILE = "jobs.sqlite"
STATES = ("queued", "running", "done", "failed")
FINAL = ("done", "failed")
VERSION = 1

_meta = sa.MetaData()
JOBS = sa.Table(
    "jobs", _meta,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("owner", sa.Text, nullable=False),          # the token's user who submitted it
    sa.Column("job_file", sa.Text, nullable=False),       # its name inside the archive (job.toml)
    sa.Column("job_name", sa.Text), sa.Column("kind", sa.Text), sa.Column("sensor", sa.Text),
    sa.Column("state", sa.Text, nullable=False),
    sa.Column("submitted", sa.Text, nullable=False), sa.Column("started", sa.Text), sa.Column("finished", sa.Text),
    sa.Column("attempt", sa.Integer, nullable=False), sa.Column("worker_failures", sa.Integer, nullable=False),
    sa.Column("message", sa.Text),                        # why it failed, or a note on its attempts
    sa.Column("run_id", sa.Integer),                      # its history run (calibrations)
    sa.Column("archive_sha256", sa.Text, nullable=False), sa.Column("archive_bytes", sa.Integer, nullable=False),
    sqlite_autoincrement=True)                            # an id is never given twice, even after a delete
META = sa.Table("pbcal_service", _meta, sa.Column("key", sa.Text, primary_key=True), sa.Column("value", sa.Text))


class JobStoreError(ValueError):
    """The jobs database cannot be used (damaged, foreign, of another version): its path and why."""


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


class JobStore:
    """The jobs database of the data folder `data_dir` (module docstring), created when missing."""

    def __init__(self, data_dir: str | os.PathLike[str]) -> None:
        self.path = os.path.join(os.path.abspath(data_dir), JOBS_FILE)

        def connect() -> sqlite3.Connection:
            con = sqlite3.connect(self.path, timeout=30, isolation_level=None, check_same_thread=False)
            con.execute("PRAGMA journal_mode=WAL")
            return con
        self.engine: Engine = sa.create_engine("sqlite://", creator=connect, poolclass=NullPool)
        # the driver in autocommit (isolation_level None) and SQLAlchemy's begin() made a real
        # transaction, taking the write lock at once: a read-then-write is one step
        sa.event.listen(self.engine, "begin", lambda con: con.exec_driver_sql("BEGIN IMMEDIATE"))
        try:
            with self.engine.begin() as con:
                tables = set(sa.inspect(con).get_table_names())
                if not tables:
                    _meta.create_all(con)
                    con.execute(META.insert().values(key="version", value=str(VERSION)))
                elif tables != {"jobs", "pbcal_service"}:
                    raise JobStoreError(f"{self.path}: not a pbcal service jobs database (tables "
                                        f"{', '.join(sorted(tables))}); move it away or give another --data")
                else:
                    version = con.execute(sa.select(META.c.value).where(META.c.key == "version")).scalar()
                    if version != str(VERSION):
                        raise JobStoreError(f"{self.path}: jobs database version {version}, this pbcal reads "
                                            f"version {VERSION}")
        except sa.exc.DBAPIError as exc:
            raise JobStoreError(f"{self.path}: {' '.join(str(exc.orig).split())}") from None

    def add(self, owner: str, job_file: str, job_name: str, kind: str, sensor: str, archive_sha256: str,
            archive_bytes: int) -> int:
        """A new queued job (attempt 1) -> its id."""
        with self.engine.begin() as con:
            r = con.execute(JOBS.insert().values(
                owner=owner, job_file=job_file, job_name=job_name, kind=kind, sensor=sensor, state="queued",
                submitted=utc_now(), attempt=1, worker_failures=0, archive_sha256=archive_sha256,
                archive_bytes=archive_bytes))
            key = r.inserted_primary_key
            assert key is not None
            return int(key[0])

    def update(self, job_id: int, **values: Any) -> None:
        """Set columns of job `job_id`, which is not final (ValueError: a done or failed job is
        never changed)."""
        if "state" in values and values["state"] not in STATES:
            raise ValueError(f"unknown job state {values['state']!r}")
        with self.engine.begin() as con:
            state = con.execute(sa.select(JOBS.c.state).where(JOBS.c.id == job_id)).scalar()
            if state in FINAL:
                raise ValueError(f"job {job_id} is {state}: a final job is not changed")
            con.execute(JOBS.update().where(JOBS.c.id == job_id).values(**values))

    def get(self, job_id: int) -> dict[str, Any] | None:
        if not 0 < job_id < 2 ** 63:                    # no such id (SQLite's integers are 64-bit)
            return None
        with self.engine.connect() as con:
            row = con.execute(sa.select(JOBS).where(JOBS.c.id == job_id)).mappings().first()
        return dict(row) if row else None

    def list(self, states: tuple[str, ...] = STATES, limit: int | None = None) -> list[dict[str, Any]]:
        """The jobs in `states`, newest first (at most `limit`)."""
        q = sa.select(JOBS).where(JOBS.c.state.in_(states)).order_by(JOBS.c.id.desc())
        with self.engine.connect() as con:
            return [dict(r) for r in con.execute(q.limit(limit) if limit else q).mappings()]

    def owners_of_runs(self) -> Mapping[int, str]:
        """{history run id: the user who submitted it} of the service's done calibrations."""
        with self.engine.connect() as con:
            return {int(r.run_id): r.owner for r in con.execute(
                sa.select(JOBS.c.run_id, JOBS.c.owner).where(JOBS.c.run_id.is_not(None)))}

    def counts(self) -> dict[str, int]:
        with self.engine.connect() as con:
            got = dict(con.execute(sa.select(JOBS.c.state, sa.func.count()).group_by(JOBS.c.state)).all())
        return {s: int(got.get(s, 0)) for s in STATES}
