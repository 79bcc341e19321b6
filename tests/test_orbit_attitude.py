"""Orbit-attitude models: orbital frame, quaternions, exterior Jacobians (central
differences, relative 1e-6), ground-to-image round trip, equivalence with the truth
simulator's orbital-frame camera."""

import numpy as np
import pytest

from pbcal.factors.gravity import frame_acceleration, gravity
from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.orbit_attitude import OA_MODELS
from pbcal.factors.platforms import platform
from pbcal.factors.orbital_frame import orbital_frame
from pbcal.factors.quaternion import quaternion_matrix, rpy_from_quaternion
from pbcal.factors.rotation import rotation_zyx
from pbcal.factors.sensor_model import ATTITUDE, POINT, TRAJECTORY, ImageModel
from pbcal.scenarios.prism import place_view

from test_jacobians import IOP, SCENE_POINTS, assert_jac, central, ccd_state

ARCSEC = np.radians(1 / 3600)


@pytest.fixture(scope="module")
def nadir():
    return place_view("nadir")


def oa_state(name, img):
    pm = platform(name)
    s = img.ephemeris(np.zeros(1))[0]
    X, V = s[:3], s[3:]
    A = gravity(X) + frame_acceleration(X, V)
    att = pm.attitude.initial(20 * ARCSEC, -15 * ARCSEC, 30 * ARCSEC)
    att[[1, 4, 7]] = [0.5 * ARCSEC, -0.3 * ARCSEC, 35 * ARCSEC]
    att[[2, 5, 8]] = [1e-8, -2e-8, 3e-8]
    st = {TRAJECTORY: pm.trajectory.initial(X, V, A), ATTITUDE: att,
          MOUNTING: np.array([30 * ARCSEC, -20 * ARCSEC, 40 * ARCSEC, 0.3, -0.2, 0.4]),
          INTERIOR: IOP, CCD: ccd_state(img.camera.layout)}
    return ImageModel(img.camera, pm), st


def test_orbital_frame_is_a_rotation_along_track(nadir):
    s = nadir.ephemeris(np.array([0.0, 8000.0]))
    R, _, _ = orbital_frame(s[:, :3], s[:, 3:])
    for Ri, si in zip(R, s):
        np.testing.assert_allclose(Ri.T @ Ri, np.eye(3), atol=1e-14)
        assert np.linalg.det(Ri) > 0
        np.testing.assert_allclose(Ri[:, 2], si[:3] / np.linalg.norm(si[:3]), atol=1e-15)
        assert Ri[:, 0] @ si[3:] / np.linalg.norm(si[3:]) > 0.9999


def test_orbital_frame_derivatives(nadir):
    s = nadir.ephemeris(np.zeros(1))[0]
    X, V = s[:3], s[3:]
    _, dX, dV = orbital_frame(X, V)
    assert_jac(dX[0], central(lambda x: orbital_frame(x, V)[0][0], X, [1.0] * 3))
    assert_jac(dV[0], central(lambda v: orbital_frame(X, v)[0][0], V, [1e-3] * 3))


def test_quaternion_eq31_and_angles():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    Q = quaternion_matrix(q)
    np.testing.assert_allclose(Q @ np.swapaxes(Q, 1, 2), np.broadcast_to(np.eye(3), Q.shape), atol=1e-14)
    np.testing.assert_allclose(rotation_zyx(*rpy_from_quaternion(q)), Q, atol=1e-14)
    # hand case: 90 deg about z, q = (cos 45, 0, 0, sin 45)
    np.testing.assert_allclose(quaternion_matrix([np.sqrt(0.5), 0, 0, np.sqrt(0.5)]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    with pytest.raises(ValueError, match="unit norm"):
        quaternion_matrix([1.0, 0.1, 0.0, 0.0])


@pytest.mark.parametrize("name", list(OA_MODELS))
def test_oa_residual_jacobians(name, nadir):
    model, st = oa_state(name, nadir)
    C, L = SCENE_POINTS
    ccd = nadir.camera.layout.ccd_of_column(C)
    X = model.image_to_ground(st, ccd, C, L, height=400.0) + np.array([20.0, -35.0, 12.0])
    _, J = model.residuals(st, ccd, C, L, X)
    for role in (TRAJECTORY, ATTITUDE, MOUNTING, INTERIOR):
        scale = np.max(np.abs(J[role]), axis=(0, 1))
        h = 1e-8 / np.where(scale > 0, scale, 1.0)

        def r_of(q, role=role):
            return model.residuals({**st, role: q}, ccd, C, L, X)[0]
        Jn = central(r_of, st[role], h)
        live = scale > 0
        assert_jac(J[role][..., live], Jn[..., live])
        assert np.all(Jn[..., ~live] == 0)
    for i in range(len(C)):
        def r_point(x, i=i):
            Xi = X.copy()
            Xi[i] = x
            return model.residuals(st, ccd, C, L, Xi)[0][i]
        assert_jac(J[POINT][i], central(r_point, X[i], [1e-3] * 3))


@pytest.mark.parametrize("name", list(OA_MODELS))
def test_oa_round_trip(name, nadir):
    model, st = oa_state(name, nadir)
    C = np.linspace(0.3, 14495.0, 21)
    L = np.linspace(0.0, 16000.0, 21)
    ccd = nadir.camera.layout.ccd_of_column(C)
    X = model.image_to_ground(st, ccd, C, L, height=np.linspace(250, 500, 21))
    _, C2, L2 = model.ground_to_image(st, X)
    assert np.max(np.abs(C2 - C)) < 1e-6 and np.max(np.abs(L2 - L)) < 1e-6


def test_oa_matches_orbital_truth_camera(nadir):
    """OA with the integrated orbit's state, zero mounting and the truth's roll/pitch/yaw
    sees the ground where the simulator's orbital-frame camera does (same frame, same sense)."""
    from pbcal.factors.interior import interior_state
    from pbcal.scenarios.prism import TRUE_ATTITUDE
    pm = platform("OA-J2")
    s = nadir.ephemeris(np.zeros(1))[0]
    roll, pitch, yaw, rate = TRUE_ATTITUDE["nadir"]
    att = pm.attitude.initial(roll, pitch, yaw)
    att[7] = rate
    st = {TRAJECTORY: s, ATTITUDE: att, MOUNTING: np.zeros(6), **interior_state(nadir.camera.layout)}
    model = ImageModel(nadir.camera, pm)
    C, L = np.array([100.0, 7000.0, 14000.0]), np.array([0.0, 0.0, 0.0])
    ccd = nadir.camera.layout.ccd_of_column(C)
    a = model.image_to_ground(st, ccd, C, L, height=400.0)
    b = nadir.truth_model.image_to_ground(nadir.truth_state, ccd, C, L, height=400.0)
    np.testing.assert_allclose(a, b, atol=1e-6)
