"""Reference chips (scenarios.ortho, measure.matching.measure_reference_chip) on the real
Ventoux Pleiades pair (scenarios/data/ventoux/PROVENANCE.md): chips orthorectified
from the left crop through the left RPC over SRTM + EGM96, resampled into the right crop's
geometry through the right RPC and measured there; the chip GeoTIFF read by GDAL; the ortho
chip against gdalwarp's; bad input refused with one line naming the file."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tifffile
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from realdata import VENTOUX  # noqa: E402

from pbcal.measure import MeasureFailure  # noqa: E402
from pbcal.measure.matching import measure_reference_chip, refine  # noqa: E402
from pbcal.scenarios.dem import read_dem  # noqa: E402
from pbcal.scenarios.files import FileError  # noqa: E402
from pbcal.scenarios.images import read_image  # noqa: E402
from pbcal.scenarios.ortho import (DEM_TOLERANCE_M, M_PER_DEG_LAT, OrthoChip, chip_around,  # noqa: E402
                                   chip_in_image, locate_on_dem, orthorectify, read_chip, write_chip)
from pbcal.scenarios.rpc import read_rpc, write_rpb  # noqa: E402

GSD_M = 0.5          # the crops' ground sampling (41 chip cells of 0.5 m span about 41 pixels of the left crop)
CELLS = 41           # chip side [cells]
HALF = 12            # template half-size in the right crop [px]
SEARCH_PX = 15       # NCC search: the SRTM height errors move the chips by up to ~10 px along the parallax


@pytest.fixture(scope="module")
def pair():
    left, right = (read_image(str(VENTOUX / f"{s}_image.tif"), crop=True) for s in ("left", "right"))
    rpcs = [read_rpc(str(VENTOUX / f"{s}_image.geom")) for s in ("left", "right")]
    dem = read_dem(str(VENTOUX / "N44E005.hgt")).ellipsoidal(str(VENTOUX / "egm96_15.gtx"))
    return left, right, *rpcs, dem


def cell_deg(lat):
    """(dlon, dlat) [deg] of GSD_M square cells at latitude `lat` (spherical: 1e-3 relative)."""
    dlat = GSD_M / M_PER_DEG_LAT
    return dlat / np.cos(np.radians(lat)), dlat


def chip_at(left, rpc, dem, c, l, cells=CELLS):
    """The ortho chip of `cells` x `cells` cells centred on the ground point of left crop pixel
    (c, l); its centre cell lies on that point (through the RPC back to the pixel)."""
    chip = chip_around(left, rpc, dem, (c, l), cells, GSD_M, h0=1000.0)
    lon, lat = chip.centre()
    C, L = rpc.ground_to_image(lon, lat, dem.height(lon, lat))
    assert np.allclose(np.ravel([C, L]) - left.origin, [c, l], atol=0.01)       # DEM_TOLERANCE_M x 0.7 px/m
    return chip


def textured_points(image, n=10):
    """The n left-crop pixels of strongest texture (smaller structure-tensor eigenvalue over
    25 x 25 px) on a grid over the part the right crop also sees (left lines 365..465), at
    least 40 px apart."""
    g = image.astype(float)
    gx, gy = ndimage.sobel(g, 1), ndimage.sobel(g, 0)
    sxx, syy, sxy = (ndimage.uniform_filter(a, 25) for a in (gx * gx, gy * gy, gx * gy))
    weakest = (sxx + syy) / 2 - np.sqrt(((sxx - syy) / 2) ** 2 + sxy ** 2)
    candidates = sorted(((c, l) for l in range(365, 470, 20) for c in range(40, 380, 30)), key=lambda p: -weakest[p[1], p[0]])
    chosen = []
    for p in candidates:
        if all(max(abs(p[0] - q[0]), abs(p[1] - q[1])) > 40 for q in chosen):
            chosen.append(p)
    return chosen[:n]


def test_locate_on_dem_converges(pair):
    """The DEM iteration ends on the DEM (height within DEM_TOLERANCE_M of the DEM's there) and
    on the pixel (the RPC of the ground point gives it back to 1e-6 px)."""
    left, _, rpc, _, dem = pair
    C, L = left.product_pixel(np.array([10.0, 250.0, 490.0]), np.array([10.0, 250.0, 490.0]))
    lon, lat, h = locate_on_dem(rpc, dem, C, L, 0.0, "test points")
    assert np.max(np.abs(h - dem.height(lon, lat))) < DEM_TOLERANCE_M
    Cb, Lb = rpc.ground_to_image(lon, lat, h)
    assert np.max(np.abs(np.r_[Cb - C, Lb - L])) < 1e-6


def test_chips_from_the_left_crop_measured_in_the_right_crop(pair):
    """Ten 41 x 41 chips (0.5 m cells) of the left crop, measured in the right crop.

    The truth the brief names, the chip centre's ground point (lon, lat, SRTM height) through
    the right RPC, is the prediction itself; the chips sit 7.3 px RMS from it, for two
    reasons the measurements separate:
    - across the epipolar direction (the direction of no parallax) the two RPCs disagree by a
      constant -4.85 px (in right-crop pixels; the 619 SIFT tie points of the pair give
      -4.76 px median): the chips agree with that constant to 0.10 px RMS (asserted 0.3 px);
    - along the parallax (0.69 px per metre of height, direction (0.18, -0.67)) each chip is
      off by the SRTM height error under it, -9..+13 m here (SRTM 3" over this relief; asserted
      within 20 m).
    The chain itself (ortho through the left RPC, back through the right, LSM) is checked
    against an independent measurement of the same point: least-squares matching of the left
    crop pixel the chip is centred on directly in the right crop (same 25 x 25 px window):
    0.05 px RMS (asserted 0.3 px); a pixel-convention slip of either RPC, crop origin or grid
    would show here as 0.5 px or more."""
    left, right, rpc_l, rpc_r, dem = pair
    points = textured_points(left.pixels)
    error, chain, parallax = [], [], []
    for c, l in points:
        chip = chip_at(left, rpc_l, dem, c, l)
        template, predicted = chip_in_image(chip, right, rpc_r, dem, HALF)
        xy, cov, ncc = measure_reference_chip(right.pixels, template, predicted, search_px=SEARCH_PX)
        assert ncc > 0.85 and np.all(np.sqrt(np.diag(cov)) < 0.1)
        direct, _, _ = refine(left.pixels, right.pixels, [[c, l]], [xy], half=HALF)
        lon, lat = chip.centre()
        h = dem.height(lon, lat)
        moved = np.ravel(rpc_r.ground_to_image(*rpc_l.image_to_ground(*left.product_pixel(c, l), h + 1.0), h + 1.0))
        parallax.append(moved - np.asarray(right.origin) - predicted)         # per metre of height
        error.append(xy - predicted)
        chain.append(xy - direct[0])
    error, chain, parallax = np.array(error), np.array(chain), np.array(parallax)
    assert len(points) == 10
    rms = lambda a: float(np.sqrt(np.mean(np.sum(a ** 2, axis=1))))  # noqa: E731
    assert rms(chain) < 0.3, f"chip vs direct matching: {rms(chain):.3f} px RMS"
    p = parallax.mean(axis=0)
    along = p / np.linalg.norm(p)
    across = np.array([-along[1], along[0]])
    offset = error @ across
    assert 4.0 < abs(offset.mean()) < 6.0 and offset.std(ddof=1) < 0.3, (offset.mean(), offset.std(ddof=1))
    dh = error @ along / np.linalg.norm(p)
    assert np.max(np.abs(dh)) < 20.0, dh
    print(f"\n{len(points)} chips: {rms(error):.2f} px RMS from the RPC prediction; across-epipolar offset "
          f"{offset.mean():.2f} px, scatter {offset.std(ddof=1):.3f} px; SRTM height errors {dh.min():.1f}..{dh.max():.1f} m; "
          f"chain vs direct matching {rms(chain):.3f} px RMS")


def test_chip_file_round_trip_read_by_gdal(pair, tmp_path):
    """write_chip / read_chip give the chip back exactly; GDAL reads the file as EPSG:4326 with
    the geotransform of corner (lon0 - dlon/2, lat0 + dlat/2), and gdallocationinfo at a cell
    centre's lon/lat returns that cell's value (cell centres, not corners)."""
    left, _, rpc, _, dem = pair
    chip = write_chip(chip_at(left, rpc, dem, 250, 250, cells=21), tmp_path / "chip.tif")
    assert [p.name for p in tmp_path.iterdir()] == ["chip.tif"]          # written atomically: no temporary left
    back = read_chip(chip.path)
    np.testing.assert_array_equal(back.pixels, chip.pixels)
    assert (back.lon0, back.lat0, back.dlon, back.dlat) == pytest.approx((chip.lon0, chip.lat0, chip.dlon, chip.dlat),
                                                                         rel=0, abs=1e-12)
    info = json.loads(subprocess.run(["gdalinfo", "-json", chip.path], capture_output=True, text=True, check=True).stdout)
    assert info["coordinateSystem"]["wkt"].rstrip().endswith('ID["EPSG",4326]]')
    np.testing.assert_allclose(info["geoTransform"], [chip.lon0 - chip.dlon / 2, chip.dlon, 0, chip.lat0 + chip.dlat / 2, 0,
                                                      -chip.dlat], rtol=0, atol=1e-12)
    for i, j in ((0, 0), (7, 15), (20, 3)):
        lon, lat = chip.lonlat(j, i)
        out = subprocess.run(["gdallocationinfo", "-valonly", "-wgs84", chip.path, f"{lon:.12f}", f"{lat:.12f}"],
                             capture_output=True, text=True, check=True).stdout
        assert float(out) == pytest.approx(chip.pixels[i, j], rel=1e-12)


def test_ortho_chip_against_gdalwarp(pair, tmp_path):
    """gdalwarp -rpc -to RPC_DEM on a copy of the left crop (its RPC as an RPB sidecar with the
    crop origin taken out of the offsets), over the same ellipsoidal DEM (SRTM + EGM96 written
    as a chip GeoTIFF: GDAL adds no geoid to a DEM without a vertical CRS), -et 0 (exact
    transformer), onto the same grid. Georeferencing: GDAL's output grid is the chip's to 1e-12
    deg, and least-squares matching of the two chips finds them 0.002 cells apart (asserted
    0.02). Interpolation: GDAL's cubic (Keys cubic convolution, a = -0.5) differs from the cubic
    B-spline by 2.3 DN RMS, 2 % of the chip's 119 DN standard deviation (asserted 4 %); its
    cubicspline (a smoothing B-spline, no prefilter) by 12.5 DN, its bilinear by 7.7 DN."""
    left, _, rpc, _, dem = pair
    chip = write_chip(chip_at(left, rpc, dem, 250, 250, cells=61), tmp_path / "chip.tif")
    j0, i0 = int((chip.lon0 - 0.01 - dem.lon0) / dem.dlon), int((dem.lat0 - chip.lat0 - 0.01) / dem.dlat)
    patch = OrthoChip(dem.heights[i0:i0 + 30, j0:j0 + 30], dem.lon0 + j0 * dem.dlon, dem.lat0 - i0 * dem.dlat, dem.dlon, dem.dlat)
    write_chip(patch, tmp_path / "dem.tif")
    tifffile.imwrite(tmp_path / "left.tif", left.pixels)
    write_rpb(dataclasses.replace(rpc, col_off=rpc.col_off - left.origin[0], row_off=rpc.row_off - left.origin[1]),
              tmp_path / "left.RPB")
    rows, cols = chip.pixels.shape
    west, north = chip.lon0 - chip.dlon / 2, chip.lat0 + chip.dlat / 2
    extent = [west, north - rows * chip.dlat, west + cols * chip.dlon, north]
    subprocess.run(["gdalwarp", "-q", "-rpc", "-to", f"RPC_DEM={tmp_path / 'dem.tif'}", "-t_srs", "EPSG:4326", "-et", "0",
                    "-r", "cubic", "-ot", "Float64", "-te", *(f"{v:.15g}" for v in extent), "-ts", str(cols), str(rows),
                    str(tmp_path / "left.tif"), str(tmp_path / "gdal.tif")], check=True)
    gdal = read_chip(tmp_path / "gdal.tif")
    assert gdal.pixels.shape == chip.pixels.shape
    assert max(abs(gdal.lon0 - chip.lon0), abs(gdal.lat0 - chip.lat0)) < 1e-12
    k = (rows - 1) // 2
    shift, _, _ = refine(chip.pixels, gdal.pixels, [[k, k]], [[k, k]], half=k - 5)
    assert np.all(np.abs(shift[0] - k) < 0.02), shift[0] - k
    difference = (gdal.pixels - chip.pixels)[5:-5, 5:-5]
    assert np.sqrt(np.mean(difference ** 2)) < 0.04 * chip.pixels.std()


@pytest.mark.parametrize("name, write, message", [
    ("plain.tif", lambda p: tifffile.imwrite(p, np.ones((9, 9), np.float32)), "no georeferencing"),
    ("flipped.tif", lambda p: write_chip(OrthoChip(np.ones((9, 9)), 5.2, 44.2, 1e-5, -1e-5), p), "pixel scale .* not positive"),
    ("nodata.tif", lambda p: write_chip(OrthoChip(np.full((9, 9), np.nan), 5.2, 44.2, 1e-5, 1e-5), p), "NaN or nodata"),
    ("text.tif", lambda p: p.write_text("not a tiff"), "unreadable TIFF"),
])
def test_a_chip_file_refused(tmp_path, name, write, message):
    path = tmp_path / name
    write(path)
    with pytest.raises(FileError, match=message) as e:
        read_chip(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_a_chip_outside_the_dem_and_a_chip_not_in_the_image(pair, tmp_path):
    left, right, rpc_l, rpc_r, dem = pair
    dlon, dlat = cell_deg(44.2)
    with pytest.raises(FileError, match="is outside the DEM") as e:
        orthorectify(left, rpc_l, dem, (6.2, 6.2 + 10 * dlon), (44.2, 44.2 + 10 * dlat), (dlon, dlat))
    assert str(e.value).startswith(dem.path) and "\n" not in str(e.value)
    with pytest.raises(FileError, match="not inside the image") as e:                 # 0.05 deg west of the crop
        orthorectify(left, rpc_l, dem, (5.15, 5.15 + 10 * dlon), (44.2, 44.2 + 10 * dlat), (dlon, dlat))
    assert str(e.value).startswith(left.path) and "\n" not in str(e.value)
    with pytest.raises(FileError, match="heights above the EGM96 geoid") as e:
        orthorectify(left, rpc_l, read_dem(str(VENTOUX / "N44E005.hgt")), (5.19, 5.19 + dlon), (44.2, 44.2 + dlat), dlon)
    assert str(e.value).startswith(str(VENTOUX / "N44E005.hgt"))
    chip = chip_at(left, rpc_l, dem, 250, 100, cells=CELLS)      # left line 100: the right crop sees lines > 334 only
    with pytest.raises(FileError, match="template is not inside the image") as e:
        chip_in_image(chip, right, rpc_r, dem, HALF)
    assert str(e.value).startswith(right.path) and "\n" not in str(e.value)
    small = write_chip(chip_at(left, rpc_l, dem, 250, 420, cells=11), tmp_path / "small.tif")
    with pytest.raises(FileError, match="leaves the chip") as e:
        chip_in_image(read_chip(small.path), right, rpc_r, dem, HALF)
    assert str(e.value).startswith(small.path) and "\n" not in str(e.value)


def test_measure_reference_chip_refuses_off_the_image_and_uniform():
    rng = np.random.default_rng(1)
    image = rng.normal(100, 10, (60, 60))
    template = image[20:45, 20:45] + rng.normal(0, 0.1, (25, 25))     # noise: an exact match has no sigma
    with pytest.raises(MeasureFailure, match="off the chip"):
        measure_reference_chip(image, template, [10.0, 32.0], search_px=5)
    with pytest.raises(MeasureFailure, match="no texture"):
        measure_reference_chip(image, np.ones((25, 25)), [32.0, 32.0], search_px=5)
    xy, cov, ncc = measure_reference_chip(image, template, [32.0 + 3, 32.0 - 2], search_px=5)
    np.testing.assert_allclose(xy, [32.0, 32.0], atol=0.01)
    assert ncc > 0.999 and np.all(np.isfinite(cov)) and cov[0, 0] > 0 and cov[1, 1] > 0


@pytest.fixture(scope="module")
def chip_job(tmp_path_factory, pair):
    """The unbiased Ventoux job with ground.csv naming three chips of the left crop: two where
    the right crop sees them (left lines 380, 430), one only the left crop shows (line 100)."""
    from pbcal.graphs.jobs.write import write_ventoux_job
    from pbcal.scenarios.files import write_ground
    left, _, rpc_l, _, dem = pair
    folder = tmp_path_factory.mktemp("chips")
    (folder / "chips").mkdir()
    xyz, names = [], {}
    for k, (c, l) in enumerate(((120, 380), (300, 430), (250, 100)), 1):
        chip = write_chip(chip_at(left, rpc_l, dem, c, l), folder / "chips" / f"G{k}.tif")
        lon, lat = chip.centre()
        xyz.append((lon, lat, float(np.ravel(dem.height(lon, lat))[0])))
        names[f"G{k}"] = f"chips/G{k}.tif"
    write_ground(folder / "ground.csv", list(names), xyz, np.full((3, 3), 0.5), ["gcp"] * 3, names)
    return folder, write_ventoux_job(str(folder), "right_image.geom", filename="job.toml", ground="ground.csv")


def test_match_measures_the_chips_of_the_ground_csv(chip_job, capsys):
    """pbcal match writes the chips' rows (the GCP id, sigma from the covariance) beside the tie
    points: G1 and G2 in both crops, G3 in the left one only, each with its summary line; G1,
    G2 measured back in the left crop lie on their centre pixels (0.02 px)."""
    import csv
    from pbcal.graphs.cli import main
    folder, job = chip_job
    assert main(["match", job, "-o", str(folder / "obs.csv")]) == 0
    err = capsys.readouterr().err
    rows = list(csv.DictReader(open(folder / "obs.csv")))
    chips = {(r["point_id"], r["image_id"]): r for r in rows if r["point_id"].startswith("G")}
    assert set(chips) == {("G1", "left"), ("G1", "right"), ("G2", "left"), ("G2", "right"), ("G3", "left")}
    assert any(r["point_id"].startswith("T") for r in rows)
    for (c, l), p in (((120, 380), "G1"), ((300, 430), "G2")):
        r = chips[(p, "left")]
        assert abs(float(r["column"]) - 5000 - c) < 0.02 and abs(float(r["line"]) - 5000 - l) < 0.02
        assert 0 < float(chips[(p, "right")]["sigma_px"]) < 0.1
    assert "3 of 3 reference chips measured" in err
    assert sum(line.startswith("chip G") for line in err.splitlines()) == 3


def test_a_missing_chip_file_is_one_line_and_exit_2(chip_job, tmp_path, capsys):
    from pbcal.graphs.cli import main
    folder, job = chip_job
    bad = folder / "ground-missing.csv"
    bad.write_text((folder / "ground.csv").read_text().replace("chips/G2.tif", "chips/none.tif"))
    text = open(job).read().replace('"ground.csv"', '"ground-missing.csv"')
    (folder / "job-missing.toml").write_text(text)
    assert main(["match", str(folder / "job-missing.toml"), "-o", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"pbcal: error: {bad}, line 3: point G2: chip file") and "none.tif not found" in err
    assert "\n" not in err and not (tmp_path / "o.csv").exists()


@pytest.mark.slow
def test_a_chip_outside_every_image_is_named_and_left_out(chip_job, tmp_path, capsys):
    """A chip whose point no image sees is reported on one line and left out; the rest are written."""
    from pbcal.graphs.cli import main
    folder, job = chip_job
    lines = (folder / "ground.csv").read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = f"{float(fields[1]) + 0.05:.9f}"             # 4 km east: outside both crops
    far = read_chip(folder / "chips" / "G3.tif")
    write_chip(dataclasses.replace(far, lon0=far.lon0 + 0.05), folder / "chips" / "far.tif")
    fields[-1] = "chips/far.tif"
    (folder / "ground-far.csv").write_text("\n".join(lines[:3] + [",".join(fields)]) + "\n")
    (folder / "job-far.toml").write_text(open(job).read().replace('"ground.csv"', '"ground-far.csv"'))
    assert main(["match", str(folder / "job-far.toml"), "-o", str(tmp_path / "o.csv"), "-q"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"pbcal: chip G3 ({folder / 'chips' / 'far.tif'}): left out: its ground point falls in no image"]
    ids = {line.split(",")[0] for line in (tmp_path / "o.csv").read_text().splitlines()}
    assert {"G1", "G2"} <= ids and "G3" not in ids
