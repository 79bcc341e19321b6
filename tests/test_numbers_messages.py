"""Issue 11, numbers and messages: physical ranges for heights and sigmas, negative values on
the command line, and messages that name the file and the problem -- never a numpy warning,
a Python traceback or internal text."""

import re
import shutil
import warnings

import pytest

from pbcal.graphs.cli import main
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.jobs import write_orientation_job
from pbcal.scenarios.prism import simulate_prism_scene

from realdata import PLEIADES

PRODUCT = str(PLEIADES[0])          # scene centre about lon 57.35, lat 22.03


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    base = tmp_path_factory.mktemp("numbers") / "job"
    write_orientation_job(base, scene_job(simulate_prism_scene(0), "nadir", "K1", 1), "nadir", "o")
    return base


@pytest.fixture
def job(template, tmp_path):
    folder = tmp_path / "job"
    shutil.copytree(template, folder)
    return folder


def run(argv, capsys):
    """main(argv) in process -> (exit code, stdout, stderr); warnings are recorded, and none
    may be raised (they would reach the user's terminal)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            code = main(argv)
        except SystemExit as e:            # argparse
            code = e.code
    out, err = capsys.readouterr()
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
    assert "Traceback" not in err and "Warning" not in err, err
    return code, out, err


def edit(path, old, new):
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new))


# ---------------------------------------------------------------------------- locate

@pytest.mark.parametrize("height", ["1e9", "1e6", "-1e7"])
def test_locate_height_outside_the_physical_range_is_an_error(capsys, height):
    code, out, err = run(["locate", PRODUCT, "1000", "2000", "--", height], capsys)
    assert code == 2 and out == ""
    assert "height" in err and "outside the physical range" in err


def test_locate_inverse_height_outside_the_physical_range_is_an_error(capsys):
    code, _, err = run(["locate", PRODUCT, "--inverse", "57.35", "22.03", "5e5"], capsys)
    assert code == 2 and "outside the physical range" in err


def test_negative_height_is_a_value_not_an_option(capsys):
    code, out, err = run(["locate", PRODUCT, "1000", "2000", "-1e3"], capsys)
    assert code == 0, err
    code2, out2, _ = run(["locate", PRODUCT, "1000", "2000", "--", "-1000"], capsys)
    assert code2 == 0 and out == out2


def test_negative_values_with_inverse_after_them(capsys):
    code, out, err = run(["locate", PRODUCT, "57.2228698951", "21.9670583901", "-1.5e2", "--inverse"], capsys)
    assert code == 0, err
    assert len(out.split()) == 2


def test_locate_binary_file_names_the_file(tmp_path, capsys):
    path = tmp_path / "image.tif"
    path.write_bytes(b"II*\x00" + bytes(range(256)) * 8)
    code, _, err = run(["locate", str(path), "1", "1", "0"], capsys)
    assert code == 2 and str(path) in err and "binary" in err


def test_locate_non_utf8_text_names_the_file(tmp_path, capsys):
    path = tmp_path / "x.rpb"
    path.write_bytes(b"lineOffset = \xff\xfe 12\n")
    code, _, err = run(["locate", str(path), "1", "1", "0"], capsys)
    assert code == 2 and str(path) in err and "codec" not in err.split(str(path))[0]


def test_inverse_with_swapped_lon_lat_says_so(capsys):
    code, _, err = run(["locate", PRODUCT, "--inverse", "21.9670583901", "57.2228698951", "100"], capsys)
    assert code == 2
    assert "behind the camera" not in err
    assert "swapped" in err and "LON LAT" in err and PRODUCT in err


def test_inverse_far_from_the_scene_says_how_far(capsys):
    code, _, err = run(["locate", PRODUCT, "--inverse", "10.0", "50.0", "100"], capsys)
    assert code == 2 and re.search(r"lies \d+ km from the scene", err), err


# ---------------------------------------------------------------------------- sigmas and metadata

def test_tiny_sigma_px_is_refused_by_file_and_line(job, capsys):
    lines = (job / "observations.csv").read_text().split("\n")
    lines[1] = lines[1].rsplit(",", 1)[0] + ",1e-300"
    (job / "observations.csv").write_text("\n".join(lines))
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 2
    assert "observations.csv, line 2: column 'sigma_px'" in err and "sanity range" in err
    assert "P0," not in err


def test_huge_ground_sigma_is_refused_by_file_and_line(job, capsys):
    edit(job / "ground.csv", "0.5,0.5,0.5,GCP", "1e308,0.5,0.5,GCP")
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 2
    assert "ground.csv, line 2: column 'sigma_e'" in err and "sanity range" in err
    assert "SVD" not in err


def test_sigma_bounds_in_the_api(template):
    """orient_image's own validation refuses implausible sigmas too (jobs built in Python)."""
    from pbcal.graphs.jobs import load_job
    from pbcal.graphs.builders.orientation import orient_image
    job = load_job(template / "job.toml").job
    job.measurements.sigma_px = job.measurements.sigma_px * 0 + 1e-300
    with pytest.raises(ValueError, match="sanity range"):
        orient_image(job)


def test_position_at_the_earth_centre_is_refused_without_warnings(job, capsys):
    text = (job / "job.toml").read_text()
    text = re.sub(r"position_m = \[[^\]]*\]", "position_m = [0, 0, 0]", text)
    (job / "job.toml").write_text(text)
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 2 and "images[0].metadata.position_m" in err and "orbit" in err


def test_velocity_that_is_not_orbital_is_refused(job, capsys):
    text = (job / "job.toml").read_text()
    text = re.sub(r"velocity_m_s = \[[^\]]*\]", "velocity_m_s = [1e9, 0, 0]", text)
    (job / "job.toml").write_text(text)
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 2 and "images[0].metadata.velocity_m_s" in err


def test_binary_observation_file_names_the_file(job, capsys):
    (job / "observations.csv").write_bytes(bytes(range(256)) * 4)
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 2 and "observations.csv: is a binary file" in err


def test_iteration_limit_is_named(job, capsys):
    edit(job / "job.toml", "max_iterations = 100", "max_iterations = 1")
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 3
    assert "iteration limit" in err and "max_iterations = 1" in err
    assert not (job / "result").exists()


# ---------------------------------------------------------------------------- report on damaged folders

@pytest.fixture(scope="module")
def result(template, tmp_path_factory):
    folder = tmp_path_factory.mktemp("result") / "job"
    shutil.copytree(template, folder)
    assert main(["run", str(folder / "job.toml"), "-q"]) == 0
    return folder / "result"


@pytest.fixture
def damaged(result, tmp_path):
    folder = tmp_path / "result"
    shutil.copytree(result, folder)
    return folder


def test_report_on_an_intact_folder(damaged, capsys):
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 0, err


def test_report_on_empty_results_json(damaged, capsys):
    (damaged / "results.json").write_text("{}")
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2
    assert "results.json" in err and "missing 'run'" in err
    assert err.strip() != "pbcal: error: 'run'"


def test_report_on_results_json_with_wrong_types(damaged, capsys):
    text = (damaged / "results.json").read_text()
    (damaged / "results.json").write_text(re.sub(r'"sigma0_sq": [^,\n]+', '"sigma0_sq": "x"', text, count=1))
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2 and "results.json" in err and "statistics.sigma0_sq" in err


def test_report_on_garbage_residuals(damaged, capsys):
    (damaged / "residuals.csv").write_text("garbage\n")
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2
    assert "residuals.csv" in err and "zero-size" not in err


def test_report_on_residuals_with_bad_numbers(damaged, capsys):
    lines = (damaged / "residuals.csv").read_text().split("\n")
    lines[2] = lines[2].rsplit(",", 1)[0] + ",oops"
    (damaged / "residuals.csv").write_text("\n".join(lines))
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2 and "residuals.csv, line 3: column 'weight': 'oops' is not a number" in err


def test_report_on_header_only_residuals(damaged, capsys):
    (damaged / "residuals.csv").write_text((damaged / "residuals.csv").read_text().split("\n")[0] + "\n")
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2 and "residuals.csv: has no data rows" in err


def test_report_on_missing_residuals_is_a_read_error(damaged, capsys):
    (damaged / "residuals.csv").unlink()
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2
    assert "residuals.csv" in err and "missing" in err and "cannot write" not in err


def test_report_on_binary_results_json(damaged, capsys):
    (damaged / "results.json").write_bytes(b"\xff\xfe\x00garbage")
    code, _, err = run(["report", str(damaged), "-q"], capsys)
    assert code == 2 and "results.json" in err and "damaged" in err


@pytest.mark.parametrize("z", ["1.3407807929942597e+154", "-1e7", "1e6"])
def test_ground_height_off_the_earth_is_refused_by_file_and_line(job, capsys, z):
    lines = (job / "ground.csv").read_text().split("\n")
    f = lines[2].split(",")
    f[3] = z
    lines[2] = ",".join(f)
    (job / "ground.csv").write_text("\n".join(lines))
    code, _, err = run(["run", str(job / "job.toml"), "-q"], capsys)
    assert code == 2 and "ground.csv, line 3: point P01" in err and "Earth's surface" in err
