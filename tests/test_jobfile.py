"""Invalid jobs: every defect is refused before anything runs, with exit code 2, a one-line
message naming the file, the key or line, and the problem, and nothing written."""

import json
import shutil
import tomllib

import pytest

from pbcal.graphs.experiments.calibration_runs import field_job
from pbcal.graphs.cli import main
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.jobs import load_job, write_calibration_job, write_orientation_job
from pbcal.scenarios.calibration_field import simulate_calibration_field
from pbcal.scenarios.prism import simulate_prism_scene


@pytest.fixture(scope="module")
def templates(tmp_path_factory):
    base = tmp_path_factory.mktemp("templates")
    write_orientation_job(base / "orientation", scene_job(simulate_prism_scene(0), "nadir", "K1", 1), "nadir", "o")
    write_calibration_job(base / "calibration", field_job(simulate_calibration_field(0)), "c")
    return base


def sub(old, new, count=1):
    def f(text):
        assert old in text, old
        return text.replace(old, new, count)
    return f


def csv_line(n, edit):
    """Edit data line n (1-based; the header is line 1) of a CSV with edit(fields) -> fields."""
    def f(text):
        lines = text.split("\n")
        lines[n - 1] = ",".join(edit(lines[n - 1].split(",")))
        return "\n".join(lines)
    return f


def setf(i, v):
    def f(fields):
        fields[i] = v
        return fields
    return f


def drop_columns(names):
    def f(text):
        lines = [l.split(",") for l in text.strip().split("\n")]
        keep = [i for i, h in enumerate(lines[0]) if h not in names]
        return "\n".join(",".join(l[i] for i in keep) for l in lines) + "\n"
    return f


def append(extra):
    return lambda text: text + extra


SENSOR = ('name = "my-prism"\nfocal_length_m = 1.939\npixel_size_m = 7.1e-6\nline_period_s = 0.37e-3\n'
          'lines = 16000\nmosaic = {ccds = 4, detectors = 4992, overlap = 32, image_columns = 14496}')


# name: (template, file to edit, edit, expected pieces of the message)
CASES = {
    "missing-key": ("orientation", "job.toml", sub('kind = "orientation"\n', ""), ["job.toml: kind: missing key"]),
    "wrong-type": ("orientation", "job.toml", sub("max_iterations = 100", 'max_iterations = "many"'),
                   ["job.toml: solver.max_iterations: must be an integer"]),
    "unknown-kind": ("orientation", "job.toml", sub('kind = "orientation"', 'kind = "triangulation"'),
                     ["kind: unknown kind 'triangulation'; known kinds: orientation, calibration"]),
    "unknown-key": ("orientation", "job.toml", sub("[solver]", "[solvr]"), ["unknown key(s) solvr"]),
    "bad-toml": ("orientation", "job.toml", sub("[solver]", "[solver"), ["job.toml: not valid TOML"]),
    "unknown-sensor": ("orientation", "job.toml", sub('"prism-nadir"', '"spot-9"'),
                       ["sensor.builtin: unknown sensor 'spot-9'"]),
    "unknown-crs": ("orientation", "job.toml", sub('"EPSG:31982"', '"EPSG:999999"'),
                    ["ground_control[0].crs: unknown CRS 'EPSG:999999'"]),
    "unknown-proj-string": ("orientation", "job.toml", sub('"EPSG:31982"', '"+proj=nowhere +ellps=GRS80"'),
                            ["ground_control[0].crs: unknown CRS"]),
    "unknown-model": ("orientation", "job.toml", sub('platform = "K1"', 'platform = "K9"'),
                      ["images[0].platform: unknown platform model 'K9'", "J2-1"]),
    "calibration-model-in-orientation": ("orientation", "job.toml", sub('platform = "K1"', 'platform = "OA-P"'),
                                         ["images[0].platform: unknown platform model 'OA-P'"]),
    "bad-mode": ("orientation", "job.toml", append('\n[images.parameters]\nkappa = "loose"\n'),
                 ["images[0].parameters.kappa.mode: unknown mode 'loose'; use one of free, fixed, weighted"]),
    "weighted-without-sigma": ("orientation", "job.toml",
                               append('\n[images.parameters]\nkappa = {mode = "weighted", value = 0.0}\n'),
                               ["images[0].parameters.kappa: a weighted parameter needs a sigma"]),
    "unknown-parameter": ("orientation", "job.toml", append('\n[images.parameters]\nroll0 = "free"\n'),
                          ["images[0].parameters.roll0: model K1 has no such parameter"]),
    "file-not-found": ("orientation", "job.toml", sub('file = "observations.csv"', 'file = "obs_missing.csv"'),
                       ["job.toml: observations[0].file: file not found", "obs_missing.csv"]),
    "position-length": ("orientation", "job.toml", sub("position_m = [", "position_m = [1.0, "),
                        ["images[0].metadata.position_m: must have 3 numbers, got 4"]),
    "not-a-rotation": ("orientation", "job.toml", sub("rotation = [[", "rotation = [[2.0, 0.0, 0.0], ["),
                       ["images[0].metadata.rotation"]),
    "gauss-newton-not-boolean": ("orientation", "job.toml",
                                 sub("max_iterations = 100", 'max_iterations = 100\ngauss_newton_first = "yes"'),
                                 ["job.toml: solver.gauss_newton_first: must be"]),
    "nan-in-job": ("orientation", "job.toml", sub("max_iterations = 100", "max_iterations = 100\nrelative_tol = nan"),
                   ["solver.relative_tol: must be finite, got nan"]),
    "mounting-in-orientation": ("orientation", "job.toml", append('\n[camera.mounting]\nbX = "free"\n'),
                                ["camera.mounting: unknown key (mounting is estimated in calibration jobs only)"]),
    "unknown-ccd-block": ("orientation", "job.toml", append('\n[camera.ccd7]\na0 = "free"\n'),
                          ["camera.ccd7: unknown key (the sensor has CCDs 0..3)"]),
    "unknown-image": ("orientation", "observations.csv", csv_line(3, setf(1, "forward")),
                      ["observations.csv, line 3: unknown image id 'forward'; the job's images: nadir"]),
    "unknown-ccd": ("orientation", "observations.csv", csv_line(2, setf(2, "7")),
                    ["observations.csv, line 2: unknown CCD 7; sensor prism-nadir has CCDs 0..3"]),
    "ccd-column-mismatch": ("orientation", "observations.csv", csv_line(2, setf(2, "2")),
                            ["observations.csv, line 2: CCD 2 given but column"]),
    "nan-observation": ("orientation", "observations.csv", csv_line(4, setf(3, "nan")),
                        ["observations.csv, line 4: column 'column' is nan (NaN or infinite)"]),
    "not-a-number": ("orientation", "observations.csv", csv_line(4, setf(4, "12x")),
                     ["observations.csv, line 4: column 'line': '12x' is not a number"]),
    "outside-image": ("orientation", "observations.csv", csv_line(5, setf(4, "99999.0")),
                      ["observations.csv, line 5: column", "lie outside the image (14496 columns x 16000 lines"]),
    "negative-sigma": ("orientation", "observations.csv", csv_line(2, setf(5, "-1")),
                       ["observations.csv, line 2: column 'sigma_px' must be positive"]),
    "measured-twice": ("orientation", "observations.csv", lambda t: t + t.split("\n")[1] + "\n",
                       ["observations.csv, line 25: point P00 measured twice in image nadir (also line 2)"]),
    "duplicate-point": ("orientation", "ground.csv", csv_line(3, setf(0, "P00")),
                        ["ground.csv, line 3: duplicate point id P00 (first on line 2)"]),
    "gcp-without-sigmas": ("orientation", "ground.csv", drop_columns({"sigma_e", "sigma_n", "sigma_u"}),
                           ["ground.csv, line 1: header lacks column(s) sigma_e, sigma_n, sigma_u"]),
    "gcp-empty-sigma": ("orientation", "ground.csv", csv_line(2, setf(5, "")),
                        ["ground.csv, line 2: column 'sigma_n' is empty"]),
    "gcp-zero-sigma": ("orientation", "ground.csv", csv_line(2, setf(6, "0")),
                       ["ground.csv, line 2: GCP P00 needs positive sigmas"]),
    "bad-role": ("orientation", "ground.csv", csv_line(2, setf(7, "tie")),
                 ["ground.csv, line 2: column 'role': 'tie' is not GCP or checkpoint"]),
    "nan-coordinate": ("orientation", "ground.csv", csv_line(3, setf(1, "inf")),
                       ["ground.csv, line 3: column 'x' is inf (NaN or infinite)"]),
    "point-without-coordinates": ("orientation", "ground.csv", lambda t: "\n".join(t.split("\n")[:1] + t.split("\n")[2:]),
                                  ["observations.csv, line 2: point P00 is not in any ground control file"]),
    "short-row": ("orientation", "ground.csv", csv_line(4, lambda f: f[:5]),
                  ["ground.csv, line 4: 5 fields, the header has 8"]),
    "sensor-definition-incomplete": ("orientation", "job.toml", sub('builtin = "prism-nadir"', SENSOR.split("lines")[0]),
                                     ["job.toml: sensor.lines: missing key"]),
    "sensor-bad-mosaic": ("orientation", "job.toml", sub('builtin = "prism-nadir"', SENSOR.replace("overlap = 32",
                                                                                                 "overlap = 5000")),
                          ["job.toml: sensor.mosaic: CCD layout: 4992 imaging detectors per CCD cannot overlap by 5000"]),
    "priors-in-orientation": ("orientation", "job.toml", append('\n[priors]\nfrom_history = "latest"\n'),
                              ["job.toml: priors: priors from the history apply to calibration jobs only"]),
    "history-in-orientation": ("orientation", "job.toml", append('\n[history]\nrecord = true\n'),
                               ["job.toml: history: only calibration runs are recorded in the history"]),
    "too-many-images": ("orientation", "job.toml", lambda t: t + t[t.index("[[images]]"):t.index("[[observations]]")]
                        .replace('id = "nadir"', 'id = "second"'),
                        ["job.toml: images: an orientation job has exactly one image, got 2"]),
    "calibration-missing-value": ("calibration", "job.toml", sub('a1 = {mode = "weighted", value = ', "a1x = {mode = "
                                                                 '"weighted", value = '),
                                  ["images[0].parameters: needs a value for every OA-P parameter; missing a1"]),
    "calibration-unknown-model": ("calibration", "job.toml", sub('platform = "OA-P"', 'platform = "K1"'),
                                  ["images[0].platform: unknown platform model 'K1'; calibration (orbit-attitude) "
                                   "models: OA-P, OA-K, OA-J2"]),
    "calibration-priors-empty-history": ("calibration", "job.toml",
                                         append('\n[priors]\nfrom_history = "latest"\ndatabase = "../h.sqlite"\n'),   # = --history
                                         ["priors.from_history: no calibration history at"]),
    "calibration-bad-priors": ("calibration", "job.toml", append('\n[priors]\nfrom_history = "first"\n'),
                               ["priors.from_history: must be \"latest\" or a run id, got 'first'"]),
}


def _prepare(templates, tmp_path, name):
    template, target, edit, _ = CASES[name]
    folder = tmp_path / "job"
    shutil.copytree(templates / template, folder)
    p = folder / target
    p.write_text(edit(p.read_text()))
    return folder


@pytest.mark.parametrize("name", list(CASES))
def test_invalid_job(templates, tmp_path, capsys, name):
    folder = _prepare(templates, tmp_path, name)
    before = sorted(p.name for p in folder.iterdir())
    code = main(["run", str(folder / "job.toml"), "-q", "--history", str(tmp_path / "h.sqlite")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("pbcal: error: ") and err.count("\n") == 1, err
    for piece in CASES[name][3]:
        assert piece in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in folder.iterdir()) == before          # nothing written
    assert not (tmp_path / "h.sqlite").exists()


def test_at_least_fifteen_defects():
    assert len(CASES) >= 15


def test_json_job_equals_toml_job(templates, tmp_path):
    folder = tmp_path / "job"
    shutil.copytree(templates / "orientation", folder)
    doc = tomllib.loads((folder / "job.toml").read_text())
    (folder / "job.json").write_text(json.dumps(doc, indent=1))
    a, b = load_job(folder / "job.toml"), load_job(folder / "job.json")
    assert a.job.model == b.job.model and a.job.gcp_ids == b.job.gcp_ids
    assert (a.job.metadata.rotation == b.job.metadata.rotation).all()


def test_json_syntax_error_names_the_line(templates, tmp_path, capsys):
    folder = tmp_path / "job"
    shutil.copytree(templates / "orientation", folder)
    (folder / "job.json").write_text('{\n "kind": "orientation",\n "sensor": {builtin: 1}\n}\n')
    assert main(["run", str(folder / "job.json"), "-q"]) == 2
    assert "job.json: line 3: not valid JSON" in capsys.readouterr().err


def test_job_file_not_found(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nothing.toml")]) == 2
    assert "nothing.toml: job file not found" in capsys.readouterr().err


def test_one_based_pixels(templates, tmp_path):
    """pixel_origin = 1: the same measurements written 1-based give the same job."""
    folder = tmp_path / "job"
    shutil.copytree(templates / "orientation", folder)
    obs = (folder / "observations.csv").read_text().strip().split("\n")
    rows = [obs[0]] + [",".join(f[:3] + [repr(float(f[3]) + 1), repr(float(f[4]) + 1), f[5]])
                       for f in (l.split(",") for l in obs[1:])]
    (folder / "obs1.csv").write_text("\n".join(rows) + "\n")
    text = (folder / "job.toml").read_text()
    (folder / "one.toml").write_text(text.replace('file = "observations.csv"\npixel_origin = 0',
                                                  'file = "obs1.csv"\npixel_origin = 1'))
    a, b = load_job(folder / "job.toml"), load_job(folder / "one.toml")
    assert b.job.measurements.C == pytest.approx(a.job.measurements.C, abs=1e-9)
    assert b.job.measurements.L == pytest.approx(a.job.measurements.L, abs=1e-9)


def test_sensor_definition(templates, tmp_path):
    """A sensor given by its definition (PRISM nadir's numbers) is the built-in one."""
    folder = tmp_path / "job"
    shutil.copytree(templates / "orientation", folder)
    text = (folder / "job.toml").read_text()
    (folder / "def.toml").write_text(text.replace('builtin = "prism-nadir"', SENSOR))
    a, b = load_job(folder / "job.toml"), load_job(folder / "def.toml")
    assert b.sensor == "my-prism"
    assert b.job.camera.layout == a.job.camera.layout
    assert (b.job.camera.focal_length, b.job.camera.n_lines, b.job.camera.line_period) == \
        (a.job.camera.focal_length, a.job.camera.n_lines, a.job.camera.line_period)


@pytest.mark.parametrize("text, expected", [("", True), ("\ngauss_newton_first = false", False),
                                            ("\ngauss_newton_first = true", True)])
def test_gauss_newton_first_key(templates, tmp_path, text, expected):
    """[solver] gauss_newton_first: default true (optimizer.LMParams), false gives every step
    damped as GTSAM's LM."""
    folder = tmp_path / "job"
    shutil.copytree(templates / "orientation", folder)
    job = folder / "job.toml"
    job.write_text(job.read_text().replace("max_iterations = 100", "max_iterations = 100" + text))
    assert load_job(job).lm.gauss_newton_first is expected
