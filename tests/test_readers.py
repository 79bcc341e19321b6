"""Readers of real sensor metadata against the vendors' own geolocation.

Every reader builds a pbcal ImageModel (MetadataPlatform + LookAngleInterior); these tests
compare its image-to-ground / ground-to-image with the independent truth in the product
(vendor RPC, frame corners) and print the measured agreement. Also: the parameter-free
platform pieces (Lagrange ephemeris, quaternion attitude, look angles) and the readers'
errors on bad files.
"""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pbcal.factors.ephemeris import (LagrangeEphemeris, QuaternionPolynomialAttitude, QuaternionSampleAttitude,
                                     lagrange_interpolate, quaternion_to_rotation)
from pbcal.factors.frames import geodetic_to_ecef
from pbcal.factors.look_angles import LookAngleInterior, PolynomialOfColumn, TableOfColumn
from pbcal.scenarios.readers import read_product
from pbcal.scenarios.readers.metadata import TimeScale
from pbcal.scenarios.readers.pleiades import read_pleiades
from pbcal.scenarios.readers.spot5 import read_spot5
from pbcal.scenarios.readers.spot6 import extent_heights, read_spot6
from pbcal.scenarios.readers.worldview import read_worldview

from realdata import PLEIADES, REAL  # noqa: E402
SPOT5 = REAL / "spot" / "SPOT5.DIM"
SPOT6 = REAL / "spot" / "SPOT6.XML"
WV1 = REAL / "worldview" / "WV1.XML"



# ------------------------------------------------------------------ platform pieces

def test_lagrange_exact_for_degree_seven():
    t = np.linspace(-100.0, 200.0, 11)
    c = np.array([3.0, -2.0, 0.5, 1e-2, -1e-3, 2e-5, -3e-7, 1e-9])
    y = np.polyval(c[::-1], t)[:, None]
    tq = np.array([-100.0, -3.3, 17.0, 150.5, 200.0])
    v, dv = lagrange_interpolate(t, y, tq, n_points=8)
    np.testing.assert_allclose(v[:, 0], np.polyval(c[::-1], tq), rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(dv[:, 0], np.polyval(np.polyder(c[::-1]), tq), rtol=1e-9, atol=1e-9)


def test_ephemeris_derivative_and_given_velocity():
    t = np.arange(10) * 30.0
    X = np.stack([7e6 * np.cos(t / 1000), 7e6 * np.sin(t / 1000), 1e3 * t], -1)
    V = np.stack([-7e3 * np.sin(t / 1000), 7e3 * np.cos(t / 1000), np.full_like(t, 1e3)], -1)
    eph = LagrangeEphemeris(t, X, V + 100.0)                # deliberately offset velocity samples
    tq = np.array([61.3, 133.0])
    P, dP = eph.state(tq)
    np.testing.assert_allclose(dP, np.stack([-7e3 * np.sin(tq / 1000), 7e3 * np.cos(tq / 1000), [1e3, 1e3]], -1),
                               atol=1e-6)
    np.testing.assert_allclose(eph.velocity(tq) - dP, 100.0, atol=1e-6)   # samples as given


def test_quaternion_rotation_hand_computed_and_derivative():
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)          # +90 deg about z
    R, _ = quaternion_to_rotation([c, 0.0, 0.0, s])
    np.testing.assert_allclose(R[0] @ [1, 0, 0], [0, 1, 0], atol=1e-15)   # active: x -> y
    R2, _ = quaternion_to_rotation([0.0, 0.0, s, c], scalar_first=False)
    np.testing.assert_allclose(R2, R, atol=1e-15)
    q = np.array([[0.3, -0.5, 0.7, 0.2], [1.1, 0.1, -0.2, 0.4]])   # not normalised
    for sf in (True, False):
        R, dR = quaternion_to_rotation(q, sf)
        np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
        h = 1e-7
        for k in range(4):
            qp, qm = q.copy(), q.copy()
            qp[:, k] += h
            qm[:, k] -= h
            num = (quaternion_to_rotation(qp, sf)[0] - quaternion_to_rotation(qm, sf)[0]) / (2 * h)
            np.testing.assert_allclose(dR[..., k], num, atol=1e-8)


def test_quaternion_attitudes_rates_and_sign_alignment():
    poly = QuaternionPolynomialAttitude([[0.9, 0.01, -1e-3], [0.1, 0.02, 0], [-0.3, 0, 2e-3], [0.2, -0.01, 0]],
                                        offset=5.0, scale=2.0)
    t = np.array([3.0, 5.5, 8.0])
    h = 1e-5
    R, dR = poly.rotation(t)
    num = (poly.rotation(t + h)[0] - poly.rotation(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(dR, num, atol=1e-9)
    # samples with a sign flip in the middle: interpolation must not pass through zero
    qs = np.array([[1.0, 0, 0, 0.0], [-np.cos(0.05), 0, 0, -np.sin(0.05)], [np.cos(0.1), 0, 0, np.sin(0.1)]])
    att = QuaternionSampleAttitude([0.0, 1.0, 2.0], qs, n_points=2)
    R, _ = att.rotation([0.5])
    ang = np.arctan2(R[0, 1, 0], R[0, 0, 0])
    assert abs(ang - 0.05) < 1e-3


def test_look_angle_interior_column_derivative():
    inter = LookAngleInterior(PolynomialOfColumn([1e-3, 2e-8], offset=-1.0),
                              TableOfColumn(np.linspace(-0.05, 0.05, 101) ** 3 + np.linspace(-0.05, 0.05, 101)),
                              tangent=True)
    C = np.array([0.0, 10.3, 57.9, 99.5])
    h = 1e-4
    x1, y1, _ = inter.correct({}, None, C + h)
    x0, y0, _ = inter.correct({}, None, C - h)
    d = inter.column_derivative({}, None, C)
    np.testing.assert_allclose(d[:, 0], (x1 - x0) / (2 * h), rtol=1e-7)
    np.testing.assert_allclose(d[:, 1], (y1 - y0) / (2 * h), rtol=1e-6)
    x, _, _ = inter.correct({}, None, np.array([-1.0]))
    np.testing.assert_allclose(x, np.tan(1e-3))


def test_time_scale_keeps_sub_microsecond_digits():
    ts = TimeScale("2017-03-08T06:55:34.3400290Z")
    assert ts.seconds("2017-03-08T06:55:34.3400290Z") == 0.0
    assert abs(ts.seconds("2017-03-08T06:55:34.3401291Z") - 1.001e-4) < 1e-12
    assert abs(ts.seconds("2017-03-09T00:00:00Z") - (86400 - 24934.340029)) < 1e-9
    assert abs(ts.seconds_of_day(24936.28125) - 1.941221) < 1e-12
    with pytest.raises(ValueError, match="not an ISO"):
        ts.seconds("08/03/2017")


# ------------------------------------------------------------------ Pleiades

def _grid(im, n=5):
    C, L = np.meshgrid(np.linspace(0, im.n_columns - 1, n), np.linspace(0, im.n_lines - 1, n))
    return C.ravel(), L.ravel()


@pytest.mark.parametrize("path", PLEIADES, ids=lambda p: p.name[15:30])
def test_pleiades_matches_vendor_rpc(path):
    im = read_pleiades(path)
    rpc = im.rpc
    C, L = _grid(im)
    heights = (rpc.h_off - rpc.h_scale, rpc.h_off, rpc.h_off + rpc.h_scale)
    worst_ground, worst_px = 0.0, 0.0
    for h in heights:
        # image -> ground: physical model vs the RPC's direct model, metres on the ground
        P = im.image_to_ground(C, L, h)
        lon, lat = rpc.image_to_ground(C, L, h)
        d = np.linalg.norm(P - geodetic_to_ecef(lon, lat, np.full(lon.shape, h)), axis=1)
        worst_ground = max(worst_ground, d.max())
        # the physical model's own round trip is exact
        C2, L2 = im.ground_to_image(P)
        np.testing.assert_allclose(np.r_[C2, L2], np.r_[C, L], atol=1e-6)
        # ground -> image: physical model vs the RPC's inverse model, pixels
        Cp, Lp = im.lonlat_to_image(lon, lat, np.full(lon.shape, h))
        Cr, Lr = rpc.ground_to_image(lon, lat, h)
        worst_px = max(worst_px, np.abs(Cp - Cr).max(), np.abs(Lp - Lr).max())
    print(f"\n{path.name}: 5x5 grid at h = {heights} m: image-to-ground vs RPC direct max "
          f"{worst_ground * 100:.2f} cm; ground-to-image vs RPC inverse max {worst_px:.4f} px")
    assert worst_ground < 0.01
    assert worst_px < 0.02


def test_pleiades_conventions():
    im = read_pleiades(PLEIADES[0])
    assert im.pixel_origin == 1.0 and im.t_first == 0.0
    assert im.n_columns == 39951 and im.n_lines == 49826
    assert abs(im.model.camera.line_period - 0.0735e-3) < 1e-15
    # the vendor's velocity samples are inertial velocities in ECEF axes: dX/dt + omega x X
    eph = im.model.platform.ephemeris
    X, dX = eph.state(eph.times[2:6])
    np.testing.assert_allclose(eph.velocity(eph.times[2:6]) - dX, np.cross([0, 0, 7.292115e-5], X), atol=0.01)
    # the frame corners are at some height of the scene: the model puts them within metres
    lon, lat = im.image_to_lonlat(*im.to_pbcal([1.0, 39951.0], [1.0, 49826.0]), height=200.0)
    ref = im.frame_points
    assert abs(lon[0] - ref[0]["lon"]) < 1e-4 and abs(lat[1] - ref[2]["lat"]) < 1e-4
    # the same ImageModel serves the factors: zero residual on its own image-to-ground
    # points, and a Jacobian for the ground point only (the platform and interior have no
    # parameters)
    C = np.array([10.0, 20000.0, 39000.0])
    L = np.array([5.0, 30000.0, 49000.0])
    X = im.image_to_ground(C, L, 200.0)
    r, J = im.model.residuals(im.state, im.model.camera.layout.ccd_of_column(C), C, L, X)
    assert np.abs(r).max() / im.model.camera.pixel_size < 1e-6
    assert set(J) == {"point"}
    assert read_product(PLEIADES[0]).sensor == im.sensor


# ------------------------------------------------------------------ SPOT 5

def test_spot5_frame_corners_on_ellipsoid():
    im = read_spot5(SPOT5)
    lines = []
    for p in im.frame_points:
        C, L = im.to_pbcal(p["col"], p["row"])
        P = im.image_to_ground(C, L, 0.0)
        err = float(np.linalg.norm(P - geodetic_to_ecef(p["lon"], p["lat"], 0.0)))
        lines.append(f"row {p['row']:.0f} col {p['col']:.0f}: {err * 100:.1f} cm")
        assert err < 0.5, lines[-1]
        # and back: ground-to-image of the vendor's point lands on the vertex pixel
        C2, L2 = im.lonlat_to_image(p["lon"], p["lat"], 0.0)
        assert abs(C2[0] - C) < 0.1 and abs(L2[0] - L) < 0.1
    print("\nSPOT5 Dataset_Frame on the ellipsoid (coordinates given to 1e-6 deg ~ 0.1 m):\n  "
          + "\n  ".join(lines))


def test_spot5_conventions():
    im = read_spot5(SPOT5)
    assert im.n_columns == 12000 and im.n_lines == 12000
    # t(row) = SCENE_CENTER_TIME + (row - 6001) * LINE_PERIOD, time origin at the centre line
    assert abs(im.t_first + 6000 * 7.5199643612e-04) < 1e-12
    ext = im.model.exterior({}, np.array([6000.0]))
    X, _ = im.model.platform.ephemeris.state(np.array([0.0]))
    np.testing.assert_allclose(ext.XS, X)
    assert read_product(SPOT5).sensor == im.sensor


# ------------------------------------------------------------------ SPOT 6

def test_spot6_extent_corners_consistent_at_one_height():
    im = read_spot6(SPOT6)
    assert im.n_columns == 25669 and im.n_lines == 25533
    fits = extent_heights(im)
    hs = np.array([f["h"] for f in fits])
    h = float(np.mean(hs))
    lines = []
    for p, f in zip(im.frame_points, fits):
        C, L = im.to_pbcal(p["col"], p["row"])
        err = float(np.linalg.norm(im.image_to_ground(C, L, h) - geodetic_to_ecef(p["lon"], p["lat"], h)))
        lines.append(f"row {p['row']:.0f} col {p['col']:.0f}: own height {f['h']:.3f} m (miss {f['miss'] * 1e3:.1f} mm), "
                     f"{err * 100:.2f} cm at h = {h:.2f} m")
        assert f["miss"] < 0.5 and err < 0.5, lines[-1]
    assert read_product(SPOT6).sensor == im.sensor
    print("\nSPOT6 Dataset_Extent: one ellipsoidal height fits all corners:\n  " + "\n  ".join(lines))
    assert np.ptp(hs) < 1.0
    # the line time convention: START + (NROWS - 1) * LINE_PERIOD is END
    assert abs(im.time_scale.seconds("2018-09-15T18:19:32.528005Z") - (im.n_lines - 1) * im.model.camera.line_period) < 1e-6


# ------------------------------------------------------------------ WorldView-1

def _wv_residuals(im, heights):
    rpc = im.rpc
    C, L = (a.ravel() for a in np.meshgrid(np.linspace(0, rpc.col_off + rpc.col_scale, 5),
                                           np.linspace(0, rpc.row_off + rpc.row_scale, 5)))
    out = {}
    for h in heights:
        lon, lat = im.image_to_lonlat(C, L, h)                    # physical image -> ground
        Cr, Lr = rpc.ground_to_image(lon, lat, h)                 # back through the RPB
        lo, la = rpc.image_to_ground(C, L, h)                     # RPB image -> ground (Newton)
        Cp, Lp = im.lonlat_to_image(lo, la, np.full(lo.shape, h))  # back through the physical model
        out[h] = np.c_[Cr - C, Lr - L, Cp - C, Lp - L]
    return out


def test_worldview_matches_rpb():
    im = read_worldview(WV1)
    rpc = im.rpc
    assert im.pixel_origin == 0.0 and im.model.camera.line_period < 0          # reverse scan
    assert read_product(WV1).sensor == "WV01"
    heights = (rpc.h_off - rpc.h_scale, rpc.h_off, rpc.h_off + rpc.h_scale)
    res = _wv_residuals(im, heights)
    lines = [f"h = {h:.0f} m: max |dC| {np.abs(r[:, [0, 2]]).max():.3f} px, max |dL| {np.abs(r[:, [1, 3]]).max():.3f} px, "
             f"mean (dC, dL) ({r[:, 0].mean():+.3f}, {r[:, 1].mean():+.3f}) px" for h, r in res.items()]
    # the effects the model carries, each measured by leaving it out
    no_ab = _wv_residuals(read_worldview(WV1, aberration=False, refraction=False), heights[1:2])[heights[1]]
    no_rf = _wv_residuals(read_worldview(WV1, refraction=False), heights)
    print("\nWorldView-1 vs RPB, 5x5 grid (refraction at h = %.0f m):\n  " % rpc.h_off + "\n  ".join(lines)
          + f"\n  without aberration: mean (dC, dL) ({no_ab[:, 0].mean():+.2f}, {no_ab[:, 1].mean():+.2f}) px"
          + "\n  without refraction: mean dL " + ", ".join(f"{r[:, 1].mean():+.2f}" for r in no_rf.values()) + " px")
    assert np.abs(res[rpc.h_off]).max() < 0.2
    assert max(np.abs(r).max() for r in res.values()) < 0.3
    assert np.abs(no_ab[:, 1].mean()) > 10.0                                 # tens of pixels without aberration
    assert all(1.5 < -r[:, 1].mean() < 3.0 for r in no_rf.values())          # ~2 lines of refraction
    assert -no_rf[heights[0]][:, 1].mean() > -no_rf[heights[2]][:, 1].mean()  # less air above higher ground
    # the IMD corners (with their heights) agree in pixels too
    for p in im.frame_points:
        a = np.r_[rpc.ground_to_image(p["lon"], p["lat"], p["h"])]
        b = np.r_[im.lonlat_to_image(p["lon"], p["lat"], p["h"])]
        assert np.abs(a - b).max() < 0.3, (p["name"], a, b)


# ------------------------------------------------------------------ bad files

def _strip(src, dst, tag):
    tree = ET.parse(src)
    for parent in tree.getroot().iter():
        for child in list(parent):
            if child.tag == tag:
                parent.remove(child)
    tree.write(dst)
    return dst


@pytest.mark.parametrize("reader,src,tag", [
    (read_pleiades, PLEIADES[0] if PLEIADES else None, "SENSOR_LINE_PERIOD"),
    (read_pleiades, PLEIADES[0] if PLEIADES else None, "Q2"),
    (read_spot5, SPOT5, "SCENE_CENTER_TIME"),
    (read_spot5, SPOT5, "Look_Angles_List"),
    (read_spot6, SPOT6, "XLOS_1"),
    (read_worldview, WV1, "DETPITCH"),
    (read_worldview, WV1, "TLCLISTList"),
])
def test_missing_element_names_file_and_element(tmp_path, reader, src, tag):
    bad = _strip(src, tmp_path / "bad.xml", tag)
    with pytest.raises(ValueError, match=rf"bad\.xml.*{tag}"):
        reader(bad)


def test_malformed_and_wrong_files(tmp_path):
    p = tmp_path / "broken.XML"
    p.write_text("<PHR_Dimap_Document><Geometric_Data>")
    with pytest.raises(ValueError, match="broken.XML: malformed XML"):
        read_pleiades(p)
    q = tmp_path / "other.XML"
    q.write_text("<Something/>")
    with pytest.raises(ValueError, match="root element"):
        read_spot5(q)
    with pytest.raises(ValueError, match="unknown product"):
        read_product(q)
    with pytest.raises(ValueError, match="cannot read"):
        read_pleiades(tmp_path / "absent.XML")


def test_coverage_check_names_the_samples():
    from pbcal.scenarios.readers.metadata import check_coverage
    check_coverage("x.xml", "EPH", np.array([-1.0, 5.0]), 0.0, 1e-3, 1000)
    with pytest.raises(ValueError, match="x.xml: ATT samples cover"):
        check_coverage("x.xml", "ATT", np.array([0.5, 5.0]), 0.0, 1e-3, 1000)
    with pytest.raises(ValueError, match="image spans -0.999"):     # reverse scan: negative period
        check_coverage("x.xml", "ATT", np.array([-0.5, 5.0]), 0.0, -1e-3, 1000)
