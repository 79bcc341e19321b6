"""Optimizer failure modes (graphs.adjustment.optimizer): only a ModelDomainError rejects a trial step,
a bug in a model surfaces; lambda's upper bound is non-convergence unless the point is
stationary; the command line tells an internal error (exit 4) from bad input (exit 2)."""

import copy

import gtsam
import numpy as np
import pytest

from pbcal.factors.domain import ModelDomainError
from pbcal.factors.parameters import ParameterBlock, UnknownParameterError
from pbcal.graphs import cli
from pbcal.graphs.experiments.prism import scene_job
from pbcal.graphs.adjustment.optimizer import LMParams, OptimizationError, levenberg_marquardt
from pbcal.graphs.builders.orientation import orient_image
import pbcal.graphs.adjustment.result as adjusted

INTERNAL = "(please report this; rerun with PBCAL_DEBUG=1 for the traceback)"


# --- a synthetic one-variable graph: residuals (x - 3) and (x - 5), minimum x = 4, error 1

def _graph(domain=None):
    """Two unit factors on key 0; `domain(x)` is called before each evaluation (it may raise)."""
    g = gtsam.NonlinearFactorGraph()
    for target in (3.0, 5.0):
        def f(this, values, H, target=target):
            x = values.atVector(0)
            if domain is not None:
                domain(float(x[0]))
            if H is not None:
                H[0] = np.ones((1, 1))
            return x - target
        g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], f))
    return g


def _values(x):
    v = gtsam.Values()
    v.insert(0, np.array([x]))
    return v


def _ordering():
    o = gtsam.Ordering()
    o.push_back(0)
    return o


def test_synthetic_graph_converges():
    res = levenberg_marquardt(_graph(), _values(0.0), _ordering())
    assert res.converged and res.refused == 0
    assert res.values.atVector(0)[0] == pytest.approx(4.0) and res.error == pytest.approx(1.0)


def test_domain_error_in_a_trial_step_is_rejected_and_lm_continues():
    refuse = [True]

    def domain(x):                      # refuses the first trial step only
        if x != 0.0 and refuse[0]:
            refuse[0] = False
            raise ModelDomainError("outside the model's range")

    res = levenberg_marquardt(_graph(domain), _values(0.0), _ordering())
    assert res.converged and res.refused == 1
    first = res.iterations[0]
    assert first.refused == 1 and first.inner == 2          # rejected, then a damped retry accepted
    assert res.values.atVector(0)[0] == pytest.approx(4.0)


@pytest.mark.parametrize("bug", [KeyError("block"), ValueError("operands could not be broadcast together"),
                                 TypeError("unsupported operand"), IndexError("index 7 is out of bounds")])
def test_a_model_bug_in_a_trial_step_surfaces(bug):
    def domain(x):
        if x != 0.0:
            raise bug

    with pytest.raises(type(bug), match=str(bug.args[0])):
        levenberg_marquardt(_graph(domain), _values(0.0), _ordering())


def test_lambda_bound_with_a_non_negligible_gradient_is_not_converged():
    def domain(x):                      # every retracted value is outside the domain
        if x != 0.0:
            raise ModelDomainError("ground point behind the camera")

    res = levenberg_marquardt(_graph(domain), _values(0.0), _ordering())
    assert not res.converged
    assert "lambda exceeded its upper bound 1e+10" in res.reason and "behind the camera" in res.reason
    assert res.values.atVector(0)[0] == 0.0 and res.error == pytest.approx(17.0)
    assert res.predicted_decrease == pytest.approx(16.0)   # the undamped step to x = 4
    assert res.refused > 0 and res.iterations == []


def test_lambda_bound_at_a_stationary_point_is_converged():
    g = _graph()
    calls = []

    def error(values):                  # every trial step refused; the start is the minimum
        calls.append(1)
        if len(calls) > 1:
            raise ModelDomainError("refused")
        return g.error(values)

    res = levenberg_marquardt(g, _values(4.0), _ordering(), LMParams(gauss_newton_first=False), error=error)
    assert res.converged and "stationary" in res.reason and "lambda exceeded its upper bound" in res.reason
    assert res.predicted_decrease <= 1e-14


def test_rejected_gauss_newton_step_at_a_stationary_point_is_converged_at_once():
    """Gauss-Newton first (the default): the undamped step of the minimum is refused, its
    predicted decrease is within the tolerance, so the loop stops converged after that one
    trial, at the start, without raising lambda to its bound (before: 11 damped trials)."""
    g = _graph()
    calls = []

    def error(values):
        calls.append(1)
        if len(calls) > 1:
            raise ModelDomainError("refused")
        return g.error(values)

    res = levenberg_marquardt(g, _values(4.0), _ordering(), error=error)
    assert res.converged and res.reason.startswith("stationary: the Gauss-Newton step predicts a decrease of")
    assert len(calls) == 2 and res.refused == 1 and res.iterations == []
    assert res.values.atVector(0)[0] == 4.0 and res.predicted_decrease <= 1e-14


def test_gauss_newton_first_takes_the_undamped_step():
    """On a graph the linear model fits exactly (residuals linear in x), the undamped step
    lands on the minimum in one iteration and leaves lambda as it was; pure LM damps that
    step (lambda 1e-5 of diag(J'J)) and needs a second iteration."""
    gn = levenberg_marquardt(_graph(), _values(0.0), _ordering())
    lm = levenberg_marquardt(_graph(), _values(0.0), _ordering(), LMParams(gauss_newton_first=False))
    assert gn.values.atVector(0)[0] == pytest.approx(4.0, abs=1e-12) and gn.iterations[0].lambda_ == 1e-5
    assert gn.iterations[0].error == pytest.approx(1.0, abs=1e-12)
    assert gn.converged and lm.converged and len(gn.iterations) < len(lm.iterations)


# --- a real single-image orientation

@pytest.fixture(scope="module")
def job():
    from pbcal.scenarios.prism import simulate_prism_scene
    return scene_job(simulate_prism_scene(0), "nadir", "K1", 1)


@pytest.fixture(scope="module")
def solved(job):
    return orient_image(copy.deepcopy(job))


def _in_trial_steps(monkeypatch, exc, times=None):
    """The image batches (ImageObservations.evaluate) raise `exc` for every Values that the
    solve's LM loop evaluates other than its start: in its trial steps. `times`: raise only
    that many times. Returns the list of raises."""
    import pbcal.graphs.adjustment.solve as solve_module
    from pbcal.factors.collinearity_factor import ImageObservations

    lm, evaluate = solve_module.levenberg_marquardt, ImageObservations.evaluate
    start, raised = [], []

    def loop(graph, values, *a, **k):
        start.append(values)
        try:
            return lm(graph, values, *a, **k)
        finally:
            start.clear()

    def patched(self, values):
        if start and values is not start[0] and (times is None or len(raised) < times):
            raised.append(1)
            raise exc
        return evaluate(self, values)

    monkeypatch.setattr(solve_module, "levenberg_marquardt", loop)
    monkeypatch.setattr(ImageObservations, "evaluate", patched)
    return raised


@pytest.mark.parametrize("bug", [KeyError("trajectory"), ValueError("shapes (5,2) and (3,) not aligned")])
def test_a_model_bug_in_a_real_trial_step_surfaces(job, monkeypatch, bug):
    raised = _in_trial_steps(monkeypatch, bug)
    with pytest.raises(type(bug), match=r"trajectory|not aligned"):
        orient_image(copy.deepcopy(job))
    assert raised == [1]


def test_a_domain_error_in_a_real_trial_step_is_rejected(job, solved, monkeypatch):
    raised = _in_trial_steps(monkeypatch, ModelDomainError("CCD bending angle above 0.01 rad"), times=1)
    res = orient_image(copy.deepcopy(job))
    assert raised == [1] and res.converged
    assert res.iterations[0].refused == 1
    np.testing.assert_allclose([v for v, _ in res.estimates().values()],
                               [v for v, _ in solved.estimates().values()], rtol=1e-6, atol=1e-9)


def test_lambda_bound_on_a_real_job_is_a_solve_failure(job):
    # no step can satisfy a model fidelity of 2, and lambda may not grow: the first
    # rejection ends the loop at the initial values, where the gradient is not negligible
    lm = LMParams(lambda_initial=1e-5, lambda_upper=1e-5, min_model_fidelity=2.0)
    with pytest.raises(OptimizationError, match="did not converge: lambda exceeded its upper bound 1e-05"):
        orient_image(copy.deepcopy(job), lm=lm)


# --- unknown parameter names are bad input (ValueError), not KeyError

def test_unknown_parameter_is_a_value_error():
    from pbcal.factors.interior import interior_block
    b = ParameterBlock(("a", "b"), [0.0, 1.0])
    with pytest.raises(UnknownParameterError, match="unknown parameter 'c'; block has a, b"):
        b.with_mode("c", "fixed")
    with pytest.raises(ValueError, match="unknown interior parameter"):
        interior_block(modes={"nope": "free"})
    assert not issubclass(UnknownParameterError, KeyError)


def test_unknown_ccd_parameter_is_named_as_one():
    """ccd_blocks names the block kind CCD (not interior) and the unknown key, on one line."""
    from pbcal.factors.focal_plane import CCDLayout
    from pbcal.factors.interior import ccd_blocks
    layout = CCDLayout(7e-6, 100, (0,), (100,), (0,), (0.0,), (0.0,))
    with pytest.raises(UnknownParameterError) as exc:
        ccd_blocks(layout, modes={"K1": "free"})
    assert str(exc.value) == "unknown CCD parameter(s) K1; known: a0, b0, py, theta, delta, dx, dy"


# --- command line: internal error exit 4, bad input exit 2

@pytest.fixture(scope="module")
def job_folder(simulated_job, tmp_path_factory):
    return simulated_job.copy("prism", tmp_path_factory.mktemp("failures") / "prism")


@pytest.mark.parametrize("bug", [TypeError("unsupported operand type(s)"), KeyError("images"),
                                 RuntimeError("gtsam: Requested variable 'x3' is not in this VectorValues")])
def test_cli_internal_error_exit_4(job_folder, tmp_path, monkeypatch, capsys, bug):
    def broken(*a, **k):
        raise bug

    monkeypatch.setattr(adjusted, "solve_adjustment", broken)
    monkeypatch.delenv("PBCAL_DEBUG", raising=False)
    assert cli.main(["run", str(job_folder / "job.toml"), "-o", str(tmp_path / "out"), "-q", "--no-history"]) == 4
    err = capsys.readouterr().err
    assert err == f"pbcal: internal error: {type(bug).__name__}: {bug} {INTERNAL}\n"
    assert not (tmp_path / "out").exists()


def test_cli_internal_error_traceback_with_debug(job_folder, tmp_path, monkeypatch, capsys):
    def broken(*a, **k):
        raise TypeError("unsupported operand type(s)")

    monkeypatch.setattr(adjusted, "solve_adjustment", broken)
    monkeypatch.setenv("PBCAL_DEBUG", "1")
    assert cli.main(["run", str(job_folder / "job.toml"), "-o", str(tmp_path / "out"), "-q", "--no-history"]) == 4
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and "in broken" in err
    assert err.endswith(f"pbcal: internal error: TypeError: unsupported operand type(s) {INTERNAL}\n")


def test_cli_bad_input_still_exit_2(job_folder, tmp_path, monkeypatch, capsys):
    text = (job_folder / "job.toml").read_text()
    bad = tmp_path / "job.toml"
    bad.write_text(text.replace('"observations.csv"', f'"{job_folder}/missing.csv"')
                   .replace('"ground.csv"', f'"{job_folder}/ground.csv"'))
    assert cli.main(["run", str(bad), "-q", "--no-history"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pbcal: error:") and "missing.csv" in err and "internal" not in err


def test_cli_domain_error_in_the_solve_is_bad_input(job_folder, tmp_path, monkeypatch, capsys):
    def refused(*a, **k):
        raise ModelDomainError("ground point behind the camera (check the initial orientation)")

    monkeypatch.setattr(adjusted, "solve_adjustment", refused)
    assert cli.main(["run", str(job_folder / "job.toml"), "-o", str(tmp_path / "out"), "-q", "--no-history"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pbcal: error:") and "behind the camera" in err


# --- the models raise ModelDomainError for domain conditions, ValueError for malformed input

@pytest.fixture(scope="module")
def image(solved, job):
    from pbcal.factors.platforms import platform
    from pbcal.factors.sensor_model import ImageModel
    return ImageModel(job.camera, platform("K1"), solved.frame), solved.state()


def test_ground_to_image_domain_errors(image, job):
    model, state = image
    X = job.ground.X[:2]
    model.ground_to_image(state, X)                                  # in the domain
    with pytest.raises(ModelDomainError, match="did not converge"):
        model.ground_to_image(state, X, max_iter=1)
    XS = model.exterior(state, np.array([0.0])).XS[0]
    with pytest.raises(ModelDomainError, match="behind the camera"):
        model.ground_to_image(state, XS[None] * 1.1)                 # above the satellite


def test_bending_angle_and_ellipsoid_domain_errors(image):
    from pbcal.factors.frames import intersect_height
    from pbcal.factors.interior import CCD
    model, state = image
    bent = dict(state)
    bent[CCD] = np.array(state[CCD], dtype=float).copy()
    bent[CCD][0, 4] = 0.02
    with pytest.raises(ModelDomainError, match="bending angle"):
        model.interior.correct(bent, np.array([0]), np.array([10.0]))
    with pytest.raises(ModelDomainError, match="miss the ellipsoid"):
        intersect_height(np.array([[7.0e6, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]), 0.0)


def test_orbit_arc_span_is_domain_but_malformed_input_is_not():
    from pbcal.factors.orbit_arc import OrbitArcPropagator
    arc = OrbitArcPropagator(-5.0, 5.0)
    with pytest.raises(ModelDomainError, match="outside the orbit arc span"):
        arc.check_times([0.0, 6.0])
    for call in (lambda: arc.check_times([[0.0]]), lambda: arc.check_times([np.nan]),
                 lambda: arc.check_state([1.0, 2.0])):
        with pytest.raises(ValueError) as info:
            call()
        assert not isinstance(info.value, ModelDomainError)


def test_check_in_scene_marks_refused_points_and_lets_bugs_through(image, job, monkeypatch):
    from pbcal.graphs.adjustment.ground import check_in_scene
    model, state = image
    X, ids = job.ground.X[:3], list(job.ground.ids[:3])
    check_in_scene(model, state, X, ids)

    def refused(*a, **k):
        raise ModelDomainError("ground point behind the camera")

    monkeypatch.setattr(model, "ground_to_image", refused)
    with pytest.raises(ValueError, match="lie outside the scene"):
        check_in_scene(model, state, X, ids)

    def bug(*a, **k):
        raise KeyError("trajectory")

    monkeypatch.setattr(model, "ground_to_image", bug)
    with pytest.raises(KeyError):
        check_in_scene(model, state, X, ids)


def test_check_in_scene_one_projection_for_gcps_and_checkpoints(image, job):
    """One projection of GCPs and checkpoints together (assemble): the error names the kind of
    the first point outside, in the order given (GCPs first), and only the points of that kind."""
    from pbcal.graphs.adjustment.ground import check_in_scene
    model, state = image
    X = job.ground.X[:4].copy()
    ids = list(job.ground.ids[:4])
    kinds = ["GCP", "GCP", "checkpoint", "checkpoint"]
    check_in_scene(model, state, X, ids, kinds)
    far = X.copy()
    east = np.cross([0.0, 0.0, 1.0], X[0])
    east /= np.linalg.norm(east)
    far[3] += 300e3 * east                           # 300 km east: off the image
    with pytest.raises(ValueError, match=rf"^checkpoint\(s\) {ids[3]} lie outside the scene"):
        check_in_scene(model, state, far, ids, kinds)
    far[1] += 300e3 * east
    with pytest.raises(ValueError, match=rf"^GCP\(s\) {ids[1]} lie outside the scene"):
        check_in_scene(model, state, far, ids, kinds)
