"""Real images, RPC files and DEMs in (scenarios.images, scenarios.rpc read_rpc, scenarios.dem)
on the shareloc Ventoux Pleiades pair (tests/data/real/pleiades-ventoux/PROVENANCE.md), with
GDAL (gdaltransform, gdallocationinfo, gdal_translate) as the independent reference."""

import shutil
import subprocess

import numpy as np
import pytest
import tifffile

from pbcal.scenarios.files import FileError
from pbcal.scenarios.rpc import RPC_COEFFICIENT_TAG, read_rpc, write_rpb

from realdata import VENTOUX  # noqa: E402

GDAL = all(shutil.which(t) for t in ("gdaltransform", "gdallocationinfo", "gdal_translate"))
needs_gdal = pytest.mark.skipif(not GDAL, reason="GDAL command-line tools not installed")
LEFT_GEOM, RIGHT_GEOM = VENTOUX / "left_image.geom", VENTOUX / "right_image.geom"
LEFT_DIMAP = VENTOUX / "RPC_PHR1B_P_201308051042194_SEN_690908101-001.XML"


def _gdal(tool, args, points):
    """Run a GDAL tool reading one point a line on stdin; its numbers as an array (N, k)."""
    text = "".join(" ".join(f"{v:.17g}" for v in p) + "\n" for p in points)
    out = subprocess.run([tool, *args], input=text, capture_output=True, text=True, check=True).stdout
    return np.array([[float(v) for v in line.split()] for line in out.strip().splitlines()])


# ---------------------------------------------------------------- RPC forms

def test_geom_and_dimap_v2_of_the_same_scene_agree():
    """The left scene's .geom (0-based centres) and its DIMAP v2 RPC_*.XML (1-based centres,
    with a direct model) are two files of one RPC: the same pbcal pixels for the same ground."""
    geom, dimap = read_rpc(LEFT_GEOM), read_rpc(LEFT_DIMAP)
    assert (geom.pixel_origin, dimap.pixel_origin) == (0.0, 1.0) and dimap.direct is not None
    np.testing.assert_allclose([dimap.col_off - geom.col_off, dimap.row_off - geom.row_off], [1.0, 1.0], atol=1e-9)
    lon, lat = (a.ravel() for a in np.meshgrid(np.linspace(5.16, 5.41, 6), np.linspace(44.04, 44.23, 6)))
    for h in (200.0, 1075.0, 1900.0):
        np.testing.assert_allclose(np.r_[geom.ground_to_image(lon, lat, h)], np.r_[dimap.ground_to_image(lon, lat, h)],
                                   atol=1e-8)
        # the vendor's direct model inverts its inverse model to its stated fit (ERR_BIAS ~2e-3 px)
        C, L = geom.ground_to_image(lon, lat, h)
        lo, la = dimap.image_to_ground(C, L, h)                # direct polynomials
        C2, L2 = dimap.ground_to_image(lo, la, h)
        assert np.max(np.abs(np.r_[C2 - C, L2 - L])) < 5e-3


def test_bias_geom_is_the_right_rpc_moved_60_lines():
    right, biased = read_rpc(RIGHT_GEOM), read_rpc(VENTOUX / "right_image_bias.geom")
    C0, L0 = right.ground_to_image(5.28, 44.14, 1000.0)
    C1, L1 = biased.ground_to_image(5.28, 44.14, 1000.0)
    np.testing.assert_allclose([C1 - C0, L1 - L0], [[0.0], [60.0]], atol=1e-9)


@needs_gdal
def test_rpc_against_gdal_both_ways(tmp_path):
    """GDAL's RPC transformer on the Ventoux RPCs (given to it as an RPB sidecar), at a grid
    over each scene and three heights. GDAL pixels have (0, 0) at the first pixel's corner:
    GDAL (x, y) = pbcal (C, L) + 0.5. Ground to image is closed-form in both (GDAL prints 15
    digits: 1e-10 px at 40000 px; asserted 1e-7 px). Image to ground GDAL iterates until its
    pixel error is below RPC_PIXEL_ERROR_THRESHOLD (default 0.1 px: its answers then miss by up
    to 0.09 px, asserted below); with the threshold at 1e-8 px GDAL and pbcal agree to 1e-6 px,
    measured in the image through the closed-form ground-to-image model."""
    for geom in (LEFT_GEOM, RIGHT_GEOM):
        rpc = read_rpc(geom)
        tif = tmp_path / f"{geom.stem}.tif"
        tifffile.imwrite(tif, np.zeros((2, 2), np.uint8))
        write_rpb(rpc, tif.with_suffix(".RPB"))
        lon, lat = (a.ravel() for a in np.meshgrid(np.linspace(rpc.lon_off - 0.9 * rpc.lon_scale, rpc.lon_off + 0.9 * rpc.lon_scale, 5),
                                                   np.linspace(rpc.lat_off - 0.9 * rpc.lat_scale, rpc.lat_off + 0.9 * rpc.lat_scale, 5)))
        C, L = (a.ravel() for a in np.meshgrid(np.linspace(0, 2 * rpc.col_off, 5), np.linspace(0, 2 * rpc.row_off, 5)))
        for h in (250.0, 1075.0, 1900.0):
            g = _gdal("gdaltransform", ["-i", "-rpc", str(tif)], np.c_[lon, lat, np.full(lon.size, h)])
            c, r = rpc.ground_to_image(lon, lat, h)
            np.testing.assert_allclose(np.r_[g[:, 0] - 0.5, g[:, 1] - 0.5], np.r_[c, r], rtol=0, atol=1e-7)

            lo, la = rpc.image_to_ground(C, L, h)
            for threshold, tol in ((None, 0.1), ("1e-8", 1e-6)):
                opts = ["-rpc", "-to", f"RPC_HEIGHT={h}"] + ([] if threshold is None else
                                                             ["-to", f"RPC_PIXEL_ERROR_THRESHOLD={threshold}"])
                g = _gdal("gdaltransform", [*opts, str(tif)], np.c_[C + 0.5, L + 0.5])
                Cg, Lg = rpc.ground_to_image(g[:, 0], g[:, 1], h)
                assert np.max(np.abs(np.r_[Cg - C, Lg - L])) < tol
            Co, Lo = rpc.ground_to_image(lo, la, h)
            assert np.max(np.abs(np.r_[Co - C, Lo - L])) < 1e-7


@needs_gdal
def test_geotiff_rpc_tag_written_by_gdal(tmp_path):
    """gdal_translate copies an RPB sidecar into the GeoTIFF RPCCoefficientTag; read_rpc reads
    the tag back to the same RPC."""
    rpc = read_rpc(LEFT_GEOM)
    src, out = tmp_path / "src.tif", tmp_path / "with_rpc.tif"
    tifffile.imwrite(src, np.zeros((2, 2), np.uint8))
    write_rpb(rpc, src.with_suffix(".RPB"))
    subprocess.run(["gdal_translate", "-q", "-of", "GTiff", str(src), str(out)], check=True)
    assert not out.with_suffix(".RPB").exists()
    with tifffile.TiffFile(out) as t:
        assert RPC_COEFFICIENT_TAG in t.pages[0].tags
    back = read_rpc(out)
    assert back.pixel_origin == 0.0 and (back.col_off, back.row_off) == (rpc.col_off, rpc.row_off)
    for a, b in zip(back.inverse, rpc.inverse):
        np.testing.assert_array_equal(a, b)


def test_read_rpc_reads_rpb_text(tmp_path):
    rpc = read_rpc(RIGHT_GEOM)
    write_rpb(rpc, tmp_path / "r.RPB")
    back = read_rpc(tmp_path / "r.RPB")
    np.testing.assert_allclose(np.r_[back.ground_to_image(5.3, 44.1, 900.0)], np.r_[rpc.ground_to_image(5.3, 44.1, 900.0)],
                               atol=1e-9)


@pytest.mark.parametrize("name, content, message", [
    ("a.txt", "hello\n", "not an RPC file pbcal reads"),
    ("a.geom", "polynomial_format:  A\n", r"only B \(RPC00B\)"),
    ("b.geom", "polynomial_format:  B\nline_off: 3\n", "RPC keyword list is missing"),
    ("a.xml", "<root><x/></root>", "holds no RPC"),
    ("b.xml", "<root><x>", "malformed XML"),
])
def test_read_rpc_refuses(tmp_path, name, content, message):
    (tmp_path / name).write_text(content)
    with pytest.raises(ValueError, match=message) as e:
        read_rpc(tmp_path / name)
    assert str(e.value).startswith(str(tmp_path / name)) and "\n" not in str(e.value)


def test_read_rpc_refuses_a_tiff_without_rpc_and_a_bad_number(tmp_path):
    with pytest.raises(FileError, match="no RPCCoefficientTag"):
        read_rpc(VENTOUX / "left_image.tif")
    text = LEFT_GEOM.read_text().replace("samp_off:  19207.5", "samp_off:  x19207.5")
    (tmp_path / "bad.geom").write_text(text)
    with pytest.raises(FileError, match="samp_off is not a number"):
        read_rpc(tmp_path / "bad.geom")
