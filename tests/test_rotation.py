import numpy as np
import pytest

from pbcal.factors.rotation import angles_from_rotation, rotation_zyx, rotation_zyx_with_derivatives


def test_active_sense_hand_computed():
    # an active rotation of +90 deg about Z takes x to y; about X takes y to z; about Y takes z to x
    np.testing.assert_allclose(rotation_zyx(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rotation_zyx(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(rotation_zyx(0, np.pi / 2, 0) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    # R = R_Z(k) R_Y(p) R_X(w), written out by hand for w = 10, p = 20, k = 30 deg
    w, p, k = np.radians([10.0, 20.0, 30.0])
    cw, sw, cp, sp, ck, sk = np.cos(w), np.sin(w), np.cos(p), np.sin(p), np.cos(k), np.sin(k)
    hand = np.array([
        [ck * cp, ck * sp * sw - sk * cw, ck * sp * cw + sk * sw],
        [sk * cp, sk * sp * sw + ck * cw, sk * sp * cw - ck * sw],
        [-sp, cp * sw, cp * cw]])
    np.testing.assert_allclose(rotation_zyx(w, p, k), hand, atol=1e-15)


@pytest.mark.parametrize("angles", [(0.1, 0.2, 0.3), (-2.6, 1.13, 2.77), (0.0, 0.415, -1.78)])
def test_derivatives_central_differences(angles):
    _, dR = rotation_zyx_with_derivatives(*angles)
    h = 1e-6
    for i in range(3):
        a, b = np.array(angles, float), np.array(angles, float)
        a[i] += h
        b[i] -= h
        num = (rotation_zyx(*a) - rotation_zyx(*b)) / (2 * h)
        np.testing.assert_allclose(dR[..., i], num, atol=1e-9)


def test_angles_round_trip():
    ang = np.array([[-2.6, 1.13, 2.77], [0.01, -0.4, 3.0]])
    R = rotation_zyx(ang[:, 0], ang[:, 1], ang[:, 2])
    np.testing.assert_allclose(np.stack(angles_from_rotation(R), -1), ang, atol=1e-12)
