"""The dashboard page of ``pbcal serve`` (graphs.service.app serves it at /): the jobs by state,
and per sensor of the history its runs, who submitted them, the drift test of the latest run
against the one before (graphs.history.store.compare, the test of ``pbcal history``) and the
plot of its parameters over the runs (graphs.history.plot, as ``pbcal history --plot``).

Plain HTML rendered on the server, every value escaped, no script and nothing loaded from
outside the server (the page's Content-Security-Policy allows only its own images); it
reloads itself every REFRESH_S seconds.
"""

from __future__ import annotations

import html
import urllib.parse
from typing import TYPE_CHECKING, Any

from ..history.schema import HistoryError
from ..history.store import comparison_shown, sensor_history
from .tokens import Principal

if TYPE_CHECKING:
    from .server import Service

REFRESH_S = 10
JOBS_SHOWN = 50
STYLE = """body{font-family:sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse;margin:.5em 0 1.5em}
td,th{border:1px solid #ccc;padding:.2em .5em;font-size:90%;text-align:left}th{background:#f0f0f0}
.queued{color:#777}.running{color:#06c;font-weight:bold}.done{color:#070}.failed{color:#b00;font-weight:bold}
.sig{color:#b00;font-weight:bold}header{display:flex;justify-content:space-between;align-items:center}
img{max-width:100%;border:1px solid #ddd}"""


def _page(title: str, body: str, refresh: bool) -> str:
    meta = f'<meta http-equiv="refresh" content="{REFRESH_S}">' if refresh else ""
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">{meta}<title>{html.escape(title)}</title>'
            f'<link rel="icon" href="data:,"><style>{STYLE}</style></head><body>{body}</body></html>')


def login_page(error: str | None) -> str:
    """The login form: a token, posted to /login."""
    said = f'<p class="failed">{html.escape(error)}</p>' if error else ""
    return _page("pbcal service: sign in", f"""<h1>pbcal calibration service</h1>{said}
<form method="post" action="/login"><label>API token <input type="password" name="token" id="token" size="60"
autocomplete="off" required></label> <button type="submit" id="signin">Sign in</button></form>
<p>A token is made on the server with <code>pbcal serve token add NAME --role viewer</code>.</p>""", False)


def _cell(value: Any) -> str:
    return f"<td>{html.escape('' if value is None else str(value))}</td>"


def _jobs(service: Service) -> str:
    counts = service.store.counts()
    rows = []
    for job in service.store.list(limit=JOBS_SHOWN):
        st = service.status_of(job)
        p = st["progress"]
        progress = f"iteration {p['iteration']}, cost {p['cost']:.6g}" if p and p["cost"] is not None else ""
        report = (f'<a href="/api/jobs/{st["id"]}/files/report.html">report</a>'
                  if "report.html" in st["files"] else "")
        rows.append(f'<tr>{_cell(st["id"])}<td class="{st["state"]}">{st["state"]}</td>{_cell(st["owner"])}'
                    f'{_cell(st["kind"])}{_cell(st["job_name"])}{_cell(st["sensor"])}{_cell(st["submitted"])}'
                    f'{_cell(st["attempt"])}{_cell(progress)}{_cell(st["run_id"])}<td>{report}</td>'
                    f'{_cell(st["message"])}</tr>')
    head = ("<tr><th>job</th><th>state</th><th>submitted by</th><th>kind</th><th>name</th><th>sensor</th>"
            "<th>submitted (UTC)</th><th>attempt</th><th>progress</th><th>history run</th><th>result</th>"
            "<th>message</th></tr>")
    summary = ", ".join(f'<span class="{s}">{n} {s}</span>' for s, n in counts.items())
    return (f'<h2>Jobs</h2><p id="job-counts">{summary}</p><table id="jobs">{head}{"".join(rows)}</table>')


def _sensor(service: Service, sensor: str, owners: dict[int, str]) -> str:
    doc = sensor_history(service.history, sensor)
    runs = doc["runs"]
    rows = "".join("<tr>" + "".join(map(_cell, (r["id"], r["utc"], owners.get(r["id"], "(not through the service)"),
                                               r["job_name"], f"{r['sigma0_sq']:.4f}", r["n_obs"],
                                               len(r["parameters"])))) + "</tr>" for r in runs)
    part = [f'<section class="sensor" data-sensor="{html.escape(sensor)}"><h2>Sensor {html.escape(sensor)}: '
            f"{len(runs)} run(s)</h2><table><tr><th>run</th><th>UTC</th><th>submitted by</th><th>job</th>"
            f"<th>sigma0²</th><th>observations</th><th>parameters</th></tr>{rows}</table>"]
    if doc["comparison"] is not None:
        new, old, cmp = doc["latest_run"], doc["against_run"], doc["comparison"]
        sig = [r["name"] for r in cmp if r["significant"]]
        body = []
        for r, text in zip(cmp, comparison_shown(cmp, new)):
            cells = (*text, f"{r['z']:.2f}", f"{r['p']:.2e}")
            verdict = '<td class="sig">YES</td>' if r["significant"] else "<td>no</td>"
            body.append("<tr>" + "".join(map(_cell, cells)) + verdict + "</tr>")
        part.append(f"<h3>Drift test: run {new['id']} against run {old['id']}</h3><p class=\"verdict\">"
                    f"z = difference / sqrt(sigma_old² + sigma_new²), significant when p &lt; {doc['alpha']:g}/"
                    f"{len(cmp)} (Bonferroni). Significant changes: <b>{html.escape(', '.join(sig) or 'none')}</b></p>"
                    "<table><tr><th>parameter</th><th>unit</th><th>old</th><th>new</th><th>difference</th><th>sigma</th>"
                    f"<th>z</th><th>p</th><th>significant</th></tr>{''.join(body)}</table>")
    else:
        part.append("<p class=\"verdict\">One run: no drift test yet.</p>")
    q = urllib.parse.quote(sensor, safe="")
    part.append(f'<img class="drift" src="/api/sensors/{q}/plot.png" alt="parameters of {html.escape(sensor)} over '
                f'the runs, estimate ± 2 sigma (unscaled)"></section>')
    return "".join(part)


def dashboard_page(service: Service, who: Principal) -> str:
    """The whole page for the signed-in user `who`."""
    owners = dict(service.store.owners_of_runs())
    sections = []
    try:
        for sensor in service.history.sensors() if service.history.exists() else {}:
            try:
                sections.append(_sensor(service, sensor, owners))
            except HistoryError as exc:             # e.g. two runs with no parameter in common
                sections.append(f"<section><h2>Sensor {html.escape(sensor)}</h2><p>{html.escape(str(exc))}</p>"
                                "</section>")
        history = (f"<p>History {html.escape(service.history.name)}: "
                   + (f"{len(sections)} sensor(s).</p>" if sections else "no calibration run recorded yet.</p>"))
    except HistoryError as exc:                     # the history unreachable: the jobs are still shown
        history = f'<p class="failed">The history cannot be read now: {html.escape(str(exc))}</p>'
        sections = []
    body = (f'<header><h1>pbcal calibration service</h1><form method="post" action="/logout">signed in as '
            f'<b id="user">{html.escape(who.name)}</b> ({html.escape(who.role)}) <button type="submit">Sign out'
            f"</button></form></header>{_jobs(service)}{history}{''.join(sections)}")
    return _page("pbcal service", body, True)
