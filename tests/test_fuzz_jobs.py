"""Issue 11: property-based fuzzing (Hypothesis) of job documents and CSV contents.

The files of a ``pbcal simulate prism`` job are mutated -- a key of the job document set to
an odd value, removed or added, the document's text damaged, a CSV cell replaced, a row
dropped, repeated or cut, a byte-order mark, stray bytes -- and ``pbcal run`` is called on
the result. The guarantee: every input ends in exit 0, or in a named error (one line,
``pbcal: error: ...`` with exit 2 or ``pbcal: solve failed: ...`` with exit 3); never a
traceback or a numpy warning, and no file outside the output folder is touched.

The number of examples is bounded (max_examples below); most mutations fail validation in
milliseconds, so the test takes seconds.
"""

import copy
import hashlib
import json
import os
import shutil
import tempfile
import tomllib
import warnings
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st   # noqa: E402

from pbcal.graphs.cli import main                                      # noqa: E402
from pbcal.graphs.experiments.prism import scene_job                          # noqa: E402
from pbcal.graphs.jobs import toml_text, write_orientation_job       # noqa: E402
from pbcal.scenarios.prism import simulate_prism_scene                  # noqa: E402

TEMPLATE = {}


def template():
    """The simulated PRISM job (job.toml, observations.csv, ground.csv), written once."""
    if not TEMPLATE:
        base = Path(tempfile.mkdtemp(prefix="pbcal-fuzz-template-"))
        write_orientation_job(base, scene_job(simulate_prism_scene(0), "nadir", "K1", 1), "nadir", "fuzz")
        TEMPLATE.update(base=base, doc=tomllib.loads((base / "job.toml").read_text()),
                        files={n: (base / n).read_bytes() for n in ("observations.csv", "ground.csv")})
    return TEMPLATE


# ---------------------------------------------------------------------------- strategies

ODD_NUMBERS = st.sampled_from([0, -1, 1, 1e-300, -1e-300, 1e308, -1e308, 1e9, -1e9, 2 ** 63, -(2 ** 63), 0.5,
                               float("nan"), float("inf"), -float("inf"), 100000000])
SCALARS = st.one_of(ODD_NUMBERS, st.integers(-10 ** 6, 10 ** 6), st.floats(allow_nan=True, allow_infinity=True),
                    st.booleans(), st.text(max_size=12),
                    st.sampled_from(["", "free", "fixed", "weighted", "EPSG:4326", "EPSG:31982+5720", "EPSG:5720",
                                     "+proj=geocent", "crs", "xy", "../outside.csv", "/dev/null", "result",
                                     "observations.csv", "ground.csv", "orientation", "calibration",
                                     "prism-nadir", "K1", "OA-P", "nadir"]))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                        st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=6)
CELLS = st.one_of(st.sampled_from(["", " ", "nan", "inf", "-inf", "1e-300", "1e308", "-1", "0", "1e9", "P00",
                                   "GCP", "checkpoint", "tie", "nadir", "forward", "99999", "1.5", "1,5", '"',
                                   '"x\ny"', "\ufeff", "\x00", "é", "7", "-0"]),
                  st.text(max_size=8), st.floats(allow_nan=True, allow_infinity=True).map(repr))


def _paths(d, prefix=()):
    """Every key path of a document (tables and arrays of tables)."""
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            if isinstance(v, (dict, list)):
                out.append(prefix + (i,))
                out += _paths(v, prefix + (i,))
    return out


@st.composite
def doc_mutation(draw):
    doc = copy.deepcopy(template()["doc"])
    paths = _paths(doc)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["set", "set", "delete", "add"]))
        try:
            parent = doc
            for k in path[:-1]:
                parent = parent[k]
            if action == "set":
                parent[path[-1]] = draw(VALUES)
            elif action == "delete":
                del parent[path[-1]]
            elif isinstance(parent, dict):
                parent[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
        except (KeyError, IndexError, TypeError):
            pass                                         # the path went away with an earlier mutation
    return ("doc", doc, draw(st.sampled_from(["json", "toml"])))


@st.composite
def text_mutation(draw):
    """Bytes of job.toml damaged: cut, a character replaced, stray bytes inserted."""
    raw = (template()["base"] / "job.toml").read_bytes()
    i = draw(st.integers(0, len(raw) - 1))
    kind = draw(st.sampled_from(["cut", "replace", "insert"]))
    if kind == "cut":
        raw = raw[:i]
    elif kind == "replace":
        raw = raw[:i] + draw(st.binary(min_size=1, max_size=3)) + raw[i + 1:]
    else:
        raw = raw[:i] + draw(st.sampled_from([b"\x00", b"\xff\xfe", b"\n[x]\n", b'"', b"=", b"\xef\xbb\xbf"])) + raw[i:]
    return ("text", raw)


@st.composite
def csv_mutation(draw):
    name = draw(st.sampled_from(["observations.csv", "ground.csv"]))
    lines = template()["files"][name].decode().split("\n")
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["cell", "cell", "cell", "drop", "repeat", "cut", "bom", "bytes", "header",
                                     "crlf"]))
        n = draw(st.integers(0, max(len(lines) - 1, 0)))
        if kind == "cell" and lines and lines[n]:
            f = lines[n].split(",")
            f[draw(st.integers(0, len(f) - 1))] = draw(CELLS)
            lines[n] = ",".join(f)
        elif kind == "drop" and lines:
            del lines[n]
        elif kind == "repeat" and lines:
            lines.insert(n, lines[draw(st.integers(0, len(lines) - 1))])
        elif kind == "cut" and lines:
            lines[n] = lines[n][:draw(st.integers(0, len(lines[n])))]
        elif kind == "bom":
            lines[0] = "\ufeff" + lines[0] if lines else "\ufeff"
        elif kind == "bytes" and lines:
            lines[n] = lines[n] + "\udcff"               # becomes a stray byte 0xff below
        elif kind == "header" and lines:
            lines[0] = ",".join(reversed(lines[0].split(",")))
        elif kind == "crlf":
            lines = [line + "\r" for line in lines]
    data = "\n".join(lines).encode("utf-8", "surrogateescape")
    return ("csv", name, data)


# the hostile inputs of issue 11 (each once gave a traceback, a numpy warning or a wrong
# message), combined with the random mutations above
HOSTILE_CELLS = {"observations.csv": [(5, "1e-300"), (5, "1e308"), (3, "1e300"), (4, "-1e300"), (2, "-9223372036854775809")],
                 "ground.csv": [(4, "1e308"), (5, "1e-300"), (1, "1e300"), (3, "-1e7"), (6, "1e308")]}
HOSTILE_DOC = [("images", 0, "metadata", "position_m", [0, 0, 0]), ("images", 0, "metadata", "velocity_m_s", [0, 0, 0]),
               ("images", 0, "metadata", "position_m", [1e30, 0, 0]), ("solver", "max_iterations", 1),
               ("solver", "lambda_initial", 1e300), ("solver", "relative_tol", 1e-300),
               ("ground_control", 0, "crs", "EPSG:31982+5720"), ("ground_control", 0, "crs", "EPSG:4326"),
               ("images", 0, "parameters", {"kappa": {"mode": "weighted", "value": 1e300, "sigma": 1e-300}})]


@st.composite
def hostile_mutation(draw):
    if draw(st.booleans()):
        name = draw(st.sampled_from(sorted(HOSTILE_CELLS)))
        col, value = draw(st.sampled_from(HOSTILE_CELLS[name]))
        lines = template()["files"][name].decode().split("\n")
        n = draw(st.integers(1, len(lines) - 2))
        f = lines[n].split(",")
        f[col] = value
        lines[n] = ",".join(f)
        return ("csv", name, "\n".join(lines).encode())
    doc = copy.deepcopy(template()["doc"])
    *path, value = draw(st.sampled_from(HOSTILE_DOC))
    parent = doc
    for k in path[:-1]:
        parent = parent.setdefault(k, {}) if isinstance(parent, dict) else parent[k]
    parent[path[-1]] = value
    return ("doc", doc, "json")


MUTATIONS = st.one_of(doc_mutation(), csv_mutation(), text_mutation(), hostile_mutation())


# ---------------------------------------------------------------------------- the property

def _snapshot(root):
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = os.path.join(dirpath, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def _materialise(mutation, folder):
    t = template()
    for name, data in t["files"].items():
        (folder / name).write_bytes(data)
    job = folder / "job.toml"
    if mutation[0] == "doc":
        _, doc, fmt = mutation
        if fmt == "json":
            job = folder / "job.json"
            job.write_text(json.dumps(doc))
        else:
            try:
                job.write_text(toml_text(doc))
            except (TypeError, ValueError, AttributeError):
                job = folder / "job.json"
                job.write_text(json.dumps(doc))
    elif mutation[0] == "text":
        job.write_bytes(mutation[1])
    else:
        shutil.copy(t["base"] / "job.toml", job)
        (folder / mutation[1]).write_bytes(mutation[2])
    return job


@settings(max_examples=int(os.environ.get("PBCAL_FUZZ_EXAMPLES", "50")), deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(MUTATIONS)
def test_every_input_ends_in_a_named_exit(capsys, mutation):
    root = Path(tempfile.mkdtemp(prefix="pbcal-fuzz-"))
    try:
        folder = root / "job"
        folder.mkdir()
        job = _materialise(mutation, folder)
        out = root / "out"
        before = _snapshot(root)
        capsys.readouterr()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                code = main(["run", str(job), "-q", "-o", str(out), "--history", str(root / "h.sqlite")])
            except SystemExit as e:
                code = e.code
        err = capsys.readouterr().err
        assert code in (0, 2, 3), (code, err)
        assert "Traceback" not in err and "Warning" not in err, err
        assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
        if code == 2:
            assert err.startswith("pbcal: error: ") and err.count("\n") == 1, err
        elif code == 3:
            assert err.startswith("pbcal: solve failed: ") and err.count("\n") == 1, err
        after = {k: v for k, v in _snapshot(root).items()           # the output folder and the history
                 if not k.startswith("out" + os.sep) and not k.startswith("h.sqlite")}   # given to the run
        assert after == before, "a file outside the output folder was touched"
        if code != 0:
            assert not out.exists(), "a failed run wrote its output folder"
    finally:
        shutil.rmtree(root, ignore_errors=True)
