"""Every analytic Jacobian against central differences (relative 1e-6 or better).

Steps are chosen per parameter so that the residual changes by ~1e-7 m of the focal plane
(0.01 pixel): truncation and rounding errors are then both far below the tolerance.
"""

import gtsam
import numpy as np
import pytest

from pbcal.factors.attitude import KappaPolynomialAttitude
from pbcal.factors.collinearity import project, through_rotation
from pbcal.factors.collinearity_factor import ImageObservations, parameter_prior
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.gravity import frame_acceleration, gravity, gravity_gradient
from pbcal.factors.interior import CCD, InteriorModel, ccd_blocks, interior_block, interior_state
from pbcal.factors.parameters import ParameterBlock
from pbcal.factors.platform_models import ECEF, PLATFORM_MODELS
from pbcal.factors.platforms import platform
from pbcal.factors.rotation import rotation_zyx_with_derivatives
from pbcal.factors.sensor_model import ATTITUDE, INTERIOR, POINT, TRAJECTORY, ImageModel
from pbcal.factors.trajectory import KeplerTrajectory, PolynomialTrajectory
from pbcal.graphs.builders.orientation import Metadata, initial_blocks
from pbcal.scenarios.prism import place_view

REL = 1e-6


def central(f, x, h):
    x = np.array(x, dtype=float)
    cols = []
    for k in range(x.size):
        a, b = x.copy(), x.copy()
        a.flat[k] += h[k]
        b.flat[k] -= h[k]
        cols.append((f(a) - f(b)) / (2 * h[k]))
    return np.stack(cols, -1)


def assert_jac(J, Jn):
    scale = np.max(np.abs(J), axis=tuple(range(J.ndim - 1)), keepdims=True)
    scale = np.where(scale == 0, 1.0, scale)
    err = np.max(np.abs(J - Jn) / scale)
    assert err < REL, f"relative Jacobian error {err:.2e}"


@pytest.mark.parametrize("j2", [False, True])
def test_gravity_gradient(j2):
    for X in ([3.69e6, -4.62e6, -2.38e6], [1e6, 2e6, 6.8e6], [7.0e6, 0.0, 1e5]):
        assert_jac(gravity_gradient(np.array(X), j2), central(lambda x: gravity(x, j2), X, [1.0] * 3))


def test_frame_acceleration_matrices():
    from pbcal.factors.gravity import FRAME_ACC_DV, FRAME_ACC_DX
    X, V = np.array([3.7e6, -4.6e6, -2.4e6]), np.array([-3000.0, 700.0, -6200.0])
    np.testing.assert_allclose(central(lambda x: frame_acceleration(x, V), X, [1.0] * 3), FRAME_ACC_DX, atol=1e-15)
    np.testing.assert_allclose(central(lambda v: frame_acceleration(X, v), V, [1.0] * 3), FRAME_ACC_DV, atol=1e-15)


TAU = np.array([0.0, 1.3, 2.96, 5.92])


@pytest.mark.parametrize("traj,p", [
    (KeplerTrajectory(False), [3.69e6, -4.62e6, -2.38e6, -3006.5, 720.8, -6231.2]),
    (KeplerTrajectory(True), [3.69e6, -4.62e6, -2.38e6, -3006.5, 720.8, -6231.2]),
    (PolynomialTrajectory(), [-6e4, -1600.0, 31.0, -2.8e5, -6670.0, -7.2, 7.0e5, 72.0, -2.8]),
])
def test_trajectory_jacobians(traj, p):
    p = np.array(p)
    X, J, dtau = traj.evaluate(p, TAU)
    h = np.where(np.abs(p) > 1e5, 1.0, 1e-3)
    assert_jac(J, central(lambda q: traj.evaluate(q, TAU)[0], p, h))
    num_tau = np.stack([(traj.evaluate(p, [t + 1e-4])[0][0] - traj.evaluate(p, [t - 1e-4])[0][0]) / 2e-4 for t in TAU])
    assert_jac(dtau, num_tau)


@pytest.mark.parametrize("degree", [1, 2])
def test_attitude_jacobians(degree):
    att = KappaPolynomialAttitude(degree, ("d1", "d2")[:degree])
    p = np.array([-2.6, 1.13, 2.77, -6.7e-4, 2e-6][: 3 + degree])
    _, J, dtau = att.evaluate(p, TAU)
    assert_jac(J, central(lambda q: att.evaluate(q, TAU)[0], p, [1e-6] * p.size))
    num_tau = np.stack([(att.evaluate(p, [t + 1e-4])[0][0] - att.evaluate(p, [t - 1e-4])[0][0]) / 2e-4 for t in TAU])
    assert_jac(dtau, num_tau)


@pytest.fixture(scope="module")
def nadir():
    return place_view("nadir")


IOP = np.array([3e-5, -2e-5, 4e-5, 2.0, -300.0, 1e4, 1e-4, -2e-4, 1e-5, -2e-5])   # x0 .. sy


def ccd_state(layout):
    rng = np.random.default_rng(3)
    q = interior_state(layout)[CCD].copy()
    q[:, 0:2] += rng.normal(0, 1e-5, (layout.n_ccd, 2))       # a0, b0
    q[:, 2] = rng.normal(0, 7e-11, layout.n_ccd)              # py
    q[:, 3] = rng.normal(0, 1e-4, layout.n_ccd)               # theta
    q[:, 4] = rng.normal(0, 5e-4, layout.n_ccd)               # delta
    q[:, 5] += rng.normal(0, 1e-5, layout.n_ccd)              # dx
    return q


def test_interior_jacobians(nadir):
    model = InteriorModel(nadir.camera)
    C = np.array([10.0, 3000.0, 9000.0, 14400.0, 7300.0])
    ccd = nadir.camera.layout.ccd_of_column(C)
    q = ccd_state(nadir.camera.layout)

    def xy(p, C=C, q=q):
        x, y, _ = model.correct({INTERIOR: p, CCD: q}, ccd, C)
        return np.stack([x, y], -1)

    _, _, J = model.correct({INTERIOR: IOP, CCD: q}, ccd, C)
    h = 1e-9 / np.maximum(np.max(np.abs(J[INTERIOR]), axis=(0, 1)), 1e-300)
    assert_jac(J[INTERIOR], central(xy, IOP, h))
    for i in range(len(C)):           # each observation w.r.t. its own CCD block
        def by_ccd(v, i=i):
            qq = q.copy()
            qq[ccd[i]] = v
            return xy(IOP, q=qq)[i]
        hc = 1e-9 / np.maximum(np.max(np.abs(J[CCD][i]), axis=0), 1e-300)
        assert_jac(J[CCD][i], central(by_ccd, q[ccd[i]], hc))
    dC = model.column_derivative({INTERIOR: IOP, CCD: q}, ccd, C)
    assert_jac(dC, (xy(IOP, C + 1e-3) - xy(IOP, C - 1e-3)) / 2e-3)


def test_bending_matches_printed_form_and_limits():
    from pbcal.factors.interior import _bending
    length, delta = 4992 * 7.1e-6, 8e-4
    y = np.linspace(-length / 2, length / 2, 7)
    r_b = length / (2 * np.sin(delta / 2))
    printed = -r_b * (np.cos(y / r_b) - np.cos(delta / 2))             # the calibration paper Eq. 18-19
    g, _, _ = _bending(delta, y, length)
    np.testing.assert_allclose(g, printed, atol=1e-14)
    assert abs(g[0]) < 1e-12 and abs(g[-1]) < 1e-12                    # zero at the ends (to 1e-7 px)
    np.testing.assert_allclose(g[3], -length * np.sin(delta / 2) / 4, rtol=1e-6)   # -l delta / 8


def test_rotated_ccd_puts_each_detector_on_the_rotated_axis(nadir):
    """A CCD rotated by theta (nothing else) moves detector y_s from (0, y_s) to
    (y_s sin theta, y_s cos theta): dy_theta = -y_s (1 - cos theta), the sign the
    calibration paper's Eq. 15 prints as a distance (+)."""
    layout = nadir.camera.layout
    model, theta = InteriorModel(nadir.camera), 0.02
    C = np.linspace(0, layout.n_image_columns - 1, 9)
    ccd = layout.ccd_of_column(C)
    q = interior_state(layout)[CCD].copy()
    x0, y0, _ = model.correct({INTERIOR: np.zeros(10), CCD: q}, ccd, C)
    q[:, 3] = theta
    x, y, _ = model.correct({INTERIOR: np.zeros(10), CCD: q}, ccd, C)
    _, y_s = layout.ccd_coordinates(ccd, C)
    assert np.max(np.abs(y_s)) > 0.015                                   # detectors 15 mm and more from a CCD centre
    np.testing.assert_allclose(x - x0, y_s * np.sin(theta), rtol=0, atol=1e-15)
    np.testing.assert_allclose(y - y0, y_s * np.cos(theta) - y_s, rtol=0, atol=1e-15)


def test_collinearity_jacobians():
    rng = np.random.default_rng(1)
    XS = np.array([[3.7e6, -4.6e6, -2.4e6]] * 4) * 1.1
    X = XS / 1.1 + rng.normal(0, 1e4, (4, 3))
    ang = np.array([[-2.6, 1.13, 2.77]] * 4)
    R, dR = rotation_zyx_with_derivatives(ang[:, 0], ang[:, 1], ang[:, 2])
    f = 1.939
    xy, J_X, P, D, _ = project(X, XS, R, f)
    J_ang = through_rotation(P, D, dR)
    for i in range(4):
        assert_jac(J_X[i], central(lambda x: project(x[None], XS[i:i + 1], R[i:i + 1], f)[0][0], X[i], [1.0] * 3))
        assert_jac(-J_X[i], central(lambda x: project(X[i:i + 1], x[None], R[i:i + 1], f)[0][0], XS[i], [1.0] * 3))

        def by_angle(a):
            return project(X[i:i + 1], XS[i:i + 1], rotation_zyx_with_derivatives(*a)[0][None], f)[0][0]
        assert_jac(J_ang[i], central(by_angle, ang[i], [1e-7] * 3))


def model_state(name, nadir):
    pm = platform(name)
    s = nadir.ephemeris(np.zeros(1))[0]
    frame = EcefFrame() if pm.frame == ECEF else TopocentricFrame(nadir.arc.state(0.0)[0, :3] * 0.8915)
    b = initial_blocks(pm, nadir.camera, frame, Metadata(s[:3], s[3:], nadir.nominal_rotation), {})
    rates = np.array([0, 0, 0, 3e-4, 2e-6])[: b[ATTITUDE].values.size]
    state = {TRAJECTORY: b[TRAJECTORY].values, ATTITUDE: b[ATTITUDE].values + rates,
             INTERIOR: IOP, CCD: ccd_state(nadir.camera.layout)}
    return ImageModel(nadir.camera, pm, frame), state


SCENE_POINTS = (np.array([5.0, 3000.0, 7300.0, 12000.0, 14490.0]), np.array([0.0, 15999.0, 8000.0, 4000.0, 11000.0]))


@pytest.mark.parametrize("name", list(PLATFORM_MODELS))
def test_image_model_jacobians(name, nadir):
    model, st = model_state(name, nadir)
    C, L = SCENE_POINTS
    ccd = nadir.camera.layout.ccd_of_column(C)
    if model.platform.frame == ECEF:
        X = model.image_to_ground(st, ccd, C, L, height=400.0)
    else:
        X = model.image_to_ground(st, ccd, C, L, plane_z=-6.0e4)
    X = X + np.array([20.0, -35.0, 12.0])          # residuals not zero
    _, J = model.residuals(st, ccd, C, L, X)
    for role in (TRAJECTORY, ATTITUDE, INTERIOR):
        p = st[role]
        h = 1e-7 / np.max(np.abs(J[role]), axis=(0, 1))

        def r_of(q, role=role):
            return model.residuals({**st, role: q}, ccd, C, L, X)[0]
        assert_jac(J[role], central(r_of, p, h))
    hp = 1e-7 / np.max(np.abs(J[POINT]))
    for i in range(len(C)):
        def r_ccd(v, i=i):
            q = st[CCD].copy()
            q[ccd[i]] = v
            return model.residuals({**st, CCD: q}, ccd, C, L, X)[0][i]
        hc = 1e-9 / np.maximum(np.max(np.abs(J[CCD][i]), axis=0), 1e-300)
        assert_jac(J[CCD][i], central(r_ccd, st[CCD][ccd[i]], hc))
        def r_point(x, i=i):
            Xi = X.copy()
            Xi[i] = x
            return model.residuals(st, ccd, C, L, Xi)[0][i]
        assert_jac(J[POINT][i], central(r_point, X[i], [hp] * 3))


@pytest.mark.parametrize("name", ["K2", "ON1", "P2"])
def test_gtsam_factor_jacobians(name, nadir):
    """The CustomFactors hand GTSAM the batch's Jacobians of the *variables* (fixed
    parameters removed): compare the linearised factor with differences of its error."""
    model, st = model_state(name, nadir)
    C, L = SCENE_POINTS
    ccd = nadir.camera.layout.ccd_of_column(C)
    X = (model.image_to_ground(st, ccd, C, L, height=400.0) if model.platform.frame == ECEF
         else model.image_to_ground(st, ccd, C, L, plane_z=-6.0e4)) + 10.0
    traj = ParameterBlock(model.platform.trajectory.names, st[TRAJECTORY])
    att = ParameterBlock(model.platform.attitude.names, st[ATTITUDE])
    for nm in model.platform.fixed_attitude:
        att = att.with_mode(nm, "fixed")
    iop = interior_block(st[INTERIOR], modes={"x0": "free", "df": "weighted", "K1": "free"}, sigmas={"df": 1e-5})
    ccds = [b.with_values(v) for b, v in zip(ccd_blocks(nadir.camera.layout), st[CCD])]
    ccds = [ccds[0]] + [b.with_mode("a0", "free").with_mode("theta", "free").with_mode("delta", "free")
                        .with_mode("py", "free") for b in ccds[1:]]
    keys = {TRAJECTORY: 1, ATTITUDE: 2, INTERIOR: 3}
    ccd_keys = [None] + [50 + i for i in range(1, len(ccds))]
    batch = ImageObservations(model, {**{r: (b, keys[r]) for r, b in ((TRAJECTORY, traj), (ATTITUDE, att), (INTERIOR, iop))},
                                      CCD: list(zip(ccds, ccd_keys))},
                              ccd, C, L, [100 + i for i in range(len(C))], 7.1e-6)
    values = gtsam.Values()
    for r, b in ((TRAJECTORY, traj), (ATTITUDE, att), (INTERIOR, iop)):
        values.insert(keys[r], b.variable_vector())
    for b, k in zip(ccds[1:], ccd_keys[1:]):
        values.insert(k, b.variable_vector())
    for i in range(len(C)):
        values.insert(100 + i, X[i])
    factors = batch.factors()
    for i, f in enumerate(factors):
        lin = f.linearize(values)
        A = lin.jacobian()[0] * 7.1e-6          # unwhiten
        col = 0
        for k in f.keys():
            v = values.atVector(k) if k < 100 else values.atPoint3(k)
            n = v.size
            Ja = A[:, col:col + n]
            h = 1e-8 / np.where(np.max(np.abs(Ja), axis=0) > 0, np.max(np.abs(Ja), axis=0), 1.0)

            def err(x, k=k):
                vv = gtsam.Values(values)
                vv.update(k, x)
                return f.unwhitenedError(vv)
            assert_jac(Ja[None], central(err, v, h)[None])
            col += n
    prior = parameter_prior(iop, 3)
    assert prior is not None and prior.dim() == 1
