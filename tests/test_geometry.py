"""Focal-plane mapping, frames, and the ground-to-image / image-to-ground round trip."""

import numpy as np
import pytest

from pbcal.factors.focal_plane import CCDLayout
from pbcal.factors.frames import TopocentricFrame, ecef_to_geodetic, geodetic_to_ecef
from pbcal.factors.platform_models import ECEF, PLATFORM_MODELS
from pbcal.scenarios.geodesy import UTM_22S, from_ecef, to_ecef
from pbcal.scenarios.sensors import prism_camera

from test_jacobians import model_state
from pbcal.scenarios.prism import place_view


def test_prism_column_mapping():
    lay = prism_camera("nadir").layout
    assert lay.n_ccd == 4 and lay.n_image_columns == 14496
    assert lay.first_column == (0, 2288, 7248, 12208)
    assert lay.first_detector == (2688, 16, 16, 16)
    C = np.array([0.0, 2287.4, 2287.6, 7247.0, 7248.0, 14495.0])
    np.testing.assert_array_equal(lay.ccd_of_column(C), [0, 0, 1, 1, 2, 3])
    # y_c is continuous across CCD boundaries and centred on the principal point
    x, y = lay.camera_coordinates(lay.ccd_of_column(C), C)
    np.testing.assert_allclose(y / lay.pixel_size, C - 7247.5, atol=1e-9)
    np.testing.assert_allclose(x, 0.0)
    # the same column seen by two CCDs in their overlap gives the same focal-plane position
    _, y1 = lay.camera_coordinates(np.array([1]), np.array([7250.0]))
    _, y2 = lay.camera_coordinates(np.array([2]), np.array([7250.0]))
    np.testing.assert_allclose(y1, y2)


def test_mosaic_with_dummy_pixels():
    lay = CCDLayout.mosaic(3, 1000, 20, 1e-5, dummy=8)
    assert lay.n_image_columns == 3 * 984 - 2 * 20
    assert lay.first_detector[0] == 8                  # the first imaging detector
    C = np.arange(lay.n_image_columns, dtype=float)
    _, y = lay.camera_coordinates(lay.ccd_of_column(C), C)
    np.testing.assert_allclose(np.diff(y), 1e-5, rtol=1e-9)   # continuous across CCDs
    np.testing.assert_allclose(y[0] + y[-1], 0.0, atol=1e-12)  # centred on the PP


def test_mosaic_rejects_bad_layouts():
    with pytest.raises(ValueError, match="image columns"):
        CCDLayout.mosaic(2, 100, 10, 1e-5, n_image_columns=500)
    with pytest.raises(ValueError, match="unknown CCD"):
        prism_camera("nadir").layout.check_ccd([0, 4])


def test_topocentric_frame_and_crs():
    P0 = geodetic_to_ecef(-51.4, -22.1, 400.0)
    F = TopocentricFrame(P0)
    np.testing.assert_allclose(F.rotation.T @ F.rotation, np.eye(3), atol=1e-14)
    up = F.from_ecef(geodetic_to_ecef(-51.4, -22.1, 1400.0))
    np.testing.assert_allclose(up, [0, 0, 1000.0], atol=1e-6)
    north = F.from_ecef(geodetic_to_ecef(-51.4, -22.09, 400.0))
    assert north[1] > 1100 and abs(north[0]) < 1e-6
    P = to_ecef(UTM_22S, 458000.0, 7556000.0, 420.0)
    e, n, h = from_ecef(31982, P)
    np.testing.assert_allclose([e, n, h], [458000.0, 7556000.0, 420.0], atol=1e-6)
    lon, lat, hh = ecef_to_geodetic(P)
    assert -51.5 < lon < -51.3 and -22.2 < lat < -22.0


LINES = np.linspace(0.0, 16000.0, 41)


@pytest.mark.parametrize("name", list(PLATFORM_MODELS))
def test_round_trip_every_line(name):
    nadir = place_view("nadir")
    model, st = model_state(name, nadir)
    C = np.linspace(0.3, 14495.0, LINES.size)      # avoid exact CCD boundaries (x.5)
    L = LINES
    ccd = nadir.camera.layout.ccd_of_column(C)
    if model.platform.frame == ECEF:
        X = model.image_to_ground(st, ccd, C, L, height=np.linspace(250.0, 500.0, L.size))
        lon, lat, h = ecef_to_geodetic(X)
        np.testing.assert_allclose(h, np.linspace(250.0, 500.0, L.size), atol=1e-6)
    else:
        X = model.image_to_ground(st, ccd, C, L, plane_z=np.linspace(-6.05e4, -6.0e4, L.size))
    ccd2, C2, L2 = model.ground_to_image(st, X)
    np.testing.assert_array_equal(ccd2, ccd)
    assert np.max(np.abs(C2 - C)) < 1e-6 and np.max(np.abs(L2 - L)) < 1e-6


@pytest.mark.parametrize("view", ["nadir", "backward"])
def test_round_trip_truth_model(view):
    img = place_view(view)
    C = np.linspace(0.0, 14495.0, LINES.size)
    ccd = img.camera.layout.ccd_of_column(C)
    X = img.truth_model.image_to_ground(img.truth_state, ccd, C, LINES, height=350.0)
    _, C2, L2 = img.truth_model.ground_to_image(img.truth_state, X)
    assert np.max(np.abs(C2 - C)) < 1e-6 and np.max(np.abs(L2 - LINES)) < 1e-6
