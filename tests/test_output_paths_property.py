"""Property (issue 24): whatever lies in and around an output path, nothing pbcal did not
write is ever removed or changed. Hypothesis draws, for every command that writes (simulate,
run, analyze, orient, experiments, report, history --plot, export, locate --points,
measure), a target name, whether pbcal's own output of an earlier run of the command is
there (copied from one made once), random entries beside the target, at the target itself
and inside it (files, folders, symbolic links to inputs, to the target, to elsewhere and
dangling, empty and pbcal-looking lock files, names shaped like pbcal's leftovers
``.NAME.tmp-*`` / ``.NAME.old-*`` / ``.NAME.lock`` / ``.tmp-*``), possibly an edit of a file
pbcal wrote, and --force given 0, 1 or 2 times. Then the command runs and every entry that
pbcal did not write is compared, byte for byte and link for link, with what it was; an
edited file counts as the user's unless --force was given twice (scenarios.outputs), and
an entry of exactly pbcal's own shape (a lock of the target holding ``pbcal PID``, the
temporary of a listed file inside a pbcal folder) as pbcal's. The
command must end with exit 0 or 2 (a refusal), never an internal error, and leave nothing
new outside its outputs.

The quick variant covers the commands that take well under a second; the slow one all of
them (about a minute)."""

import contextlib
import io
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pbcal.graphs.cli import main


def quiet_main(argv):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        code = main([str(a) for a in argv])
    return code, err.getvalue()


def snapshot(root):
    """{relative path: ('dir',) | ('link', target) | ('file', bytes) | ('other',)} of every
    entry under `root`, links not followed."""
    out = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            p = os.path.join(folder, name)
            rel = os.path.relpath(p, root)
            if os.path.islink(p):
                out[rel] = ("link", os.readlink(p))
            elif os.path.isdir(p):
                out[rel] = ("dir",)
            elif os.path.isfile(p):
                with open(p, "rb") as f:
                    out[rel] = ("file", f.read())
            else:
                out[rel] = ("other",)
        dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(folder, d))]
    return out


# ---------------------------------------------------------------------------- the commands

class Command:
    """A command that writes `target` (a folder, or files named from it) in the folder `work`."""

    def __init__(self, name, argv, outputs=lambda t: [t], folder=True, force=True):
        self.name, self._argv, self.outputs, self.folder, self.force = name, argv, outputs, folder, force

    def argv(self, inputs, target, force):
        return self._argv(inputs, target) + ["--force"] * (force if self.force else 0)


COMMANDS = {
    "simulate": Command("simulate", lambda i, t: ["simulate", "prism", "-o", t, "-q"]),
    "run": Command("run", lambda i, t: ["run", i / "prism" / "job.toml", "--out", t, "-q", "--no-history"]),
    "analyze": Command("analyze", lambda i, t: ["analyze", i / "prism" / "job.toml", "-o", t, "-q"]),
    "orient": Command("orient", lambda i, t: ["orient", "prism", "--out", t, "-q"]),
    "experiments": Command("experiments", lambda i, t: ["experiments", "targets", "-o", t, "--n", "10", "-q"]),
    "report": Command("report", lambda i, t: ["report", t], force=False),
    "plot": Command("plot", lambda i, t: ["history", "prism-nadir", "--history", i / "h.sqlite", "--plot", f"{t}.png"],
                    lambda t: [f"{t}.png"], folder=False),
    "export": Command("export", lambda i, t: ["export", i / "prism" / "result", "--image", "nadir", "--rpc", t, "-q"],
                      lambda t: [f"{t}.RPB", f"{t}.XML"], folder=False),
    "locate": Command("locate", lambda i, t: ["locate", i / "prism" / "result", "--image", "nadir", "--points",
                                              i / "points.csv", "-o", f"{t}.csv"], lambda t: [f"{t}.csv"], folder=False),
    "measure": Command("measure", lambda i, t: ["measure", i / "chips" / "chips.csv", "-o", f"{t}.csv", "-q"],
                       lambda t: [f"{t}.csv"], folder=False),
}
QUICK = ("simulate", "analyze", "export", "locate")


@pytest.fixture(scope="module")
def made(tmp_path_factory, simulated_job):
    """(inputs folder, {command: folder holding its output `T` as an earlier run wrote it})."""
    base = tmp_path_factory.mktemp("property")
    inputs = base / "inputs"
    inputs.mkdir()
    simulated_job.copy("prism", inputs / "prism", solved=True)
    (inputs / "points.csv").write_text("column,line,height_m\n100,200,500\n1000,2000,300\n")
    earlier = {}

    def earlier_output(name):
        if name not in earlier:
            folder = base / f"earlier-{name}"
            folder.mkdir()
            if name == "report":                        # report rewrites a result folder: one of run
                shutil.copytree(inputs / "prism" / "result", folder / "T", symlinks=True)
            else:
                code, err = quiet_main(COMMANDS[name].argv(inputs, folder / "T", 0))
                assert code == 0, err
            earlier[name] = folder
        return earlier[name]

    return inputs, earlier_output


@pytest.fixture(scope="module")
def history_inputs(made):
    """The history database and the chip list, for the slow variant's plot and measure."""
    inputs, _ = made
    if not (inputs / "h.sqlite").exists():
        assert quiet_main(["simulate", "prism-calibration", "-o", inputs / "cal", "-q"])[0] == 0
        assert quiet_main(["run", inputs / "cal" / "job.toml", "--history", inputs / "h.sqlite", "-q"])[0] == 0
        assert quiet_main(["simulate", "prism-calibration", "--chips", "-o", inputs / "chips", "-q"])[0] == 0
    return inputs


# ---------------------------------------------------------------------------- what lies around the target

RANDOM8 = st.text("abcdefghijklmnopqrstuvwxyz0123456789_", min_size=8, max_size=8)
PLAIN = st.text("abcdefghijklmnopqrstuvwxyzABC0123456789._-é ü", min_size=1, max_size=10).filter(
    lambda n: n not in (".", "..") and not n.startswith("-"))
TARGET = st.one_of(st.sampled_from(["out", ".hidden", "x y", "é-ü", "res.d"]), PLAIN)


def entry_names(target):
    """Names of entries beside or inside `target`, shaped as pbcal's or not."""
    other = st.sampled_from(["photos", "config", "myapp", "result", "job"])
    return st.one_of(
        PLAIN,
        st.builds(lambda r: f".{target}.tmp-{r}", RANDOM8), st.builds(lambda r: f".{target}.old-{r}", RANDOM8),
        st.just(f".{target}.lock"),
        st.builds(lambda n, r: f".{n}.old-{r}", other, RANDOM8), st.builds(lambda n, r: f".{n}.tmp-{r}", other, RANDOM8),
        st.builds(lambda n: f".{n}.lock", other),
        st.builds(lambda r, n: f".tmp-{r}{n}", RANDOM8, st.sampled_from(["report.md", "results.json", "x"])))


# kinds of entries: a file, an empty or pbcal-looking lock-like file, a folder (with a file, or
# shaped like a folder a run moved aside), links to an input, to the target, elsewhere, dangling
KINDS = ("file", "empty", "pbcal-lock", "folder", "aside", "link-input", "link-target", "link-elsewhere", "dangling")


def place(path, kind, payload, inputs, target):
    if os.path.lexists(path):
        return
    if kind == "file":
        path.write_bytes(payload)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "pbcal-lock":
        path.write_text("pbcal 1\n")
    elif kind == "folder":
        path.mkdir()
        (path / "mine.txt").write_bytes(payload)
    elif kind == "aside":
        (path / "previous").mkdir(parents=True)
        (path / "previous" / "mine.txt").write_bytes(payload)
    elif kind == "link-input":
        path.symlink_to(inputs / "prism" / "job.toml")
    elif kind == "link-target":
        path.symlink_to(target)
    elif kind == "link-elsewhere":
        path.symlink_to(path.parent.parent / "elsewhere")
    else:
        path.symlink_to(path.parent / "no-such-file")


@st.composite
def surroundings(draw, folder_target):
    target = draw(TARGET)
    names = entry_names(target)
    entry = st.tuples(names, st.sampled_from(KINDS), st.binary(max_size=40))
    return {"target": target,
            "earlier": draw(st.booleans()),
            "at_target": draw(st.none() | st.sampled_from(KINDS)),
            "beside": draw(st.lists(entry, max_size=6)),
            "inside": draw(st.lists(entry, max_size=3)) if folder_target else [],
            "edit": draw(st.booleans()),
            "force": draw(st.integers(0, 2))}


def check(command, made, s):
    """Set the scene `s` up for `command` in a new folder, run it, compare."""
    inputs, earlier_output = made
    root = Path(tempfile.mkdtemp(dir=inputs.parent, prefix="case-"))
    (root / "elsewhere").mkdir()                     # what links point to, outside the target's folder
    (root / "elsewhere" / "keep.txt").write_text("elsewhere")
    work = root / "work"                             # the target's folder
    work.mkdir()
    target = work / s["target"]
    ours = set()                                     # relative paths pbcal wrote
    name = command.name
    if s["earlier"] or name == "report":             # report rewrites a result folder: it must exist
        src = earlier_output(name)
        pre = set(snapshot(root))
        for entry in os.listdir(src):
            dest = work / entry.replace("T", s["target"], 1)
            (shutil.copytree(src / entry, dest, symlinks=True) if (src / entry).is_dir() else
             shutil.copy2(src / entry, dest))
        ours = set(snapshot(root)) - pre
    if s["at_target"] and not os.path.lexists(target):
        place(target, s["at_target"], b"mine", inputs, work / "elsewhere-target")
        if command.folder is False:
            for out in command.outputs(target):
                place(Path(out), s["at_target"], b"mine", inputs, target)
    for n, kind, payload in s["beside"]:
        place(work / n, kind, payload, inputs, target)
    if target.is_dir() and not target.is_symlink():
        for n, kind, payload in s["inside"]:
            place(target / n, kind, payload, inputs, target)
    listed = {os.path.basename(p) for p in ours}
    for p in os.listdir(work):                       # entries of exactly pbcal's own shapes are pbcal's:
        if p == f".{target.name}.lock" and (work / p).is_file() and not (work / p).is_symlink() and \
                (work / p).read_bytes() == b"pbcal 1\n":
            ours.add(os.path.relpath(work / p, root))           # a killed run's stale lock of this target
    if target.is_dir() and not target.is_symlink():
        for p in os.listdir(target):                 # a killed pbcal report's temporary of a listed file
            if p.startswith(".tmp-") and p[13:] in listed and (target / p).is_file() and not (target / p).is_symlink():
                ours.add(os.path.relpath(target / p, root))
    edited = None
    if s["edit"] and ours and command.folder and command.force:
        edited = sorted(p for p in ours if snapshot(root)[p][0] == "file" and "manifest" not in p)[0]
        with open(os.path.join(root, edited), "ab") as f:
            f.write(b"\n# the user's edit\n")
    before = snapshot(root)
    mine = {p for p in before if p not in ours or (p == edited and s["force"] < 2)}
    cwd = os.getcwd()
    os.chdir(work)
    try:
        code, err = quiet_main(command.argv(inputs, target.name, s["force"]))
    finally:
        os.chdir(cwd)
    after = snapshot(root)
    assert code in (0, 2), err
    changed = sorted(p for p in mine if after.get(p) != before[p])
    assert not changed, (changed, err)
    outputs = {os.path.relpath(o, root) for o in command.outputs(str(target))}
    new = sorted(p for p in set(after) - set(before)
                 if not any(p == o or p.startswith(o + os.sep) for o in outputs))
    assert not new, (new, err)
    shutil.rmtree(root)


PROPERTY = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("name", QUICK)
@given(s=st.data())
@settings(PROPERTY, max_examples=10)
def test_nothing_pbcal_did_not_write_is_touched_quick(name, made, s):
    command = COMMANDS[name]
    check(command, made, s.draw(surroundings(command.folder)))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(COMMANDS))
@given(s=st.data())
@settings(PROPERTY, max_examples=3)
def test_nothing_pbcal_did_not_write_is_touched(name, made, history_inputs, s):
    command = COMMANDS[name]
    check(command, made, s.draw(surroundings(command.folder)))
