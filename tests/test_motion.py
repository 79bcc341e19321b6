"""The exterior's time derivatives without its parameter Jacobians (ImageModel.motion, the
orbit-attitude platforms' `motion`, OrbitArcPropagator.motion), which ground-to-image's line
rate reads: the same X_S, R, dX_S/dtau and dR/dtau as the full exterior (the calibration paper
(Rodrigues, "Aspectos teóricos da calibração geométrica em órbita de sensores remotos
imageadores lineares do tipo pushbroom") Eq. 23-28) to 1e-12 relative, the time derivatives
against central differences of X_S(tau) and R(tau), and the line rate of the prediction
against central differences over the line."""

import numpy as np
import pytest

from pbcal.factors.collinearity import project
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.orbit_attitude import OA_MODELS
from pbcal.factors.sensor_model import TRAJECTORY, ImageModel
from pbcal.scenarios.orbit import alos_like_state
from pbcal.scenarios.prism import place_view
from pbcal.scenarios.triplet import arc_platform

from test_jacobians import SCENE_POINTS
from test_orbit_attitude import oa_state


@pytest.fixture(scope="module")
def nadir():
    return place_view("nadir")


def _arc_model(img):
    """An orbit-arc view (scenarios.triplet.arc_platform) with the OA-J2 test state's
    attitude, mounting and interior; the arc's epoch state as its trajectory."""
    model, st = oa_state("OA-J2", img)
    arc = OrbitArcPropagator(-10.0, 80.0)
    st = dict(st, **{TRAJECTORY: alos_like_state(-22.1, -51.4)})
    return ImageModel(img.camera, arc_platform(arc, 5.0, img.camera)), st


def _models(img):
    return [oa_state(name, img) for name in OA_MODELS] + [_arc_model(img)]


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("which", list(OA_MODELS) + ["arc"])
def test_motion_equals_the_full_exterior(which, nadir):
    model, st = dict(zip(list(OA_MODELS) + ["arc"], _models(nadir)))[which]
    L = np.linspace(0.0, nadir.camera.n_lines - 1.0, 7)
    full, fast = model.exterior(st, L), model.motion(st, L)
    assert fast.jac == {} and full.jac
    for a, b in ((fast.XS, full.XS), (fast.R, full.R), (fast.dXS_dtau, full.dXS_dtau), (fast.dR_dtau, full.dR_dtau)):
        assert _rel(a, b) < 1e-12


@pytest.mark.parametrize("which", list(OA_MODELS) + ["arc"])
def test_motion_time_derivatives_against_central_differences(which, nadir):
    model, st = dict(zip(list(OA_MODELS) + ["arc"], _models(nadir)))[which]
    tau = model.tau(np.linspace(10.0, nadir.camera.n_lines - 10.0, 5))
    ext, h = model.platform.motion(st, tau), 1e-3
    plus, minus = model.platform.motion(st, tau + h), model.platform.motion(st, tau - h)
    assert _rel(ext.dXS_dtau, (plus.XS - minus.XS) / (2 * h)) < 1e-7
    assert _rel(ext.dR_dtau, (plus.R - minus.R) / (2 * h)) < 1e-6


def test_arc_motion_equals_the_state_with_its_stm():
    arc = OrbitArcPropagator(-10.0, 80.0)
    p, t = alos_like_state(-22.1, -51.4), np.array([-9.0, 0.0, 3.3, 41.0, 79.5])
    X, V, a = arc.motion(p, t)
    s, _, ds = arc.state_with_stm(p, t)
    assert _rel(X, s[:, :3]) < 1e-15 and _rel(V, s[:, 3:]) < 1e-14 and _rel(a, ds[:, 3:]) < 1e-14


@pytest.mark.parametrize("which", list(OA_MODELS) + ["arc"])
def test_line_rate_against_central_differences(which, nadir):
    model, st = dict(zip(list(OA_MODELS) + ["arc"], _models(nadir)))[which]
    C, L = SCENE_POINTS
    ccd = nadir.camera.layout.ccd_of_column(C)
    X = model.image_to_ground(st, ccd, C, L, height=400.0) + np.array([20.0, -35.0, 12.0])
    f = model.interior.focal_length

    def xy(lines):
        ext = model.exterior(st, lines)
        return project(X, ext.XS, ext.R, f)[0]

    h = 0.5
    assert _rel(model.predicted_line_rate(st, L, X), (xy(L + h) - xy(L - h)) / (2 * h)) < 1e-6


@pytest.mark.parametrize("which", list(OA_MODELS) + ["arc"])
def test_residuals_without_trajectory_columns(which, nadir):
    """A restricted exterior with no trajectory column evaluates the trajectory by `motion`
    (no dX/dp, dV/dp): the same residuals and the same Jacobians of the other blocks."""
    model, st = dict(zip(list(OA_MODELS) + ["arc"], _models(nadir)))[which]
    C, L = SCENE_POINTS
    ccd = nadir.camera.layout.ccd_of_column(C)
    X = model.image_to_ground(st, ccd, C, L, height=400.0) + np.array([20.0, -35.0, 12.0])
    r, J = model.residuals(st, ccd, C, L, X)
    rn, Jn = model.residuals(st, ccd, C, L, X, need={TRAJECTORY: ()})
    assert TRAJECTORY not in Jn and np.max(np.abs(rn - r)) < 1e-14      # [m] in the focal plane: 1e-9 px
    for role, Jr in Jn.items():
        assert _rel(Jr, J[role]) < 1e-9
