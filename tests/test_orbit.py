import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pbcal.factors.constants import A_E, GM, J2, OMEGA_E
from pbcal.factors.gravity import gravity
from pbcal.scenarios.orbit import (
    acceleration_ecef,
    alos_like_state,
    integrate_orbit,
)

LAT, LON = -22.1, -51.4
A = A_E + 691650.0
OMEGA = np.array([0.0, 0.0, OMEGA_E])


def potential(r):
    r = np.asarray(r, dtype=float)
    rn = np.linalg.norm(r, axis=-1)
    return GM / rn * (1 - J2 * (A_E / rn) ** 2 * (3 * (r[..., 2] / rn) ** 2 - 1) / 2)


def jacobi(states):
    r, v = states[:, :3], states[:, 3:]
    return 0.5 * np.sum(v**2, axis=1) - potential(r) - 0.5 * OMEGA_E**2 * (r[:, 0] ** 2 + r[:, 1] ** 2)


def geocentric_lat_lon(r):
    return (np.degrees(np.arcsin(r[..., 2] / np.linalg.norm(r, axis=-1))),
            np.degrees(np.arctan2(r[..., 1], r[..., 0])))


@pytest.mark.parametrize("r", [
    [A, 0.0, 0.0],
    [0.0, 0.0, -A],
    [3.1e6, -4.2e6, 4.0e6],
    [-5.0e6, 1.5e6, -4.5e6],
])
def test_gravity_is_gradient_of_j2_potential(r):
    r = np.array(r)
    h = 1.0
    grad = np.array([(potential(r + h * e) - potential(r - h * e)) / (2 * h) for e in np.eye(3)])
    g = gravity(r)
    assert np.linalg.norm(g - grad) < 1e-7 * np.linalg.norm(g)


def test_gravity_broadcasts():
    r = np.array([[A, 0.0, 0.0], [3.1e6, -4.2e6, 4.0e6]])
    g = gravity(r)
    assert g.shape == (2, 3)
    assert np.allclose(g[1], gravity(r[1]), rtol=0, atol=0)


def test_jacobi_integral_conserved():
    arc = integrate_orbit(alos_like_state(LAT, LON), 0.0, 0.0, 200.0)
    c = jacobi(arc.state(np.linspace(0.0, 200.0, 41)))
    assert np.max(np.abs(c - c[0])) < 1e-10 * abs(c[0])


@pytest.mark.parametrize("descending", [True, False])
def test_alos_like_state(descending):
    s = alos_like_state(LAT, LON, descending=descending)
    r, v = s[:3], s[3:]
    lat, lon = geocentric_lat_lon(r)
    assert lat == pytest.approx(LAT, abs=1e-9)
    assert lon == pytest.approx(LON, abs=1e-9)
    assert np.linalg.norm(r) == pytest.approx(A, rel=1e-14)
    v_in = v + np.cross(OMEGA, r)
    assert np.linalg.norm(v_in) == pytest.approx(np.sqrt(GM / A), rel=1e-14)
    assert abs(np.dot(r, v_in)) < 1e-9 * A * np.linalg.norm(v_in)  # circular
    h = np.cross(r, v_in)
    assert abs(np.arccos(h[2] / np.linalg.norm(h)) - np.radians(98.16)) < 1e-9
    lats, _ = geocentric_lat_lon(integrate_orbit(s, 0.0, 0.0, 5.0).position([0.0, 1.0, 5.0]))
    if descending:
        assert lats[0] > lats[1] > lats[2]
    else:
        assert lats[0] < lats[1] < lats[2]


def test_unreachable_latitude_rejected():
    with pytest.raises(ValueError):
        alos_like_state(85.0, 0.0)


def test_dense_output_accuracy_and_span():
    s0 = alos_like_state(LAT, LON)
    t0, t_start, t_end = 50.0, -100.0, 300.0
    arc = integrate_orbit(s0, t0, t_start, t_end)
    assert (arc.t0, arc.t1) == (t_start, t_end)
    assert np.array_equal(arc.state(t0)[0], s0)

    def reference(t_stop, t_eval):
        sol = solve_ivp(lambda t, y: np.concatenate([y[3:], acceleration_ecef(y[:3], y[3:])]),
                        (t0, t_stop), s0, method="DOP853", rtol=1e-13,
                        atol=[1e-8] * 3 + [1e-11] * 3, t_eval=t_eval)
        return sol.y.T

    t_fwd = np.array([51.3, 123.4567, 217.0, 299.9, 300.0])
    t_bwd = np.array([49.99, 3.21, -41.7, -100.0])
    for t_stop, t_eval in [(t_end, t_fwd), (t_start, t_bwd)]:
        err = np.linalg.norm(arc.position(t_eval) - reference(t_stop, t_eval)[:, :3], axis=1)
        assert np.max(err) < 1e-3
    both = np.concatenate([t_bwd, t_fwd])
    assert arc.state(both).shape == (9, 6)
    assert np.array_equal(arc.velocity(both), arc.state(both)[:, 3:])

    for bad in (-100.5, 300.1, [0.0, 400.0]):
        with pytest.raises(ValueError, match=r"\[-100.0, 300.0\]"):
            arc.state(bad)


def test_constant_acceleration_model_error():
    s0 = alos_like_state(LAT, LON)
    x0, v0 = s0[:3], s0[3:]
    a0 = acceleration_ecef(x0, v0)
    arc = integrate_orbit(s0, 0.0, 0.0, 105.0)
    errors = {}
    for t in (6.0, 105.0):
        model = x0 + v0 * t + 0.5 * a0 * t**2
        errors[t] = np.linalg.norm(model - arc.position(t)[0])
    print(f"\nconstant-acceleration model error: {errors[6.0]:.3f} m at 6 s, "
          f"{errors[105.0] / 1e3:.3f} km at 105 s")
    assert 0.15 < errors[6.0] < 0.6
    assert 800.0 < errors[105.0] < 3500.0
