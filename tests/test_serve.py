"""pbcal serve end to end (issue 26): a real server process on 127.0.0.1 with a LocalCluster of
Dask workers, real HTTP, the client commands, the dashboard in headless Chromium, a worker
killed under a run and a server killed and restarted (tests/service.py starts them)."""

import io
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tarfile
import time
import zipfile

import pytest

from service import Server, call, call_json, free_port, wait_state, worker_of

PBCAL = [sys.executable, "-m", "pbcal.graphs.cli"]
pytestmark = pytest.mark.xdist_group("serve")        # one worker: the module's server is started once (the slow
                                                     # tests with servers of their own: group serve-faults)


def simulate(folder, scenario="prism-calibration", seed=0):
    from pbcal.graphs.experiments.simulate import SIMULATED_JOBS
    folder.mkdir(parents=True)
    SIMULATED_JOBS[scenario](str(folder), seed)
    return folder / "job.toml"


def archive(folder):
    from pbcal.graphs.service.client import pack_job
    return pack_job(folder / "job.toml")


def pbcal(*args, env=None, cwd=None):
    return subprocess.run([*PBCAL, *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd,
                          env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A server of two workers, its tokens (alice and bob submit, vic views, root administers) and three job
    folders."""
    root = tmp_path_factory.mktemp("service")
    srv = Server(root / "svc", workers=2, max_upload_mb=1)
    tokens = {name: srv.token(name, role) for name, role in
              (("alice", "submitter"), ("bob", "submitter"), ("vic", "viewer"), ("root", "admin"))}
    jobs = {"calibration": simulate(root / "cal"), "orientation": simulate(root / "ori", "prism"),
            "calibration-2": simulate(root / "cal2", seed=1)}
    with srv:
        yield srv, tokens, jobs, root


def test_who_may_do_what(served):
    srv, tok, jobs, _ = served
    status, headers, body = call(srv.url + "/api/jobs")
    assert status == 401 and headers.get("www-authenticate") == "Bearer" and "no token" in json.loads(body)["error"]
    assert call(srv.url + "/api/jobs", token="pbcal_" + "x" * 43)[0] == 401
    assert call(srv.url + "/api/jobs", headers={"Authorization": "Basic YWxpY2U6eA=="})[0] == 401
    assert call(srv.url + "/api/jobs", token=tok["vic"])[0] == 200
    status, doc = call_json(srv.url + "/api/jobs", token=tok["vic"], body=archive(jobs["calibration"].parent))
    assert status == 403 and "vic is a viewer" in doc["error"]
    assert call_json(srv.url + "/api/whoami", token=tok["bob"]) == (200, {"name": "bob", "role": "submitter"})
    assert call(srv.url + "/api/users", token=tok["bob"])[0] == 403
    status, doc = call_json(srv.url + "/api/users", token=tok["root"])
    assert status == 200 and {u["name"]: u["role"] for u in doc["users"]}["vic"] == "viewer"
    assert not any(t in json.dumps(doc) for t in tok.values())
    assert call(srv.url + "/api/jobs/" + "9" * 9000, token=tok["vic"])[0] == 414
    assert call(srv.url + "/api/jobs", token=tok["vic"], headers={"X-Junk": "a" * 20000})[0] == 431
    assert tok["vic"] not in srv.log() and tok["alice"] not in srv.log()        # tokens never logged


def naming(job, folder, ground):
    """A copy of `job`'s folder in `folder` whose job file names `ground` as its ground control file."""
    shutil.copytree(job.parent, folder)
    text = (folder / "job.toml").read_text()
    (folder / "job.toml").write_text(text.replace('file = "ground.csv"', f'file = "{ground}"', 1))
    return text


def test_one_server_per_data_folder(served):
    srv, *_ = served
    second = pbcal("serve", "--data", srv.data, "--port", free_port())
    assert second.returncode == 2
    assert second.stderr.strip() == (f"pbcal: error: {srv.data}: another pbcal serve (pid {srv.proc.pid}) serves this "
                                     f"data folder; stop it or give another --data")


def test_a_bad_job_gets_422_with_pbcal_runs_message(served, tmp_path):
    srv, tok, jobs, _ = served
    bad = tmp_path / "bad"
    naming(jobs["calibration"], bad, "missing.csv")
    run = pbcal("run", "job.toml", "--no-history", "--out", tmp_path / "out", cwd=bad)
    assert run.returncode == 2
    status, doc = call_json(srv.url + "/api/jobs", token=tok["alice"], body=archive(bad))
    assert status == 422
    # pbcal run's line, its paths named as they are inside the archive (the job's folder taken off)
    assert doc["error"] == run.stderr.strip().splitlines()[-1].replace(f"{bad}/", "")
    assert "missing.csv" in doc["error"] and str(srv.data) not in doc["error"]


def test_a_job_may_read_only_its_own_files(served, tmp_path):
    srv, tok, jobs, _ = served
    bad = tmp_path / "passwd"
    text = naming(jobs["calibration"], bad, "/etc/passwd")
    status, doc = call_json(srv.url + "/api/jobs", token=tok["alice"], body=archive(bad))
    assert status == 422 and "'/etc/passwd' is an absolute path" in doc["error"], doc
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("job.toml", text)
        z.writestr("../escape.csv", "x")
    status, doc = call_json(srv.url + "/api/jobs", token=tok["alice"], body=buf.getvalue())
    assert status == 422 and "'..'" in doc["error"]
    status, doc = call_json(srv.url + "/api/jobs", token=tok["alice"], body=b"{not json, not an archive")
    assert status == 422 and "neither a zip nor a tar archive" in doc["error"]
    with socket.create_connection(("127.0.0.1", srv.port), timeout=30) as s:     # refused before it is sent
        s.sendall(f"POST /api/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {tok['alice']}\r\n"
                  f"Content-Length: {1100 * 1024}\r\n\r\n".encode())
        answer = ""
        while "}" not in answer and (chunk := s.recv(65536)):             # the headers, then the JSON body
            answer += chunk.decode()
    assert answer.startswith("HTTP/1.1 413") and "1048576 bytes" in answer
    assert not list((srv.data / "incoming").iterdir())                       # nothing left of the refused ones


@pytest.mark.slow                                    # jobs run: the quick tier keeps the refusals only
def test_jobs_run_and_their_results_are_served(served, tmp_path):
    srv, tok, jobs, root = served
    env = {"PBCAL_SERVER": srv.url, "PBCAL_TOKEN": tok["alice"]}
    sub = pbcal("submit", jobs["calibration"], env=env)
    assert sub.returncode == 0, sub.stderr
    cal = int(sub.stdout)
    ori = int(pbcal("submit", jobs["orientation"], "--server", srv.url, "--token", tok["bob"]).stdout)
    for job_id in (cal, ori):
        st = pbcal("status", job_id, "--json", "--wait", "240", env=env)
        doc = json.loads(st.stdout)
        assert doc["state"] == "done", (doc, srv.log()[-3000:])
        assert doc["progress"]["iteration"] >= 1 and doc["progress"]["cost"] > 0
        assert {"report.html", "results.json", "points.csv"} <= set(doc["files"])
    assert json.loads(pbcal("status", cal, "--json", env=env).stdout)["run_id"] is not None
    status, results = call_json(f"{srv.url}/api/jobs/{cal}/files/results.json", token=tok["vic"])
    assert status == 200 and results["run"]["kind"] == "calibration"
    status, headers, html = call(f"{srv.url}/api/jobs/{cal}/files/report.html", token=tok["vic"])
    assert status == 200 and b"<html" in html[:500].lower() and "sandbox" in headers["content-security-policy"]
    assert call(f"{srv.url}/api/jobs/{ori}/files/points.csv", token=tok["vic"])[2].startswith(b"point_id")
    assert call(f"{srv.url}/api/jobs/{cal}/files/..%2Fjob", token=tok["vic"])[0] == 404
    assert call(f"{srv.url}/api/jobs/{cal}/files/.pbcal-manifest.json", token=tok["vic"])[0] == 404
    fetched = pbcal("fetch", cal, "-o", tmp_path / "fetched", env=env)
    assert fetched.returncode == 0, fetched.stderr
    result = srv.data / "jobs" / str(cal) / "attempt-1" / "result"
    assert sorted(p.name for p in (tmp_path / "fetched").iterdir() if not p.name.startswith(".")) == \
        sorted(p.name for p in result.iterdir() if not p.name.startswith("."))
    assert (tmp_path / "fetched" / "results.json").read_bytes() == (result / "results.json").read_bytes()
    again = pbcal("fetch", cal, "-o", tmp_path / "fetched", env=env)
    assert again.returncode == 2 and "--force" in again.stderr
    status, hist = call_json(srv.url + "/api/sensors/prism-nadir/runs", token=tok["vic"])
    assert status == 200 and results["run"]["history"]["run_id"] in [r["id"] for r in hist["runs"]]
    assert hist["submitted_by"][str(results["run"]["history"]["run_id"])] == "alice"
    assert call(srv.url + "/api/sensors/no-such-sensor/runs", token=tok["vic"])[0] == 404
    status, headers, png = call(srv.url + "/api/sensors/prism-nadir/plot.png", token=tok["vic"])
    assert status == 200 and png.startswith(b"\x89PNG")
    listed = call_json(srv.url + "/api/jobs?state=done", token=tok["vic"])[1]
    assert {cal, ori} <= {j["id"] for j in listed["jobs"]} and all(j["state"] == "done" for j in listed["jobs"])
    gone = pbcal("status", 99999, env=env)
    assert gone.returncode == 2 and "HTTP 404: no job 99999" in gone.stderr


@pytest.mark.slow                                    # jobs run: the quick tier keeps the refusals only
def test_the_history_comparison_of_two_runs(served):
    srv, tok, jobs, _ = served
    ids = [int(pbcal("submit", jobs[k], "--server", srv.url, "--token", tok["alice"]).stdout)
           for k in ("calibration", "calibration-2")]
    runs = [wait_state(srv, tok["vic"], i, timeout=240)["run_id"] for i in ids]
    status, doc = call_json(f"{srv.url}/api/sensors/prism-nadir/runs?against={runs[0]}", token=tok["vic"])
    assert status == 200 and doc["against"] == runs[0] and doc["comparison"]
    cli = pbcal("history", "prism-nadir", "--history", srv.data / "history.sqlite", "--against", runs[0], "--json")
    expected = json.loads(cli.stdout)
    assert doc["comparison"] == expected["comparison"] and doc["latest"] == expected["latest"]
    assert call(f"{srv.url}/api/sensors/prism-nadir/runs?alpha=2", token=tok["vic"])[0] == 400
    assert call(f"{srv.url}/api/sensors/prism-nadir/runs?against=99999", token=tok["vic"])[0] == 404


@pytest.mark.slow                                    # jobs run: the quick tier keeps the refusals only
def test_the_dashboard_in_chromium(served):
    from browser import Page, chromium
    if chromium() is None:
        pytest.skip("no Chromium (CI installs it: .ci/run)")
    srv, tok, jobs, _ = served
    job_id = int(pbcal("submit", jobs["calibration"], "--server", srv.url, "--token", tok["bob"]).stdout)
    run_id = wait_state(srv, tok["vic"], job_id, timeout=240)["run_id"]
    with Page() as page:
        page.navigate(srv.url + "/")
        assert page.evaluate("document.querySelector('#token') !== null")       # the login form
        page.evaluate(f"document.querySelector('#token').value = {json.dumps(tok['vic'])}; "
                      "document.querySelector('form').submit()", loads=True)
        assert page.evaluate("document.querySelector('#user').textContent") == "vic"
        assert page.evaluate(f"[...document.querySelectorAll('#jobs td')].some(td => td.textContent === '{job_id}')")
        assert page.evaluate(f"[...document.querySelectorAll('section.sensor td')].some(td => "
                             f"td.textContent === '{run_id}')")
        deadline = time.monotonic() + 60
        while not page.evaluate("[...document.querySelectorAll('img.drift')].every(i => i.complete) && "
                                "document.querySelectorAll('img.drift').length > 0"):
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert page.evaluate("[...document.querySelectorAll('img.drift')].every(i => i.naturalWidth > 100)")
        assert page.errors() == []
    with Page() as page:                                   # a wrong token: the form again, nothing else
        page.navigate(srv.url + "/")
        page.evaluate("document.querySelector('#token').value = 'pbcal_wrong'; document.querySelector('form').submit()",
                      loads=True)
        assert page.evaluate("document.querySelector('#user')") is None
        assert "not valid" in page.evaluate("document.body.textContent")


def _history_runs(path):
    with sqlite3.connect(path) as con:
        return con.execute("SELECT id, status, result_dir FROM runs ORDER BY id").fetchall()


@pytest.mark.slow
@pytest.mark.xdist_group("serve-faults")
def test_a_worker_killed_under_a_run_is_retried_once(tmp_path):
    cal, other = simulate(tmp_path / "cal"), simulate(tmp_path / "cal1", seed=1)
    with Server(tmp_path / "svc", workers=1) as srv:
        tok = srv.token("alice", "submitter")
        status, doc = call_json(srv.url + "/api/jobs", token=tok, body=archive(cal.parent))
        assert status == 201
        job_id = doc["id"]
        waiting = call_json(srv.url + "/api/jobs", token=tok, body=archive(other.parent))[1]["id"]
        wait_state(srv, tok, job_id, ("running",))
        os.kill(worker_of(srv, job_id, 1), signal.SIGKILL)
        doc = wait_state(srv, tok, job_id, timeout=240)
        assert doc["state"] == "done" and doc["worker_failures"] == 1, doc
        assert "the Dask worker running attempt 1 died; retried in attempt 2" in doc["message"]
        queued = wait_state(srv, tok, waiting, timeout=240)     # it waited at the scheduler: not the worker's
        assert queued["state"] == "done" and queued["worker_failures"] == 0 and queued["message"] is None, queued
        first = srv.data / "jobs" / str(job_id) / "attempt-1"
        assert not (first / "result").exists() and not [p for p in first.iterdir() if p.name.startswith(".")]
        runs = _history_runs(srv.data / "history.sqlite")
        assert sorted(r[2] for r in runs if r[1] == "complete") == sorted(
            str(srv.data / "jobs" / str(i) / f"attempt-{d['attempt']}" / "result") for i, d in ((job_id, doc),
                                                                                             (waiting, queued)))


@pytest.mark.slow
@pytest.mark.xdist_group("serve-faults")
def test_a_server_killed_and_restarted_takes_its_jobs_up(tmp_path):
    jobs = [simulate(tmp_path / f"cal{i}", seed=i) for i in range(2)]
    srv = Server(tmp_path / "svc", workers=1)
    try:
        srv.start()
        tok = srv.token("alice", "submitter")
        ids = [call_json(srv.url + "/api/jobs", token=tok, body=archive(j.parent))[1]["id"] for j in jobs]
        wait_state(srv, tok, ids[0], ("running",))
        srv.kill()                                        # the server only: its workers are left to notice
        srv.start()
        docs = [wait_state(srv, tok, i, timeout=300) for i in ids]
        assert [d["state"] for d in docs] == ["done", "done"], docs
        assert "interrupted by a restart of the server" in docs[0]["message"] and docs[0]["worker_failures"] == 0
        runs = _history_runs(srv.data / "history.sqlite")
        complete = sorted(r[2] for r in runs if r[1] == "complete")
        assert complete == sorted(str(srv.data / "jobs" / str(d["id"]) / f"attempt-{d['attempt']}" / "result")
                                  for d in docs)                      # each job recorded once, by its done attempt
    finally:
        srv.close()


@pytest.mark.slow
@pytest.mark.xdist_group("serve-faults")
def test_the_service_records_into_a_postgresql_history(tmp_path, postgres_url):
    cal = simulate(tmp_path / "cal")
    with Server(tmp_path / "svc", workers=1, history=postgres_url) as srv:
        tok = srv.token("alice", "submitter")
        job_id = call_json(srv.url + "/api/jobs", token=tok, body=archive(cal.parent))[1]["id"]
        doc = wait_state(srv, tok, job_id, timeout=240)
        assert doc["state"] == "done", doc
        hist = call_json(srv.url + "/api/sensors/prism-nadir/runs", token=tok)[1]
        assert doc["run_id"] in [r["id"] for r in hist["runs"]] and "***" in hist["database"]
        assert postgres_url.split("@")[0].split(":")[-1] not in srv.log()      # the password never logged
        with tarfile.open(fileobj=io.BytesIO(call(f"{srv.url}/api/jobs/{job_id}/result", token=tok)[2])) as t:
            assert f"job-{job_id}/results.json" in t.getnames()
