"""Issue 11, data loss: pbcal replaces only folders it wrote itself, never the job, its inputs,
the current or home folder; one writer per output; leftovers of killed runs are cleaned up.

Each case starts as the issue's reproductions do, from `pbcal simulate prism -o X`, and
calls the command line's main() in process; the user's files must survive byte for byte."""

import fcntl
import json
import os
import shutil
import subprocess
import sys

import pytest

from pbcal.graphs.cli import main
from pbcal.scenarios import outputs
from pbcal.scenarios.manifest import MANIFEST, PARTIAL, verify_manifest
from pbcal.scenarios.outputs import OutputRefused, atomic_folder


def snapshot(folder):
    """{relative path: bytes} of every file under `folder`."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            out[os.path.relpath(p, folder)] = open(p, "rb").read()
    return out


def pbcal(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


@pytest.fixture
def job(simulated_job, tmp_path, monkeypatch):
    """X = `pbcal simulate prism -o X`, with the current folder X (as in the issue)."""
    x = simulated_job.copy("prism", tmp_path / "X")
    monkeypatch.chdir(x)
    return x


@pytest.fixture
def solved(simulated_job, tmp_path, monkeypatch):
    """X as `job` after `pbcal run job.toml -q`: X/result, copied from the session's solved
    prism job (the same folder; a PRISM orientation records no history), so that the tests
    whose subject is what follows a first run do not each solve and render it again."""
    x = simulated_job.copy("prism", tmp_path / "X", solved=True)
    monkeypatch.chdir(x)
    return x


def refused(code, err, path, reason):
    assert code == 2, err
    assert err.startswith(f"pbcal: error: {path}: ") and reason in err and err.count("\n") == 1, err


# ---------------------------------------------------------------------------- the cases

def test_run_output_current_folder_with_force_is_refused(job, capsys):
    """`pbcal run job.toml -o . --force` deleted job.toml and both CSVs."""
    before = snapshot(job)
    code, err = pbcal(capsys, "run", "job.toml", "-o", ".", "--force", "-q")
    refused(code, err, job, "is the current folder")
    assert snapshot(job) == before


def test_run_output_job_file_with_force_is_refused(job, capsys):
    """`-o job.toml --force` turned the job file into a folder."""
    before = snapshot(job)
    code, err = pbcal(capsys, "run", "job.toml", "-o", "job.toml", "--force", "-q")
    refused(code, err, job / "job.toml", "is a file, not a folder")
    assert (job / "job.toml").is_file() and snapshot(job) == before


def test_run_output_input_csv_with_force_is_refused(job, capsys):
    """`-o ground.csv --force` did the same to an input."""
    before = snapshot(job)
    code, err = pbcal(capsys, "run", "job.toml", "-o", "ground.csv", "--force", "-q")
    refused(code, err, job / "ground.csv", "is a file, not a folder")
    assert (job / "ground.csv").is_file() and snapshot(job) == before


def test_user_file_inside_result_folder_survives_force(solved, capsys):
    """An extra user file inside an existing result/ was deleted."""
    job = solved
    (job / "result" / "my_notes.txt").write_text("keep me")
    before = snapshot(job)
    code, err = pbcal(capsys, "run", "job.toml", "--force", "-q")
    refused(code, err, job / "result", "holds 1 item(s) pbcal did not write as part of it (my_notes.txt)")
    assert snapshot(job) == before


def test_simulate_force_keeps_unrelated_file(tmp_path, capsys):
    """`pbcal simulate prism -o dir --force` deleted an unrelated file in dir."""
    d = tmp_path / "dir"
    d.mkdir()
    (d / "thesis.tex").write_text("years of work")
    code, err = pbcal(capsys, "simulate", "prism", "-o", d, "--force", "-q")
    refused(code, err, d, "was not written by pbcal")
    assert snapshot(d) == {"thesis.tex": b"years of work"}


# ---------------------------------------------------------------------------- what --force may replace

def test_force_replaces_a_pbcal_result_folder(solved, capsys):
    job = solved
    first = json.loads((job / "result" / MANIFEST).read_text())
    assert first["kind"] == "run" and first["written_by"].startswith("pbcal ") and first["written_by"].endswith(" run")
    assert set(first["files"]) == {"results.json", "residuals.csv", "checkpoints.csv", "checkpoints_multi_image.csv",
                                   "points.csv", "points.geojson", "report.md", "report.html",
                                   "residuals.png", "checkpoints.png", "residual_distribution.png", "correlation.png",
                                   "convergence.png"}
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    refused(code, err, job / "result", "exists (use --force to replace it)")
    (job / "result" / "report.md").write_text("edited")             # a listed file: pbcal's, but edited
    code, err = pbcal(capsys, "run", "job.toml", "--force", "-q")
    refused(code, err, job / "result", "report.md changed since pbcal wrote it")
    assert pbcal(capsys, "run", "job.toml", "--force", "--force", "-q") == (0, "")
    assert verify_manifest(job / "result") == []
    assert sorted(p.name for p in job.iterdir()) == [MANIFEST, "ground.csv", "job.toml", "observations.csv", "result",
                                                     "truth.json"]


def test_simulate_force_replaces_its_job_folder_but_not_the_results_in_it(solved, capsys):
    job = solved
    os.chdir(job.parent)
    before = snapshot(job)
    for force in ([], ["--force"]):
        code, err = pbcal(capsys, "simulate", "prism", "-o", job, "-q", *force)
        refused(code, err, job, "holds 1 item(s) pbcal did not write as part of it (result/, a pbcal run folder)")
    assert snapshot(job) == before
    shutil.rmtree(job / "result")
    (job / "job.toml").write_text("# edited by the user\n")      # a listed file: replaced with --force twice
    assert pbcal(capsys, "simulate", "prism", "-o", job, "--force", "--force", "--seed", "3", "-q") == (0, "")
    assert verify_manifest(job) == [] and "edited" not in (job / "job.toml").read_text()


def test_force_replaces_only_a_folder_of_the_same_kind(job, tmp_path, capsys):
    """`experiments --out JOB --force` does not replace a job folder, nor `run -o` one."""
    os.chdir(tmp_path)
    before = snapshot(job)
    code, err = pbcal(capsys, "experiments", "blunders", "--out", job, "--force", "-q")
    refused(code, err, job, "is a pbcal simulate folder, not a pbcal experiments folder")
    code, err = pbcal(capsys, "simulate", "prism", "-o", tmp_path / "Y", "-q")
    code, err = pbcal(capsys, "run", job / "job.toml", "-o", tmp_path / "Y", "--force", "-q")
    refused(code, err, tmp_path / "Y", "is a pbcal simulate folder, not a pbcal run folder")
    assert snapshot(job) == before and (tmp_path / "Y" / "job.toml").exists()


def test_folder_without_manifest_is_refused(solved, capsys):
    """A result folder written by hand (or by an older pbcal) has no manifest."""
    job = solved
    (job / "result" / MANIFEST).unlink()
    before = snapshot(job)
    code, err = pbcal(capsys, "run", "job.toml", "--force", "-q")
    refused(code, err, job / "result", f"no valid {MANIFEST}")
    assert snapshot(job) == before


def test_damaged_manifest_is_refused(solved, capsys):
    job = solved
    (job / "result" / MANIFEST).write_text("{not json")
    code, err = pbcal(capsys, "run", "job.toml", "--force", "-q")
    refused(code, err, job / "result", f"no valid {MANIFEST}")
    assert (job / "result" / "results.json").exists()


def test_folder_containing_the_job_is_refused(job, tmp_path, capsys):
    """The job folder carries pbcal's manifest, but it holds the job and its inputs."""
    os.chdir(tmp_path)
    before = snapshot(job)
    code, err = pbcal(capsys, "run", job / "job.toml", "-o", job, "--force", "-q")
    refused(code, err, job, "which this run reads")
    assert snapshot(job) == before


def test_folder_holding_an_input_is_refused(job, tmp_path, capsys):
    """A job elsewhere that reads X's CSVs: X is pbcal-written, but its inputs live there."""
    other = tmp_path / "other"
    other.mkdir()
    text = (job / "job.toml").read_text()
    (other / "job.toml").write_text(text.replace('"observations.csv"', f'"{job}/observations.csv"')
                                    .replace('"ground.csv"', f'"{job}/ground.csv"'))
    before = snapshot(job)
    os.chdir(other)
    code, err = pbcal(capsys, "run", "job.toml", "-o", job, "--force", "-q")
    refused(code, err, job, "observations.csv, which this run reads")
    assert snapshot(job) == before


def test_parent_of_current_folder_is_refused(job, capsys):
    before = snapshot(job.parent)
    code, err = pbcal(capsys, "simulate", "prism", "-o", "..", "--force", "-q")
    refused(code, err, job.parent, "contains the current folder")
    assert snapshot(job.parent) == before


def test_home_folder_is_refused(job, tmp_path, monkeypatch, capsys):
    home = tmp_path / "home"
    shutil.copytree(job, home)                       # even a home folder that looks pbcal-written
    monkeypatch.setenv("HOME", str(home))
    os.chdir(tmp_path)
    code, err = pbcal(capsys, "simulate", "prism", "-o", home, "--force", "-q")
    refused(code, err, home, "is the home folder")
    code, err = pbcal(capsys, "simulate", "prism", "-o", tmp_path, "--force", "-q")
    refused(code, err, tmp_path, "is the current folder")
    assert (home / "job.toml").exists()


def test_root_folder_is_refused(job, capsys):
    code, err = pbcal(capsys, "simulate", "prism", "-o", "/", "--force", "-q")
    refused(code, err, "/", "is the root folder")


def test_symlink_output_is_refused(solved, tmp_path, capsys):
    job = solved
    (job / "link").symlink_to(job / "result")
    code, err = pbcal(capsys, "run", "job.toml", "-o", "link", "--force", "-q")
    refused(code, err, job / "link", "is a symbolic link")
    assert (job / "link").is_symlink() and verify_manifest(job / "result") == []


def test_file_put_in_during_the_work_stops_the_replacement(solved, capsys):
    """The rules are checked again just before the swap."""
    job = solved
    before = snapshot(job / "result")
    with pytest.raises(OutputRefused, match="did not write"):
        with atomic_folder(job / "result", "run", overwrite=True) as tmp:
            (job / "result" / "late.txt").write_text("user")
            open(os.path.join(tmp, "results.json"), "w").write("{}")
    assert snapshot(job / "result") == {**before, "late.txt": b"user"}
    assert [p.name for p in job.iterdir() if ".tmp-" in p.name or p.name.endswith(".lock")] == []


def test_replacement_without_atomic_exchange(solved, monkeypatch, capsys):
    """Systems without renameat2 move the old folder aside first; nothing is left over."""
    job = solved
    monkeypatch.setattr(outputs, "_exchange", lambda a, b: False)
    assert pbcal(capsys, "run", "job.toml", "--force", "-q") == (0, "")
    assert verify_manifest(job / "result") == []
    assert sorted(p.name for p in job.iterdir() if p.name.startswith(".")) == [MANIFEST]


def test_failed_solve_leaves_nothing(job, capsys):
    text = (job / "job.toml").read_text().replace("max_iterations = 100", "max_iterations = 2")
    (job / "weak.toml").write_text(text)
    code, err = pbcal(capsys, "run", "weak.toml", "-o", "new/deep/result", "-q")
    assert code == 3, err
    assert not (job / "new").exists()
    assert sorted(p.name for p in job.iterdir()) == [MANIFEST, "ground.csv", "job.toml", "observations.csv",
                                                     "truth.json", "weak.toml"]


def test_report_keeps_the_manifest_valid(solved, capsys):
    job = solved
    (job / "result" / "report.md").unlink()
    assert pbcal(capsys, "report", "result", "-q") == (0, "")
    assert verify_manifest(job / "result") == []


# ---------------------------------------------------------------------------- one writer at a time

def hold_lock(path):
    """Hold `path` as another pbcal process would (a lock file holding pbcal PID)."""
    path.write_text("pbcal 99999\n")
    fd = os.open(path, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def test_second_writer_of_the_same_output_fails(job, capsys):
    """While another process holds result's lock, a run with that output fails at once."""
    fd = hold_lock(job / ".result.lock")
    try:
        code, err = pbcal(capsys, "run", "job.toml", "-q")
        refused(code, err, job / "result", "another pbcal process is writing it")
        os.chdir(job.parent)
        code, err = pbcal(capsys, "simulate", "prism", "-o", job, "--force", "-q")
        os.chdir(job)
        assert code == 2 and "another pbcal process is writing inside it" in err     # the job folder
    finally:
        os.close(fd)
    assert not (job / "result").exists()
    assert pbcal(capsys, "run", "job.toml", "-q") == (0, "")
    assert not (job / ".result.lock").exists()                                       # removed after use


def test_concurrent_runs_do_not_both_succeed(job):
    cmd = [sys.executable, "-m", "pbcal", "run", "job.toml", "-q"]
    procs = [subprocess.Popen(cmd, cwd=job, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    for p in procs:
        p.stderr.close()
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2], results
    err = next(e for c, e in results if c == 2)
    assert "another pbcal process is writing it" in err or "exists (use --force to replace it)" in err
    assert verify_manifest(job / "result") == []


# ---------------------------------------------------------------------------- leftovers of killed runs

def leftover(path, *files):
    """A temporary folder as pbcal makes it (with its marker), holding `files`."""
    path.mkdir()
    (path / PARTIAL).write_text("")
    for f in files:
        (path / f).parent.mkdir(parents=True, exist_ok=True)
        (path / f).write_text("partial")
    return path


def test_leftovers_are_removed_and_reported(job, capsys):
    """The marked leftovers of the target written go; another target's stay for a run of it."""
    tmp = leftover(job / ".result.tmp-ab12cd34", "sub/residuals.csv")
    old = leftover(job / ".result.old-zz99yy88", "half-removed.csv")
    sibling = leftover(job / ".r2.tmp-ab12cd34")              # another target's, its lock is free
    (job / ".r2.lock").write_text("pbcal 12345\n")            # a killed writer's stale lock
    (job / ".tool.lock").write_text("another program's lock")
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    assert code == 0, err
    for p in (tmp, old):
        assert f"pbcal: note: removed {p}, left by an interrupted run" in err and not p.exists()
    assert sibling.exists() and (job / ".r2.lock").exists() and str(sibling) not in err
    assert (job / ".tool.lock").read_text() == "another program's lock"
    code, err = pbcal(capsys, "run", "job.toml", "-q", "--out", "r2")
    assert code == 0 and f"pbcal: note: removed {sibling}" in err and not sibling.exists()
    assert not (job / ".r2.lock").exists()


def test_leftovers_of_a_run_killed_at_its_very_start_are_removed(job, capsys):
    """Killed before the marker was written (an empty folder) or while its lock file was being
    made (the lock's temporary, holding pbcal PID or nothing); a file of yours of that shape stays."""
    empty = job / ".result.tmp-ab12cd34"
    empty.mkdir()
    temporaries = [job / ".tmp-ab12cd34.result.lock", job / ".tmp-zz99yy88.result.lock"]
    temporaries[0].write_text("pbcal 12345\n")
    temporaries[1].write_text("")
    mine = job / ".tmp-qq11ww22.result.lock"
    mine.write_text("my own")
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    assert code == 0, err
    for p in (empty, *temporaries):
        assert f"pbcal: note: removed {p}, left by an interrupted run" in err and not p.exists()
    assert mine.read_text() == "my own"


def test_foreign_lock_file_is_not_touched(job, capsys):
    (job / ".result.lock").write_text("my notes, oddly named")
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    refused(code, err, job / "result", ".result.lock exists and is not a pbcal lock file")
    assert (job / ".result.lock").read_text() == "my notes, oddly named" and not (job / "result").exists()


def test_folder_moved_aside_by_a_killed_run_is_restored(solved, capsys):
    """Killed between moving the old folder aside and renaming the new one in place."""
    job = solved
    before = snapshot(job / "result")
    old = leftover(job / ".result.old-ab12cd34")
    (job / "result").rename(old / "previous")
    code, err = pbcal(capsys, "run", "job.toml", "-q")
    refused(code, err.splitlines()[-1] + "\n", job / "result", "exists (use --force to replace it)")
    assert f"pbcal: note: restored {job / 'result'} from {old}" in err
    assert snapshot(job / "result") == before and not old.exists()


def test_folder_moved_aside_blocks_replacing_its_parent(job, tmp_path, capsys):
    """simulate --force on the job folder does not delete a result a killed run moved aside."""
    (leftover(job / ".result.old-ab12cd34") / "previous").mkdir()
    os.chdir(tmp_path)
    code, err = pbcal(capsys, "simulate", "prism", "-o", job, "--force", "-q")
    refused(code, err, job, ".result.old-ab12cd34/, a folder an interrupted run moved aside")
    assert (job / ".result.old-ab12cd34" / "previous").is_dir()


def test_leftovers_of_a_live_writer_are_left_alone(job, capsys):
    tmp = leftover(job / ".result.tmp-ab12cd34")
    fd = hold_lock(job / ".result.lock")
    try:
        code, err = pbcal(capsys, "run", "job.toml", "-q")
        assert code == 2 and "another pbcal process is writing it" in err
        assert tmp.exists()
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------- experiments --out

def test_experiments_refuse_a_folder_pbcal_did_not_write(tmp_path, capsys):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "experiments.csv").write_text("my own table")
    for scenario in ("prism", "calibration", "preanalysis", "blunders", "consistency"):
        for force in ([], ["--force"]):
            code, err = pbcal(capsys, "experiments", scenario, "--out", d, "-q", *force)
            refused(code, err, d, "was not written by pbcal")
    assert snapshot(d) == {"experiments.csv": b"my own table"}


def test_experiments_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("x")
    code, err = pbcal(capsys, "experiments", "preanalysis", "--out", f, "-q")
    refused(code, err, f, "is a file, not a folder")
    assert f.read_text() == "x"


def test_experiments_write_a_pbcal_folder_and_replace_it_with_force(tmp_path, monkeypatch, capsys):
    from pbcal.graphs.experiments import preanalysis_studies as preanalysis   # the studies themselves: test_cli
    monkeypatch.setattr(preanalysis, "gcp_study", lambda model: [dict(model=model, layout="spread", n_gcp=6)])
    monkeypatch.setattr(preanalysis, "interior_study", lambda: [dict(passes=1, interior="f", estimable=True,
                                                                    max_correlation=0.1, between="")])
    d = tmp_path / "pre"
    assert pbcal(capsys, "experiments", "preanalysis", "--out", d, "-q") == (0, "")
    doc = json.loads((d / MANIFEST).read_text())
    assert doc["kind"] == "experiments" and doc["written_by"].endswith("experiments preanalysis")
    assert verify_manifest(d) == []
    assert set(doc["files"]) == {"preanalysis.md", "preanalysis_gcp.csv", "preanalysis_interior.csv"}
    code, err = pbcal(capsys, "experiments", "preanalysis", "--out", d, "-q")
    refused(code, err, d, "exists (use --force to replace it)")
    assert pbcal(capsys, "experiments", "preanalysis", "--out", d, "--force", "-q") == (0, "")
    assert verify_manifest(d) == [] and sorted(os.listdir(tmp_path)) == ["pre"]


def test_a_file_that_cannot_be_written_is_named_not_its_temporary(tmp_path):
    """atomic_write_text writes a temporary sibling first: when even that cannot be made, the
    error names the file asked for (it named .tmp-XXXXXXXX<name>, a file the user never gave)."""
    from pbcal.scenarios.atomic import atomic_write_text
    (tmp_path / "plain").write_text("a file, not a folder")
    target = tmp_path / "plain" / "out.csv"
    with pytest.raises(OSError) as e:
        atomic_write_text(target, "x", create_folder=False)
    assert e.value.filename == str(target)


@pytest.mark.parametrize("signal_exc", [KeyboardInterrupt, SystemExit])
def test_interrupt_between_temporary_and_its_guard_leaves_nothing(tmp_path, monkeypatch, signal_exc):
    """A signal that lands right after the temporary folder is made (before atomic_folder's
    clean-up guards it: the window test_hostile_runs' signal at the folder's first appearance
    hit, leaving a `.NAME.tmp-*`): the reservation's release removes it with the lock held;
    an existing folder of the user is untouched."""
    made = outputs._temporary_folder

    def interrupted(parent, name, kind):
        made(parent, name, kind)
        raise signal_exc()
    monkeypatch.setattr(outputs, "_temporary_folder", interrupted)
    (tmp_path / "other.txt").write_text("user")
    with pytest.raises(signal_exc):
        with atomic_folder(tmp_path / "result", "run"):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.txt"]
