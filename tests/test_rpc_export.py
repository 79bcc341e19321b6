"""RPC export: an RPC00B fitted to pbcal's rigorous Pleiades model, written as RPB text and
as a DIMAP Global_RFM XML, read back.

Reference reader: rpcm and GDAL's Python bindings do not install from the registry in this
environment (rpcm needs srtm4, whose build needs libtiff headers; `pip install gdal` needs
libgdal), and rpcm reads neither RPB text nor the DIMAP v1 Global_RFM layout. The
independent check here is ``_reference_rpb``: a reading of the RPB written straight from
NITF STDI-0002 RPC00B (key = value; lists; the 20 monomials spelled out), evaluated against
the rigorous model.
"""

import os
import re
from pathlib import Path

import numpy as np
import pytest

from pbcal.factors.frames import geodetic_to_ecef
from pbcal.scenarios.readers.pleiades import read_pleiades
from pbcal.scenarios.rpc_fit import fit_rpc, rpc_fit_error
from pbcal.scenarios.rpc import (format_rpb, read_dimap_global_rfm, read_rpb,
                                 write_dimap_rfm, write_rpb)

from realdata import PLEIADES


@pytest.fixture(scope="module")
def pleiades_fit():
    im = read_pleiades(PLEIADES[0])
    hr = (im.rpc.h_off - im.rpc.h_scale, im.rpc.h_off + im.rpc.h_scale)     # the vendor's range
    return im, hr, fit_rpc(im.model, im.state, hr, pixel_origin=1.0, source="pleiades fit")


def _reference_rpb(path):
    """(lon, lat, h) -> (col, row) (0-based) from an RPB file, written from the spec."""
    text = Path(path).read_text()
    f = {k: v for k, v in re.findall(r"(\w+)\s*=\s*([^;]*);", text)}
    num = {k: float(f[k]) for k in f if k.endswith(("Offset", "Scale"))}
    lst = {k: np.array([float(x) for x in f[k].strip("()").split(",")]) for k in f if k.endswith("Coef")}

    def project(lon, lat, h):
        L = (lon - num["longOffset"]) / num["longScale"]
        P = (lat - num["latOffset"]) / num["latScale"]
        H = (h - num["heightOffset"]) / num["heightScale"]
        t = np.stack([np.ones_like(L), L, P, H, L * P, L * H, P * H, L * L, P * P, H * H, P * L * H, L ** 3,
                      L * P * P, L * H * H, L * L * P, P ** 3, P * H * H, L * L * H, P * P * H, H ** 3], -1)
        col = (t @ lst["sampNumCoef"]) / (t @ lst["sampDenCoef"]) * num["sampScale"] + num["sampOffset"]
        row = (t @ lst["lineNumCoef"]) / (t @ lst["lineDenCoef"]) * num["lineScale"] + num["lineOffset"]
        return col, row

    return project


def test_pleiades_refit_within_a_hundredth_of_a_pixel(pleiades_fit):
    im, hr, rpc = pleiades_fit
    err = rpc_fit_error(rpc, im.model, im.state, hr)
    print(f"\n{PLEIADES[0].name}: RPC00B refit of the physical model, h {hr[0]:.0f}..{hr[1]:.0f} m, check grid "
          f"{err.n_points} points: ground-to-image max {err.inverse_max:.2e} px, RMS {err.inverse_rms:.2e} px; "
          f"image-to-ground max {err.direct_max:.2e} px, RMS {err.direct_rms:.2e} px")
    assert err.inverse_max < 0.01 and err.direct_max < 0.01
    # RPC00B normalisation: image offsets at the centre pixel, as the vendor's own RPC
    assert rpc.col_off == im.rpc.col_off and rpc.row_off == im.rpc.row_off
    assert rpc.col_scale == im.rpc.col_scale and rpc.h_off == im.rpc.h_off


def test_written_rpb_and_dimap_read_back(pleiades_fit, tmp_path):
    im, hr, rpc = pleiades_fit
    rpb, xml = tmp_path / "fit.RPB", tmp_path / "fit_RPC.XML"
    write_rpb(rpc, rpb)
    write_dimap_rfm(rpc, xml)
    assert sorted(os.listdir(tmp_path)) == ["fit.RPB", "fit_RPC.XML"]        # no temporary left behind
    back_rpb = read_rpb(rpb)                                                 # 0-based pixel centres
    back_xml = read_dimap_global_rfm(xml)                                    # 1-based pixel centres
    rng = np.random.default_rng(0)
    C = rng.uniform(0, im.n_columns - 1, 50)
    L = rng.uniform(0, im.n_lines - 1, 50)
    h = rng.uniform(*hr, 50)
    lon, lat = im.image_to_lonlat(C, L, h)
    ref = np.r_[rpc.ground_to_image(lon, lat, h)]
    np.testing.assert_allclose(np.r_[back_rpb.ground_to_image(lon, lat, h)], ref, atol=1e-8)
    np.testing.assert_allclose(np.r_[back_xml.ground_to_image(lon, lat, h)], ref, atol=1e-8)
    np.testing.assert_allclose(np.r_[back_xml.image_to_ground(C, L, h)], np.r_[rpc.image_to_ground(C, L, h)],
                               rtol=0, atol=1e-12)
    # the independent reading of the RPB against the rigorous model, in pbcal pixels
    col, row = _reference_rpb(rpb)(lon, lat, h)
    d = np.abs(np.r_[col - C, row - L]).max()
    print(f"\nspec-written RPB evaluation vs rigorous model: max {d:.2e} px (50 random points)")
    assert d < 0.01
    # the direct model of the XML lands on the rigorous model's ground
    lo, la = back_xml.image_to_ground(C, L, h)
    assert np.linalg.norm(geodetic_to_ecef(lo, la, h) - im.image_to_ground(C, L, h), axis=1).max() < 0.01


def test_vendor_rpc_rewritten_as_rpb_keeps_its_geometry(tmp_path):
    vendor = read_pleiades(PLEIADES[0]).rpc
    write_rpb(vendor, tmp_path / "vendor.RPB")
    back = read_rpb(tmp_path / "vendor.RPB")
    lon = vendor.lon_off + vendor.lon_scale * np.array([-0.8, 0.0, 0.6])
    lat = vendor.lat_off + vendor.lat_scale * np.array([0.5, 0.0, -0.7])
    np.testing.assert_allclose(np.r_[back.ground_to_image(lon, lat, 210.0)],
                               np.r_[vendor.ground_to_image(lon, lat, 210.0)], atol=1e-8)
    assert "SpecId = \"RPC00B\";" in format_rpb(vendor)


def test_fit_bad_input(pleiades_fit, tmp_path):
    im, _, rpc = pleiades_fit
    with pytest.raises(ValueError, match="height_range"):
        fit_rpc(im.model, im.state, (300.0, 100.0))
    with pytest.raises(ValueError, match="grid"):
        fit_rpc(im.model, im.state, (0.0, 100.0), grid=(21, 3, 7))
    with pytest.raises(OSError):
        write_rpb(rpc, tmp_path / "missing" / "x.RPB")
