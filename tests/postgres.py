"""A temporary PostgreSQL server for the tests of the history on a server database.

`temporary_server()` runs initdb into a new folder under the system's temporary folder (not
pytest's tmp_path: its parents are private to the current user, and the server may run as
another), starts the server with pg_ctl on
127.0.0.1 and a free port (no Unix socket, no other address: nothing outside the machine can
reach it), creates a database and yields its URL `postgresql+psycopg://USER:PASSWORD@127.0.0.1:PORT/pbcal`;
the server is stopped (pg_ctl stop -m immediate) and its folder removed when the block ends.
The binaries are Debian's `postgresql` package (/usr/lib/postgresql/VERSION/bin, installed
by .ci/run). initdb refuses to run as root: as root the cluster belongs to the `postgres`
user (runuser), otherwise to the current user. The password is real (md5/scram over TCP), so
the wrong-password test meets a real authentication failure.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

USER, PASSWORD, DATABASE = "pbcal", "s3cret-pw", "pbcal"


def _bin(name: str) -> str:
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    if not found:
        raise RuntimeError(f"PostgreSQL's {name} is not installed (Debian package postgresql; .ci/run installs it)")
    return found[-1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _as_owner(cmd: list[str]) -> list[str]:
    return ["runuser", "-u", "postgres", "--", *cmd] if os.getuid() == 0 else cmd


@contextlib.contextmanager
def temporary_server() -> Iterator[str]:
    """The URL of a database on a fresh PostgreSQL server (module docstring)."""
    folder = Path(tempfile.mkdtemp(prefix="pbcal-postgres-"))
    data, pwfile, log = folder / "data", folder / "pw", folder / "server.log"
    pwfile.write_text(PASSWORD + "\n")
    if os.getuid() == 0:
        shutil.chown(folder, "postgres")
        shutil.chown(pwfile, "postgres")
    subprocess.run(_as_owner([_bin("initdb"), "-D", str(data), "-U", USER, "--pwfile", str(pwfile),
                              "--auth", "scram-sha-256", "-E", "UTF8", "--no-sync"]),
                   check=True, capture_output=True, text=True)
    pwfile.unlink()
    port = _free_port()
    opts = f"-c listen_addresses=127.0.0.1 -c port={port} -c unix_socket_directories='' -c fsync=off"
    subprocess.run(_as_owner([_bin("pg_ctl"), "-D", str(data), "-l", str(log), "-o", opts, "-w", "-t", "60", "start"]),
                   check=True, capture_output=True, text=True)
    try:
        env = dict(os.environ, PGPASSWORD=PASSWORD)
        subprocess.run([_bin("createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", USER, DATABASE],
                       check=True, capture_output=True, text=True, env=env)
        yield f"postgresql+psycopg://{USER}:{PASSWORD}@127.0.0.1:{port}/{DATABASE}"
    finally:
        subprocess.run(_as_owner([_bin("pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"]),
                       capture_output=True, text=True)
        shutil.rmtree(folder, ignore_errors=True)


def fresh_database(url: str) -> str:
    """A new, empty database on the server of `url` (one per test: they do not see each
    other's histories); its URL."""
    import uuid

    import sqlalchemy as sa
    name = f"t{uuid.uuid4().hex[:16]}"
    engine = sa.create_engine(url, isolation_level="AUTOCOMMIT", poolclass=sa.pool.NullPool)
    with engine.connect() as con:
        con.exec_driver_sql(f"CREATE DATABASE {name}")
    engine.dispose()
    return url.rsplit("/", 1)[0] + "/" + name
