"""Real images, RPC files and DEMs in (scenarios.images, scenarios.rpc read_rpc, scenarios.dem)
on the shareloc Ventoux Pleiades pair (scenarios/data/ventoux/PROVENANCE.md), with
GDAL (gdaltransform, gdallocationinfo, gdal_translate; apt-get install gdal-bin, like the RPC
export tests: they fail without it) as the independent reference."""

import re
import subprocess

import numpy as np
import pytest
import tifffile

from pbcal.scenarios.dem import geoid_undulation, read_dem, read_hgt
from pbcal.scenarios.files import FileError
from pbcal.scenarios.images import read_image
from pbcal.scenarios.rpc import RPC_COEFFICIENT_TAG, read_rpc, write_rpb

from realdata import VENTOUX  # noqa: E402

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


# ---------------------------------------------------------------- images

def test_read_the_ventoux_crops_with_their_origins():
    """Pixels as tifffile and GDAL see them, origins from ModelTransformationTag."""
    left = read_image(VENTOUX / "left_image.tif", crop=True)
    right = read_image(VENTOUX / "right_image.tif", crop=True)
    assert left.pixels.shape == (500, 500) and right.pixels.shape == (495, 498) and left.pixels.dtype == np.uint16
    assert (left.origin, right.origin) == ((5000.0, 5000.0), (4915.0, 5162.0))
    np.testing.assert_array_equal(np.r_[right.product_pixel(3, 7)], [4918.0, 5169.0])


def test_crop_pixels_and_origin_against_gdal():
    """GDAL's value at crop pixel (c, l) and its geotransform: crop pixel centre (c + 0.5, l +
    0.5) in GDAL's corner coordinates is product (X + c + 0.5, Y + l + 0.5), i.e. pbcal product
    pixel (X + c, Y + l)."""
    path = VENTOUX / "right_image.tif"
    image = read_image(path, crop=True)
    for c, l in ((0, 0), (497, 494), (123, 321)):
        out = subprocess.run(["gdallocationinfo", "-valonly", str(path), str(c), str(l)], capture_output=True,
                             text=True, check=True).stdout
        assert int(out) == image.pixels[l, c]
    g = _gdal("gdaltransform", [str(path)], [(c + 0.5, l + 0.5) for c, l in ((0, 0), (123, 321))])
    np.testing.assert_array_equal(g[:, :2] - 0.5, np.c_[image.product_pixel([0, 123], [0, 321])])


def test_jpeg2000_written_by_gdal(tmp_path):
    """A lossless JP2 written by GDAL's OpenJPEG driver decodes to the same pixels; it is a whole
    product (origin (0, 0)) and refused as a crop."""
    jp2 = tmp_path / "part.jp2"
    subprocess.run(["gdal_translate", "-q", "-of", "JP2OpenJPEG", "-co", "REVERSIBLE=YES", "-co", "QUALITY=100",
                    "-srcwin", "10", "20", "64", "48", str(VENTOUX / "left_image.tif"), str(jp2)], check=True)
    image = read_image(jp2)
    np.testing.assert_array_equal(image.pixels, read_image(VENTOUX / "left_image.tif").pixels[20:68, 10:74])
    assert image.origin == (0.0, 0.0)
    with pytest.raises(FileError, match="JPEG 2000 file records no crop origin"):
        read_image(jp2, crop=True)


def test_read_image_refuses(tmp_path):
    with pytest.raises(FileError, match="not a TIFF or JPEG 2000 image") as e:
        read_image(LEFT_GEOM)
    assert str(e.value).startswith(str(LEFT_GEOM))
    plain = tmp_path / "plain.tif"
    tifffile.imwrite(plain, np.zeros((3, 4), np.uint16))
    assert read_image(plain).origin == (0.0, 0.0)
    with pytest.raises(FileError, match="crop without its origin"):
        read_image(plain, crop=True)
    broken = tmp_path / "broken.jp2"
    broken.write_bytes(b"\x00\x00\x00\x0cjP  \r\n\x87\n" + b"\x00" * 40)
    with pytest.raises(FileError, match="undecodable JPEG 2000"):
        read_image(broken)
    scaled = tmp_path / "map.tif"
    tifffile.imwrite(scaled, np.zeros((3, 4), np.uint16), extratags=[(34264, "d", 16, (0.5, 0, 0, 100, 0, -0.5, 0, 200,
                                                                                        0, 0, 0, 0, 0, 0, 0, 1), True)])
    with pytest.raises(FileError, match="scales or rotates"):
        read_image(scaled, crop=True)


def test_origin_from_a_single_tiepoint(tmp_path):
    path = tmp_path / "tie.tif"
    tifffile.imwrite(path, np.zeros((3, 4), np.uint16), extratags=[(33922, "d", 6, (1, 2, 0, 4001, 3002, 0), True)])
    assert read_image(path, crop=True).origin == (4000.0, 3000.0)


# ---------------------------------------------------------------- DEM and geoid

HGT, GTX = VENTOUX / "N44E005.hgt", VENTOUX / "egm96_15.gtx"


def _gdal_value(path, lon, lat):
    out = subprocess.run(["gdallocationinfo", "-valonly", "-wgs84", str(path), f"{lon:.12f}", f"{lat:.12f}"],
                         capture_output=True, text=True, check=True).stdout
    return float(out)


def test_hgt_nodes_and_bilinear_against_gdal():
    """At SRTM nodes (lon 5 + j/1200, lat 45 - i/1200) pbcal's height is GDAL's sample; between
    nodes it is the bilinear blend, by hand, of the four samples GDAL reads around the point."""
    dem = read_hgt(HGT)
    assert dem.heights.shape == (1201, 1201) and dem.extent() == (5.0, 6.0, 44.0, 45.0)
    for i, j in ((1000, 327), (839, 350), (0, 0), (1200, 1200), (555, 777)):
        lon, lat = 5 + j / 1200, 45 - i / 1200
        assert dem.height(lon, lat)[0] == pytest.approx(_gdal_value(HGT, lon, lat), abs=1e-9)
    for i, j, u, v in ((839, 350, 0.3, 0.8), (1000, 327, 0.75, 0.1)):
        z00, z01, z10, z11 = (_gdal_value(HGT, 5 + (j + dj) / 1200, 45 - (i + di) / 1200)
                              for di, dj in ((0, 0), (0, 1), (1, 0), (1, 1)))
        expected = (1 - v) * ((1 - u) * z00 + u * z01) + v * ((1 - u) * z10 + u * z11)
        got = dem.height(5 + (j + u) / 1200, 45 - (i + v) / 1200)[0]
        assert got == pytest.approx(expected, abs=1e-9) and abs(z00 - z11) > 1     # not a flat cell


def test_geotiff_dem_written_by_gdal(tmp_path):
    """gdal_translate of a window of the tile to GeoTIFF (tie point, pixel scale, PixelIsArea,
    GDAL_NODATA): the same nodes at the same places, voids NaN."""
    tif = tmp_path / "dem.tif"
    subprocess.run(["gdal_translate", "-q", "-srcwin", "100", "200", "300", "250", str(HGT), str(tif)], check=True)
    part, whole = read_dem(tif), read_dem(HGT)
    np.testing.assert_array_equal(part.heights, whole.heights[200:450, 100:400])
    np.testing.assert_allclose([part.lon0, part.lat0, part.dlon, part.dlat],
                               [5 + 100 / 1200, 45 - 200 / 1200, 1 / 1200, 1 / 1200], rtol=0, atol=1e-12)
    assert np.isnan(whole.heights).any()
    lon, lat = 5.2, 44.7
    assert part.height(lon, lat)[0] == pytest.approx(whole.height(lon, lat)[0], abs=1e-6)


def test_geoid_undulation_against_gdal_and_ellipsoidal_heights():
    """N from pyproj's vgridshift against GDAL's own +geoidgrids handling of the same grid
    (both bilinear in the float32 grid: asserted 1e-4 m); the sign h = H + N with N(0, 0) = 17.16
    m, the known EGM96 value; a DEM turned to the ellipsoid gains N at the Ventoux (~51 m)."""
    lon = np.array([5.27, 5.0, 0.0, 5.123, 5.9])
    lat = np.array([44.17, 45.0, 0.0, 44.01, 44.9])
    N = geoid_undulation(lon, lat, GTX)
    srs = f"+proj=longlat +datum=WGS84 +geoidgrids={GTX} +vunits=m +no_defs"
    g = _gdal("gdaltransform", ["-s_srs", srs, "-t_srs", "EPSG:4979"], np.c_[lon, lat, np.zeros(lon.size)])
    np.testing.assert_allclose(N, g[:, 2], rtol=0, atol=1e-4)
    assert N[2] == pytest.approx(17.16, abs=0.01)
    dem = read_hgt(HGT)
    h = dem.ellipsoidal(GTX).height(5.27, 44.174)[0]
    assert h - dem.height(5.27, 44.174)[0] == pytest.approx(geoid_undulation(5.27, 44.174, GTX), abs=0.01)


def test_dem_refusals(tmp_path):
    dem = read_hgt(HGT)
    with pytest.raises(FileError, match=r"DEM covers lon 5.000000..6.000000, lat 44.000000..45.000000 deg; asked lon 5.500000..6.500000") as e:
        dem.height([5.5, 6.5], [44.5, 44.5])
    assert str(e.value).startswith(str(HGT))
    with pytest.raises(FileError, match="not an SRTM tile"):
        (tmp_path / "N44E005.hgt").write_bytes(b"\x00" * 100)
        read_dem(tmp_path / "N44E005.hgt")
    with pytest.raises(FileError, match="named like N44E005.hgt"):
        (tmp_path / "tile.hgt").write_bytes(b"\x00" * 100)
        read_dem(tmp_path / "tile.hgt")
    with pytest.raises(FileError, match="geoid grid not found"):
        geoid_undulation(5.0, 44.0, tmp_path / "none.gtx")
    with pytest.raises(FileError, match="without ModelTiepointTag and ModelPixelScaleTag"):
        read_dem(VENTOUX / "left_image.tif")
    ungeo = tmp_path / "ungeo.tif"
    tifffile.imwrite(ungeo, np.zeros((3, 4), np.int16), extratags=[(33922, "d", 6, (0, 0, 0, 5, 45, 0), True),
                                                                   (33550, "d", 3, (0.1, 0.1, 0), True)])
    with pytest.raises(FileError, match="not on a WGS 84 lon/lat grid"):
        read_dem(ungeo)
    with pytest.raises(FileError, match="not a DEM pbcal reads"):
        read_dem(LEFT_GEOM)


def test_hostile_headers_and_values_are_refused_by_name(tmp_path):
    """A TIFF header that claims 2e9 x 2e9 pixels (no allocation, no tifffile warning), a
    non-finite crop origin, a non-finite RPC coefficient or scale, a keyword given twice in a
    .geom, and a chip on a projected grid: each one FileError/ValueError naming the file."""
    import struct
    import warnings

    from pbcal.scenarios.dem import read_geographic_tiff
    tifffile.imwrite(tmp_path / "small.tif", np.zeros((10, 10), np.uint16),
                     extratags=[(34264, "d", 16, (1, 0, 0, 5000, 0, 1, 0, 5000, 0, 0, 1, 0, 0, 0, 0, 1))])
    b = bytearray((tmp_path / "small.tif").read_bytes())
    ifd = struct.unpack("<I", b[4:8])[0]
    for k in range(struct.unpack("<H", b[ifd:ifd + 2])[0]):
        e = ifd + 2 + 12 * k
        tag, typ = struct.unpack("<HH", b[e:e + 4])
        if tag in (256, 257):
            b[e + 8:e + 12] = struct.pack("<I", 2_000_000_000) if typ == 4 else struct.pack("<HH", 65535, 0)
    (tmp_path / "huge.tif").write_bytes(b)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FileError, match=r"huge.tif: an image of .* is beyond 8 GB"):
            read_image(str(tmp_path / "huge.tif"), crop=True)
    tifffile.imwrite(tmp_path / "nan.tif", np.zeros((10, 10), np.uint16),
                     extratags=[(34264, "d", 16, (1, 0, 0, float("nan"), 0, 1, 0, 5000, 0, 0, 1, 0, 0, 0, 0, 1))])
    with pytest.raises(FileError, match=r"nan.tif: the crop origin \(nan, 5000\) is not finite"):
        read_image(str(tmp_path / "nan.tif"), crop=True)
    geom = (VENTOUX / "right_image.geom").read_text()
    (tmp_path / "nan.geom").write_text(re.sub(r"(?m)^line_num_coeff_05:.*$", "line_num_coeff_05:  nan", geom))
    with pytest.raises(ValueError, match=r"nan.geom: RPC inverse model, set 3 of 4, coefficient 6 is not finite"):
        read_rpc(str(tmp_path / "nan.geom"))
    (tmp_path / "inf.geom").write_text(re.sub(r"(?m)^lat_scale:.*$", "lat_scale: inf", geom))
    with pytest.raises(ValueError, match=r"inf.geom: RPC lat_scale is inf"):
        read_rpc(str(tmp_path / "inf.geom"))
    (tmp_path / "twice.geom").write_text(geom + "line_off: 99999\n")
    with pytest.raises(FileError, match=r"twice.geom, line \d+: line_off is given twice"):
        read_rpc(str(tmp_path / "twice.geom"))
    keys = (1, 1, 0, 2, 1024, 0, 1, 2, 3072, 0, 1, 32631)           # geographic model type, a projected CRS
    tifffile.imwrite(tmp_path / "utm.tif", np.ones((5, 5), np.float32),
                     extratags=[(33922, "d", 6, (0, 0, 0, 5.0, 44.0, 0)), (33550, "d", 3, (1e-5, 1e-5, 0)),
                                (34735, "H", len(keys), keys)])
    with pytest.raises(FileError, match=r"utm.tif: reference chip not on a WGS 84 lon/lat grid"):
        read_geographic_tiff(tmp_path / "utm.tif", "reference chip")
