"""Orbit-arc trajectory (factors/orbit_arc.py): propagation accuracy against a high-accuracy
reference, the state-transition matrix against central differences, sharing of one integration
between image views, input validation, and the J3/J4 zonal terms."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pbcal.factors.attitude import KappaPolynomialAttitude
from pbcal.factors.constants import A_E, GM, J2
from pbcal.factors.exterior import position_rotation
from pbcal.factors.gravity import frame_acceleration, gravity
from pbcal.factors.orbit_arc import (
    J3,
    J4,
    OrbitArcPropagator,
    OrbitArcTrajectory,
    _DOP853_A_ROWS,
    _DOP853_B,
    zonal_gravity,
    zonal_gravity_gradient,
)
from pbcal.scenarios.orbit import alos_like_state, integrate_orbit

S0 = alos_like_state(-22.1, -51.4)
REL = 1e-6


def reference(state0, t, j2=True, j3_j4=False):
    """solve_ivp DOP853 rtol 1e-13, atol 1e-8 from the epoch 0 to the times t (either side)."""
    def rhs(_t, y):
        a = gravity(y[:3], j2) + frame_acceleration(y[:3], y[3:])
        if j3_j4:
            a = a + zonal_gravity(y[:3])
        return np.concatenate([y[3:], a])

    t = np.asarray(t, dtype=float)
    out = np.empty((t.size, 6))
    for side in (t >= 0, t < 0):
        ts = t[side]
        if ts.size:
            order = np.argsort(np.abs(ts))
            end = ts[order[-1]]
            if end == 0.0:
                out[side] = state0
                continue
            sol = solve_ivp(rhs, (0.0, end), state0, method="DOP853", rtol=1e-13, atol=1e-8,
                            t_eval=ts[order])
            out[np.flatnonzero(side)[order]] = sol.y.T
    return out


def central(f, x, h):
    x = np.array(x, dtype=float)
    cols = []
    for k in range(x.size):
        a, b = x.copy(), x.copy()
        a[k] += h[k]
        b[k] -= h[k]
        cols.append((f(a) - f(b)) / (2 * h[k]))
    return np.stack(cols, -1)


def assert_jac(J, Jn, rel=REL):
    scale = np.max(np.abs(J), axis=tuple(range(J.ndim - 1)), keepdims=True)
    scale = np.where(scale == 0, 1.0, scale)
    err = np.max(np.abs(J - Jn) / scale)
    assert err < rel, f"relative Jacobian error {err:.2e}"


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("span", [(0.0, 120.0), (-60.0, 60.0), (-120.0, 0.0)])
def test_positions_against_reference(span):
    arc = OrbitArcPropagator(*span)
    t = np.linspace(*span, 241)
    ref = reference(S0, t)
    s = arc.state(S0, t)
    assert np.max(np.abs(s[:, :3] - ref[:, :3])) < 1e-3          # measured ~4e-7 m
    assert np.max(np.abs(s[:, 3:] - ref[:, 3:])) < 1e-6          # measured ~2e-8 m/s
    X, _, V = arc.position(S0, t)
    np.testing.assert_array_equal(X, s[:, :3])
    np.testing.assert_array_equal(V, s[:, 3:])


def test_agrees_with_integrate_orbit():
    t = np.linspace(0.0, 120.0, 97)
    s = OrbitArcPropagator(0.0, 120.0).state(S0, t)
    sim = integrate_orbit(S0, 0.0, 0.0, 120.0).state(t)
    assert np.max(np.abs(s[:, :3] - sim[:, :3])) < 1e-3
    assert np.max(np.abs(s[:, 3:] - sim[:, 3:])) < 1e-6


@pytest.mark.parametrize("j2, j3_j4", [(False, False), (True, True)])
def test_force_model_variants(j2, j3_j4):
    t = np.linspace(0.0, 120.0, 61)
    s = OrbitArcPropagator(0.0, 120.0, j2=j2, j3_j4=j3_j4).state(S0, t)
    assert np.max(np.abs(s[:, :3] - reference(S0, t, j2, j3_j4)[:, :3])) < 1e-3
    j2_only = reference(S0, t)
    assert np.max(np.abs(s[:, :3] - j2_only[:, :3])) > 0.01      # the variants do differ


def test_unsorted_times():
    arc = OrbitArcPropagator(-30.0, 120.0)
    t = np.random.default_rng(1).uniform(-30.0, 120.0, 500)
    t[:3] = [-30.0, 120.0, 0.0]
    order = np.argsort(t)
    for a, b in zip(arc.position(S0, t), arc.position(S0, t[order])):
        np.testing.assert_allclose(a[order], b, rtol=1e-15, atol=1e-15)
    for a, b in zip(arc.state_with_stm(S0, t), arc.state_with_stm(S0, t[order])):
        np.testing.assert_allclose(a[order], b, rtol=1e-15, atol=1e-15)


def test_view_offset_maps_tau_to_arc_time():
    arc = OrbitArcPropagator(-10.0, 130.0)
    view = arc.trajectory(offset=40.0, t_start=35.0, t_end=100.0)
    tau = np.linspace(-5.0, 60.0, 27)
    X, J, V = view.evaluate(S0, tau)
    X2, J2_, V2 = arc.position(S0, 40.0 + tau)
    np.testing.assert_array_equal(X, X2)
    np.testing.assert_array_equal(J, J2_)
    np.testing.assert_array_equal(V, V2)
    ref = reference(S0, 40.0 + tau)
    assert np.max(np.abs(X - ref[:, :3])) < 1e-3


# --------------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("span, t", [
    ((0.0, 120.0), [0.0, 1.0, 10.0, 33.3, 45.0, 90.0, 120.0]),
    ((-60.0, 60.0), [-60.0, -25.0, -1.0, 0.0, 7.5, 60.0]),
])
@pytest.mark.parametrize("j3_j4", [False, True])
def test_stm_against_central_differences(span, t, j3_j4):
    arc = OrbitArcPropagator(*span, j3_j4=j3_j4)
    t = np.array(t)
    h = [1.0] * 3 + [1e-3] * 3
    X, J, V = arc.position(S0, t)
    assert_jac(J, central(lambda p: arc.position(p, t)[0], S0, h))
    s, stm, ds = arc.state_with_stm(S0, t)
    assert_jac(stm, central(lambda p: arc.state(p, t), S0, h))
    np.testing.assert_array_equal(stm[:, :3], J)
    np.testing.assert_allclose(stm[0 if span[0] == 0 else 3], np.eye(6), atol=1e-15)   # Phi(0) = I


def test_time_derivatives():
    arc = OrbitArcPropagator(0.0, 120.0)
    view = arc.trajectory(offset=20.0, t_start=0.0, t_end=120.0)
    tau = np.array([-20.0 + 1e-3, -3.0, 0.0, 12.0, 29.99, 44.0, 100.0 - 1e-3])
    X, _, dX = view.evaluate(S0, tau)
    ref = reference(S0, 20.0 + tau)
    assert np.max(np.abs(dX - ref[:, 3:])) < 1e-6                # d X / d tau = velocity
    dXn = (view.evaluate(S0, tau + 1e-3)[0] - view.evaluate(S0, tau - 1e-3)[0]) / 2e-3
    assert np.max(np.abs(dXn - dX)) < 1e-5                       # derivative of the same X
    s, _, ds = arc.state_with_stm(S0, 20.0 + tau)
    np.testing.assert_array_equal(ds[:, :3], s[:, 3:])
    acc = gravity(s[:, :3]) + frame_acceleration(s[:, :3], s[:, 3:])
    assert np.max(np.abs(ds[:, 3:] - acc)) < 1e-6


# --------------------------------------------------------------------------- sharing
def test_views_share_one_integration_per_p():
    arc = OrbitArcPropagator(-5.0, 125.0)
    a = arc.trajectory(offset=0.0)
    b = OrbitArcTrajectory(50.0, 125.0, offset=50.0, propagator=arc)
    tau = np.linspace(0.0, 60.0, 13)
    p = S0.copy()
    Xa = a.evaluate(p, tau + 50.0)
    Xb = b.evaluate(p, tau)
    assert arc.n_integrations == 1
    for x, y in zip(Xa, Xb):
        np.testing.assert_array_equal(x, y)
    a.state(p, [3.0]), b.state_with_stm(p, [70.0])
    assert arc.n_integrations == 1
    p[0] += 1.0                          # the caller's array changes: a new p, a new integration
    b.evaluate(p, tau)
    a.evaluate(p, tau)
    assert arc.n_integrations == 2
    assert not np.array_equal(b.evaluate(p, tau)[0], Xb[0])
    b.evaluate(S0, tau)                  # the earlier p is still cached (cache_size 4)
    assert arc.n_integrations == 2
    arc.clear_cache()
    a.evaluate(S0, tau)
    assert arc.n_integrations == 3


def test_cache_size_one_invalidates_on_change():
    arc = OrbitArcPropagator(0.0, 60.0, cache_size=1)
    view = arc.trajectory()
    q = S0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1e-9])
    for p, n in ((S0, 1), (S0, 1), (q, 2), (q, 2), (S0, 3)):
        view.evaluate(p, [1.0])
        assert arc.n_integrations == n


def test_plugs_into_position_rotation():
    view = OrbitArcTrajectory(0.0, 10.0)
    att = KappaPolynomialAttitude(1, ("d1",))
    tau = np.array([0.0, 2.5, 9.0])
    ext = position_rotation(view, att, view.initial(S0[:3], S0[3:], None), att.initial(0.0, 0.1, 0.2),
                            tau, "trajectory", "attitude")
    assert ext.XS.shape == (3, 3) and ext.jac["trajectory"][0].shape == (3, 3, 6)
    q = view.translate(S0, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(q - S0, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0])


def test_epoch_state_inverts_the_propagation():
    arc = OrbitArcPropagator(0.0, 100.0)
    s = arc.state(S0, [73.0])[0]
    p = arc.epoch_state(s, 73.0)
    assert np.max(np.abs(p[:3] - S0[:3])) < 1e-5
    assert np.max(np.abs(p[3:] - S0[3:])) < 1e-7


# --------------------------------------------------------------------------- validation
def test_input_validation():
    arc = OrbitArcPropagator(0.0, 120.0)
    view = arc.trajectory(offset=30.0, t_start=30.0, t_end=90.0)
    with pytest.raises(ValueError, match=r"\[30.0, 90.0\] s of arc time.*tau in \[0.0, 60.0\]"):
        view.evaluate(S0, [0.0, 60.5])
    with pytest.raises(ValueError, match=r"\[30.0, 90.0\]"):
        view.evaluate(S0, [-1e-6])
    with pytest.raises(ValueError, match=r"\[0.0, 120.0\]"):
        arc.state(S0, [121.0])
    with pytest.raises(ValueError, match=r"\[30.0, 90.0\]"):
        view.state(S0, [10.0])                   # arc time, outside the view
    with pytest.raises(ValueError, match="finite"):
        view.evaluate(S0, [np.nan])
    with pytest.raises(ValueError, match="1-D"):
        view.evaluate(S0, np.zeros((2, 2)))
    for bad in (np.r_[S0[:5], np.nan], np.r_[np.inf, S0[1:]]):
        with pytest.raises(ValueError, match="finite"):
            view.evaluate(bad, [1.0])
    with pytest.raises(ValueError, match="6 elements"):
        view.evaluate(S0[:5], [1.0])
    with pytest.raises(ValueError, match="finite"):
        view.initial([np.nan, 0.0, 0.0], S0[3:], None)
    with pytest.raises(ValueError, match="empty"):
        OrbitArcPropagator(10.0, 10.0)
    with pytest.raises(ValueError, match="finite"):
        OrbitArcPropagator(0.0, np.inf)
    with pytest.raises(ValueError, match="max_step"):
        OrbitArcPropagator(0.0, 10.0, max_step=0.0)
    with pytest.raises(ValueError, match="not inside"):
        OrbitArcTrajectory(-1.0, 50.0, propagator=arc)
    with pytest.raises(ValueError, match="force model"):
        OrbitArcTrajectory(0.0, 50.0, j2=False, propagator=arc)
    with pytest.raises(ValueError, match="non-finite"):
        arc.state(np.zeros(6), [1.0])            # the centre of the Earth
    assert arc.n_integrations == 0
    odd = arc.trajectory(offset=0.1, t_start=0.1, t_end=0.3)    # 0.1 + 0.2 > 0.3 in floats
    assert odd.evaluate(S0, [0.0, 0.2])[0].shape == (2, 3)


# --------------------------------------------------------------------------- physics pieces
def zonal_potential(X, n, Jn):
    r = np.linalg.norm(X)
    P = np.polynomial.legendre.Legendre.basis(n)(X[2] / r)
    return -GM * Jn * A_E**n * P / r ** (n + 1)


POSITIONS = ([3.69e6, -4.62e6, -2.38e6], [1e6, 2e6, 6.8e6], [7.0e6, 0.0, 1e5], [-2e6, 1e6, -6.6e6])


@pytest.mark.parametrize("X", POSITIONS)
def test_zonal_gravity_is_gradient_of_potential(X):
    X = np.array(X)
    grad = sum(central(lambda x: np.array([zonal_potential(x, n, Jn)]), X, [10.0] * 3)[0]
               for n, Jn in ((3, J3), (4, J4)))
    a = zonal_gravity(X)
    assert np.linalg.norm(a - grad) < 1e-7 * np.linalg.norm(a)
    assert_jac(zonal_gravity_gradient(X), central(zonal_gravity, X, [10.0] * 3))
    G = zonal_gravity_gradient(X)
    np.testing.assert_allclose(G, G.T, rtol=1e-12, atol=0)
    # the same code reproduces the J2 part of factors.gravity
    np.testing.assert_allclose(zonal_gravity(X, {2: J2}), gravity(X) - gravity(X, False), rtol=1e-12)
    from pbcal.factors.gravity import gravity_gradient
    np.testing.assert_allclose(zonal_gravity_gradient(X, {2: J2}),
                               gravity_gradient(X) - gravity_gradient(X, False), rtol=1e-10, atol=1e-22)


def test_zonal_gravity_broadcasts():
    X = np.array(POSITIONS)
    np.testing.assert_array_equal(zonal_gravity(X)[1], zonal_gravity(X[1]))
    np.testing.assert_array_equal(zonal_gravity_gradient(X)[2], zonal_gravity_gradient(X[2]))


def test_acceleration_matches_frame_acceleration():
    arc = OrbitArcPropagator(0.0, 1.0)
    X, V = S0[:3], S0[3:]
    a = gravity(X) + frame_acceleration(X, V)
    np.testing.assert_allclose(arc.acceleration(X, V), a, rtol=1e-15, atol=1e-15)


def test_rk8_tableau():
    A = np.zeros((12, 12))
    for i, row in enumerate(_DOP853_A_ROWS):
        for j, a in row:
            A[i, j] = a
    b = np.array(_DOP853_B)
    c = A.sum(axis=1)
    for k in range(8):                           # quadrature conditions of order 8
        assert b @ c**k == pytest.approx(1.0 / (k + 1), abs=1e-13)
    try:
        from scipy.integrate._ivp import dop853_coefficients as d
    except ImportError:                          # private scipy module: optional cross-check
        return
    np.testing.assert_array_equal(A, d.A[:12, :12])
    np.testing.assert_array_equal(b, d.B)
    np.testing.assert_allclose(c, d.C[:12], atol=1e-15)
