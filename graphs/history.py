"""Calibration history: every calibration run of a sensor in an SQLite database.

The database path is, in order: the one given (--history / the job's [history] database),
$PBCAL_HISTORY, $XDG_DATA_HOME/pbcal/history.sqlite, ~/.local/share/pbcal/history.sqlite.
A run stores its camera parameters (interior, per-CCD, mounting: the blocks shared across
campaigns; image blocks are not kept) with their estimates and the unscaled covariance
of those that were estimated, sigma0^2, the job hash and the result folder. A run is
written in one transaction after its result folder exists; a run that fails stores
nothing.

Comparison of two runs, parameter by parameter, for the parameters estimated in both:
d = x_new - x_old, sigma_d = sqrt(sigma_new^2 + sigma_old^2) (independent campaigns),
z = d / sigma_d, two-sided p-value from the normal distribution; a difference is
significant when p < alpha / m with m the number of parameters compared (Bonferroni: the
family-wise error rate over the comparison is at most alpha).
"""

import json
import os
import sqlite3

import numpy as np
from scipy import stats

CAMERA_PREFIXES = ("interior.", "ccd", "mounting.")
SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    sensor TEXT NOT NULL,
    utc TEXT NOT NULL,
    job_name TEXT, job_hash TEXT, result_dir TEXT,
    sigma0_sq REAL, n_obs INTEGER, redundancy INTEGER,
    parameters TEXT NOT NULL,      -- JSON list of the estimated camera parameters
    covariance TEXT NOT NULL,      -- JSON matrix (unscaled), order of parameters
    fixed TEXT NOT NULL            -- JSON {name: value} of the camera parameters held fixed
);
CREATE TABLE IF NOT EXISTS estimates (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    name TEXT NOT NULL, mode TEXT NOT NULL, value REAL NOT NULL, sigma REAL,
    PRIMARY KEY (run_id, name)
);
"""


class HistoryError(ValueError):
    pass


def default_database():
    if os.environ.get("PBCAL_HISTORY"):
        return os.environ["PBCAL_HISTORY"]
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return os.path.join(base, "pbcal", "history.sqlite")


def camera_parameter(name):
    return name.startswith(CAMERA_PREFIXES)


class History:
    """The history database at `path` (default_database() when None)."""

    def __init__(self, path=None):
        self.path = path or default_database()

    def _connect(self, create=False):
        if not create and not os.path.exists(self.path):
            raise HistoryError(f"no calibration history at {self.path}")
        if create:
            os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        try:
            con = sqlite3.connect(self.path)
            con.executescript(SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise HistoryError(f"{self.path}: not a pbcal history database ({exc})") from None
        return con

    def record(self, doc, result_dir=None):
        """Store the calibration run of a results document (results.results_document) in one
        transaction; returns its run id."""
        names = [n for n in doc["parameters"] if camera_parameter(n)]
        idx = [doc["parameters"].index(n) for n in names]
        cov = np.asarray(doc["covariance_unscaled"])[np.ix_(idx, idx)]
        fixed = {k: e["value"] for k, e in doc["estimates"].items() if camera_parameter(k) and e["mode"] == "fixed"}
        run, st = doc["run"], doc["statistics"]
        con = self._connect(create=True)
        try:
            with con:                                   # one transaction: all or nothing
                cur = con.execute(
                    "INSERT INTO runs (sensor, utc, job_name, job_hash, result_dir, sigma0_sq, n_obs, redundancy, "
                    "parameters, covariance, fixed) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (run["sensor"], run["utc"], run["job_name"], run["job_hash_sha256"], result_dir, st["sigma0_sq"],
                     st["n_obs"], st["redundancy"], json.dumps(names), json.dumps(cov.tolist()), json.dumps(fixed)))
                rid = cur.lastrowid
                con.executemany("INSERT INTO estimates (run_id, name, mode, value, sigma) VALUES (?, ?, ?, ?, ?)",
                                [(rid, k, e["mode"], e["value"], e["sigma"]) for k, e in doc["estimates"].items()
                                 if camera_parameter(k)])
        finally:
            con.close()
        return rid

    def runs(self, sensor):
        """Every run of `sensor`, oldest first, as dicts (see get_run)."""
        con = self._connect()
        try:
            rows = con.execute("SELECT id, utc, job_name, job_hash, result_dir, sigma0_sq, n_obs, redundancy, "
                               "parameters, covariance, fixed FROM runs WHERE sensor = ? ORDER BY id",
                               (sensor,)).fetchall()
            out = []
            for r in rows:
                est = con.execute("SELECT name, mode, value, sigma FROM estimates WHERE run_id = ?", (r[0],)).fetchall()
                out.append(_run(sensor, r, est))
        finally:
            con.close()
        return out

    def sensors(self):
        con = self._connect()
        try:
            return [r[0] for r in con.execute("SELECT DISTINCT sensor FROM runs ORDER BY sensor")]
        finally:
            con.close()

    def get_run(self, sensor, run_id=None):
        """One run of `sensor` (the latest when run_id is None)."""
        runs = self.runs(sensor)
        if not runs:
            known = self.sensors()
            raise HistoryError(f"no calibration run of sensor {sensor!r} in {self.path}"
                               + (f" (sensors there: {', '.join(known)})" if known else ""))
        if run_id is None:
            return runs[-1]
        for r in runs:
            if r["id"] == run_id:
                return r
        raise HistoryError(f"sensor {sensor!r} has no run {run_id} in {self.path} (runs: "
                           f"{', '.join(str(r['id']) for r in runs)})")


def _run(sensor, r, est):
    names = json.loads(r[8])
    cov = np.array(json.loads(r[9]), dtype=float).reshape(len(names), len(names))
    values = {n: v for n, _, v, _ in est}
    sig = dict(zip(names, np.sqrt(np.diag(cov))))

    def estimate(name):
        return (values[name], float(sig[name])) if name in sig else None
    return {"id": r[0], "sensor": sensor, "utc": r[1], "job_name": r[2], "job_hash": r[3], "result_dir": r[4],
            "sigma0_sq": r[5], "n_obs": r[6], "redundancy": r[7], "parameters": names,
            "values": [values[n] for n in names], "covariance": cov, "fixed": json.loads(r[10]),
            "modes": {n: m for n, m, _, _ in est}, "estimate": estimate}


def compare(old, new, alpha=0.05):
    """Parameter-by-parameter comparison of two runs (see module docstring): rows of dicts
    name, old, new, difference, sigma, z, p, significant."""
    names = [n for n in new["parameters"] if n in set(old["parameters"])]
    if not names:
        raise HistoryError(f"runs {old['id']} and {new['id']} have no estimated parameter in common")
    limit = alpha / len(names)
    out = []
    for n in names:
        (x0, s0), (x1, s1) = old["estimate"](n), new["estimate"](n)
        s = float(np.hypot(s0, s1))
        z = (x1 - x0) / s
        p = float(2 * stats.norm.sf(abs(z)))
        out.append(dict(name=n, old=x0, new=x1, difference=x1 - x0, sigma=s, z=float(z), p=p,
                        significant=bool(p < limit)))
    return out


def history_text(sensor, runs, rows, old, new, alpha):
    """Terminal listing of the runs and the comparison."""
    lines = [f"Calibration history of {sensor}: {len(runs)} run(s)", "",
             f"{'run':>4}  {'utc':25s}  {'job':24s}  {'sigma0^2':>8}  {'obs':>6}  parameters"]
    for r in runs:
        lines.append(f"{r['id']:>4}  {r['utc']:25s}  {str(r['job_name'])[:24]:24s}  {r['sigma0_sq']:8.4f}  "
                     f"{r['n_obs']:>6}  {len(r['parameters'])}")
    if rows is not None:
        lim = stats.norm.isf(alpha / len(rows) / 2)
        lines += ["", f"Run {new['id']} against run {old['id']}: z = difference / sqrt(sigma_old^2 + sigma_new^2); "
                  f"significant: p < {alpha:g}/{len(rows)} (|z| > {lim:.2f})", "",
                  f"{'parameter':16s}  {'old':>13}  {'new':>13}  {'difference':>11}  {'sigma':>10}  {'z':>7}  "
                  f"{'p':>9}  significant"]
        for r in rows:
            lines.append(f"{r['name']:16s}  {r['old']:13.6g}  {r['new']:13.6g}  {r['difference']:11.3g}  "
                         f"{r['sigma']:10.3g}  {r['z']:7.2f}  {r['p']:9.2e}  {'YES' if r['significant'] else 'no'}")
        sig = [r["name"] for r in rows if r["significant"]]
        lines += ["", f"Significant changes: {', '.join(sig) if sig else 'none'}"]
    return "\n".join(lines) + "\n"
