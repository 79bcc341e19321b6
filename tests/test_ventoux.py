"""The real Ventoux Pleiades pair (scenarios/data/ventoux, its PROVENANCE.md) through what a
user runs: `pbcal simulate ventoux`, `pbcal match`, `pbcal run`; the DEM height prior
(factors.height_prior) against central differences and in the one assembler; the DEM
intersection of the rays; bad inputs of `pbcal match`, each one line and exit code 2.

The figures of the study (ventoux.md, ventoux.csv, ventoux.png) come from
`pbcal experiments ventoux`, not from these tests.
"""

import csv
import shutil

import gtsam
import numpy as np
import pytest
import tifffile

from pbcal.factors.frames import EcefFrame, TopocentricFrame, ecef_to_geodetic, geodetic_to_ecef
from pbcal.factors.height_prior import height_prior_factor, height_residual
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.adjustment.ground import on_surface
from pbcal.graphs.cli import main
from pbcal.graphs.jobs.load import load_job
from pbcal.graphs.jobs.matching import place_images

SITE = (5.25, 44.18, 1200.0)          # lon, lat [deg], h [m] near the crops


@pytest.mark.parametrize("frame", [EcefFrame(), TopocentricFrame(geodetic_to_ecef(*SITE))], ids=["ecef", "local"])
def test_height_prior_jacobian_against_central_differences(frame):
    rng = np.random.default_rng(0)
    for _ in range(5):
        X = frame.from_ecef(geodetic_to_ecef(SITE[0] + rng.uniform(-0.1, 0.1), SITE[1] + rng.uniform(-0.1, 0.1),
                                             SITE[2] + rng.uniform(-500, 500)))
        r, J = height_residual(X, 1000.0, frame)
        step = 0.5          # [m]: PROJ's heights are exact to ~1e-9 m, the curvature error is step^2 / R ~ 4e-8
        num = np.array([(height_residual(X + step * e, 1000.0, frame)[0] - height_residual(X - step * e, 1000.0,
                                                                                         frame)[0]) / (2 * step)
                        for e in np.eye(3)])
        np.testing.assert_allclose(J.ravel(), num, atol=1e-6)
        assert r == pytest.approx(float(ecef_to_geodetic(frame.to_ecef(X))[2]) - 1000.0, abs=1e-6)


def test_height_prior_factor_error_and_jacobian_through_gtsam():
    X = geodetic_to_ecef(*SITE)
    f = height_prior_factor(7, SITE[2] - 3.0, 2.0, EcefFrame())
    v = gtsam.Values()
    v.insert(7, X)
    assert f.error(v) == pytest.approx(0.5 * (3.0 / 2.0) ** 2, rel=1e-6)
    A = f.linearize(v).jacobian()[0]
    np.testing.assert_allclose(A[0] * 2.0, _up(X), atol=1e-9)     # whitened: u^T / sigma


def _up(X):
    lon, lat, _ = ecef_to_geodetic(X)
    lo, la = np.radians(lon), np.radians(lat)
    return np.array([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])


def _run(args, capsys):
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def ventoux(tmp_path_factory):
    """The job folder of `pbcal simulate ventoux` with the observations of `pbcal match`."""
    folder = tmp_path_factory.mktemp("ventoux") / "job"
    assert main(["simulate", "ventoux", "-o", str(folder), "-q"]) == 0
    assert main(["match", str(folder / "job.toml"), "-o", str(folder / "observations.csv"), "-q"]) == 0
    return folder


def test_match_writes_the_observations_pbcal_run_reads(ventoux, capsys):
    with open(ventoux / "observations.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["point_id", "image_id", "ccd", "column", "line", "sigma_px", "sigma_column_px",
                             "sigma_line_px", "correlation", "ncc"]
    ids = {r["point_id"] for r in rows}
    assert len(ids) >= 200 and len(rows) == 2 * len(ids)
    left = np.array([[float(r["column"]), float(r["line"])] for r in rows if r["image_id"] == "left"])
    assert np.all((left >= 5000) & (left <= 5499))          # product pixels of the left crop at (5000, 5000)
    sig = np.array([float(r["sigma_px"]) for r in rows])
    assert 0.005 < np.median(sig) < 0.2
    code, err = _run(["run", ventoux / "job.toml", "-o", ventoux / "result"], capsys)
    assert code == 0, err
    loaded = load_job(ventoux / "job.toml")
    asm = assemble(loaded.adjustment)
    assert asm.n_prior == len(ids) and asm.schur is not False     # one height row per tie point, Schur path


def test_ventoux_job_recovers_the_60_line_bias(ventoux):
    import json
    est = json.loads((ventoux / "result" / "results.json").read_text())["estimates"]["rpc_bias[right].a0"]
    assert abs(est["value"] + 60.0) < 8.0                      # a0 = -60: the biased RPC's lines are 60 too large
    assert 0 < est["sigma_scaled"] < 2.0


def test_tie_points_start_on_the_dem(ventoux):
    loaded = load_job(ventoux / "job.toml")
    asm = assemble(loaded.adjustment)
    X = np.array([asm.values.atPoint3(asm.point_keys[p]) for p in asm.tie_ids[:50]])
    lon, lat, h = ecef_to_geodetic(X)
    np.testing.assert_allclose(h, loaded.dem.height(lon, lat), atol=SURFACE_TOL_M)
    placed = place_images(load_job(ventoux / "job.toml", observations=False))
    xy = np.array([[10.0, 20.0], [250.0, 250.0], [480.0, 470.0]])
    C, L = placed[0].product(xy)
    P = on_surface(placed[0].model, placed[0].state, np.zeros(3, int), C, L, loaded.adjustment.surface, 0.0)
    lon, lat, h = ecef_to_geodetic(P)
    np.testing.assert_allclose(h, loaded.dem.height(lon, lat), atol=SURFACE_TOL_M)
    _, Cb, Lb = placed[0].model.ground_to_image(placed[0].state, P)     # the point is on the pixel's ray
    np.testing.assert_allclose(np.stack([Cb, Lb], 1), np.stack([C, L], 1), atol=1e-6)


SURFACE_TOL_M = 0.02     # on_surface stops when the height changes by less than 1 cm


def _tiff(path, pixels, origin=None):
    extratags = [] if origin is None else [(34264, "d", 16, [1, 0, 0, origin[0], 0, 1, 0, origin[1], 0, 0, 1, 0,
                                                             0, 0, 0, 1], True)]
    tifffile.imwrite(path, pixels, extratags=extratags)


def _edit(folder, old, new):
    p = folder / "job.toml"
    p.write_text(p.read_text().replace(old, new))


BAD = {
    "not an image": (lambda f: _edit(f, 'image = "left_image.tif"', 'image = "left_image.geom"'),
                     "left_image.geom: not a TIFF or JPEG 2000 image"),
    "crop without origin": (lambda f: _tiff(f / "left_image.tif", tifffile.imread(f / "left_image.tif")),
                            "left_image.tif: an image crop without its origin"),
    "dem elsewhere": (lambda f: (shutil.copy(f / "N44E005.hgt", f / "N10E005.hgt"),
                                 _edit(f, '"N44E005.hgt"', '"N10E005.hgt"')), "N10E005.hgt: does not cover image left"),
    "no overlap": (lambda f: _tiff(f / "right_image.tif", tifffile.imread(f / "right_image.tif"), (20000, 5162)),
                   "do not overlap"),
    "no texture": (lambda f: _tiff(f / "right_image.tif", np.full((495, 498), 700, np.uint16), (4915, 5162)),
                   "right_image.tif: no texture: image right: the image is constant"),
    "too few matches": (lambda f: _edit(f, "window_px = 100.0", "window_px = 100.0\nmin_matches = 5000"),
                        "pair left - right:"),
    "height range": (lambda f: (f / "left_image.geom").write_text(      # RPC valid at -500 .. 500 m only
        (f / "left_image.geom").read_text().replace("height_off:  1075", "height_off:  0").replace(
            "height_scale:  885", "height_scale:  500")), "outside its RPC's height range"),
    "negative height sigma": (lambda f: _edit(f, "sigma_m = 10.0", "sigma_m = -1.0"), "dem.sigma_m: must be positive"),
    "ratio above 1": (lambda f: _edit(f, "window_px = 100.0", "window_px = 100.0\nratio = 1.5"),
                      "matching.ratio: must lie in (0, 1), got 1.5"),
    "hgt without geoid": (lambda f: _edit(f, 'geoid = "egm96_15.gtx"\n', ""), "dem.geoid: missing key"),
    "image file missing": (lambda f: (f / "right_image.tif").unlink(), "images[1].image: "),
    "one file for two images": (lambda f: _edit(f, 'image = "right_image.tif"', 'image = "left_image.tif"'),
                                "images[1].image: "),
    "an inf pixel": (lambda f: _spoil_pixels(f / "right_image.tif", lambda a: a.__setitem__((0, 0), np.inf)),
                     "right_image.tif: has 1 non-finite pixels (NaN or inf)"),
    "a NaN block": (lambda f: _spoil_pixels(f / "left_image.tif", lambda a: a.__setitem__(
        (slice(100, 200), slice(100, 200)), np.nan)), "left_image.tif: has 10000 non-finite pixels (NaN or inf)"),
    "height range excludes the DEM": (lambda f: (f / "left_image.geom").write_text(   # RPC valid at -2500 .. -1500 m
        (f / "left_image.geom").read_text().replace("height_off:  1075", "height_off:  -2000").replace(
            "height_scale:  885", "height_scale:  500")), "left_image.geom: heights "),
}


def _spoil_pixels(path, spoil):
    """The crop at `path` rewritten as float32 with its origin, spoiled in place by `spoil(array)`."""
    from pbcal.scenarios.images import read_image
    image = read_image(path, crop=True)
    pixels = image.pixels.astype(np.float32)
    spoil(pixels)
    _tiff(path, pixels, image.origin)


@pytest.mark.parametrize("case", list(BAD))
def test_bad_match_input_is_one_line_and_exit_2(ventoux, tmp_path, capsys, case):
    folder = tmp_path / "job"
    shutil.copytree(ventoux, folder, ignore=shutil.ignore_patterns("result", "observations.csv"))
    spoil, needle = BAD[case]
    spoil(folder)
    code, err = _run(["match", folder / "job.toml", "-o", folder / "observations.csv", "-q"], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pbcal: error: ") and needle in lines[0], err
    assert not (folder / "observations.csv").exists()


def test_an_exact_match_is_not_refined():
    from pbcal.measure.matching import refine
    rng = np.random.default_rng(3)
    img = rng.normal(1000, 100, (60, 60))
    xy = np.array([[30.0, 30.0], [20.0, 25.0]])
    out, cov, ncc = refine(img, img, xy, xy)                 # identical pixels: e'e = 0, no sigma
    assert np.all(np.isnan(out)) and np.all(np.isnan(cov)) and np.all(np.isnan(ncc))
    out, cov, ncc = refine(img, img + rng.normal(0, 1, img.shape), xy, xy)
    assert np.all(np.isfinite(out)) and np.all(cov[:, [0, 1], [0, 1]] > 0)


def test_write_observations_refuses_a_sigma_that_is_not_positive(tmp_path):
    from pbcal.graphs.jobs.matching import MatchResult, write_observations
    from pbcal.scenarios.outputs import OutputRefused
    row = {"point_id": "T00001", "image_id": "left", "ccd": 0, "column": 1.0, "line": 2.0, "sigma_px": 0.0,
           "sigma_column_px": 0.0, "sigma_line_px": 0.0, "correlation": "nan", "ncc": "1.0000"}
    with pytest.raises(OutputRefused, match="T00001 in image left has sigma 0.0 px"):
        write_observations(str(tmp_path / "o.csv"), MatchResult([row], [], 1, 0))
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.slow
def test_a_window_larger_than_the_image_is_clamped(ventoux, tmp_path, capsys):
    """window_px = 2000 on two 500 x 500 crops: the window is the whole image and the
    candidates are searched blockwise (tests/test_matching.py checks that the blockwise search
    gives the same matches; the time and memory it saves are a bench's figures, not asserted)."""
    folder = tmp_path / "job"
    shutil.copytree(ventoux, folder, ignore=shutil.ignore_patterns("result", "observations.csv"))
    _edit(folder, "window_px = 100.0", "window_px = 2000.0")
    code, err = _run(["match", folder / "job.toml", "-o", folder / "observations.csv", "-q"], capsys)
    assert code in (0, 2), err
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and "pair left - right" in err, err


def test_dem_intersection_against_gdal(ventoux, tmp_path):
    """on_surface (the left RPC's rays onto SRTM + EGM96) against GDAL's RPC transformer with
    RPC_DEM (its own inversion of the RPC and its own bilinear DEM intersection): the same DEM
    as an ellipsoidal GeoTIFF (PixelIsPoint, the SRTM nodes, h = H + N from pbcal's geoid
    undulation), GDAL's pixel error threshold at 1e-6 px (its default 0.1 px would be GDAL's
    own error). Agreement to 1e-8 deg (1 mm) on pixels across the crop; without the DEM GDAL's
    points lie ~80 m away (at h = 0), so the comparison sees the DEM."""
    import subprocess
    from pbcal.scenarios.rpc import read_rpc, write_rpb
    loaded = load_job(ventoux / "job.toml", observations=False)
    dem = loaded.dem
    j0, j1 = int((5.1 - dem.lon0) / dem.dlon), int((5.35 - dem.lon0) / dem.dlon)
    i0, i1 = int((dem.lat0 - 44.3) / dem.dlat), int((dem.lat0 - 44.1) / dem.dlat)
    keys = [1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 2, 2048, 0, 1, 4326]     # geographic, PixelIsPoint, WGS84
    tifffile.imwrite(tmp_path / "dem.tif", dem.heights[i0:i1 + 1, j0:j1 + 1],
                     extratags=[(33922, "d", 6, [0, 0, 0, dem.lon0 + j0 * dem.dlon, dem.lat0 - i0 * dem.dlat, 0], True),
                                (33550, "d", 3, [dem.dlon, dem.dlat, 0], True), (34735, "H", len(keys), keys, True)])
    write_rpb(read_rpc(ventoux / "left_image.geom"), tmp_path / "left.RPB")
    tifffile.imwrite(tmp_path / "left.tif", np.zeros((4, 4), np.uint8))
    C, L = np.array([5010.0, 5250.0, 5480.0, 5100.0]), np.array([5020.0, 5250.0, 5470.0, 5400.0])
    text = "".join(f"{c + 0.5} {l + 0.5}\n" for c, l in zip(C, L))               # GDAL: pbcal + 0.5
    out = subprocess.run(["gdaltransform", "-rpc", "-to", f"RPC_DEM={tmp_path / 'dem.tif'}", "-to",
                          "RPC_DEMINTERPOLATION=bilinear", "-to", "RPC_PIXEL_ERROR_THRESHOLD=0.000001",
                          str(tmp_path / "left.tif")], input=text, capture_output=True, text=True, check=True).stdout
    g = np.array([[float(v) for v in line.split()[:2]] for line in out.strip().splitlines()])
    p = place_images(loaded)[0]
    lon, lat, _ = ecef_to_geodetic(on_surface(p.model, p.state, np.zeros(4, int), C, L, loaded.adjustment.surface,
                                              1000.0))
    np.testing.assert_allclose(np.stack([lon, lat], 1), g, atol=1e-8)


def _chip_job(folder, spoil):
    """The unbiased Ventoux job with ground.csv naming one chip G1 (of the left crop at pixel
    (300, 430), seen by both crops) written by `spoil(chip, path)`."""
    from pbcal.graphs.jobs.write import write_ventoux_job
    from pbcal.scenarios.dem import read_dem
    from pbcal.scenarios.files import write_ground
    from pbcal.scenarios.images import read_image
    from pbcal.scenarios.ortho import chip_around
    from pbcal.scenarios.rpc import read_rpc
    data = ventoux_data()
    left = read_image(str(data / "left_image.tif"), crop=True)
    rpc = read_rpc(str(data / "left_image.geom"))
    dem = read_dem(str(data / "N44E005.hgt")).ellipsoidal(str(data / "egm96_15.gtx"))
    folder.mkdir()
    chip = chip_around(left, rpc, dem, (300, 430), 41, 0.5, h0=1000.0)
    spoil(chip, folder / "G1.tif")
    lon, lat = chip.centre()
    write_ground(folder / "ground.csv", ["G1"], [(lon, lat, float(np.ravel(dem.height(lon, lat))[0]))],
                 np.full((1, 3), 0.5), ["gcp"], {"G1": "G1.tif"})
    return write_ventoux_job(str(folder), "right_image.geom", filename="job.toml", ground="ground.csv")


def ventoux_data():
    from pathlib import Path
    import pbcal.scenarios
    return Path(pbcal.scenarios.__file__).parent / "data" / "ventoux"


def test_a_bad_chip_is_the_only_line_before_any_detection(tmp_path, capsys):
    """A chip without georeferencing is refused before the SIFT pass: without -q the error is
    the only line on stderr (no 'image left: N features' progress before it)."""
    job = _chip_job(tmp_path / "job", lambda chip, path: tifffile.imwrite(path, chip.pixels))
    code, err = _run(["match", job, "-o", tmp_path / "o.csv"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("pbcal: error: ") and "G1" in lines[0], err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.slow
def test_a_constant_chip_is_no_texture(tmp_path, capsys):
    import dataclasses
    from pbcal.scenarios.ortho import write_chip
    job = _chip_job(tmp_path / "job", lambda chip, path: write_chip(
        dataclasses.replace(chip, pixels=np.full(chip.pixels.shape, 700.0, chip.pixels.dtype)), path))
    code, err = _run(["match", job, "-o", tmp_path / "o.csv", "-q"], capsys)
    assert code == 0, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "chip G1" in lines[0] and "no texture" in lines[0] and "converge" not in lines[0], err
