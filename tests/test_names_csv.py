"""Issue 24, items 17-19: names and CSV headers refused as ids are, and every error on one
short line.

- A CSV header that names a column twice is refused by every reader of CSV input
  (observations, ground control, chip lists, locate --points, a result folder's CSVs),
  naming the file and the column: which of the two columns holds the values would be a guess.
- A name of the job (the job's name, a sensor's, a camera's, an arc's) becomes a history key,
  a folder name or report text: a line break, another control character, a path separator,
  a blank or surrounding blanks are refused, naming the key.
- An error message is one line, without numpy's RuntimeWarnings before it, and a huge value
  in it (a 300 KB point id) is cut, saying so.
"""

import json
import warnings

import pytest

from pbcal.graphs.cli import main
from pbcal.graphs.jobs import load_job
from pbcal.graphs.jobs.schema import JobError
from pbcal.graphs.output.result_folder import read_csv
from pbcal.graphs.products.locate import read_points
from pbcal.scenarios.chip_files import CHIP_COLUMNS, read_chip_list
from pbcal.scenarios.files import FileError, read_ground, read_observations


def _run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# ------------------------------------------------------------------ item 19: duplicated columns

def _duplicated(path, column):
    """The CSV `path` with its column `column` repeated as the last column (other values)."""
    lines = path.read_text().splitlines()
    k = lines[0].split(",").index(column)
    out = [lines[0] + f",{column}"] + [row + "," + ("x" if row.split(",")[k] else "") for row in lines[1:]]
    path.write_text("\n".join(out) + "\n")
    return str(path)


@pytest.mark.parametrize("name, column, reader", [("observations.csv", "column", read_observations),
                                                   ("observations.csv", "point_id", read_observations),
                                                   ("ground.csv", "x", read_ground),
                                                   ("ground.csv", "role", read_ground)])
def test_a_job_csv_naming_a_column_twice_is_refused(simulated_job, tmp_path, name, column, reader):
    path = _duplicated(simulated_job.copy("prism", tmp_path / "job") / name, column)
    with pytest.raises(FileError) as exc:
        reader(path)
    assert str(exc.value).startswith(f"{path}, line 1: the header names column {column!r} twice")


def test_a_chip_list_naming_a_column_twice_is_refused(tmp_path):
    path = tmp_path / "chips.csv"
    path.write_text(",".join(CHIP_COLUMNS + ("size_px",)) + "\nc.tif,P1,img,0,10,20,5,5,disc,8,,9\n")
    with pytest.raises(FileError, match=r"chips.csv, line 1: the header names column 'size_px' twice \(fields 10 "
                                        r"and 12\)"):
        read_chip_list(str(path))


def test_a_points_file_naming_a_column_twice_is_refused(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("column,line,height_m,line\n200,100,180,5\n")
    with pytest.raises(FileError, match="p.csv, line 1: the header names column 'line' twice"):
        read_points(str(path))


def test_a_result_csv_naming_a_column_twice_is_refused(simulated_job, tmp_path):
    result = simulated_job.copy("prism", tmp_path / "job", solved=True) / "result"
    path = _duplicated(result / "residuals.csv", "v_column_px")
    with pytest.raises(FileError, match="residuals.csv, line 1: the header names column 'v_column_px' twice"):
        read_csv(path)


def test_run_refuses_a_duplicated_column_on_one_line(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism", tmp_path / "job")
    path = _duplicated(job / "observations.csv", "line")
    code, _, err = _run(["run", str(job / "job.toml"), "-q", "--no-history"], capsys)
    assert code == 2 and not (job / "result").exists()
    assert err == f"pbcal: error: {path}, line 1: the header names column 'line' twice (fields 5 and 7); " \
                  f"rename or remove one\n"


# ------------------------------------------------------------------ item 18: names

def _renamed(job, old, new):
    """job.toml of `job` with its first line `old` (a `name = ...` or `id = ...` line) giving
    the value `new` (a TOML basic string: JSON's escapes are TOML's)."""
    path = job / "job.toml"
    text = path.read_text()
    assert old in text
    key = old.split(" = ")[0]
    path.write_text(text.replace(old, f"{key} = {json.dumps(new)}", 1))
    return path


BAD_NAMES = [("a\nb", "holds a line break or another control character"),
             ("prism\abell", "holds a line break or another control character"),
             ("   ", "is blank"), (" nadir", "begins or ends with blanks"),
             ("../../x", "holds a path separator"), ("a\\b", "holds a path separator")]


@pytest.mark.parametrize("scenario, line, key", [
    ("prism", 'name = "prism-nadir-K1-seed0"', "name"),
    ("prism", 'id = "nadir"', "images[0].id"),
    ("jitter", 'name = "STAGGERED"', "sensor.name"),
    ("strip", 'name = "nadir"', "cameras[1].name"),
    ("strip", 'name = "pass"', "arcs[0].name")])
@pytest.mark.parametrize("bad, why", BAD_NAMES)
def test_a_name_that_cannot_be_a_key_file_name_or_report_text_is_refused(simulated_job, tmp_path, scenario, line,
                                                                         key, bad, why):
    path = _renamed(simulated_job.copy(scenario, tmp_path / "job"), line, bad)
    with pytest.raises(JobError) as exc:
        load_job(path, observations=False)
    assert str(exc.value).startswith(f"{path}: {key}: {bad!r} {why}; a name is printable text")


def test_a_good_name_with_blanks_and_unicode_is_kept(simulated_job, tmp_path):
    path = _renamed(simulated_job.copy("prism", tmp_path / "job"), 'name = "prism-nadir-K1-seed0"', "Ré 2 nadir")
    assert load_job(path).name == "Ré 2 nadir"


def test_a_name_never_puts_the_result_folder_outside_the_job_folder(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism", tmp_path / "a" / "b" / "job")
    path = _renamed(job, 'name = "prism-nadir-K1-seed0"', "../../x")
    path.write_text(path.read_text().replace('[output]\nfolder = "result"\n', ""))
    code, _, err = _run(["run", str(path), "-q", "--no-history"], capsys)
    assert code == 2 and err.count("\n") == 1 and "name: '../../x' holds a path separator" in err
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_dir()) == ["a", "b", "job"]


# ------------------------------------------------------------------ item 17: one short line

def _edited(job, old, new):
    path = job / "job.toml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("scenario, old, new, message", [
    ("prism", "position_m = [4099242.9784568762", "position_m = [1e300",
     "images[0].metadata.position_m: lies inf km from the Earth's centre, not on an orbit"),
    ("prism", "velocity_m_s = [-2990.1101781764005", "velocity_m_s = [-1e300",
     "images[0].metadata.velocity_m_s: speed inf m/s is not an orbital speed"),
    ("prism-calibration", 'X0 = {mode = "weighted", value = 4095537.2895545634',
     'X0 = {mode = "weighted", value = 1e300',
     "images[0].parameters.X0.value: 1e+300 is beyond the sanity bound +-1e+15 of a parameter value"),
    ("prism-calibration", 'VX0 = {mode = "fixed", value = -3000.8037346107685}', 'VX0 = {mode = "fixed", value = -1e200}',
     "images[0].parameters.VX0.value: -1e+200 is beyond the sanity bound"),
    ("prism-calibration", 'df = {mode = "free", value = 0.0}', 'df = {mode = "fixed", value = 1e300}',
     "camera.interior.df.value: 1e+300 is beyond the sanity bound"),
    ("prism-calibration", 'py = {mode = "free", value = 0.0}', 'py = {mode = "fixed", value = 1e300}',
     "camera.ccd0.py.value: 1e+300 is beyond the sanity bound"),
    ("prism-calibration", 'py = {mode = "free", value = 0.0}', 'py = {mode = "fixed", value = 1e15}',
     "calibration run did not converge")])
def test_a_wild_value_is_refused_without_numpy_warnings(simulated_job, tmp_path, capsys, scenario, old, new,
                                                        message):
    """numpy's RuntimeWarnings (overflow, divide by zero, invalid value) turned into errors:
    a warning anywhere would end the run with exit 4 (internal error) instead of this line.
    A parameter value within the sanity bound (py = 1e15 m) is solved and fails without one."""
    path = _edited(simulated_job.copy(scenario, tmp_path / "job"), old, new)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code, _, err = _run(["run", str(path), "-q", "--no-history"], capsys)
    assert err.count("\n") == 1 and message in err
    assert (code, err.split(": ")[1]) == ((3, "solve failed") if "converge" in message else (2, "error"))


def test_a_huge_point_id_is_cut_in_the_message_saying_so(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism", tmp_path / "job")
    with open(job / "observations.csv", "a") as f:
        f.write("Q" * 300_000 + ",nadir,0,100.0,200.0,1.0\n")
    code, _, err = _run(["run", str(job / "job.toml"), "-q", "--no-history"], capsys)
    assert code == 2 and err.count("\n") == 1 and len(err) < 1000
    assert f"point {'Q' * 100}...[299800 characters cut]...{'Q' * 100} is not in any ground control file" in err


def test_a_huge_pixel_value_is_written_as_a_number(simulated_job, tmp_path, capsys):
    job = simulated_job.copy("prism", tmp_path / "job")
    lines = (job / "observations.csv").read_text().splitlines()
    row = lines[1].split(",")
    lines[1] = ",".join(row[:3] + ["1e300"] + row[4:])
    (job / "observations.csv").write_text("\n".join(lines) + "\n")
    code, _, err = _run(["run", str(job / "job.toml"), "-q", "--no-history"], capsys)
    assert code == 2 and "line 2: column 1e+300, line 2820.761 lie outside the image" in err
