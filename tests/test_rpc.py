"""RPC00B: monomial order, derivatives, Newton inversions, DIMAP and RPB readers."""


import numpy as np
import pytest

from pbcal.scenarios.rpc import RPC, monomials, parse_rpb, read_dimap_global_rfm, read_isd_rpb

from realdata import PLEIADES, REAL  # noqa: E402
WV1 = REAL / "worldview" / "WV1.XML"


def test_monomial_order_rpc00b():
    x, y, z = 2.0, 3.0, 5.0      # L, P, H
    expected = [1, x, y, z, x * y, x * z, y * z, x * x, y * y, z * z, x * y * z, x ** 3, x * y * y, x * z * z,
                x * x * y, y ** 3, y * z * z, x * x * z, y * y * z, z ** 3]
    m, _ = monomials(x, y, z)
    np.testing.assert_array_equal(m[0], expected)


def test_monomial_derivatives():
    p = np.array([0.3, -0.7, 0.2])
    _, dm = monomials(*p)
    h = 1e-6
    for k in range(3):
        a, b = p.copy(), p.copy()
        a[k] += h
        b[k] -= h
        np.testing.assert_allclose(dm[0, :, k], (monomials(*a)[0] - monomials(*b)[0])[0] / (2 * h), atol=1e-9)


def _toy_rpc():
    rng = np.random.default_rng(3)
    cn = np.zeros(20); cn[1], cn[2], cn[3] = 1.0, 0.05, 0.02
    rn = np.zeros(20); rn[1], rn[2], rn[3] = -0.04, 1.0, -0.03
    cd, rd = np.zeros(20), np.zeros(20)
    cd[0] = rd[0] = 1.0
    cn[4:] = rng.normal(0, 1e-3, 16)
    rn[4:] = rng.normal(0, 1e-3, 16)
    cd[1:4] = rd[1:4] = rng.normal(0, 1e-3, 3)
    return RPC(10.0, 0.1, 45.0, 0.08, 300.0, 500.0, 5000.0, 5000.0, 4000.0, 4000.0,
               inverse=(cn, cd, rn, rd), pixel_origin=0.0, source="toy")


def test_newton_inverse_of_ground_to_image():
    rpc = _toy_rpc()
    C = np.array([0.0, 123.4, 9999.0, 5000.0])
    L = np.array([0.0, 7999.0, 17.5, 4000.0])
    lon, lat = rpc.image_to_ground(C, L, 250.0)          # no direct model: Newton
    C2, L2 = rpc.ground_to_image(lon, lat, 250.0)
    np.testing.assert_allclose(np.r_[C2, L2], np.r_[C, L], atol=1e-6)
    # analytic Jacobian of the ground-to-image polynomials
    _, _, J = rpc.evaluate_inverse(lon, lat, 250.0, jacobian=True)
    h = 1e-7
    c1, r1 = rpc.evaluate_inverse(lon + h, lat, 250.0)
    c0, r0 = rpc.evaluate_inverse(lon - h, lat, 250.0)
    np.testing.assert_allclose(J[:, 0, 0], (c1 - c0) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(J[:, 1, 0], (r1 - r0) / (2 * h), rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("path", PLEIADES, ids=lambda p: p.name[15:30])
def test_dimap_global_rfm_direct_and_inverse(path):
    rpc = read_dimap_global_rfm(path)
    assert rpc.pixel_origin == 1.0 and rpc.direct is not None and rpc.inverse is not None
    C, L = (a.ravel() for a in np.meshgrid(np.linspace(0, 2 * rpc.col_scale, 7), np.linspace(0, 2 * rpc.row_scale, 7)))
    worst = 0.0
    for h in (rpc.h_off - rpc.h_scale, rpc.h_off, rpc.h_off + rpc.h_scale):
        lon, lat = rpc.image_to_ground(C, L, h)                      # direct polynomials
        C2, L2 = rpc.ground_to_image(lon, lat, h)                    # inverse polynomials
        worst = max(worst, np.abs(C2 - C).max(), np.abs(L2 - L).max())
        # Newton on the inverse polynomials gives the exact inverse of ground_to_image
        lon_n, lat_n = rpc.image_to_ground(C, L, h, method="newton")
        Cn, Ln = rpc.ground_to_image(lon_n, lat_n, h)
        np.testing.assert_allclose(np.r_[Cn, Ln], np.r_[C, L], atol=1e-6)
        # and Newton on the direct polynomials inverts image_to_ground
        Cd, Ld = rpc.ground_to_image(lon, lat, h, method="newton")
        np.testing.assert_allclose(np.r_[Cd, Ld], np.r_[C, L], atol=1e-6)
    print(f"\n{path.name}: RPC direct/inverse self-consistency {worst:.4f} px")
    assert worst < 0.05


RPB_TEXT = """satId = "WV01";
bandId = "P";
SpecId = "RPC00B";
BEGIN_GROUP = IMAGE
\terrBias =   3.96;
\terrRand =   0.27;
\tlineOffset = {lineOffset};
\tsampOffset = {sampOffset};
\tlatOffset = {latOffset};
\tlongOffset = {longOffset};
\theightOffset = {heightOffset};
\tlineScale = {lineScale};
\tsampScale = {sampScale};
\tlatScale = {latScale};
\tlongScale = {longScale};
\theightScale = {heightScale};
\tlineNumCoef = ({lineNumCoef});
\tlineDenCoef = ({lineDenCoef});
\tsampNumCoef = ({sampNumCoef});
\tsampDenCoef = ({sampDenCoef});
END_GROUP = IMAGE
END;
"""


def test_rpb_text_and_isd_xml_agree():
    isd = read_isd_rpb(WV1)
    vals = dict(lineOffset=isd.row_off, sampOffset=isd.col_off, latOffset=isd.lat_off, longOffset=isd.lon_off,
                heightOffset=isd.h_off, lineScale=isd.row_scale, sampScale=isd.col_scale, latScale=isd.lat_scale,
                longScale=isd.lon_scale, heightScale=isd.h_scale)
    for name, c in zip(("sampNumCoef", "sampDenCoef", "lineNumCoef", "lineDenCoef"), isd.inverse):
        vals[name] = ",\n\t\t\t".join(f"{v:+.15E}" for v in c)
    text = parse_rpb(RPB_TEXT.format(**vals), "WV1.RPB")
    lon = isd.lon_off + isd.lon_scale * np.array([-0.9, 0.0, 0.7])
    lat = isd.lat_off + isd.lat_scale * np.array([0.5, 0.0, -0.8])
    np.testing.assert_allclose(np.r_[text.ground_to_image(lon, lat, 900.0)], np.r_[isd.ground_to_image(lon, lat, 900.0)],
                               atol=1e-9)
    with pytest.raises(ValueError, match="WV1.RPB: RPC is missing lineScale"):
        parse_rpb(RPB_TEXT.format(**vals).replace("lineScale", "lineScal"), "WV1.RPB")
