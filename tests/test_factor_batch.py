"""The batch behind the collinearity factors: one vectorised evaluation per Values, and a
fresh evaluation whenever the factors are handed another Values."""

import gtsam
import numpy as np

from pbcal.factors.collinearity_factor import ImageObservations
from pbcal.factors.interior import CCD, ccd_blocks, interior_block
from pbcal.factors.parameters import ParameterBlock
from pbcal.factors.sensor_model import ATTITUDE, INTERIOR, TRAJECTORY
from pbcal.scenarios.prism import place_view

from test_jacobians import SCENE_POINTS, model_state


def setup_batch():
    nadir = place_view("nadir")
    model, st = model_state("K1", nadir)
    C, L = SCENE_POINTS
    ccd = nadir.camera.layout.ccd_of_column(C)
    X = model.image_to_ground(st, ccd, C, L, height=400.0) + 5.0
    blocks = {TRAJECTORY: (ParameterBlock(model.platform.trajectory.names, st[TRAJECTORY]), 1),
              ATTITUDE: (ParameterBlock(model.platform.attitude.names, st[ATTITUDE]), 2),
              INTERIOR: (interior_block(st[INTERIOR]), None),
              CCD: [(b.with_values(v), None) for b, v in zip(ccd_blocks(nadir.camera.layout), st[CCD])]}
    batch = ImageObservations(model, blocks, ccd, C, L, [10 + i for i in range(len(C))], 7.1e-6)
    values = gtsam.Values()
    values.insert(1, st[TRAJECTORY])
    values.insert(2, st[ATTITUDE])
    for i in range(len(C)):
        values.insert(10 + i, X[i])
    graph = gtsam.NonlinearFactorGraph()
    for f in batch.factors():
        graph.add(f)
    return model, st, batch, graph, values, (ccd, C, L, X)


def direct_error(model, st, obs, traj, X):
    ccd, C, L, _ = obs
    r, _ = model.residuals({**st, TRAJECTORY: traj}, ccd, C, L, X)
    return 0.5 * np.sum((r / 7.1e-6) ** 2)


def test_one_evaluation_per_values():
    model, st, batch, graph, values, obs = setup_batch()
    calls = []
    original = model.residuals
    model.residuals = lambda *a: calls.append(1) or original(*a)
    graph.linearize(values)
    graph.error(values)
    assert len(calls) == 1, "linearize + error on the same Values must share one evaluation"
    model.residuals = original


def test_new_values_are_noticed():
    model, st, batch, graph, values, obs = setup_batch()
    other = gtsam.Values(values)                         # a copy with a changed trajectory
    traj2 = st[TRAJECTORY] + np.array([30.0, -20.0, 10.0, 0.5, 0.0, -0.3])
    other.update(1, traj2)
    X = obs[3]
    e1, e2 = direct_error(model, st, obs, st[TRAJECTORY], X), direct_error(model, st, obs, traj2, X)
    assert abs(e1 - e2) > 1.0
    for _ in range(2):                                   # alternate: no stale cache either way
        np.testing.assert_allclose(graph.error(values), e1, rtol=1e-12)
        np.testing.assert_allclose(graph.error(other), e2, rtol=1e-12)


def test_values_identity_cannot_be_reused():
    """The batch holds the Values it evaluated, so a new Values cannot reuse its address."""
    model, st, batch, graph, values, obs = setup_batch()
    graph.error(values)
    ref = batch._values
    del values
    assert ref is batch._values and ref.exists(1)
