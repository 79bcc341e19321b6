"""One attempt of a submitted job, as a Dask task (graphs.service.server hands it to a worker):
``pbcal run`` in a child process, and the attempt's folder through which the worker and the
server speak.

The folder ``attempt-N`` of a job holds:

- ``progress.json``: written by the task (atomically) when the child started, {pid, host,
  started} and, after each LM iteration, {iteration, cost, lambda, seconds} (``pbcal run
  --progress json``);
- ``ended.json``: written by the task when the child has exited, {code, message, fenced}
  (`message`: the child's last ``pbcal:`` line, the same words ``pbcal run`` prints);
- ``fence``: written by the server when the attempt must stop (a restarted server
  starting a new attempt); the task checks it every POLL_S and then stops the child with
  SIGTERM, which unwinds as on Ctrl-C (nothing written, the pending history row removed);
- ``result/``: the result folder, written atomically by ``pbcal run`` (it exists only
  complete) and, for a calibration, recorded in the history in the same step
  (graphs.history.store.write_and_record).

Why a child process and not ``pbcal run`` in the worker's thread: a thread cannot be stopped,
a crash or a leak of one run does not take the worker with it, and the child is told to die
with its parent: it is started with the parent-death signal SIGTERM (Linux prctl
PR_SET_PDEATHSIG), so that a worker killed with SIGKILL takes its run with it, cleanly: no
result folder and no complete history record of a run nobody waits for.

The history comes without its password (a PostgreSQL URL: graphs.history.schema.split_password):
the server puts it in the environment of its local workers (PGPASSWORD), which the child
inherits; it is never in a task's arguments nor on a command line.
"""

from __future__ import annotations

import collections
import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any

from pbcal.scenarios.atomic import atomic_write_text

from .jobs import utc_now

POLL_S = 0.25
PROGRESS, ENDED, FENCE, RESULT = "progress.json", "ended.json", "fence", "result"
PR_SET_PDEATHSIG = 1


def _json(path: Path, doc: dict[str, Any]) -> None:
    atomic_write_text(str(path), json.dumps(doc, allow_nan=False))


def read_json(path: Path) -> dict[str, Any] | None:
    """A small JSON file of an attempt folder, None when it is missing or being replaced."""
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
        return doc if isinstance(doc, dict) else None
    except (OSError, ValueError):
        return None


def _die_with_parent(parent: int) -> Any:
    """The child's pre-exec step: receive SIGTERM when the thread that started it dies (its
    worker killed), and stop at once when that has already happened."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl

    def set_signal() -> None:
        prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        if os.getppid() != parent:
            os._exit(143)
    return set_signal


def _follow(stream: IO[str], progress: dict[str, Any], path: Path, said: collections.deque[str]) -> None:
    """Read the child's stderr: a JSON line is an iteration (progress.json rewritten), any
    other line is kept (the last few: the message of a failure)."""
    for line in stream:
        line = line.rstrip("\n")
        if line.startswith("{"):
            try:
                step = json.loads(line)
            except ValueError:
                said.append(line)
                continue
            progress.update({k: step.get(k) for k in ("iteration", "cost", "lambda", "seconds")})
            _json(path, progress)
        elif line:
            said.append(line)


def run_attempt(job_file: str, attempt_dir: str, history: str) -> dict[str, Any]:
    """Run the job file `job_file` once, into `attempt_dir`/result, recording into the
    history `history` (a path or URL; module docstring) -> the ``ended.json`` document
    {code, message, fenced}. The Dask task of graphs.service.server."""
    folder = Path(attempt_dir)
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / FENCE).exists():                      # stopped before it started
        ended: dict[str, Any] = {"code": None, "message": "stopped before it started (a restarted server took the job over)",
                 "fenced": True}
        _json(folder / ENDED, ended)
        return ended
    command = [sys.executable, "-m", "pbcal.graphs.cli", "run", job_file, "--out", str(folder / RESULT),
               "--history", history, "--progress", "json"]
    child = subprocess.Popen(command, cwd=folder, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, errors="replace",
                             preexec_fn=_die_with_parent(os.getpid()))
    progress: dict[str, Any] = {"pid": child.pid, "host": socket.gethostname(), "started": utc_now()}
    _json(folder / PROGRESS, progress)
    said: collections.deque[str] = collections.deque(maxlen=20)
    assert child.stderr is not None
    reader = threading.Thread(target=_follow, args=(child.stderr, progress, folder / PROGRESS, said), daemon=True)
    reader.start()
    fenced = False
    while True:
        try:
            code = child.wait(POLL_S)
            break
        except subprocess.TimeoutExpired:
            if not fenced and (folder / FENCE).exists():
                fenced = True
                child.terminate()
    reader.join()
    lines = [s for s in said if s.startswith("pbcal:")]
    ended = {"code": code, "message": lines[-1] if lines else (said[-1] if said else ""), "fenced": fenced}
    _json(folder / ENDED, ended)
    return ended
