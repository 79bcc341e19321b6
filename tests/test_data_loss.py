"""Issue 24, data loss (items 1-5): every file pbcal writes is guarded. history --plot is an
output like any other (never the database, never an input, the format its suffix names);
orient --out DIR follows the rules of every output folder; leftover clean-up touches only the
marked leftovers of the target being written; export never writes onto a file the solved
model was read from, found from the result folder given; a file of a pbcal folder edited
since pbcal wrote it is replaced only with --force twice. Each case is the issue's
reproduction (scenarios.outputs, graphs.history.plot, graphs.products.export)."""

import os
import shutil

import pytest

from pbcal.graphs.cli import main
from pbcal.scenarios.manifest import PARTIAL, refresh_manifest


def pbcal(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def refused(code, err, text):
    assert code == 2 and err.startswith("pbcal: error: ") and text in err and err.count("\n") == 1, err


# ---------------------------------------------------------------------------- 1. history --plot

@pytest.fixture(scope="module")
def history(simulated_job, tmp_path_factory):
    """A calibration job `cal/` (the session's `pbcal simulate prism-calibration`) with two
    runs of prism-nadir in `h.sqlite`."""
    base = tmp_path_factory.mktemp("history")
    simulated_job.copy("prism-calibration", base / "cal")
    for out in ("r1", "r2"):
        assert main(["run", str(base / "cal" / "job.toml"), "--history", str(base / "h.sqlite"), "-o",
                     str(base / out), "-q"]) == 0
    return base


def plot(capsys, history, target, *more):
    return pbcal(capsys, "history", "prism-nadir", "--history", history / "h.sqlite", "--plot", target, *more)


def test_plot_onto_the_history_database_is_refused(history, capsys):
    before = (history / "h.sqlite").read_bytes()
    for more in ((), ("--force",)):
        code, err = plot(capsys, history, history / "h.sqlite", *more)
        refused(code, err, "the suffix names the format; give a .png, .pdf or .svg file")
    link = history / "db.png"                       # the database under a plot's name: an input all the same
    link.symlink_to(history / "h.sqlite")
    code, err = plot(capsys, history, link, "--force")
    refused(code, err, f"{link}: is an input of this command")
    assert (history / "h.sqlite").read_bytes() == before


def test_plot_onto_the_job_file_is_refused(history, capsys):
    before = (history / "cal" / "job.toml").read_bytes()
    code, err = plot(capsys, history, history / "cal" / "job.toml", "--force")
    refused(code, err, "give a .png, .pdf or .svg file")
    assert (history / "cal" / "job.toml").read_bytes() == before


def test_plot_writes_the_format_its_suffix_names(history, capsys):
    for name, magic in (("p.pdf", b"%PDF-"), ("p.png", b"\x89PNG\r\n\x1a\n"), ("p.svg", b"<?xml")):
        code, err = plot(capsys, history, history / name)
        assert code == 0, err
        assert (history / name).read_bytes().startswith(magic)
    assert b"<svg" in (history / "p.svg").read_bytes()


def test_plot_replaces_only_a_plot_of_its_format_and_only_with_force(history, capsys):
    target = history / "q.png"
    target.write_text("my notes")
    code, err = plot(capsys, history, target)
    refused(code, err, f"{target}: exists (use --force to replace a file pbcal history --plot wrote)")
    code, err = plot(capsys, history, target, "--force")
    refused(code, err, "is not a file pbcal history --plot wrote (its PNG signature differs")
    assert target.read_text() == "my notes"
    target.unlink()
    assert plot(capsys, history, target)[0] == 0
    first = target.read_bytes()
    target.write_bytes(first[:100])                  # still a PNG: pbcal's to replace
    assert plot(capsys, history, target, "--force")[0] == 0 and target.read_bytes() == first
    assert not [p for p in os.listdir(history) if p.startswith(".tmp-")]
    refused(*pbcal(capsys, "history", "prism-nadir", "--history", history / "h.sqlite", "--force"),
            "--force goes with --plot FILE")


# ---------------------------------------------------------------------------- 2. orient --out

def test_orient_into_a_folder_pbcal_did_not_write_is_refused(tmp_path, monkeypatch, capsys):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "report.md").write_text("mine")
    monkeypatch.chdir(tmp_path)
    for more in ((), ("--force",)):
        code, err = pbcal(capsys, "orient", "prism", "--out", "notes", "-q", *more)
        refused(code, err, f"{notes}: exists and was not written by pbcal")
    assert os.listdir(notes) == ["report.md"] and (notes / "report.md").read_text() == "mine"


def test_orient_into_the_current_or_home_folder_is_refused(tmp_path, monkeypatch, capsys):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(tmp_path)
    refused(*pbcal(capsys, "orient", "prism", "--out", ".", "-q", "--force"), "is the current folder")
    refused(*pbcal(capsys, "orient", "prism", "--out", home, "-q", "--force"), "is the home folder")
    assert os.listdir(home) == [] and sorted(os.listdir(tmp_path)) == ["home"]


def test_orient_folder_is_a_pbcal_folder_replaced_with_force(tmp_path, capsys):
    out = tmp_path / "o"
    assert pbcal(capsys, "orient", "prism", "--out", out, "-q")[0] == 0
    capsys.readouterr()
    assert sorted(os.listdir(out)) == [".pbcal-manifest.json", "job", "result"]
    refused(*pbcal(capsys, "orient", "prism", "--out", out, "-q"), "exists (use --force to replace it)")
    (out / "job" / "job.toml").write_text((out / "job" / "job.toml").read_text() + "# my edit\n")
    refused(*pbcal(capsys, "orient", "prism", "--out", out, "-q", "--force"),
            "job/job.toml changed since pbcal wrote it")
    assert (out / "job" / "job.toml").read_text().endswith("# my edit\n")
    assert pbcal(capsys, "orient", "prism", "--out", out, "-q", "--force", "--force")[0] == 0
    assert "# my edit" not in (out / "job" / "job.toml").read_text()
    (out / "result" / "report.md").write_text("re-rendered")    # as pbcal report rewrites a file of result/ ...
    refresh_manifest(out / "result", ["report.md"])              # ... and refreshes result/'s manifest
    assert pbcal(capsys, "orient", "prism", "--out", out, "-q", "--force")[0] == 0     # not an edit of the user's


# ---------------------------------------------------------------------------- 3. leftovers

@pytest.fixture
def job(simulated_job, tmp_path, monkeypatch):
    x = simulated_job.copy("prism", tmp_path / "X")
    monkeypatch.chdir(x)
    return x


def test_other_programs_entries_beside_the_output_are_not_touched(job, capsys):
    photos = job / ".photos.old-20240101"
    photos.mkdir()
    (photos / "img.jpg").write_text("a photo")
    config = job / ".config.old-20240115"          # a file, not a folder
    config.write_text("settings")
    aside = job / ".X2.old-abcdefgh"                # another program's, shaped like a moved-aside folder
    (aside / "previous").mkdir(parents=True)
    (aside / "previous" / "keep.txt").write_text("keep")
    (job / ".myapp.lock").write_text("")
    (job / ".tool.lock").write_text("pbcal 1\n")    # pbcal's shape, but of another target
    assert pbcal(capsys, "run", "job.toml", "-q")[0] == 0
    assert (photos / "img.jpg").read_text() == "a photo" and config.read_text() == "settings"
    assert (aside / "previous" / "keep.txt").read_text() == "keep" and not (job / "X2").exists()
    assert (job / ".myapp.lock").read_text() == "" and (job / ".tool.lock").read_text() == "pbcal 1\n"


def test_leftovers_in_the_parent_of_an_output_outside_the_job(job, tmp_path, capsys):
    home = tmp_path / "home"
    (home / ".config.old-20240115").mkdir(parents=True)
    (home / ".config.old-20240115" / "rc").write_text("mine")
    assert pbcal(capsys, "run", "job.toml", "--out", home / "res", "-q")[0] == 0
    assert (home / ".config.old-20240115" / "rc").read_text() == "mine"


def test_an_unmarked_folder_named_like_the_targets_leftover_is_not_touched(job, capsys):
    """Even for the target being written: without pbcal's marker it is not pbcal's."""
    tmp = job / ".result.tmp-20240101"
    tmp.mkdir()
    (tmp / "data").write_text("mine")
    old = job / ".result.old-20240101"
    (old / "previous").mkdir(parents=True)
    (old / "previous" / "data").write_text("mine")
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    assert code == 0 and "note:" not in err, err
    assert (tmp / "data").read_text() == "mine" and (old / "previous" / "data").read_text() == "mine"
    assert not (job / "result" / "data").exists()


def test_marked_leftovers_of_the_target_are_still_removed(job, capsys):
    tmp = job / ".result.tmp-ab12cd34"
    tmp.mkdir()
    (tmp / PARTIAL).write_text("")
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    assert code == 0 and f"pbcal: note: removed {tmp}, left by an interrupted run" in err and not tmp.exists()


def test_an_empty_lock_file_of_the_target_is_not_pbcals(job, capsys):
    (job / ".myapp.lock").write_text("")
    code, err = pbcal(capsys, "run", "job.toml", "--out", "myapp", "-q")
    refused(code, err, ".myapp.lock exists and is not a pbcal lock file")
    assert (job / ".myapp.lock").read_text() == "" and not (job / "myapp").exists()


def test_a_lock_file_with_more_than_pbcal_pid_is_not_pbcals(job, capsys):
    """Only a file holding exactly `pbcal PID` is a pbcal lock (found by the Hypothesis test:
    a stale lock with a line added was taken over and removed); a stale one is taken over."""
    (job / ".myapp.lock").write_text("pbcal 1\n# the user's edit\n")
    code, err = pbcal(capsys, "run", "job.toml", "--out", "myapp", "-q")
    refused(code, err, ".myapp.lock exists and is not a pbcal lock file")
    assert (job / ".myapp.lock").read_text() == "pbcal 1\n# the user's edit\n"
    (job / ".myapp.lock").write_text("pbcal 999999999\n")           # a killed run's lock: taken over, removed
    code, err = pbcal(capsys, "run", "job.toml", "--out", "myapp", "-q")
    assert code == 0, err
    assert not (job / ".myapp.lock").exists() and (job / "myapp" / "results.json").is_file()


# ---------------------------------------------------------------------------- 4. export in a copied project

def test_export_in_a_copied_project_protects_the_copy(simulated_job, tmp_path, monkeypatch, capsys):
    pl = simulated_job.copy("pleiades", tmp_path / "pl", solved=True)
    pl2 = tmp_path / "pl2"
    shutil.copytree(pl, pl2, symlinks=True)
    monkeypatch.chdir(pl2)
    product = "PHRDIMAP_P1BP--2018122638935449CP"
    before = (pl2 / f"{product}.XML").read_bytes()
    for more in ((), ("--force",)):
        code, err = pbcal(capsys, "export", "result", "--image", "product", "--rpc", product, *more)
        refused(code, err, f"{product}.XML: the solved model was read from this file")
        assert "--force to" not in err
    assert (pl2 / f"{product}.XML").read_bytes() == before and not (pl2 / f"{product}.RPB").exists()


# ---------------------------------------------------------------------------- 5. edited files

def test_simulate_force_keeps_an_edited_job_file(tmp_path, capsys):
    out = tmp_path / "sim"
    assert pbcal(capsys, "simulate", "prism", "-o", out, "-q")[0] == 0
    edited = (out / "job.toml").read_text().replace('name = ', '# my note\nname = ', 1)
    (out / "job.toml").write_text(edited)
    code, err = pbcal(capsys, "simulate", "prism", "-o", out, "-q", "--force")
    refused(code, err, f"{out}: job.toml changed since pbcal wrote it (its sha256 differs from .pbcal-manifest.json); "
            "not replaced: give --force twice to replace it anyway")
    assert (out / "job.toml").read_text() == edited
    assert pbcal(capsys, "simulate", "prism", "-o", out, "-q", "--force", "--force")[0] == 0
    assert "# my note" not in (out / "job.toml").read_text()
