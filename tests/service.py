"""A real ``pbcal serve`` for the tests and the benches (tests/test_serve.py, bench/serve.py):
a server process on 127.0.0.1 and a free port, its data folder, tokens, and plain HTTP calls
with the standard library.

    with Server(tmp_path / "svc", workers=2) as srv:
        token = srv.token("alice", "submitter")
        status, headers, body = call(srv.url + "/api/jobs", token=token)

The server runs in its own session (process group): `kill()` sends a signal to the server
process only (its Dask workers are its children), `close()` ends the whole group.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def call(url, method=None, token=None, body=None, headers=None, timeout=60):
    """(status, headers, body bytes) of one HTTP request; an error status is returned, not raised."""
    h = dict(headers or {})
    if token is not None:
        h["Authorization"] = f"Bearer {token}"
    req = urllib.request.Request(url, data=body, headers=h, method=method or ("POST" if body is not None else "GET"))
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def call_json(url, **kw):
    status, _, body = call(url, **kw)
    return status, json.loads(body) if body else None


class Server:
    """``pbcal serve --data DATA`` on a free port (module docstring)."""

    def __init__(self, data, history=None, workers=1, max_upload_mb=None, env=None):
        self.data, self.history, self.workers = Path(data), history, workers
        self.max_upload_mb = max_upload_mb
        self.env = {**os.environ, **(env or {})}
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None
        self.logs = []

    def token(self, name, role):
        """A new token of `name` (pbcal serve token add, its stdout)."""
        r = subprocess.run([sys.executable, "-m", "pbcal.graphs.cli", "serve", "token", "add", name, "--role", role,
                            "--data", str(self.data)], capture_output=True, text=True, env=self.env, timeout=60)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    def start(self, timeout=90):
        self.data.mkdir(parents=True, exist_ok=True)
        log = self.data.parent / f"{self.data.name}-serve-{len(self.logs)}.log"
        self.logs.append(log)
        cmd = [sys.executable, "-m", "pbcal.graphs.cli", "serve", "--data", str(self.data), "--port", str(self.port),
               "--workers", str(self.workers)]
        cmd += ["--history", self.history] if self.history else []
        cmd += ["--max-upload-mb", str(self.max_upload_mb)] if self.max_upload_mb else []
        with open(log, "wb") as out:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         env=self.env, start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"pbcal serve exited with {self.proc.returncode}: {log.read_text()[-2000:]}")
            try:
                if call(self.url + "/api/jobs", timeout=5)[0] == 401:
                    return self
            except OSError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"pbcal serve did not answer in {timeout} s: {log.read_text()[-2000:]}")

    def log(self):
        return "".join(p.read_text(errors="replace") for p in self.logs if p.exists())

    def kill(self, sig=signal.SIGKILL):
        """`sig` to the server process alone; waits for it to exit."""
        self.proc.send_signal(sig)
        self.proc.wait(60)

    def close(self):
        """End the server and everything it started (its process group)."""
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False


def wait_state(srv, token, job_id, states=("done", "failed"), timeout=180):
    """The status of job `job_id` once its state is among `states`."""
    deadline = time.monotonic() + timeout
    while True:
        status, doc = call_json(f"{srv.url}/api/jobs/{job_id}", token=token)
        assert status == 200, doc
        if doc["state"] in states:
            return doc
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job_id} still {doc['state']} after {timeout} s:\n{srv.log()[-3000:]}")
        time.sleep(0.2)


def worker_of(srv, job_id, attempt):
    """The pid of the Dask worker process running `job_id`'s attempt (the parent of its pbcal run)."""
    progress = srv.data / "jobs" / str(job_id) / f"attempt-{attempt}" / "progress.json"
    pid = json.loads(progress.read_text())["pid"]
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])
