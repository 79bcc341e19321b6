"""The calibration service's core (issue 26): jobs in, runs on Dask, states in the jobs
database; graphs.service.app puts HTTP in front of it.

Submit (`Service.submit`): the archive is unpacked by graphs.service.archive (its own files
only, size and bomb limits) into a temporary folder, then validated exactly as ``pbcal run``
validates (graphs.jobs.load_job with the server's history, and the history checked for
writing: graphs.history.store.run_history); a job ``pbcal run`` would refuse raises
JobRefused with ``pbcal run``'s one line, its paths as they are inside the archive. A valid job
gets its row (queued) and its folder ``jobs/ID/job`` in the data folder, and its first
attempt goes to the Dask scheduler (graphs.service.runner.run_attempt).

Execution (`Service.start`): a LocalCluster of `workers` worker processes of one thread each
on 127.0.0.1 (the scheduler's allowed-failures 0: a worker that dies under a task fails that
task at once, KilledWorker, and the service decides; worker-saturation 1.0: a worker holds
only the task it runs, the others wait at the scheduler), its connections over TLS with
certificates made for it (distributed.security.Security.temporary: a Dask scheduler runs any
task it is sent, so another user of the machine must not be able to reach it) and no HTTP
routes (no Dask dashboard), or the scheduler at `scheduler`, whose
workers must see the data folder at the same path (a shared file system). A monitor thread
follows every unfinished job: ``running`` once its attempt's progress.json exists, ``done``
or ``failed`` when its task ends.

A worker killed during a run (KilledWorker, or a lost connection): its child ``pbcal run``
received SIGTERM with it (runner), unwinds and leaves neither a result folder nor a complete
history record; the monitor waits until that child has exited, then looks: a run that had
completed just before is ``done``, else the job is **retried once**, in a new attempt folder;
a second worker death fails it, saying so. A task lost before its child started (it waited
on the dead worker, or the scheduler lost it) is not the job's failure: it is dispatched again,
at most UNSTARTED_RETRIES times. A dispatch that fails (the scheduler unreachable) is tried
again by the monitor; a job the monitor cannot decide on one pass (the history unreachable)
keeps its future and is decided on a later one.

A restarted server (`Service.recover`, called by start): every job still queued or running
in the database has its latest attempt fenced (runner's ``fence``: a task still running on a
surviving worker stops its child); once that attempt's child is gone, a run that completed is
``done`` and any other gets a new attempt (not counted as a worker failure). No job is lost,
none is left ``running`` with nothing behind it, and no run is recorded twice.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import shutil
import signal
import socket
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from ..history.schema import is_url, split_password
from ..history.store import History, run_history
from ..output.messages import one_line
from .archive import Limits, unpack_job
from .jobs import FINAL, JobStore, utc_now
from .runner import ENDED, FENCE, PROGRESS, RESULT, read_json, run_attempt

MiB = 1 << 20
MONITOR_S = 0.25             # the monitor's period
GONE_WAIT_S = 60.0           # how long a killed or fenced attempt's child may take to unwind
REMOTE_GRACE_S = 30.0        # ... when it runs on another host (its pid cannot be watched)
UNSTARTED_RETRIES = 3        # a job whose task is lost this many times before it starts fails
log = logging.getLogger("pbcal.serve")


class JobRefused(ValueError):
    """A submitted job ``pbcal run`` would refuse (or an archive the service refuses): HTTP
    422 with this one line."""


class JobNotFound(LookupError):
    """No such job, or no such file of its result: HTTP 404 with this line."""


@dataclass(frozen=True)
class Config:
    """What ``pbcal serve`` was started with (graphs.cli)."""

    data: Path                                  # tokens.json, jobs.sqlite, jobs/ID/
    history: str                                # the history every calibration is recorded in
    scheduler: str | None = None                # tcp://HOST:PORT of a Dask scheduler, else a LocalCluster ...
    workers: int = 2                            # ... of this many workers
    max_upload_bytes: int = 512 * MiB           # a request body beyond this: 413
    limits: Limits = field(default_factory=Limits)


def _allowed_failures() -> Any:
    """The scheduler's distributed.scheduler.allowed-failures (run on the scheduler)."""
    import dask
    return dask.config.get("distributed.scheduler.allowed-failures")


def _sha256(path: Path) -> tuple[str, int]:
    """(SHA-256 hex digest, size) of a file."""
    h, n = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while block := f.read(MiB):
            h.update(block)
            n += len(block)
    return h.hexdigest(), n


def _alive(pid: int, marker: str) -> bool:
    """Process `pid` exists and its command line holds `marker` (its attempt folder: a
    recycled pid is not taken for it)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return marker.encode() in f.read()
    except OSError:
        return False


def _hold_data(data: Path) -> IO[str]:
    """The exclusive lock of the data folder (``.serve.lock``, its holder's pid inside), held
    until the process ends (the kernel drops it even after SIGKILL); ValueError naming the
    holder when another server has it."""
    f = open(data / ".serve.lock", "a+", encoding="utf-8")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        raise ValueError(f"{data}: another pbcal serve (pid {holder}) serves this data folder; stop it or give "
                         f"another --data") from None
    f.truncate(0)
    f.write(str(os.getpid()))
    f.flush()
    return f


def stop_server(data: Path, wait_s: float = 120.0) -> int:
    """SIGTERM to the server holding the lock of the data folder `data`, then wait until the
    lock is let go -> its pid; ValueError when no server holds it, or it does not stop in time."""
    path = data / ".serve.lock"
    try:
        f = open(path, encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{data}: no pbcal serve has served this data folder") from None
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            raise ValueError(f"{data}: no pbcal serve is serving this data folder now")
        except BlockingIOError:
            pass
        pid = int(f.read().strip() or 0)
        if pid <= 0:
            raise ValueError(f"{path}: holds no pid")
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return pid
            except BlockingIOError:
                time.sleep(0.2)
    raise ValueError(f"{data}: the server (pid {pid}) has not stopped after {wait_s:g} s")


class Service:
    """The service of the data folder `config.data` (module docstring): `start`, `submit`,
    `status`, `result_file`, `result_archive`, `close`."""

    def __init__(self, config: Config) -> None:
        self.config = config
        config.data.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(config.data, 0o700)                    # tokens, jobs and results: the server's user only
        self.held = _hold_data(config.data)             # one server per data folder, for its lifetime
        self.store = JobStore(config.data)
        self.history = History(config.history)
        self.history.check(write=True)                  # HistoryError now, not at the first job
        self.futures: dict[int, Any] = {}               # job id -> the Dask future of its latest attempt
        self.unstarted: dict[int, int] = {}             # job id -> its tasks lost before they started
        self.undispatched: set[int] = set()             # jobs whose dispatch failed, dispatched again by the monitor
        self.task_history = config.history              # the history as the tasks get it (no password: start)
        self.stopping = threading.Event()
        self.client: Any = None
        self.cluster: Any = None
        self.monitor: threading.Thread | None = None
        self.incoming = config.data / "incoming"
        shutil.rmtree(self.incoming, ignore_errors=True)   # the unpacking of requests a killed server was reading
        self.incoming.mkdir(mode=0o700)

    # ------------------------------------------------------------------ folders

    def job_dir(self, job_id: int) -> Path:
        return self.config.data / "jobs" / str(job_id)

    def attempt_dir(self, job_id: int, attempt: int) -> Path:
        return self.job_dir(job_id) / f"attempt-{attempt}"

    def result_dir(self, job: dict[str, Any]) -> Path | None:
        """The result folder of a done job."""
        return self.attempt_dir(job["id"], job["attempt"]) / RESULT if job["state"] == "done" else None

    # ------------------------------------------------------------------ execution

    def start(self) -> None:
        """Connect to (or start) the Dask cluster, recover the jobs a previous server left,
        start the monitor."""
        import dask
        from distributed import Client, LocalCluster
        logging.getLogger("distributed").setLevel(logging.WARNING)     # its start-up chatter, not the service's log
        if is_url(self.config.history):                 # the password never travels in a task's arguments
            self.task_history, password = split_password(self.config.history)
            if password is not None and not self.config.scheduler:
                os.environ["PGPASSWORD"] = password         # the local workers inherit it, their pbcal run too
            elif password is not None:
                log.warning("the history's password is not sent to the workers of %s: give them PGPASSWORD or "
                            "~/.pgpass", self.config.scheduler)
        if self.config.scheduler:
            self.client = Client(self.config.scheduler, timeout="10s", set_as_default=False)
            failures = self.client.run_on_scheduler(_allowed_failures)
            if failures != 0:
                log.warning("the scheduler %s retries a task whose worker died %s times itself (distributed.scheduler."
                            "allowed-failures): a killed worker's job is then rerun in the same attempt, not counted",
                            self.config.scheduler, failures)
        else:
            from distributed.security import Security
            dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0,
                             "distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []})
            self.cluster = LocalCluster(n_workers=self.config.workers, threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address=None, silence_logs=logging.WARNING,
                                        security=Security.temporary())
            self.client = Client(self.cluster, set_as_default=False)
        self.recover()
        self.monitor = threading.Thread(target=self._monitor, name="pbcal-monitor", daemon=True)
        self.monitor.start()

    def close(self) -> None:
        self.stopping.set()
        if self.monitor is not None:
            self.monitor.join(10)
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def _dispatch(self, job: dict[str, Any], attempt: int) -> None:
        folder = self.attempt_dir(job["id"], attempt)
        job_file = str(self.job_dir(job["id"]) / "job" / job["job_file"])
        try:
            self.futures[job["id"]] = self.client.submit(run_attempt, job_file, str(folder), self.task_history,
                                                         key=f"pbcal-job-{job['id']}-{attempt}", pure=False)
        except Exception:                                  # the scheduler unreachable: the monitor tries again
            log.exception("job %d: its dispatch to the scheduler failed; trying again", job["id"])
            self.futures.pop(job["id"], None)
            self.undispatched.add(job["id"])

    def recover(self) -> None:
        """The jobs a previous server left queued or running (module docstring): every latest
        attempt fenced first, then each one waited for and decided."""
        left = []
        for job in reversed(self.store.list(("queued", "running"))):
            if not (self.job_dir(job["id"]) / "job" / job["job_file"]).is_file():
                self._fail(job, "its job folder is missing from the data folder (removed while the server was down?)")
                continue
            folder = self.attempt_dir(job["id"], job["attempt"])
            folder.mkdir(parents=True, exist_ok=True)
            (folder / FENCE).touch()
            left.append(job)
        for job in left:
            folder = self.attempt_dir(job["id"], job["attempt"])
            self._wait_gone(folder)
            if not self._settle_finished(job):
                started = (folder / PROGRESS).exists()
                self._retry(job, f"attempt {job['attempt']} was interrupted by a restart of the server" if started
                            else None)

    def _wait_gone(self, folder: Path) -> None:
        """Return when the child of the attempt `folder` has exited (or never started), the
        temporary files of the task's writes that a killed worker left removed."""
        self._await_child(folder)
        for p in folder.glob(".tmp-*"):                 # scenarios.atomic's, of progress.json or ended.json
            p.unlink(missing_ok=True)

    def _await_child(self, folder: Path) -> None:
        started = read_json(folder / PROGRESS)
        if started is None or (folder / ENDED).exists():
            return
        deadline = time.monotonic() + (GONE_WAIT_S if started.get("host") == socket.gethostname() else REMOTE_GRACE_S)
        while time.monotonic() < deadline and not (folder / ENDED).exists():
            if started.get("host") == socket.gethostname() and not _alive(int(started["pid"]), str(folder)):
                return
            time.sleep(0.1)
        if started.get("host") == socket.gethostname() and _alive(int(started["pid"]), str(folder)):
            os.kill(int(started["pid"]), signal.SIGKILL)       # did not unwind in a minute: its pending row is settled later

    def _settle_finished(self, job: dict[str, Any]) -> bool:
        """Mark `job` done when its latest attempt wrote a complete result (and, for a
        calibration, its history record is complete); whether it did."""
        result = self.attempt_dir(job["id"], job["attempt"]) / RESULT
        doc = read_json(result / "results.json")
        if doc is None:
            return False
        run = doc.get("run", {})
        run_id = (run.get("history") or {}).get("run_id")
        if run_id is not None and run_id not in self.history.runs_in(str(result)):
            return False
        self.store.update(job["id"], state="done", finished=utc_now(), run_id=run_id,
                          started=job["started"] or (read_json(result.parent / PROGRESS) or {}).get("started"))
        log.info("job %d done (attempt %d%s)", job["id"], job["attempt"], f", history run {run_id}" if run_id else "")
        return True

    def _retry(self, job: dict[str, Any], why: str | None, worker_died: bool = False) -> None:
        """Queue `job` again in a new attempt; `why` (None: the attempt had not started, it is
        not told) is added to its message."""
        failures = job["worker_failures"] + worker_died
        message = job["message"]
        if why is not None:
            note = f"{why}; retried in attempt {job['attempt'] + 1}"
            message = f"{message}; {note}" if message else note
            log.info("job %d: %s", job["id"], note)
        self.store.update(job["id"], state="queued", attempt=job["attempt"] + 1, worker_failures=failures,
                          started=None, message=message)
        self._dispatch(self.store.get(job["id"]) or job, job["attempt"] + 1)

    def _fail(self, job: dict[str, Any], message: str) -> None:
        self.store.update(job["id"], state="failed", finished=utc_now(), message=message)
        self.futures.pop(job["id"], None)
        log.info("job %d failed: %s", job["id"], message)

    def _monitor(self) -> None:
        while not self.stopping.wait(MONITOR_S):
            try:
                self._follow()
            except Exception:                              # the monitor never dies: the next pass tries again
                log.exception("monitor pass failed")

    def _follow(self) -> None:
        """One pass over the unfinished jobs; a job that cannot be decided now (the history
        unreachable, the scheduler gone) keeps its future, or gets one, and is looked at again
        on the next pass."""
        for job in self.store.list(("queued", "running")):
            try:
                self._follow_job(job)
            except Exception:                              # this job's turn again next pass, the others go on
                log.exception("job %d: following it failed; trying again", job["id"])

    def _follow_job(self, job: dict[str, Any]) -> None:
        folder = self.attempt_dir(job["id"], job["attempt"])
        if job["state"] == "queued" and (started := read_json(folder / PROGRESS)) is not None:
            self.store.update(job["id"], state="running", started=started.get("started"))
        future = self.futures.get(job["id"])
        if future is None:
            if job["id"] in self.undispatched:             # its dispatch failed: again
                self.undispatched.discard(job["id"])
                self._dispatch(job, job["attempt"])
            return
        if not future.done() and future.status != "lost":
            return
        self._ended(self.store.get(job["id"]) or job, future, folder)
        if self.futures.get(job["id"]) is future:          # decided (a retry has put a new future)
            self.futures.pop(job["id"])

    def _ended(self, job: dict[str, Any], future: Any, folder: Path) -> None:
        """The task of `job`'s latest attempt ended: done, failed or retried (module docstring)."""
        from distributed import KilledWorker
        from distributed.comm import CommClosedError
        if future.status == "finished":
            ended = future.result()
            if ended["code"] == 0 and self._settle_finished(job):
                return
            said = ended["message"].replace(f"{self.job_dir(job['id'])}/job/", "")   # the archive's names
            self._fail(job, said or f"pbcal run ended with exit code {ended['code']} and no message")
            return
        exc = future.exception() if future.status == "error" else None
        if exc is not None and not isinstance(exc, (KilledWorker, CommClosedError)):
            self._fail(job, f"the service could not run it: {type(exc).__name__}: {one_line(exc)}")
            return
        self._wait_gone(folder)                            # a worker lost (or the task lost with the scheduler)
        if self._settle_finished(job):
            return
        if not (folder / PROGRESS).exists():               # lost with a worker before it started: not its failure
            self.unstarted[job["id"]] = lost = self.unstarted.get(job["id"], 0) + 1
            if lost > UNSTARTED_RETRIES:
                self._fail(job, f"its task was lost {lost} times before it started (workers dying or the scheduler "
                           f"restarting); not retried again")
            else:
                self._retry(job, None)
        elif job["worker_failures"] >= 1:
            self._fail(job, f"its Dask worker died under it a second time (attempt {job['attempt']}); not retried again")
        else:
            self._retry(job, f"the Dask worker running attempt {job['attempt']} died", worker_died=True)

    # ------------------------------------------------------------------ submit and read

    def upload(self) -> IO[bytes]:
        """A new file in incoming/ for the body of a submission (removed by `submit`, or by the
        next start of the server)."""
        return tempfile.NamedTemporaryFile(prefix="upload-", dir=self.incoming, delete=False)

    def submit(self, owner: str, upload: Path) -> dict[str, Any]:
        """Unpack, validate and queue the job archive in the file `upload` (module docstring,
        removed here) -> its status."""
        tmp = Path(tempfile.mkdtemp(prefix="job-", dir=self.incoming))
        try:
            try:
                job_file = unpack_job(upload, tmp, self.config.limits)
                loaded = self._validate(job_file)
            except (ValueError, OSError) as exc:
                said = one_line(exc).replace(f"{tmp / 'job'}/", "").replace(f"{tmp}/", "")
                raise JobRefused(f"pbcal: error: {said}") from None
            digest, size = _sha256(upload)
            job_id = self.store.add(owner, job_file.name, loaded.name, loaded.kind, loaded.sensor, digest, size)
            try:
                self.job_dir(job_id).mkdir(parents=True)
                os.rename(job_file.parent, self.job_dir(job_id) / "job")
            except OSError as exc:                          # the data folder: a server's problem, the job not run
                self._fail(self.job(job_id), f"the service could not store the job: {one_line(exc)}")
                raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            upload.unlink(missing_ok=True)
        self._dispatch(self.job(job_id), 1)
        log.info("job %d submitted by %s: %s %s of %s, %d bytes", job_id, owner, loaded.kind, loaded.name,
                 loaded.sensor, size)
        return self.status(job_id)

    def _validate(self, job_file: Path) -> Any:
        """graphs.jobs.load_job and the history check, as ``pbcal run`` does before solving."""
        from ..jobs import load_job
        loaded = load_job(str(job_file), output=str(job_file.parent.parent / "result"), history=self.config.history)
        run_history(loaded)
        return loaded

    def job(self, job_id: int) -> dict[str, Any]:
        job = self.store.get(job_id)
        if job is None:
            raise JobNotFound(f"no job {job_id}")
        return job

    def status(self, job_id: int) -> dict[str, Any]:
        """A job's state, its latest attempt's progress (iteration, cost, lambda, seconds), and
        the files of its result once done (JobNotFound when there is no such job)."""
        return self.status_of(self.job(job_id))

    def status_of(self, job: dict[str, Any]) -> dict[str, Any]:
        """`status` of a job row already read (a listing: JobStore.list)."""
        progress = read_json(self.attempt_dir(job["id"], job["attempt"]) / PROGRESS) or {}
        result = self.result_dir(job)
        doc = {k: job[k] for k in ("id", "state", "owner", "job_name", "kind", "sensor", "submitted", "started",
                                   "finished", "attempt", "worker_failures", "message", "run_id")}
        doc["progress"] = ({k: progress.get(k) for k in ("iteration", "cost", "lambda", "seconds")}
                           if "iteration" in progress else None)
        doc["files"] = sorted(p.name for p in result.iterdir() if p.is_file() and not p.is_symlink()
                              and not p.name.startswith(".")) if result is not None and result.is_dir() else []
        return doc

    def _result(self, job_id: int) -> Path:
        """The result folder of done job `job_id` (JobNotFound: no such job, or not done)."""
        job = self.job(job_id)
        result = self.result_dir(job)
        if result is None:
            raise JobNotFound(f"job {job_id} is {job['state']}: it has no result" if job["state"] not in FINAL
                              else f"job {job_id} failed: it has no result")
        return result

    def result_file(self, job_id: int, name: str) -> Path:
        """The file `name` of a done job's result folder (JobNotFound otherwise)."""
        path = self._result(job_id) / name
        if "/" in name or name.startswith(".") or path.is_symlink() or not path.is_file():
            raise JobNotFound(f"job {job_id}'s result has no file {name!r}")
        return path

    def result_archive(self, job_id: int, into: IO[bytes]) -> None:
        """The result folder of a done job as a tar.gz written to `into` (its top folder
        ``job-ID``; pbcal's manifest and lock files left out)."""
        result = self._result(job_id)
        with tarfile.open(fileobj=into, mode="w:gz") as t:
            for p in sorted(result.rglob("*")):
                if p.is_file() and not p.is_symlink() and not any(s.startswith(".") for s in p.relative_to(result).parts):
                    t.add(p, arcname=f"job-{job_id}/{p.relative_to(result)}", recursive=False)
