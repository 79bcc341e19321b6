"""The HTTP interface of ``pbcal serve`` (issue 26), on FastAPI: the API under /api/ and the
dashboard under /.

Every request needs a user: an API token (graphs.service.tokens) as ``Authorization: Bearer
TOKEN``, or, for the dashboard's pages and what they load (GET only), the session cookie the
login form sets. No user: 401; a user whose role does not allow it: 403 (viewer: read;
submitter: also submit). A token is never logged, never put in a URL and never echoed.

    POST /api/jobs                        body: the job's folder as a zip or tar(.gz) archive -> 201 {status}
    GET  /api/jobs[?state=S&limit=N]      {"jobs": [status, ...], "counts": {state: n}}, newest first (N <= 1000)
    GET  /api/jobs/ID                     status: state, attempt, progress {iteration, cost, lambda, seconds},
                                          message, run_id, files
    GET  /api/jobs/ID/result              the result folder, tar.gz
    GET  /api/jobs/ID/files/NAME          one file of it: report.html, results.json, points.csv, a plot ...
    GET  /api/sensors                     {"database", "sensors": {SENSOR: runs}}
    GET  /api/sensors/SENSOR/runs[?against=RUN&alpha=A]
                                          `pbcal history SENSOR --json` (graphs.history.store.history_json),
                                          and "submitted_by": {run id: user} of the runs the service ran
    GET  /api/sensors/SENSOR/plot.png     the parameters over the runs (graphs.history.plot)
    GET  /api/whoami                      {"name", "role"}
    GET  /api/users                       admin: {"users": [{name, role, created}]} (never a token or its digest)
    GET  /          POST /login  POST /logout        the dashboard (graphs.service.dashboard)

Errors are JSON {"error": one line}: 400 a malformed request, 401, 403, 404 an unknown job,
file or sensor, 503 the history or the token file unreadable now, 413 a body over the upload limit (said before it is read when the request
declares its length), 414 a URL over 8 KiB, 431 headers over 16 KiB, 422 a job ``pbcal run`` would refuse (its message) or an archive the
service refuses (graphs.service.archive), 500 a bug (logged, not shown).
"""

from __future__ import annotations

import logging
import secrets
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from ..history.schema import HistoryError
from ..history.store import history_json, sensor_history
from ..output.messages import one_line
from .dashboard import dashboard_page, login_page
from .jobs import STATES
from .server import JobNotFound, JobRefused, Service
from .tokens import Principal, TokenStoreError, authenticate, list_tokens

SESSION_COOKIE = "pbcal_session"
SESSION_S = 12 * 3600
PLOTS_KEPT = 64
MAX_TARGET_BYTES = 8192            # a request's path and query
MAX_HEADER_BYTES = 16384           # all its header names and values
MAX_LISTED = 1000                  # jobs in one answer of GET /api/jobs
VALIDATIONS = 2                    # submissions unpacked and validated at once (the others wait their turn)
log = logging.getLogger("pbcal.serve")


class Refused(Exception):
    """An HTTP error answer: status and one line."""

    def __init__(self, status: int, message: str) -> None:
        self.status, self.message = status, message


class Sessions:
    """The dashboard's login sessions: random ids -> (token, expiry), in memory (a restarted
    server asks for the token again). A session is its token: each request checks the token
    again (graphs.service.tokens.authenticate), so that a token removed, or a role changed, is
    so for its sessions at once."""

    def __init__(self, data: Path) -> None:
        self.data = data
        self.held: dict[str, tuple[str, float]] = {}
        self.lock = threading.Lock()

    def open(self, token: str) -> str:
        sid = secrets.token_urlsafe(32)
        with self.lock:
            now = time.monotonic()
            self.held = {k: v for k, v in self.held.items() if v[1] > now}
            self.held[sid] = (token, now + SESSION_S)
        return sid

    def user(self, sid: str | None) -> Principal | None:
        with self.lock:
            got = self.held.get(sid or "")
        return authenticate(self.data, got[0]) if got and got[1] > time.monotonic() else None

    def close(self, sid: str | None) -> None:
        with self.lock:
            self.held.pop(sid or "", None)


def create_app(service: Service) -> FastAPI:
    """The application serving `service`, which its caller starts and closes (graphs.cli.service)."""
    sessions = Sessions(service.config.data)
    validating = threading.BoundedSemaphore(VALIDATIONS)   # submissions unpacked and validated at once
    plot_lock = threading.Lock()                        # matplotlib's pyplot is not thread-safe
    plots: dict[tuple[str, tuple[int, ...]], bytes] = {}  # the drift plots drawn, by sensor and its runs

    app = FastAPI(title="pbcal", docs_url=None, redoc_url=None, openapi_url=None)

    def user(request: Request, role: str, cookie: bool = True) -> Principal:
        header = request.headers.get("authorization")
        if header is not None:
            scheme, _, token = header.partition(" ")
            who = authenticate(service.config.data, token.strip()) if scheme.lower() == "bearer" else None
            if who is None:
                raise Refused(401, "the token is not valid (Authorization: Bearer TOKEN; pbcal serve token add)")
        else:
            who = sessions.user(request.cookies.get(SESSION_COOKIE)) if cookie else None
            if who is None:
                raise Refused(401, "no token: send Authorization: Bearer TOKEN (pbcal serve token add NAME)"
                              + ("" if cookie else "; a dashboard session does not submit"))
        if not who.may(role):
            raise Refused(403, f"{who.name} is a {who.role}: this needs the role {role} or above")
        return who

    @app.exception_handler(Refused)
    async def refused(request: Request, exc: Refused) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse({"error": exc.message}, exc.status, headers=headers)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def bad_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(x) for x in first.get("loc", ()))
        return JSONResponse({"error": f"{where}: {first.get('msg', 'invalid request')}"}, 400)

    @app.exception_handler(JobNotFound)
    async def not_found(request: Request, exc: JobNotFound) -> JSONResponse:
        return JSONResponse({"error": str(exc)}, 404)

    @app.exception_handler(HistoryError)
    async def history_down(request: Request, exc: HistoryError) -> JSONResponse:
        return JSONResponse({"error": f"the history cannot be read now: {one_line(exc)}"}, 503)

    @app.exception_handler(TokenStoreError)
    async def tokens_down(request: Request, exc: TokenStoreError) -> JSONResponse:
        log.error("the token file cannot be read: %s", one_line(exc))
        return JSONResponse({"error": "the service's token file cannot be read (see the server's log)"}, 503)

    @app.exception_handler(Exception)
    async def internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("internal error answering %s %s", request.method, request.url.path)
        return JSONResponse({"error": "internal error of the service (logged on the server)"}, 500)

    @app.middleware("http")
    async def headers(request: Request, call_next: Callable[[Request], Any]) -> Response:
        target = len(request.scope.get("raw_path") or b"") + len(request.scope.get("query_string") or b"")
        if target > MAX_TARGET_BYTES:
            response: Response = JSONResponse({"error": f"the URL is longer than {MAX_TARGET_BYTES} bytes"}, 414)
        elif sum(len(k) + len(v) for k, v in request.scope["headers"]) > MAX_HEADER_BYTES:
            response = JSONResponse({"error": f"the headers hold more than {MAX_HEADER_BYTES} bytes"}, 431)
        else:
            response = await call_next(request)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "same-origin")     # no-referrer: a form sends Origin: null
        response.headers.setdefault("Content-Security-Policy",
                                    "default-src 'none'; img-src 'self' data:; style-src 'unsafe-inline'; "
                                    "form-action 'self'; frame-ancestors 'none'")
        return response

    # ------------------------------------------------------------------ jobs

    @app.post("/api/jobs", status_code=201)
    async def submit(request: Request) -> JSONResponse:
        who = user(request, "submitter", cookie=False)
        limit = service.config.max_upload_bytes
        declared = request.headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            raise Refused(413 if declared.isdigit() else 400, f"the archive may hold at most {limit} bytes"
                          if declared.isdigit() else "Content-Length is not a number")
        upload = service.upload()                       # the body goes to disk, not to memory
        path = Path(upload.name)
        try:
            with upload:
                size = 0
                try:
                    async for chunk in request.stream():
                        size += len(chunk)
                        if size > limit:
                            raise Refused(413, f"the archive may hold at most {limit} bytes")
                        upload.write(chunk)
                except ClientDisconnect:
                    raise Refused(400, "the client went away before the archive had arrived") from None
            if size == 0:
                raise Refused(422, "the request has no body: send the job's folder as a zip or tar archive")
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        def validated() -> dict[str, Any]:
            with validating:
                return service.submit(who.name, path)
        try:
            status = await run_in_threadpool(validated)
        except JobRefused as exc:
            raise Refused(422, str(exc)) from None
        except ValueError as exc:                     # the archive refused (ArchiveRefused), named
            raise Refused(422, f"pbcal: error: {one_line(exc)}") from None
        return JSONResponse(status, 201, headers={"Location": f"/api/jobs/{status['id']}"})

    @app.get("/api/jobs")
    def jobs(request: Request, state: str | None = None, limit: int = MAX_LISTED) -> dict[str, Any]:
        user(request, "viewer")
        if state is not None and state not in STATES:
            raise Refused(400, f"state: one of {', '.join(STATES)}, not {state[:40]!r}")
        if not 1 <= limit <= MAX_LISTED:
            raise Refused(400, f"limit: from 1 to {MAX_LISTED}")
        rows = service.store.list((state,) if state else STATES, limit)
        return {"jobs": [service.status_of(r) for r in rows], "counts": service.store.counts()}

    @app.get("/api/jobs/{job_id}")
    def job(request: Request, job_id: int) -> dict[str, Any]:
        user(request, "viewer")
        return service.status(job_id)

    @app.get("/api/jobs/{job_id}/result")
    def result(request: Request, job_id: int) -> Response:
        user(request, "viewer")
        spool = tempfile.SpooledTemporaryFile(max_size=64 << 20)
        try:
            service.result_archive(job_id, spool)
        except BaseException:
            spool.close()
            raise
        spool.seek(0)

        def chunks() -> Iterator[bytes]:
            with spool:
                while block := spool.read(1 << 20):
                    yield block
        return StreamingResponse(chunks(), media_type="application/gzip", headers={
            "Content-Disposition": f'attachment; filename="job-{job_id}.tar.gz"'})

    @app.get("/api/jobs/{job_id}/files/{name}")
    def result_file(request: Request, job_id: int, name: str) -> FileResponse:
        user(request, "viewer")
        path = service.result_file(job_id, name)
        # a report opened from the service shows its own plots, and runs nothing
        return FileResponse(path, headers={"Content-Security-Policy": "sandbox; default-src 'none'; img-src 'self'; "
                                           "style-src 'unsafe-inline'"})

    # ------------------------------------------------------------------ history

    def history_of(sensor: str, against: int | None, alpha: float) -> dict[str, Any]:
        if not 0 < alpha < 1:
            raise Refused(400, f"alpha must lie in (0, 1), got {alpha}")
        if against is not None and not 0 < against < 2 ** 63:
            raise Refused(404, f"no run {against} of {sensor[:100]}")
        if sensor not in service.history.sensors():         # HistoryError here: the history unreachable, 503
            raise Refused(404, f"no calibration run of sensor {sensor[:100]!r} in the history")
        try:
            return sensor_history(service.history, sensor, against, alpha)
        except HistoryError as exc:                           # a run not of this sensor, or the latest itself
            raise Refused(404, one_line(exc)) from None

    @app.get("/api/sensors")
    def sensors(request: Request) -> dict[str, Any]:
        user(request, "viewer")
        return {"database": service.history.name, "sensors": service.history.sensors()}

    @app.get("/api/sensors/{sensor}/runs")
    def runs(request: Request, sensor: str, against: int | None = None, alpha: float = 0.05) -> dict[str, Any]:
        user(request, "viewer")
        doc = history_json(history_of(sensor, against, alpha))
        owners = service.store.owners_of_runs()
        doc["submitted_by"] = {str(r["id"]): owners[r["id"]] for r in doc["runs"] if r["id"] in owners}
        return doc

    @app.get("/api/sensors/{sensor}/plot.png")
    def plot(request: Request, sensor: str) -> Response:
        user(request, "viewer")
        from ..history.plot import history_figure
        doc = history_of(sensor, None, 0.05)
        key = (sensor, tuple(r["id"] for r in doc["runs"]))        # a new run of the sensor makes a new plot
        with plot_lock:
            png = plots.get(key)
            if png is None:
                png = history_figure(doc["runs"], list(doc["latest_run"]["parameters"]), "png")
                if len(plots) >= PLOTS_KEPT:
                    plots.clear()
                plots[key] = png
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    @app.get("/api/users")
    def users(request: Request) -> dict[str, Any]:
        user(request, "admin")
        return {"users": list_tokens(service.config.data)}

    @app.get("/api/whoami")
    def whoami(request: Request) -> dict[str, str]:
        who = user(request, "viewer")
        return {"name": who.name, "role": who.role}

    # ------------------------------------------------------------------ dashboard

    @app.get("/", response_class=HTMLResponse, response_model=None)
    def dashboard(request: Request) -> Response:
        who = sessions.user(request.cookies.get(SESSION_COOKIE))
        if who is None:
            return HTMLResponse(login_page(None))
        return HTMLResponse(dashboard_page(service, who))

    @app.post("/login", response_model=None)
    async def login(request: Request) -> Response:
        body = await request.body()
        if len(body) > 4096:
            raise Refused(413, "a login form holds a token, not this much")
        try:
            form = urllib.parse.parse_qs(body.decode("ascii"), strict_parsing=True, max_num_fields=4)
        except (UnicodeDecodeError, ValueError):
            return HTMLResponse(login_page("the form could not be read"), 400)
        origin = request.headers.get("origin")
        if origin is not None and urllib.parse.urlsplit(origin).netloc != request.headers.get("host"):
            raise Refused(403, "a login from another site's page is refused")
        token = (form.get("token") or [""])[0].strip()
        who = authenticate(service.config.data, token)
        if who is None:
            return HTMLResponse(login_page("that token is not valid"), 401)
        response = RedirectResponse("/", 303)
        response.set_cookie(SESSION_COOKIE, sessions.open(token), max_age=SESSION_S, httponly=True, samesite="strict",
                            path="/")
        log.info("dashboard login of %s (%s)", who.name, who.role)
        return response

    @app.post("/logout", response_model=None)
    def logout(request: Request) -> Response:
        sessions.close(request.cookies.get(SESSION_COOKIE))
        response = RedirectResponse("/", 303)
        response.delete_cookie(SESSION_COOKIE, path="/")
        return response

    return app
