"""The calibration service under load, faults and hostile requests (issue 26). Figures are
printed, never asserted; each part says what it counted.

    python bench/serve.py load [--clients 20] [--jobs 60] [--workers 2]
    python bench/serve.py concurrency [--processes 10] [--runs 20]
    python bench/serve.py faults [--worker-kills 10] [--server-kills 5] [--workers 2]
    python bench/serve.py security
    python bench/serve.py screenshot [--out docs/img/dashboard.png]

load: `--clients` threads submit `--jobs` small simulated jobs in all (two calibrations to
one orientation) to a `pbcal serve` of a `--workers` LocalCluster, then poll their jobs'
status until all are final; reported: jobs done, lost (submitted, not final or missing) and
duplicated (two ids for one archive, or two history records of one job), whether the history
holds exactly the calibration runs submitted, and the p50/p95 latency of the status calls
made while at least one job was running.

concurrency: `--processes` processes per back end, all at once, each recording `--runs`
runs through graphs.history.store.write_and_record (reserve pending -> write the result
folder -> complete), into one PostgreSQL history (a temporary server, tests/postgres.py) and
one SQLite history: complete records, unique ids, no pending row, and the drift test
(compare) over every consecutive pair of runs.

faults: a server with `--workers` workers and a queue of calibration jobs; `--worker-kills`
times a worker running a job is killed (SIGKILL) while its job is running, each time a job
not killed before (a job is retried once); then `--server-kills` times the server is killed
(SIGKILL) while a job runs and started again on the same data folder. Counted at the end:
lost jobs, partial results (a result folder in an attempt that is not its job's done one, a
temporary folder left, a complete history record that is not a done job's result), stuck
states (queued or running once the server is idle) and duplicate history records.

security: the hostile requests of issue 26 against one server; a table of each request, the
answer expected and the answer got.

screenshot: three calibration runs of one sensor from two users, the dashboard signed in,
a PNG of the whole page.
"""

from __future__ import annotations

import argparse
import io
import json
import multiprocessing
import os
import signal
import socket
import sqlite3
import statistics
import sys
import tarfile
import tempfile
import threading
import time
import zipfile
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from service import Server, call, call_json, wait_state, worker_of  # noqa: E402


def simulate(folder: Path, scenario: str, seed: int) -> Path:
    from pbcal.graphs.experiments.simulate import SIMULATED_JOBS
    folder.mkdir(parents=True)
    SIMULATED_JOBS[scenario](str(folder), seed)
    return folder / "job.toml"


def archive(job: Path) -> bytes:
    from pbcal.graphs.service.client import pack_job
    return pack_job(job)


def complete_runs(history: Path) -> list[tuple[int, str]]:
    with sqlite3.connect(history) as con:
        return con.execute("SELECT id, result_dir FROM runs WHERE status = 'complete' ORDER BY id").fetchall()


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


# ---------------------------------------------------------------------------- load

def load(args: argparse.Namespace, work: Path) -> None:
    kinds = [("prism-calibration" if i % 3 != 2 else "prism") for i in range(args.jobs)]
    jobs = [simulate(work / f"job{i}", k, i) for i, k in enumerate(kinds)]
    with Server(work / "svc", workers=args.workers) as srv:
        tokens = [srv.token(f"user{c}", "submitter") for c in range(args.clients)]
        busy_latency: list[float] = []
        all_latency: list[float] = []
        submitted: dict[int, tuple[int, str]] = {}      # job index -> (job id, kind)
        lock = threading.Lock()
        errors: list[str] = []

        def client(c: int) -> None:
            mine = list(range(c, args.jobs, args.clients))
            ids = {}
            for i in mine:
                status, doc = call_json(srv.url + "/api/jobs", token=tokens[c], body=archive(jobs[i]))
                if status != 201:
                    errors.append(f"job {i}: HTTP {status} {doc}")
                    continue
                ids[i] = doc["id"]
                with lock:
                    submitted[i] = (doc["id"], kinds[i])
            left = set(ids.values())
            while left:
                for job_id in sorted(left):
                    t0 = time.perf_counter()
                    status, doc = call_json(f"{srv.url}/api/jobs/{job_id}", token=tokens[c])
                    dt = time.perf_counter() - t0
                    all_latency.append(dt)
                    _, counts = call_json(srv.url + "/api/jobs?limit=1", token=tokens[c])
                    if counts["counts"]["running"] > 0:
                        busy_latency.append(dt)
                    if doc["state"] in ("done", "failed"):
                        left.discard(job_id)
                time.sleep(0.5)

        t0 = time.perf_counter()
        threads = [threading.Thread(target=client, args=(c,)) for c in range(args.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        _, listed = call_json(srv.url + "/api/jobs?limit=1000", token=tokens[0])
        states = {j["id"]: j["state"] for j in listed["jobs"]}
        ids = [v[0] for v in submitted.values()]
        runs = complete_runs(srv.data / "history.sqlite")
        cal_results = sorted(str(srv.data / "jobs" / str(j["id"]) / f"attempt-{j['attempt']}" / "result")
                             for j in listed["jobs"] if j["kind"] == "calibration" and j["state"] == "done")
        print(f"load: {args.clients} clients, {args.jobs} jobs ({kinds.count('prism-calibration')} calibration, "
              f"{kinds.count('prism')} orientation), {args.workers} workers: {wall:.0f} s")
        print(f"  submitted {len(ids)}, distinct ids {len(set(ids))}, jobs on the server {len(states)}, "
              f"done {sum(s == 'done' for s in states.values())}, failed {sum(s == 'failed' for s in states.values())}, "
              f"lost {len([i for i in ids if states.get(i) not in ('done', 'failed')])}, submit errors {len(errors)}")
        print(f"  history: {len(runs)} complete calibration runs for {kinds.count('prism-calibration')} calibrations "
              f"submitted; the runs are exactly the done calibrations' results: {sorted(r[1] for r in runs) == cal_results}")
        print(f"  status latency while the workers were busy: p50 {pct(busy_latency, .5) * 1e3:.1f} ms, "
              f"p95 {pct(busy_latency, .95) * 1e3:.1f} ms over {len(busy_latency)} calls (all calls: p50 "
              f"{pct(all_latency, .5) * 1e3:.1f} ms, p95 {pct(all_latency, .95) * 1e3:.1f} ms, {len(all_latency)})")
        for e in errors[:5]:
            print("  ", e)


# ---------------------------------------------------------------------------- concurrency

def _record(locator: str, worker: int, runs: int, folder: str, queue: "multiprocessing.Queue[object]") -> None:
    from pbcal.graphs.history.store import History, write_and_record
    h = History(locator)
    ids = []
    t0 = time.perf_counter()
    for k in range(runs):
        n = worker * runs + k
        out = os.path.join(folder, f"w{worker}-r{k}")

        def write(n: int = n, out: str = out) -> dict:
            doc = _doc(n)
            os.makedirs(out)
            with open(os.path.join(out, "results.json"), "w") as f:
                json.dump(doc, f)
            return doc
        ids.append(write_and_record(h, "tiny", write, out)[1])
    queue.put((worker, ids, time.perf_counter() - t0))


def _doc(k: int) -> dict:
    sigma = 1e-6

    def est(value: float, ccd: int, mode: str = "free") -> dict:
        return {"kind": "ccd", "mode": mode, "value": value, "sigma": sigma if mode == "free" else None,
                "owner": None, "ccd": ccd, "band": None}
    return {"run": {"sensor": "tiny", "utc": f"2026-01-01T00:00:{k % 60:02d}+00:00", "job_name": f"tiny{k}",
                    "job_hash_sha256": f"{k:064x}"},
            "statistics": {"sigma0_sq": 1.0 + k / 1000, "n_obs": 10, "redundancy": 4},
            "parameters": ["ccd2.a0", "ccd2.b0"], "covariance_unscaled": [[sigma ** 2, 0.0], [0.0, sigma ** 2]],
            "estimates": {"ccd2.a0": est(1e-7 * (k % 3), 2), "ccd2.b0": est(0.0, 2), "ccd1.a0": est(0.0, 1, "fixed")}}


def concurrency(args: argparse.Namespace, work: Path) -> None:
    from pbcal.graphs.history.store import History, compare
    from postgres import fresh_database, temporary_server
    with temporary_server() as url:
        locators = {"SQLite": str(work / "history.sqlite"), "PostgreSQL": fresh_database(url)}
        for loc in locators.values():
            History(loc).check(write=True)
        ctx = multiprocessing.get_context("fork")
        queues = {name: ctx.Queue() for name in locators}
        procs = []
        for name, loc in locators.items():
            (work / name).mkdir()
            procs += [ctx.Process(target=_record, args=(loc, w, args.runs, str(work / name), queues[name]))
                      for w in range(args.processes)]
        t0 = time.perf_counter()
        for p in procs:
            p.start()
        got = {name: [queues[name].get(timeout=600) for _ in range(args.processes)] for name in locators}
        for p in procs:
            p.join(60)
        wall = time.perf_counter() - t0
        print(f"concurrency: {args.processes} processes per back end, {args.runs} runs each, both back ends at once, "
              f"{wall:.1f} s in all; exit codes {sorted({p.exitcode for p in procs})}")
        for name, loc in locators.items():
            h = History(loc)
            ids = [i for _, w_ids, _ in got[name] for i in w_ids]
            runs = h.runs("tiny")
            slowest = max(s for _, _, s in got[name])
            pairs = sum(len(compare(a, b)) == 2 for a, b in zip(runs, runs[1:]))
            print(f"  {name}: {len(ids)} runs recorded, {len(set(ids))} distinct ids, {len(runs)} complete records, "
                  f"{len(h.pending())} pending, ids as recorded = ids read: {sorted(ids) == [r['id'] for r in runs]}; "
                  f"drift test over {pairs} of {len(runs) - 1} consecutive pairs; slowest process {slowest:.1f} s "
                  f"({len(ids) / slowest:.0f} records/s)")


# ---------------------------------------------------------------------------- faults

def _running(srv: Server, tok: str, spared: set[int], phase: str) -> dict | None:
    """A running job not in `spared` once its run is in `phase`: start-up (0.5 s after it
    started), solve (its first LM iteration reported) or writing (its last iteration reported,
    the result folder being written); None when none gets there (poll again)."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        _, doc = call_json(srv.url + "/api/jobs?state=running", token=tok)
        for j in doc["jobs"]:
            if j["id"] in spared:
                continue
            p = j["progress"] or {}
            if (phase == "start-up" and not p) or (phase == "solve" and p.get("iteration") == 1) or (
                    phase == "writing" and (p.get("iteration") or 0) >= 3):
                if phase == "start-up":
                    time.sleep(0.5)
                return j
        time.sleep(0.05)
    return None


def _next_target(srv: Server, tok: str, spared: set[int], phase: str) -> dict | None:
    """The next running job to kill in `phase` (_running); None when no job is left queued or
    running (the kills have run out of jobs: said)."""
    while (target := _running(srv, tok, spared, phase)) is None:
        counts = call_json(srv.url + "/api/jobs?limit=1", token=tok)[1]["counts"]
        if counts["queued"] + counts["running"] == 0:
            print("  (ran out of jobs before every kill was made)")
            return None
    return target


def faults(args: argparse.Namespace, work: Path) -> None:
    n = 2 * args.worker_kills + 4 * args.server_kills + 10   # each kill spares the jobs it hit, and waits for a phase
    jobs = [simulate(work / f"cal{i}", "prism-calibration", i) for i in range(n)]
    srv = Server(work / "svc", workers=args.workers)
    try:
        srv.start()
        tok = srv.token("alice", "submitter")
        ids = [call_json(srv.url + "/api/jobs", token=tok, body=archive(j))[1]["id"] for j in jobs]
        killed_jobs: set[int] = set()
        kills: list[tuple[int, int]] = []                 # (job, attempt) under which a worker was killed
        restarts: list[list[tuple[int, int]]] = []        # the (job, attempt)s running when the server was killed
        worker_kills = server_kills = 0
        t0 = time.perf_counter()
        phases = ("start-up", "solve", "writing")      # where in the run each kill lands, in turn
        phase_of: dict[tuple[int, int], str] = {}
        while worker_kills < args.worker_kills:
            phase = phases[worker_kills % 3]
            target = _next_target(srv, tok, killed_jobs, phase)
            if target is None:
                break
            try:
                os.kill(worker_of(srv, target["id"], target["attempt"]), signal.SIGKILL)
            except (ProcessLookupError, FileNotFoundError, OSError):
                continue                                # it ended first
            killed_jobs.add(target["id"])
            kills.append((target["id"], target["attempt"]))
            phase_of[kills[-1]] = phase
            worker_kills += 1
        while server_kills < args.server_kills:
            phase = phases[server_kills % 3]
            target = _next_target(srv, tok, killed_jobs, phase)
            if target is None:
                break
            running = call_json(srv.url + "/api/jobs?state=running", token=tok)[1]["jobs"]
            restarts.append([(j["id"], j["attempt"]) for j in running])
            killed_jobs.update(j["id"] for j in running)
            phase_of[(target["id"], target["attempt"])] = phase
            srv.kill()
            server_kills += 1
            srv.start()
        final = [wait_state(srv, tok, i, timeout=900) for i in ids]
        wall = time.perf_counter() - t0
        runs = complete_runs(srv.data / "history.sqlite")
        with sqlite3.connect(srv.data / "history.sqlite") as con:
            pending = con.execute("SELECT count(*) FROM runs WHERE status = 'pending'").fetchone()[0]
        done = {str(srv.data / "jobs" / str(d["id"]) / f"attempt-{d['attempt']}" / "result")
                for d in final if d["state"] == "done"}
        partial = []
        for d in final:
            for a in (srv.data / "jobs" / str(d["id"])).glob("attempt-*"):
                if (a / "result").exists() and str(a / "result") not in done:
                    partial.append(str(a / "result"))
                partial += [str(p) for p in a.iterdir() if p.name.startswith(".")]
        partial += [r[1] for r in runs if r[1] not in done]
        _, listed = call_json(srv.url + "/api/jobs", token=tok)
        stuck = [j["id"] for j in listed["jobs"] if j["state"] in ("queued", "running")]
        print(f"faults: {len(ids)} calibration jobs, {args.workers} workers; {worker_kills} workers killed (SIGKILL) "
              f"under a running job, {server_kills} server kills (SIGKILL) and restarts; {wall:.0f} s")
        print(f"  final states: done {sum(d['state'] == 'done' for d in final)}, failed "
              f"{sum(d['state'] == 'failed' for d in final)}; retried after a worker death "
              f"{sum(d['worker_failures'] > 0 for d in final)}, taken up after a restart "
              f"{sum('restart' in (d['message'] or '') for d in final)}")
        print(f"  lost {len([d for d in final if d['state'] not in ('done', 'failed')])}, partial results "
              f"{len(partial)}, stuck {len(stuck)}, duplicate history records {len(runs) - len(set(r[1] for r in runs))}, "
              f"history records {len(runs)} for {len(done)} done jobs, pending rows left {pending}")
        by_id = {d["id"]: d for d in final}
        retried = sum(by_id[j]["worker_failures"] == 1 for j, _ in kills)
        finished_first = [(j, a) for j, a in kills if by_id[j]["worker_failures"] == 0]
        print(f"  worker kills in the {', '.join(f'{p} {sum(v == p for k, v in phase_of.items() if k in kills)}' for p in phases)}"
              f" of their runs; server kills in the {', '.join(f'{p} {sum(v == p for k, v in phase_of.items() if k not in kills)}' for p in phases)}")
        print(f"  worker kills: {retried} of {len(kills)} killed jobs retried once"
              + (f"; {len(finished_first)} had completed their run before the kill reached it (done in the killed "
                 f"attempt: {all(by_id[j]['attempt'] == a for j, a in finished_first)})" if finished_first else ""))
        for k, running in enumerate(restarts, 1):
            print(f"  server kill {k}: running " + (", ".join(
                f"job {j} attempt {a} -> {by_id[j]['state']} in attempt {by_id[j]['attempt']}" for j, a in running)
                or "nothing (between two jobs)"))
        for p in partial[:5]:
            print("   partial:", p)
        for d in final:
            if d["state"] == "failed":
                print(f"   job {d['id']} failed: {d['message']}")
    finally:
        srv.close()


# ---------------------------------------------------------------------------- security

def _tar(members: list[tuple[str, bytes | None, bytes]]) -> bytes:
    """A tar.gz of (name, type, data) members (type None: a regular file)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as t:
        for name, kind, data in members:
            info = tarfile.TarInfo(name)
            if kind is None:
                info.size = len(data)
                t.addfile(info, io.BytesIO(data))
            else:
                info.type = kind
                info.linkname = data.decode()
                if kind in (tarfile.CHRTYPE, tarfile.BLKTYPE):
                    info.devmajor, info.devminor = 1, 3
                t.addfile(info)
    return buf.getvalue()


def _zip(members: list[tuple[str, bytes]]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members:
            z.writestr(name, data)
    return buf.getvalue()


def _zip_bomb() -> bytes:
    """A zip of one 4 GiB member of zeros (about 4 MB), written as a stream."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("job.toml", "kind = 'calibration'\n")
        with z.open("dem.tif", "w", force_zip64=True) as f:
            block = bytes(1 << 20)
            for _ in range(4096):
                f.write(block)
    return buf.getvalue()


def _raw(port: int, data: bytes) -> str:
    """The status line of the answer to raw bytes sent on a new connection."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(data)
        try:
            answer = s.recv(4096)
        except (ConnectionResetError, socket.timeout):
            return "connection closed"
    return answer.split(b"\r\n", 1)[0].decode("latin-1") or "connection closed"


def _job_naming(text: str, ground: str) -> bytes:
    return _tar([("job.toml", None, text.replace('file = "ground.csv"', f'file = "{ground}"', 1).encode()),
                 ("ground.csv", None, b"x")])


def security(args: argparse.Namespace, work: Path) -> None:
    job = simulate(work / "cal", "prism-calibration", 0)
    text = job.read_text()
    with Server(work / "svc", workers=1, max_upload_mb=64) as srv:
        sub, view, gone = srv.token("alice", "submitter"), srv.token("vic", "viewer"), srv.token("eve", "submitter")
        from pbcal.graphs.service.tokens import remove_token
        remove_token(srv.data, "eve")
        good = archive(job)
        status, first = call_json(srv.url + "/api/jobs", token=sub, body=good)
        assert status == 201, first
        wait_state(srv, sub, first["id"], timeout=300)
        login = call(srv.url + "/login", body=f"token={view}".encode(),
                     headers={"Content-Type": "application/x-www-form-urlencoded"})
        cookie = login[1].get("set-cookie", "").split(";")[0] if login[0] == 303 else ""
        u = srv.url
        cases: list[tuple[str, str, object]] = [
            ("GET /api/jobs, no token", "401", lambda: call(u + "/api/jobs")),
            ("GET /api/jobs, a wrong token", "401", lambda: call(u + "/api/jobs", token="pbcal_" + "A" * 43)),
            ("GET /api/jobs, a removed user's token", "401", lambda: call(u + "/api/jobs", token=gone)),
            ("GET /api/jobs, Basic credentials", "401",
             lambda: call(u + "/api/jobs", headers={"Authorization": "Basic YWxpY2U6c2VjcmV0"})),
            ("GET /api/jobs, 'Bearer' and no token", "401", lambda: call(u + "/api/jobs", headers={"Authorization": "Bearer"})),
            ("GET /api/jobs?token=..., the token in the URL", "401", lambda: call(u + f"/api/jobs?token={sub}")),
            ("GET /api/jobs, a forged session cookie", "401",
             lambda: call(u + "/api/jobs", headers={"Cookie": "pbcal_session=forged"})),
            ("POST /api/jobs as a viewer", "403", lambda: call(u + "/api/jobs", token=view, body=good)),
            ("POST /api/jobs with a viewer's dashboard session", "401",
             lambda: call(u + "/api/jobs", body=good, headers={"Cookie": cookie})),
            ("archive: member ../../etc/cron.d/x", "422", lambda: call(u + "/api/jobs", token=sub, body=_zip(
                [("job.toml", text.encode()), ("../../etc/cron.d/x", b"* * * * * root id")]))),
            ("archive: member /etc/passwd (absolute)", "422", lambda: call(u + "/api/jobs", token=sub, body=_tar(
                [("job.toml", None, text.encode()), ("/etc/passwd", None, b"root::0:0")]))),
            ("archive: a symbolic link to /etc/passwd", "422", lambda: call(u + "/api/jobs", token=sub, body=_tar(
                [("job.toml", None, text.encode()), ("ground.csv", tarfile.SYMTYPE, b"/etc/passwd")]))),
            ("archive: a hard link to /etc/shadow", "422", lambda: call(u + "/api/jobs", token=sub, body=_tar(
                [("job.toml", None, text.encode()), ("ground.csv", tarfile.LNKTYPE, b"/etc/shadow")]))),
            ("archive: a character device (/dev/null's numbers)", "422", lambda: call(u + "/api/jobs", token=sub, body=_tar(
                [("job.toml", None, text.encode()), ("dev", tarfile.CHRTYPE, b"")]))),
            ("archive: a FIFO", "422", lambda: call(u + "/api/jobs", token=sub, body=_tar(
                [("job.toml", None, text.encode()), ("fifo", tarfile.FIFOTYPE, b"")]))),
            ("archive: a zip bomb (4 GiB of zeros in 4 MB)", "422", lambda: call(u + "/api/jobs", token=sub,
                                                                                 body=_zip_bomb())),
            ("archive: a gzip bomb (tar.gz, 2 GiB in 2 MB)", "422", lambda: call(u + "/api/jobs", token=sub,
                                                                                body=_gzip_bomb())),
            ("archive: a member name with NUL (a\\0b)", "422", lambda: call(u + "/api/jobs", token=sub, body=_zip(
                [("job.toml", text.encode()), ("a\x01b", b"x")]).replace(b"a\x01b", b"a\x00b"))),
            ("archive: two job files", "422", lambda: call(u + "/api/jobs", token=sub, body=_zip(
                [("job.toml", text.encode()), ("job.json", b"{}")]))),
            ("job naming /etc/passwd", "422", lambda: call(u + "/api/jobs", token=sub, body=_job_naming(text, "/etc/passwd"))),
            ("job naming ../../../etc/passwd", "422",
             lambda: call(u + "/api/jobs", token=sub, body=_job_naming(text, "../../../etc/passwd"))),
            ("job naming ~/.ssh/id_rsa", "422", lambda: call(u + "/api/jobs", token=sub, body=_job_naming(text, "~/.ssh/id_rsa"))),
            ("job naming /proc/self/environ", "422",
             lambda: call(u + "/api/jobs", token=sub, body=_job_naming(text, "/proc/self/environ"))),
            ("an upload declaring 1 GiB (Content-Length)", "413", lambda: _raw(srv.port, (
                f"POST /api/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {sub}\r\nContent-Length: {1 << 30}\r\n\r\n"
            ).encode())),
            ("an upload of 65 MiB, chunked (no length)", "413", lambda: call(u + "/api/jobs", token=sub,
                                                                            body=_chunks(65 << 20))),
            ("Content-Length: -1", "400", lambda: _raw(srv.port, (
                f"POST /api/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {sub}\r\nContent-Length: -1\r\n\r\n"
            ).encode())),
            ("malformed JSON as a job (Content-Type: application/json)", "422", lambda: call(
                u + "/api/jobs", token=sub, body=b'{"kind": "calibration", ', headers={"Content-Type": "application/json"})),
            ("an empty body", "422", lambda: call(u + "/api/jobs", token=sub, body=b"")),
            ("malformed login form (not urlencoded)", "400", lambda: call(u + "/login", body=b"\xff\xfe{]",
                                                                           headers={"Content-Type": "text/plain"})),
            ("a login form of 100 KB", "413", lambda: call(u + "/login", body=b"token=" + b"a" * 100_000)),
            ("login with a wrong token", "401", lambda: call(u + "/login", body=b"token=pbcal_nope")),
            ("a URL of 100 KB", "414", lambda: call(u + "/api/jobs/" + "a" * 100_000, token=view)),
            ("a header of 100 KB", "431", lambda: call(u + "/api/jobs", token=view, headers={"X-Junk": "a" * 100_000})),
            ("GET /api/jobs/1/files/..%2F..%2Fjob%2Fjob.toml", "404",
             lambda: call(u + f"/api/jobs/{first['id']}/files/..%2F..%2Fjob%2Fjob.toml", token=view)),
            ("GET /api/jobs/1/files/%2Fetc%2Fpasswd", "404",
             lambda: call(u + f"/api/jobs/{first['id']}/files/%2Fetc%2Fpasswd", token=view)),
            ("GET /api/jobs/1/files/.pbcal-manifest.json (hidden)", "404",
             lambda: call(u + f"/api/jobs/{first['id']}/files/.pbcal-manifest.json", token=view)),
            ("GET /api/jobs/abc", "400", lambda: call(u + "/api/jobs/abc", token=view)),
            ("GET /api/jobs/99999999999999999999999", "4xx", lambda: call(u + "/api/jobs/99999999999999999999999",
                                                                         token=view)),
            ("GET /api/jobs?state=running' OR '1'='1", "400",
             lambda: call(u + "/api/jobs?state=running%27%20OR%20%271%27=%271", token=view)),
            ("GET /api/sensors/x' OR '1'='1/runs (SQL in a sensor)", "404",
             lambda: call(u + "/api/sensors/x%27%20OR%20%271%27=%271/runs", token=view)),
            ("GET /api/sensors/prism-nadir/runs?alpha=nan", "400",
             lambda: call(u + "/api/sensors/prism-nadir/runs?alpha=nan", token=view)),
            ("DELETE /api/jobs", "405", lambda: call(u + "/api/jobs", method="DELETE", token=sub)),
            ("GET /api/users as a submitter (admins only)", "403", lambda: call(u + "/api/users", token=sub)),
            ("garbage instead of HTTP", "400", lambda: _raw(srv.port, b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\r\n\r\n")),
            ("the Dask scheduler reached without its TLS certificate", "refused", lambda: _dask_plain(srv)),
        ]
        rows = []
        for what, expected, send in cases:
            try:
                got = send()
            except OSError as exc:                      # the server closed the connection
                got = f"connection closed ({type(exc).__name__})"
            if isinstance(got, tuple):
                status, headers, body = got
                try:
                    said = json.loads(body).get("error", "")
                except (ValueError, AttributeError):
                    said = body[:80].decode("utf-8", "replace").replace("\n", " ")
                shown = f"{status} {said}"
                ok = (str(status) == expected or (expected == "4xx" and 400 <= status < 500))
            else:
                shown = str(got)
                ok = expected in shown or (expected == "4xx" and shown[9:10] == "4")
            rows.append((what, expected, shown[:150], ok))
        alive = call(u + "/api/jobs", token=view)[0] == 200
        print(f"security: {len(rows)} hostile requests; as expected {sum(r[3] for r in rows)}; the server still "
              f"answers: {alive}; the tokens in its log: {any(t in srv.log() for t in (sub, view, gone))}")
        print("| # | request | expected | got |\n|---|---|---|---|")
        for i, (what, expected, shown, ok) in enumerate(rows, 1):
            print(f"| {i} | {what} | {expected} | {shown.replace('|', '/')}{'' if ok else ' **(unexpected)**'} |")


def _gzip_bomb() -> bytes:
    """A tar.gz of a job file and a 2 GiB member of zeros, compressed as a stream (about 2 MB)."""
    z = zlib.compressobj(9, zlib.DEFLATED, 31)                  # 31: the gzip format
    job = tarfile.TarInfo("job.toml")
    dem = tarfile.TarInfo("dem.tif")
    dem.size = 2 << 30
    parts = [z.compress(job.tobuf(format=tarfile.GNU_FORMAT)), z.compress(dem.tobuf(format=tarfile.GNU_FORMAT))]
    block = bytes(1 << 20)
    parts += [z.compress(block) for _ in range(2048)]
    parts += [z.compress(bytes(1024)), z.flush()]
    return b"".join(parts)


def _chunks(n: int):
    """`n` bytes as an iterable (urllib then sends them chunked, without a length)."""
    block = bytes(1 << 20)
    return (block for _ in range(n >> 20))


def _dask_plain(srv: Server) -> str:
    """Reach the ports of the server's Dask cluster (every listening port of the server process
    but its HTTP one) as another local user could: a TLS handshake without the cluster's
    certificate, then a Dask message."""
    import psutil
    import ssl
    proc = psutil.Process(srv.proc.pid)
    connections = proc.net_connections("tcp") if hasattr(proc, "net_connections") else proc.connections("tcp")
    ports = sorted({c.laddr.port for c in connections if c.status == "LISTEN" and c.laddr.port != srv.port})
    ctx = ssl.create_default_context()
    ctx.check_hostname, ctx.verify_mode = False, ssl.CERT_NONE
    got = []
    for port in ports:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=5) as raw:
                with ctx.wrap_socket(raw) as tls:
                    tls.sendall(b"\x00" * 64)
                    answer = tls.recv(64)
                    got.append(f"{port}: answered {answer[:16]!r}" if answer else f"{port}: closed")
        except (ssl.SSLError, OSError) as exc:
            got.append(f"{port}: {type(exc).__name__}")
    return f"refused on {len(ports)} ports ({'; '.join(got)})"


# ---------------------------------------------------------------------------- screenshot

def screenshot(args: argparse.Namespace, work: Path) -> None:
    from browser import Page
    jobs = [simulate(work / f"cal{i}", "prism-calibration", i) for i in range(3)]
    with Server(work / "svc", workers=2) as srv:
        alice, bob, vic = srv.token("alice", "submitter"), srv.token("bob", "submitter"), srv.token("vic", "viewer")
        for job, who in zip(jobs, (alice, bob, alice)):
            status, doc = call_json(srv.url + "/api/jobs", token=who, body=archive(job))
            wait_state(srv, who, doc["id"], timeout=300)
        with Page(width=1300) as page:
            page.navigate(srv.url + "/")
            page.evaluate(f"document.querySelector('#token').value = {json.dumps(vic)}; "
                          "document.querySelector('form').submit()", loads=True)
            deadline = time.monotonic() + 60
            while not page.evaluate("[...document.images].every(i => i.complete && i.naturalWidth > 0)"):
                if time.monotonic() > deadline:
                    raise TimeoutError("the drift plot did not load")
                time.sleep(0.2)
            png = page.screenshot()
            errors = page.errors()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(png)
    print(f"screenshot: {out} ({len(png)} bytes); page errors: {errors or 'none'}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="part", required=True)
    lo = sub.add_parser("load")
    lo.add_argument("--clients", type=int, default=20)
    lo.add_argument("--jobs", type=int, default=60)
    lo.add_argument("--workers", type=int, default=2)
    co = sub.add_parser("concurrency")
    co.add_argument("--processes", type=int, default=10)
    co.add_argument("--runs", type=int, default=20)
    fa = sub.add_parser("faults")
    fa.add_argument("--worker-kills", type=int, default=10)
    fa.add_argument("--server-kills", type=int, default=5)
    fa.add_argument("--workers", type=int, default=2)
    sub.add_parser("security")
    sc = sub.add_parser("screenshot")
    sc.add_argument("--out", default=str(ROOT / "docs" / "img" / "dashboard.png"))
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix=f"pbcal-bench-{args.part}-") as work:
        {"load": load, "concurrency": concurrency, "faults": faults, "security": security,
         "screenshot": screenshot}[args.part](args, Path(work))


if __name__ == "__main__":
    main()
