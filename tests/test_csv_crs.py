"""Issue 11, CSV and CRS: a UTF-8 byte-order mark is accepted, the axis order of geographic
CRSs is explicit and documented (EPSG:4326 in its official lat, lon order works with
axis_order = "crs" and is explained without it), and compound CRSs with a vertical part are
refused instead of taking orthometric heights as ellipsoidal."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer

import pbcal.graphs.jobs as jobfile
from pbcal.graphs.cli import main
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.jobs import load_job, write_orientation_job
from pbcal.scenarios.files import read_ground, read_observations
from pbcal.scenarios.prism import simulate_prism_scene

README = Path(__file__).resolve().parent.parent / "README.md"


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    base = tmp_path_factory.mktemp("crs") / "job"
    write_orientation_job(base, scene_job(simulate_prism_scene(0), "nadir", "K1", 1), "nadir", "o")
    return base


@pytest.fixture(scope="module")
def reference(template):
    return load_job(template / "job.toml")


@pytest.fixture
def job(template, tmp_path):
    folder = tmp_path / "job"
    shutil.copytree(template, folder)
    return folder


def _geographic(folder, lat_first):
    """ground.csv rewritten in EPSG:4326 degrees (ellipsoidal heights kept)."""
    g = read_ground(folder / "ground.csv")
    lon, lat = Transformer.from_crs("EPSG:31982", "EPSG:4326", always_xy=True).transform(g.xyz[:, 0], g.xyz[:, 1])
    lines = (folder / "ground.csv").read_text().strip().split("\n")
    out = [lines[0]]
    for k, line in enumerate(lines[1:]):
        f = line.split(",")
        f[1], f[2] = (repr(float(lat[k])), repr(float(lon[k]))) if lat_first else (repr(float(lon[k])), repr(float(lat[k])))
        out.append(",".join(f))
    (folder / "ground.csv").write_text("\n".join(out) + "\n")


def _crs(folder, crs, extra=""):
    text = (folder / "job.toml").read_text()
    assert 'crs = "EPSG:31982"' in text
    (folder / "job.toml").write_text(text.replace('crs = "EPSG:31982"', f'crs = "{crs}"{extra}'))


# ---------------------------------------------------------------------------- BOM

@pytest.mark.parametrize("name", ["observations.csv", "ground.csv"])
def test_utf8_bom_is_accepted(job, reference, name):
    p = job / name
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    loaded = load_job(job / "job.toml")
    assert loaded.ground_ids == reference.ground_ids
    assert np.array_equal(loaded.ground_ecef, reference.ground_ecef)
    assert loaded.job.measurements.point_ids == reference.job.measurements.point_ids


def test_bom_job_runs(job, capsys):
    for name in ("observations.csv", "ground.csv"):
        p = job / name
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes().replace(b"\n", b"\r\n"))   # as a spreadsheet saves it
    assert main(["run", str(job / "job.toml"), "-q"]) == 0, capsys.readouterr().err


def test_bom_reader_directly(tmp_path):
    p = tmp_path / "o.csv"
    p.write_text("point_id,image_id,ccd,column,line,sigma_px\nA,img,0,1.0,2.0,1.0\n", encoding="utf-8-sig")
    assert read_observations(p).point_ids == ["A"]


# ---------------------------------------------------------------------------- axis order

def test_epsg4326_lon_lat_is_the_default(job, reference):
    _geographic(job, lat_first=False)
    _crs(job, "EPSG:4326")
    loaded = load_job(job / "job.toml")
    assert np.abs(loaded.ground_ecef - reference.ground_ecef).max() < 1e-3


def test_epsg4326_in_its_official_lat_lon_order(job, reference):
    _geographic(job, lat_first=True)
    _crs(job, "EPSG:4326", '\naxis_order = "crs"')
    loaded = load_job(job / "job.toml")
    assert np.abs(loaded.ground_ecef - reference.ground_ecef).max() < 1e-3


def test_epsg4326_lat_lon_without_axis_order_is_explained(job, capsys):
    """Was "GCPs lie outside the scene" from deep inside the solve."""
    _geographic(job, lat_first=True)
    _crs(job, "EPSG:4326")
    assert main(["run", str(job / "job.toml"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "ground.csv" in err and "axis_order" in err and "latitude" in err
    assert "outside the scene" not in err
    assert not (job / "result").exists()


def test_projected_crs_axis_order_crs_is_still_easting_first(job, reference):
    """EPSG:31982 defines easting, northing: axis_order = "crs" changes nothing."""
    _crs(job, "EPSG:31982", '\naxis_order = "crs"')
    assert np.array_equal(load_job(job / "job.toml").ground_ecef, reference.ground_ecef)


def test_unknown_axis_order(job, capsys):
    _crs(job, "EPSG:31982", '\naxis_order = "yx"')
    assert main(["run", str(job / "job.toml"), "-q"]) == 2
    assert "ground_control[0].axis_order: must be \"xy\"" in capsys.readouterr().err


def test_latitude_out_of_range_names_the_axis_order(job, capsys):
    _geographic(job, lat_first=False)
    _crs(job, "EPSG:4326")
    lines = (job / "ground.csv").read_text().split("\n")
    f = lines[3].split(",")
    f[1], f[2] = f[2], "-120.5"
    lines[3] = ",".join(f)
    (job / "ground.csv").write_text("\n".join(lines))
    assert main(["run", str(job / "job.toml"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "ground.csv, line 4" in err and "latitude -120.5" in err and "axis_order" in err


def test_axis_order_is_documented():
    import pbcal.graphs.jobs.inputs as job_inputs
    for text in (jobfile.__doc__, job_inputs.__doc__, README.read_text()):
        assert "axis_order" in text and "EPSG:4326" in text and "ellipsoidal" in text


# ---------------------------------------------------------------------------- vertical CRSs

@pytest.mark.parametrize("crs", ["EPSG:31982+5720", "EPSG:5720"])
def test_vertical_crs_is_refused(job, capsys, crs):
    """Was accepted, with the orthometric heights silently taken as ellipsoidal."""
    _crs(job, crs)
    assert main(["run", str(job / "job.toml"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "ground_control[0].crs" in err and "vertical" in err and "geoid" in err
    assert not (job / "result").exists()


def test_vertical_crs_message_names_the_horizontal_part(job, capsys):
    _crs(job, "EPSG:31982+5720")
    main(["run", str(job / "job.toml"), "-q"])
    assert "EPSG:31982" in capsys.readouterr().err.split("horizontal CRS")[-1]


def test_3d_geographic_crs_with_ellipsoidal_heights_is_accepted(job, reference):
    _geographic(job, lat_first=False)
    _crs(job, "EPSG:4979")
    assert np.abs(load_job(job / "job.toml").ground_ecef - reference.ground_ecef).max() < 1e-3
