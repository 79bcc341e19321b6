"""Memory and messages (issue 24, items 11 and 13-16): every refusal is one line that names
the file, the key or the holder, and gives the real cause.

- 11: a chip is bounded in size before its pixels are read, and `pbcal measure` reads and
  measures the chips one at a time (a chip list never sits in memory whole);
- 13: a history locked by another process is reported as locked (by the pbcal runs in
  progress in it when the database shows them), after waiting for it;
- 14: a job folder whose name is not UTF-8 is refused before the solve, by name;
- 15: a 5000-digit TOML integer, a zero quaternion of the product's attitude, a NaN or
  negative variance in the history's priors, a deleted working folder and an ASCII-only
  standard output each give a message that names the file, the key or the folder;
- 16: a NaN of the product's ephemeris is named as such (not "GCPs lie outside the scene"),
  and a history whose `runs` table has lost its primary key is refused before the solve.

Every database is an explicit path under tmp_path (XDG_DATA_HOME points there)."""

import pbcal  # noqa: F401

import csv
import io
import json
import os
import re
import shutil
import sqlite3
import sys

import numpy as np
import pytest

import pbcal.graphs.adjustment.result as adjusted_module
import pbcal.graphs.history.store as store_module
import pbcal.graphs.jobs.chip_measurements as chip_measurements
from pbcal.graphs.cli import main
from pbcal.scenarios import chip_files

SENSOR = "prism-nadir"
PRODUCT = "PHRDIMAP_P1BP--2018122638935449CP.XML"


@pytest.fixture(autouse=True)
def private_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("PBCAL_HISTORY", raising=False)


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(code, err):
    assert code == 2, err
    assert err.startswith("pbcal: error: ") and len(err.strip().splitlines()) == 1, err
    return err


@pytest.fixture
def no_solve(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("the solve ran although the input is refused")
    monkeypatch.setattr(adjusted_module, "solve_adjustment", fail)


@pytest.fixture(scope="module")
def recorded(simulated_job, tmp_path_factory):
    """A calibration job and one real run of it recorded in h.sqlite: (job file, database)."""
    base = tmp_path_factory.mktemp("recorded")
    job = simulated_job.copy("prism-calibration", base / "job") / "job.toml"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_DATA_HOME", str(base / "xdg"))
        assert main(["run", str(job), "-o", str(base / "r1"), "--history", str(base / "h.sqlite"), "-q"]) == 0
    return job, base / "h.sqlite"


# ------------------------------------------------------------------ 15: the file and the key

def test_a_5000_digit_toml_integer_names_the_job_and_its_line(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism-calibration", tmp_path / "job") / "job.toml"
    lines = job.read_text().splitlines()
    lines.insert(3, "seed = " + "9" * 5000)
    job.write_text("\n".join(lines) + "\n")
    err = one_line_error(*run(["run", job, "--no-history", "-q"], capsys)[::2])
    assert f"{job}: line 4: " in err and "5000 digits" in err


def _product_copy(simulated_job, tmp_path, edit):
    folder = simulated_job.copy("pleiades", tmp_path / "pl")
    xml = folder / PRODUCT
    xml.write_text(edit(xml.read_text()))
    return folder / "job.toml", xml


def _zero_attitude_polynomials(text):
    i, j = text.index("<Polynomial_Models>"), text.index("</Polynomial_Models>")
    zeroed = re.sub(r"<COEFFICIENTS>([^<]*)</COEFFICIENTS>",
                    lambda m: "<COEFFICIENTS>" + " ".join("0" for _ in m.group(1).split()) + "</COEFFICIENTS>",
                    text[i:j])
    return text[:i] + zeroed + text[j:]


def test_a_zero_quaternion_of_the_product_names_the_product(simulated_job, tmp_path, capsys, no_solve):
    job, xml = _product_copy(simulated_job, tmp_path, _zero_attitude_polynomials)
    err = one_line_error(*run(["run", job, "-q"], capsys)[::2])
    assert f"{xml}: Sensor_Attitudes" in err and "quaternion of norm 0" in err, err
    assert "job.toml: zero quaternion" not in err


def test_a_nan_of_the_product_ephemeris_is_named_not_ground_outside_the_scene(simulated_job, tmp_path, capsys,
                                                                               no_solve):
    job, xml = _product_copy(simulated_job, tmp_path,
                             lambda t: re.sub(r'(<LOCATION_VALUES unit="m">)[0-9.]+ ', r"\1NaN ", t))
    err = one_line_error(*run(["run", job, "-q"], capsys)[::2])
    assert f"{xml}: element LOCATION_VALUES holds NaN" in err, err
    assert "outside the scene" not in err


def _damaged_prior(recorded, tmp_path, variance):
    job, db = recorded
    folder = tmp_path / "job"
    shutil.copytree(job.parent, folder)
    copy = tmp_path / "h.sqlite"
    shutil.copy(db, copy)
    with sqlite3.connect(copy) as con:
        names, cov = con.execute("SELECT parameters, covariance FROM runs WHERE id = 1").fetchone()
        cov = json.loads(cov)
        k = json.loads(names).index("mounting.bX")
        cov[k][k] = variance
        con.execute("UPDATE runs SET covariance = ? WHERE id = 1", (json.dumps(cov),))
    (folder / "job.toml").write_text(job.read_text() + '\n[priors]\nfrom_history = "latest"\n')
    return folder / "job.toml", copy


@pytest.mark.parametrize("variance, shown", [(float("nan"), "nan"), (-1e-8, "-1e-08")])
def test_a_damaged_prior_variance_names_the_history_run_and_parameter(recorded, tmp_path, capsys, no_solve,
                                                                      variance, shown):
    job, db = _damaged_prior(recorded, tmp_path, variance)
    err = one_line_error(*run(["run", job, "--history", db, "-o", tmp_path / "r", "-q"], capsys)[::2])
    assert "priors.from_history" in err and str(db) in err and "run 1" in err, err
    assert f"mounting.bX has the variance {shown}" in err, err
    assert "no positive sigma" not in err


def test_a_deleted_working_folder_is_named(simulated_job, tmp_path, capsys, monkeypatch):
    job = simulated_job.copy("prism-calibration", tmp_path / "job") / "job.toml"
    gone = tmp_path / "gone"
    gone.mkdir()
    monkeypatch.chdir(gone)
    gone.rmdir()
    err = one_line_error(*run(["run", job, "--no-history", "-o", "r", "-q"], capsys)[::2])
    assert "the current folder no longer exists" in err, err       # $PWD is not this folder: not named
    monkeypatch.setenv("PWD", str(gone))                            # as the shell that was in it
    err = one_line_error(*run(["run", job, "--no-history", "-o", "r", "-q"], capsys)[::2])
    assert f"the current folder {gone} no longer exists" in err, err


def test_an_ascii_standard_output_prints_other_characters_escaped(recorded, tmp_path, capsys, monkeypatch):
    """PYTHONIOENCODING=ascii: a history in a folder named "é" is listed, its name escaped, not
    refused with "'ascii' codec can't encode character"."""
    (tmp_path / "é").mkdir()
    db = tmp_path / "é" / "h.sqlite"
    shutil.copy(recorded[1], db)
    capsys.readouterr()
    with capsys.disabled():
        stdout = io.TextIOWrapper(io.BytesIO(), encoding="ascii")
        monkeypatch.setattr(sys, "stdout", stdout)
        code = main(["history", SENSOR, "--history", str(db)])
        stdout.flush()
        printed = stdout.buffer.getvalue().decode("ascii")
    assert code == 0
    assert f"History database: {tmp_path}/\\xe9/h.sqlite" in printed, printed


# ------------------------------------------------------------------ 16: the real cause

def test_a_history_whose_runs_table_lost_its_primary_key_is_refused_before_the_solve(recorded, tmp_path, capsys,
                                                                                     no_solve):
    job, db = recorded
    damaged = tmp_path / "h.sqlite"
    with sqlite3.connect(db) as src, sqlite3.connect(damaged) as con:
        for (sql,) in src.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND name != 'sqlite_sequence'"):
            con.execute(sql.replace("id INTEGER PRIMARY KEY AUTOINCREMENT", "id INTEGER"))
        con.executemany("INSERT INTO pbcal_meta VALUES (?, ?)", src.execute("SELECT * FROM pbcal_meta").fetchall())
    err = one_line_error(*run(["run", job, "--history", damaged, "-o", tmp_path / "r", "-q"], capsys)[::2])
    assert f"{damaged} is not a pbcal history (table runs has no primary key id" in err, err
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------ 13: a locked history

@pytest.fixture
def short_wait(monkeypatch):
    monkeypatch.setattr(store_module, "LOCK_TIMEOUT_S", 0.3)


def test_a_locked_history_is_reported_as_locked(recorded, tmp_path, capsys, short_wait):
    db = tmp_path / "h.sqlite"
    shutil.copy(recorded[1], db)
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        err = one_line_error(*run(["history", SENSOR, "--history", db], capsys)[::2])
    finally:
        holder.close()
    assert f"history {db} is locked by another process" in err and "waited 0.3 s" in err, err
    assert "not a pbcal history" not in err and "damaged" not in err
    assert run(["history", SENSOR, "--history", db], capsys)[0] == 0      # free again: read


def test_a_locked_history_names_the_run_in_progress(recorded, tmp_path, capsys, short_wait):
    """A run in progress (its pending row: pid, host) holds the database for writing: a run
    that must record waits, then names it."""
    job, src = recorded
    db = tmp_path / "h.sqlite"
    shutil.copy(src, db)
    import socket
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("INSERT INTO runs (sensor, utc, parameters, covariance, fixed, status, pid, host) VALUES "
                   "(?, '2026-01-01T00:00:00+00:00', '[]', '[]', '{}', 'pending', ?, ?)",
                   (SENSOR, os.getppid(), socket.gethostname()))
    holder.execute("BEGIN IMMEDIATE")
    holder.execute("UPDATE runs SET utc = utc WHERE id = 2")
    try:
        err = one_line_error(*run(["run", job, "--history", db, "-o", tmp_path / "r", "-q"], capsys)[::2])
    finally:
        holder.close()
    assert f"history {db} is locked by another process" in err, err
    assert f"(pbcal runs in progress in it: run 2 (pid {os.getppid()} on {socket.gethostname()}, since" in err, err
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------ 14: a job folder whose name is not UTF-8

@pytest.mark.skipif(sys.getfilesystemencoding() != "utf-8", reason="needs a UTF-8 file system encoding")
def test_a_job_folder_whose_name_is_not_utf8_is_refused_before_the_solve(simulated_job, tmp_path, capsys, no_solve):
    folder = tmp_path / os.fsdecode(b"bad\xff")
    job = simulated_job.copy("prism-calibration", folder) / "job.toml"
    err = one_line_error(*run(["run", job, "--history", tmp_path / "h.sqlite", "-q"], capsys)[::2])
    assert f"{tmp_path}/bad\\xff" in err and "is not valid UTF-8" in err, err
    assert "surrogates not allowed" not in err
    assert not (folder / "result").exists() and not (tmp_path / "h.sqlite").exists()


# ------------------------------------------------------------------ 11: chips bounded and streamed

def _huge_tiff(path, side):
    import tifffile
    tifffile.imwrite(path, np.zeros((side, 8), np.uint8))


def _huge_png_header(path, side):
    """A PNG whose header (IHDR: width, height, 8-bit grey) promises side x side pixels and
    which holds none: only a reader of the header refuses it by its size."""
    import struct
    import zlib
    ihdr = struct.pack(">II5B", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
                     + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))


@pytest.mark.parametrize("name, write, shown", [("huge.tif", _huge_tiff, "8 x {side}"),
                                                ("huge.png", _huge_png_header, "{side} x {side}")])
def test_a_huge_chip_is_refused_before_its_pixels_are_read(tmp_path, capsys, monkeypatch, name, write, shown):
    side = chip_files.MAX_CHIP_SIDE + 1
    write(tmp_path / name, side)
    with open(tmp_path / "chips.csv", "w", newline="") as f:
        csv.writer(f).writerows([chip_files.CHIP_COLUMNS, [name, "P1", "img", 1, 4.0, 4.0, 0, 0, "circle", 14.0, ""]])

    def no_pixels(path):
        raise AssertionError("the pixels of a chip over the bound were read")
    monkeypatch.setattr(chip_files, "_read_tiff", no_pixels)
    monkeypatch.setattr(chip_files, "_read_png", no_pixels)
    err = one_line_error(*run(["measure", tmp_path / "chips.csv", "-o", tmp_path / "obs.csv"], capsys)[::2])
    assert (f"{name}: is {shown.format(side=side)} pixels; a chip is at most {chip_files.MAX_CHIP_SIDE} pixels"
            in err), err
    assert not (tmp_path / "obs.csv").exists()


def test_the_chip_bound_holds_the_largest_target_a_chip_list_takes():
    """size_px is at most 1000 (chip_files.read_chip_list); its chip must be allowed."""
    from pbcal.measure import min_chip_side
    assert max(min_chip_side(t, 1000.0, 499.0) for t in ("circle", "cross", "L")) <= chip_files.MAX_CHIP_SIDE


def test_measure_reads_and_measures_one_chip_at_a_time(simulated_job, tmp_path, capsys, monkeypatch):
    folder = tmp_path / "field"
    assert main(["simulate", "prism-calibration", "--chips", "-o", str(folder), "-q"]) == 0
    with open(folder / "chips.csv") as f:
        rows = list(csv.reader(f))
    with open(folder / "chips.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows[:6])                       # five chips suffice
    held = []
    read, measure = chip_files.read_chip, chip_measurements.measure_chip

    def reading(path):
        held.append(path)
        return read(path)

    def measuring(pixels, *a, **k):
        assert len(held) == 1, f"{len(held)} chips in memory at once"
        try:
            return measure(pixels, *a, **k)
        finally:
            held.clear()
    monkeypatch.setattr(chip_measurements, "read_chip", reading)
    monkeypatch.setattr(chip_measurements, "measure_chip", measuring)
    assert main(["measure", str(folder / "chips.csv"), "-o", str(tmp_path / "obs.csv"), "-q"]) == 0
    assert len((tmp_path / "obs.csv").read_text().splitlines()) == 6
