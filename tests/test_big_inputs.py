"""Issue 11, big inputs: every validation and reading step is linear, and absurd sizes are
refused at once by sanity bounds. Linearity is shown by counting passes over the inputs (no
timing): a check that scans a list once per element needs n passes, a linear one a few."""

import dataclasses
import shutil

import numpy as np
import pytest

from pbcal.factors.focal_plane import CCDLayout
from pbcal.graphs.cli import main
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.jobs import load_job, write_orientation_job
from pbcal.graphs.adjustment.ground import check_ground, check_points, validate_measurements
from pbcal.scenarios.files import read_ground, read_observations
from pbcal.scenarios.prism import simulate_prism_scene


class CountingList(list):
    """A list that counts how often it is iterated over (list(x), set(x), `for` loops)."""

    def __init__(self, items):
        super().__init__(items)
        self.passes = 0

    def __iter__(self):
        self.passes += 1
        return super().__iter__()


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    base = tmp_path_factory.mktemp("big") / "job"
    write_orientation_job(base, scene_job(simulate_prism_scene(0), "nadir", "K1", 1), "nadir", "o")
    return base


def _many_points_job(template, n=2000):
    """The PRISM job with n extra checkpoints (ground and measurements; ids unique)."""
    job = load_job(template / "job.toml").job
    g, m = job.ground, job.measurements
    extra = [f"X{i:06d}" for i in range(n)]
    X = np.vstack([g.X, np.repeat(g.X[:1], n, axis=0)])
    sigma = np.vstack([g.sigma, np.full((n, 3), 0.5)])
    ground = dataclasses.replace(g, ids=list(g.ids) + extra, X=X, sigma=sigma)
    meas = dataclasses.replace(m, point_ids=list(m.point_ids) + extra, ccd=np.r_[m.ccd, np.full(n, m.ccd[0])],
                               C=np.r_[m.C, np.full(n, m.C[0])], L=np.r_[m.L, np.full(n, m.L[0])],
                               sigma_px=np.r_[m.sigma_px, np.ones(n)])
    return dataclasses.replace(job, ground=ground, measurements=meas, check_ids=list(job.check_ids) + extra)


def test_check_ground_passes_over_the_ids_a_bounded_number_of_times(template):
    """Was `list(ids).count(p)` per point: n + 1 passes over the ground ids."""
    job = _many_points_job(template)
    ids = CountingList(job.ground.ids)
    ground = dataclasses.replace(job.ground, ids=ids)
    checks = CountingList(job.check_ids)
    gcp_idx, chk_idx = check_ground(ground, job.gcp_ids, checks)
    assert len(chk_idx) == len(checks) and len(gcp_idx) == len(job.gcp_ids)
    assert ids.passes <= 6, ids.passes
    assert checks.passes <= 8, checks.passes


def test_check_ground_still_names_repeated_ids(template):
    job = _many_points_job(template, 50)
    ground = dataclasses.replace(job.ground, ids=job.ground.ids[:-1] + [job.ground.ids[0]])
    with pytest.raises(ValueError, match=r"ground points: repeated id\(s\) P00"):
        check_ground(ground, job.gcp_ids, job.check_ids[:-1])


def test_check_points_builds_the_known_set_once(template):
    """Was `set(job.gcp_ids) | set(job.check_ids)` rebuilt per measured point."""
    job = _many_points_job(template)
    job = dataclasses.replace(job, gcp_ids=CountingList(job.gcp_ids), check_ids=CountingList(job.check_ids))
    validate_measurements(job.camera, job.measurements)
    gcp_idx, chk_idx, obs_of = check_points(job.ground, job.gcp_ids, job.check_ids, job.measurements)
    assert len(obs_of) == len(job.measurements.point_ids)
    assert job.gcp_ids.passes <= 10, job.gcp_ids.passes
    assert job.check_ids.passes <= 10, job.check_ids.passes


def test_check_points_still_names_stray_points(template):
    job = _many_points_job(template, 10)
    job = dataclasses.replace(job, check_ids=job.check_ids[:-1])
    with pytest.raises(ValueError, match="X000009"):
        check_points(job.ground, job.gcp_ids, job.check_ids, job.measurements)


def test_mosaic_with_a_hundred_million_ccds_is_refused_at_once():
    """Was a loop over 10^8 CCDs (168 s) and then a huge layout."""
    with pytest.raises(ValueError, match="sanity"):
        CCDLayout.mosaic(100_000_000, 5000, 0, 7e-6)


def test_job_with_a_hundred_million_ccds_exits_2(template, tmp_path, capsys):
    folder = tmp_path / "job"
    shutil.copytree(template, folder)
    text = (folder / "job.toml").read_text()
    sensor = ('name = "X"\nfocal_length_m = 1.9\npixel_size_m = 7e-6\nline_period_s = 3e-4\nlines = 16000\n'
              'mosaic = {ccds = 100000000, detectors = 5000}')
    (folder / "job.toml").write_text(text.replace('builtin = "prism-nadir"', sensor))
    assert main(["run", str(folder / "job.toml"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "sensor.mosaic.ccds" in err and "sanity bound" in err


@pytest.mark.parametrize("key,value", [("lines", "10000000000"), ("detectors", "1000000000")])
def test_absurd_sensor_sizes_are_refused(template, tmp_path, capsys, key, value):
    folder = tmp_path / "job"
    shutil.copytree(template, folder)
    text = (folder / "job.toml").read_text()
    sensor = ('name = "X"\nfocal_length_m = 1.9\npixel_size_m = 7e-6\nline_period_s = 3e-4\nlines = 16000\n'
              'mosaic = {ccds = 4, detectors = 4992, overlap = 32, image_columns = 14496}')
    sensor = sensor.replace("lines = 16000", f"lines = {value}") if key == "lines" else \
        sensor.replace("detectors = 4992", f"detectors = {value}")
    (folder / "job.toml").write_text(text.replace('builtin = "prism-nadir"', sensor))
    assert main(["run", str(folder / "job.toml"), "-q"]) == 2
    assert f"{key}: {value} is beyond the sanity bound" in capsys.readouterr().err


def _write_obs(path, rows, header="point_id,image_id,ccd,column,line,sigma_px"):
    path.write_text(header + "\n" + "".join(r + "\n" for r in rows))
    return path


def test_plain_and_irregular_files_read_the_same(tmp_path):
    """The fast (numpy) reader of plain files and the row-by-row reader of the others agree,
    line numbers included."""
    rows = [f"P{i},img,{i % 4},{100.0 + i},{200.5 + i},1.0" for i in range(50)]
    plain = read_observations(_write_obs(tmp_path / "plain.csv", rows))
    quoted = read_observations(_write_obs(tmp_path / "quoted.csv", [r.replace("P1,", '"P1",', 1) for r in rows]))
    blank = read_observations(_write_obs(tmp_path / "blank.csv", rows[:10] + [""] + rows[10:]))
    for other in (quoted, blank):
        assert other.point_ids == plain.point_ids and other.image_ids == plain.image_ids
        for a in ("ccd", "C", "L", "sigma_px"):
            assert np.array_equal(getattr(other, a), getattr(plain, a))
    assert plain.origin[0][1] == 2 and plain.origin[49][1] == 51
    assert blank.origin[9][1] == 11 and blank.origin[10][1] == 13        # the blank line 12 is skipped


def test_a_defect_deep_in_a_big_file_names_its_line(tmp_path):
    rows = [f"P{i},img,0,{10.0 + i % 1000},{20.0 + i},1.0" for i in range(250_000)]
    rows[234_567] = rows[234_567].replace(",1.0", ",abc")
    with pytest.raises(ValueError, match=r"line 234569: column 'sigma_px': 'abc' is not a number"):
        read_observations(_write_obs(tmp_path / "big.csv", rows))
    rows[234_567] = rows[5]
    with pytest.raises(ValueError, match=r"line 234569: point P5 measured twice in image img \(also line 7\)"):
        read_observations(_write_obs(tmp_path / "big.csv", rows))


def test_wrong_field_count_is_found_on_the_fast_path(tmp_path):
    rows = [f"P{i},img,0,{10.0 + i},{20.0 + i},1.0" for i in range(30)]
    rows[7] += ",extra"
    rows[8] = rows[8].rsplit(",", 1)[0]                 # the total number of commas is unchanged
    with pytest.raises(ValueError, match="line 9: 7 fields, the header has 6"):
        read_observations(_write_obs(tmp_path / "o.csv", rows))


def test_ground_reader_keeps_checkpoint_sigmas_optional(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("point_id,x,y,z,sigma_e,sigma_n,sigma_u,role\nA,1,2,3,0.5,0.5,0.5,GCP\nB,4,5,6,,,,checkpoint\n")
    g = read_ground(p)
    assert g.ids == ["A", "B"] and g.roles == ["gcp", "checkpoint"]
    assert np.isnan(g.sigma[1]).all() and np.array_equal(g.xyz[1], [4, 5, 6])


def test_duplicate_point_across_ground_files_names_both(template, tmp_path, capsys):
    folder = tmp_path / "job"
    shutil.copytree(template, folder)
    (folder / "g2.csv").write_text("\n".join((folder / "ground.csv").read_text().split("\n")[:3]) + "\n")
    text = (folder / "job.toml").read_text()
    (folder / "job.toml").write_text(text.replace('crs = "EPSG:31982"\n', 'crs = "EPSG:31982"\n\n[[ground_control]]\n'
                                                  'file = "g2.csv"\ncrs = "EPSG:31982"\n'))
    assert main(["run", str(folder / "job.toml"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "g2.csv, line 2: duplicate point id P00 (also" in err and "ground.csv, line 2)" in err


def test_two_ground_files_join(template, tmp_path):
    folder = tmp_path / "job"
    shutil.copytree(template, folder)
    lines = (folder / "ground.csv").read_text().strip().split("\n")
    (folder / "ground.csv").write_text("\n".join(lines[:12]) + "\n")
    (folder / "g2.csv").write_text("\n".join(lines[:1] + lines[12:]) + "\n")
    text = (folder / "job.toml").read_text()
    (folder / "job.toml").write_text(text.replace('crs = "EPSG:31982"\n', 'crs = "EPSG:31982"\n\n[[ground_control]]\n'
                                                  'file = "g2.csv"\ncrs = "EPSG:31982"\n'))
    a, b = load_job(template / "job.toml"), load_job(folder / "job.toml")
    assert a.ground_ids == b.ground_ids and np.array_equal(a.ground_ecef, b.ground_ecef)
    assert a.job.gcp_ids == b.job.gcp_ids and a.job.check_ids == b.job.check_ids


def test_non_ascii_integer_cell_is_an_error_not_a_crash(tmp_path):
    """numpy 2.4's loadtxt crashes (bus error) on some non-ASCII text in an integer column;
    the fast reader takes ASCII files only (found by tests/test_fuzz_jobs.py)."""
    p = tmp_path / "o.csv"
    p.write_bytes(b"point_id,image_id,ccd,column,line,sigma_px\nA,img,\xf2\xa4\x84\xae,1.0,2.0,1.0\n")
    with pytest.raises(ValueError, match="line 2: column 'ccd'"):
        read_observations(p)
