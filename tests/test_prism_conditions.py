"""The PRISM scene under the paper's conditions (scenarios.prism_conditions) and the experiment
matrix's comparison with the PRISM paper (graphs.experiments.prism_findings). Fast: one seed."""

import numpy as np
import pytest

from pbcal.factors.constants import A_E
from pbcal.factors.frames import ecef_to_geodetic
from pbcal.graphs.experiments.prism import MODELS, run_experiments, scene_job
from pbcal.graphs.experiments.prism_findings import (COMPARISON_COLUMNS, SENSITIVITY_COLUMNS, checks, comparison,
                                               study_markdown, true_phi_local)
from pbcal.graphs.builders.orientation import orient_image
from pbcal.scenarios.orbit import alos_like_state, integrate_orbit
from pbcal.scenarios.prism import GRID, LAYOUTS, PAPER_LIKE, WELL_SPREAD, layout_map, simulate_prism_scene
from pbcal.scenarios.prism_conditions import (ALOS_ATTITUDE_SIGMA, IDEAL, PAPER, PUBLISHED_CHI2, PUBLISHED_RMSE,
                                              conditions)


@pytest.fixture(scope="module")
def paper_rows():
    return run_experiments(seeds=[0], conditions=PAPER)


def test_ideal_conditions_are_the_earlier_scene():
    a, b = IDEAL.scene(3), simulate_prism_scene(3)
    np.testing.assert_array_equal(a.X_survey, b.X_survey)
    for v in a.observations:
        np.testing.assert_array_equal(a.observations[v]["C"], b.observations[v]["C"])
        np.testing.assert_array_equal(a.observations[v]["L"], b.observations[v]["L"])
    assert a.distributions == b.distributions


def test_unknown_conditions_and_layout_are_named():
    with pytest.raises(ValueError, match="unknown conditions 'spot'; known: paper, ideal"):
        conditions("spot")
    with pytest.raises(ValueError, match="unknown GCP layout 'ring'"):
        simulate_prism_scene(0, layout="ring")


@pytest.mark.parametrize("layout", [WELL_SPREAD, PAPER_LIKE])
def test_layouts_have_the_papers_counts(layout):
    d = LAYOUTS[layout]
    assert (len(d[1]), len(d[2])) == (14, 9)
    assert set(d[1]) | set(d[2]) <= set(GRID) and len(set(d[1])) == 14 and len(set(d[2])) == 9
    if layout == PAPER_LIKE:       # distribution 2 inverts distribution 1: the roles swap
        assert set(d[2]) == set(GRID) - set(d[1])
        rows = {i for i, _ in d[2]}
        cols = {j for _, j in d[2]}
        assert rows == cols == {0, 1, 2, 3, 4}      # the 9 GCPs span the scene both ways
    else:
        assert set(d[2]) < set(d[1])
    m = layout_map(layout)                          # the map in experiments.md
    assert len(m) == 6 and sum(line.split("|")[1].count("G") for line in m[1:]) == 9
    assert sum(line.split("|")[0].count("G") for line in m[1:]) == 14


def test_paper_noise_gives_the_papers_residuals():
    """The paper's Table 4 (experiments 1-4): residual RMSE 0.0045 mm = 0.64 px; ours over 6 seeds."""
    rmse = []
    for seed in range(6):
        res = orient_image(scene_job(PAPER.scene(seed), "backward", "K1", 1))
        rmse.append(np.sqrt(np.mean(res.residuals ** 2)) / res.pixel_size)
    assert 0.5 < np.mean(rmse) < 0.8


def test_paper_attitude_and_geometry():
    scene = PAPER.scene(0)
    for v, img in scene.images.items():
        p = img.truth_model.platform
        assert p.yaw == 0.0 and p.yaw_rate == 0.0                 # no yaw beyond the steering
        assert abs(p.roll) < 3 * ALOS_ATTITUDE_SIGMA and abs(p.pitch) < 3 * ALOS_ATTITUDE_SIGMA
    # backward: the line of sight in the local frame adds the geocentric angle between the
    # satellite's nadir and the scene to the nominal tilt
    img = scene.images["backward"]
    t = np.array([img.t_first + (img.camera.n_lines - 1) / 2.0 * img.camera.line_period])
    X_sat = img.arc.position(t)[0]
    centre = scene.X_true.mean(axis=0)
    angle = np.degrees(np.arccos(X_sat @ centre / np.linalg.norm(X_sat) / np.linalg.norm(centre)))
    assert 2.0 < angle < 3.5
    phi = true_phi_local(scene, "backward")
    # (abs 0.25: the local vertical is the ellipsoid normal, 0.13 deg from the geocentric radial here)
    assert phi == pytest.approx(23.8 + angle + np.degrees(img.truth_model.platform.pitch), abs=0.25)
    assert abs(true_phi_local(scene, "nadir")) < 0.5


def test_higher_zonals_change_the_orbit_slightly():
    s0 = alos_like_state(-22.1, -51.4)
    a, b = integrate_orbit(s0, 0.0, -30.0, 30.0), integrate_orbit(s0, 0.0, -30.0, 30.0, j3_j4=True)
    t = np.linspace(-30.0, 30.0, 7)
    d = np.linalg.norm(a.position(t) - b.position(t), axis=1)
    assert d[3] == 0.0 and 1e-4 < d.max() < 1.0        # J3, J4 ~1e-5 m/s^2: millimetres in 30 s
    lon, lat, h = ecef_to_geodetic(b.position(t))
    assert np.all(np.abs(h - 691650.0) < 30e3) and np.linalg.norm(s0[:3]) == pytest.approx(A_E + 691650.0)


def test_models_constrained_as_the_papers_table_2(paper_rows):
    """Every experiment's redundancy equals the paper's degrees of freedom (Tables 4, 8): the
    eight models estimate exactly Table 2's parameters; ON fixes omega = 0, phi = the tilt."""
    assert len(paper_rows) == 32
    for r in paper_rows:
        assert r["redundancy"] == PUBLISHED_CHI2[r["experiment"]][1], r
    scene = PAPER.scene(0)
    for view in ("nadir", "backward"):
        res = orient_image(scene_job(scene, view, "ON1", 2))
        att = res.blocks["attitude"]
        assert att.values[0] == 0.0 and att.values[1] == scene.images[view].camera.view_tilt
        assert res.redundancy == 2 * 9 - 11


def test_comparison_and_checks(paper_rows):
    comp = comparison(paper_rows)
    assert len(comp) == 32 and set(COMPARISON_COLUMNS) == set(comp[0])
    for c in comp:
        e = int(c["exp (model)"].split()[0])
        assert c["paper X_L"] == f"{PUBLISHED_RMSE[e][0]:.2f}" and c["paper Y_L"] == f"{PUBLISHED_RMSE[e][1]:.2f}"
    assert comp[12]["paper v'Pv / dof"] == "61.42 / 7 (rejected)"    # experiment 13
    assert comp[0]["paper v'Pv / dof"] == "12.09 / 18 (accepted)"
    got = checks(paper_rows)
    assert len(got) == 11 and all(isinstance(ok, (bool, np.bool_)) for _, _, ok in got)
    j2 = [ok for c, _, ok in got if c.startswith("J2-1 = K1")]
    assert j2 == [True]                     # the J2 term moves the trajectory by centimetres


@pytest.mark.slow
def test_study_markdown_has_findings_and_sensitivity(paper_rows):
    md = study_markdown(paper_rows, PAPER, [0])
    assert "## The paper's published values beside ours" in md and "## Findings" in md
    for group in ("Kepler and J2 models", "ON1/ON2 on the backward view", "P1/P2 with distribution 2",
                  "Crab motion", "Iterations"):
        assert f"**{group}" in md
    assert md.count("eproduced") >= 5
    sens = md[md.index("## Sensitivity"):]
    assert "| " + " | ".join(SENSITIVITY_COLUMNS) + " |" in sens
    assert sens.count("\n| ") == 1 + 13           # header + ideal, 4 + paper, 4 + noise-free + 2 what-ifs
    assert "**Sensitivity.**" in sens and "GCP layout" in sens and "**What-ifs" in sens
    assert {r["model"] for r in paper_rows} == set(MODELS)
