"""The client of ``pbcal serve`` (``pbcal submit``, ``pbcal status``, ``pbcal fetch``), on the
standard library's urllib: the token sent as ``Authorization: Bearer TOKEN``, an error answer
turned into one line naming the server and the HTTP status (ServiceError, a ValueError: exit
code 2), the result archive unpacked by the same rules as a submitted one
(graphs.service.archive.unpack_folder).
"""

from __future__ import annotations

import io
import json
import os
import stat
import tarfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

from .archive import JOB_FILES, Limits, unpack_folder
from .jobs import FINAL

TIMEOUT_S = 300.0
MAX_PACKED_BYTES = Limits().total_bytes     # a job folder beyond what the server unpacks is refused before packing


class ServiceError(ValueError):
    """The server refused a request, or could not be reached: one line."""


class ConnectionRefused(ServiceError):
    """Nothing listens at the server's address (yet)."""


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """A redirect is an error answer: urllib would send the token along to wherever it points."""

    def redirect_request(self, *args: Any, **kwargs: Any) -> None:
        return None


_OPENER = urllib.request.build_opener(_NoRedirect())


def _url(server: str, path: str) -> str:
    u = urllib.parse.urlsplit(server)
    if u.scheme not in ("http", "https") or not u.netloc:
        raise ServiceError(f"--server {server!r}: give the server's URL, http://HOST:PORT")
    return server.rstrip("/") + path


def request(server: str, path: str, token: str | None, body: bytes | None = None,
            content_type: str = "application/octet-stream") -> bytes:
    """The body of the server's answer to GET (`body` None) or POST `path`; ServiceError for
    an error answer (its "error" line) or an unreachable server."""
    if not token:
        raise ServiceError("no token: give --token TOKEN or set PBCAL_TOKEN (pbcal serve token add NAME on the server)")
    headers = {"Authorization": f"Bearer {token}", "Accept": "application/json"}
    if body is not None:
        headers["Content-Type"] = content_type
    req = urllib.request.Request(_url(server, path), data=body, headers=headers, method="POST" if body else "GET")
    try:
        with _OPENER.open(req, timeout=TIMEOUT_S) as answer:
            data: bytes = answer.read()
            return data
    except urllib.error.HTTPError as exc:
        raw = exc.read()
        try:
            said = json.loads(raw)["error"]
        except (ValueError, KeyError, TypeError):
            said = raw[:200].decode("utf-8", "replace").strip() or exc.reason
        raise ServiceError(f"{server}: HTTP {exc.code}: {said}") from None
    except (urllib.error.URLError, OSError) as exc:
        reason = exc.reason if isinstance(exc, urllib.error.URLError) else exc
        if body is not None and isinstance(reason, (BrokenPipeError, ConnectionResetError)):
            raise ServiceError(f"{server}: the server closed the connection while the archive was being sent "
                               f"({len(body)} bytes): is it over the server's upload limit (--max-upload-mb)?") from None
        raise (ConnectionRefused if isinstance(reason, ConnectionRefusedError) else ServiceError)(
            f"cannot reach the server {server}: {reason}") from None


def pack_job(job_file: str | os.PathLike[str]) -> bytes:
    """The job's folder (the job file's) as a tar.gz: its regular files and folders. A
    symbolic link or a special file is refused here, naming it, as the server would refuse it."""
    job = Path(job_file)
    if not job.is_file():
        raise ServiceError(f"{job}: no such job file")
    if job.name not in JOB_FILES:
        raise ServiceError(f"{job}: the service runs the job file of the folder named {' or '.join(JOB_FILES)}; "
                           f"rename it (or copy its folder)")
    top = job.resolve().parent
    members, total = [], 0
    for here, dirs, files in os.walk(top):
        dirs.sort()
        for name in dirs + sorted(files):
            p = Path(here) / name
            st = p.lstat()
            if stat.S_ISLNK(st.st_mode) or not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
                raise ServiceError(f"{p}: a {'symbolic link' if stat.S_ISLNK(st.st_mode) else 'special file'} in the "
                                   f"job's folder; the server takes only regular files (copy it in)")
            if stat.S_ISREG(st.st_mode):
                members.append(p)
                total += st.st_size
                if total > MAX_PACKED_BYTES:
                    raise ServiceError(f"{top}: the job's folder holds more than {MAX_PACKED_BYTES >> 20} MiB (is it "
                                       f"the job's own folder?); the service takes at most that")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as t:
        for p in members:
            t.add(p, arcname=str(p.relative_to(top)), recursive=False)
    return buf.getvalue()


def submit(server: str, token: str | None, job_file: str | os.PathLike[str], wait_server_s: float = 0.0
           ) -> dict[str, Any]:
    """Send the job's folder -> the new job's status; a server that refuses connections is
    tried again for up to `wait_server_s` (one just started)."""
    archive = pack_job(job_file)
    deadline = time.monotonic() + wait_server_s
    while True:
        try:
            doc: dict[str, Any] = json.loads(request(server, "/api/jobs", token, archive, "application/gzip"))
            return doc
        except ConnectionRefused:
            if time.monotonic() >= deadline:
                raise
        time.sleep(0.5)


def status(server: str, token: str | None, job_id: int, wait_s: float | None = None) -> dict[str, Any]:
    """The job's status; with `wait_s`, polled until the job is done or failed, or `wait_s` has passed."""
    deadline = None if wait_s is None else time.monotonic() + wait_s
    while True:
        doc: dict[str, Any] = json.loads(request(server, f"/api/jobs/{job_id}", token))
        if deadline is None or doc["state"] in FINAL or time.monotonic() >= deadline:
            return doc
        time.sleep(1.0)


def fetch(server: str, token: str | None, job_id: int, into: str | os.PathLike[str]) -> None:
    """The result folder of job `job_id` unpacked into the empty folder `into` (its top folder
    job-ID taken away)."""
    data = request(server, f"/api/jobs/{job_id}/result", token)
    unpack_folder(data, into)
    top = Path(into) / f"job-{job_id}"
    if top.is_dir():
        for p in top.iterdir():
            os.rename(p, Path(into) / p.name)
        top.rmdir()
