"""Strip triangulation of a simulated PRISM triplet (two scenes, six images, one pass):
shared orbit arc vs per-image trajectories, truth recovery within 4 sigma, tie-point errors
consistent with their marginal covariances, and clear errors for bad jobs."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from pbcal.factors.collinearity import intersect_ray_groups, intersect_rays
from pbcal.factors.sensor_model import ATTITUDE
from pbcal.graphs.adjustment.keys import attitude_key, interior_key, trajectory_key
from pbcal.graphs.builders.strip import (ARC_KEY0, StripImage, build_strip, ground_from_crs,
                                point_covariances, solve_strip, triplet_job)
from pbcal.scenarios.triplet import FREE_INTERIOR, simulate_triplet_strip
from pbcal.factors.interior import NAMES as IOP_NAMES


@pytest.fixture(scope="module")
def strip():
    return simulate_triplet_strip(seed=3, n_points=600)


@pytest.fixture(scope="module")
def rich_shared(strip):
    pb = build_strip(triplet_job(strip, "rich", "shared"))
    return pb, solve_strip(pb)


def normalised(result, label, names, truth):
    est = result.blocks[label]
    sig = result.sigmas(scaled=True)
    return np.array([(est.values[est.names.index(n)] - t) / sig[f"{label}.{n}"] for n, t in zip(names, truth)])


def check_truth(strip, result, shared=True):
    if shared:
        z = normalised(result, "orbit[pass]", ("X0", "Y0", "Z0", "VX0", "VY0", "VZ0"), strip.p_true)
        assert np.all(np.abs(z) < 4), z
    for im in strip.images:
        names = ("roll0", "roll1", "pitch0", "pitch1", "yaw0", "yaw1")
        truth = im.truth_state[ATTITUDE][[0, 1, 3, 4, 6, 7]]
        z = normalised(result, f"attitude[{im.name}]", names, truth)
        assert np.all(np.abs(z) < 4), (im.name, z)
    for view, iop in strip.interior_truth.items():
        z = normalised(result, f"interior[{view}]", FREE_INTERIOR, [iop[IOP_NAMES.index(n)] for n in FREE_INTERIOR])
        assert np.all(np.abs(z) < 4), (view, z)


def test_scenario_geometry(strip):
    assert [im.name for im in strip.images] == ["forward0", "forward1", "nadir0", "nadir1", "backward0", "backward1"]
    t = {im.name: im.t_first for im in strip.images}
    assert 40 < t["nadir0"] - t["forward0"] < 50 and 40 < t["backward0"] - t["nadir0"] < 50
    counts = np.bincount(np.concatenate([im.observations["point"] for im in strip.images]))
    assert np.all(counts[:600] >= 3)                   # every tie point in the three views of its scene
    assert len(strip.gcp_sets["rich"]) >= 20 and len(strip.gcp_sets["poor"]) == 4


def test_shared_orbit_is_one_variable(rich_shared):
    pb, _ = rich_shared
    keys = pb.variables.keys
    assert trajectory_key(ARC_KEY0) in keys
    assert not any(trajectory_key(j) in keys for j in range(6))
    assert all(attitude_key(j) in keys for j in range(6))
    assert all(interior_key(c) in keys for c in range(3))
    assert len({id(b.model.platform.trajectory.view.propagator) for _, b, _ in pb.batches}) == 1


def test_shared_orbit_recovers_truth(strip, rich_shared):
    _, res = rich_shared
    assert res.converged and res.chi2.passed, res.chi2
    check_truth(strip, res)
    c = res.checkpoints
    assert len(c.ids) == len(strip.check_ids)
    assert c.rmse_3d < 10.0 and set(c.per_image) == {im.name for im in strip.images}


def test_tie_points_consistent_with_covariance(strip, rich_shared):
    pb, res = rich_shared
    ids = pb.tie_ids[:300]
    cov = point_covariances(res, ids) * res.sigma0_sq
    index = {p: i for i, p in enumerate(strip.point_ids)}
    err = np.array([res.points[p] - strip.X_true[index[p]] for p in ids])
    q = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err)
    # chi-square with 3 dof per point: mean 3, few beyond the 99.9 % quantile
    assert 2.5 < q.mean() < 3.6, q.mean()
    assert np.mean(q > stats.chi2.ppf(0.999, 3)) < 0.02


@pytest.mark.parametrize("gcp_set", ["poor", "none"])
def test_poor_and_no_control(strip, gcp_set):
    res = solve_strip(build_strip(triplet_job(strip, gcp_set, "shared")))
    assert res.converged and res.chi2.passed
    check_truth(strip, res)


def test_per_image_and_mixed_models(strip):
    res = solve_strip(build_strip(triplet_job(strip, "poor", "per-image")))
    assert res.converged and res.chi2.passed
    check_truth(strip, res, shared=False)
    # mix: nadir images on the shared arc, forward/backward with their own OA-J2 trajectories
    shared = triplet_job(strip, "poor", "shared")
    own = triplet_job(strip, "poor", "per-image")
    images = [s if s.camera == "nadir" else o for s, o in zip(shared.images, own.images)]
    pb = build_strip(dataclasses.replace(shared, images=images))
    assert trajectory_key(ARC_KEY0) in pb.variables.keys and trajectory_key(0) in pb.variables.keys
    res = solve_strip(pb)
    assert res.converged and res.chi2.passed
    check_truth(strip, res)


def test_ground_from_crs(strip):
    ids = [strip.point_ids[i] for i in strip.surveyed]
    g = ground_from_crs(ids, strip.survey_crs, strip.survey_xyz, 0.5)
    err = np.linalg.norm(g.X - strip.X_true[strip.surveyed], axis=1)
    assert np.all(err < 3.0) and g.sigma.shape == (len(ids), 3)
    with pytest.raises(ValueError, match="must be"):
        ground_from_crs(ids, strip.survey_crs, strip.survey_xyz[:, :2], 0.5)


def test_batched_intersection_matches_intersect_rays():
    rng = np.random.default_rng(0)
    X = rng.normal(0, 100, (5, 3))
    group = np.repeat(np.arange(5), 3)
    o = X[group] + rng.normal(0, 1000, (15, 3))
    d = X[group] - o + rng.normal(0, 0.5, (15, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P, cond = intersect_ray_groups(group, o, d, 5)
    for k in range(5):
        np.testing.assert_allclose(P[k], intersect_rays(o[group == k], d[group == k]), atol=1e-8)
    _, cond = intersect_ray_groups(np.array([0, 0, 1]), o[:3], d[:3], 2)
    assert np.isinf(cond[1])


def test_bad_jobs(strip):
    job = triplet_job(strip, "rich", "shared")
    img = job.images[0]
    both = dataclasses.replace(img, platform="OA-J2")
    with pytest.raises(ValueError, match="exactly one of arc"):
        build_strip(dataclasses.replace(job, images=[both] + job.images[1:]))
    with pytest.raises(ValueError, match="unknown camera"):
        build_strip(dataclasses.replace(job, images=[dataclasses.replace(img, camera="side")] + job.images[1:]))
    with pytest.raises(ValueError, match="unknown arc"):
        build_strip(dataclasses.replace(job, images=[dataclasses.replace(img, arc="other")] + job.images[1:]))
    with pytest.raises(ValueError, match="only one image"):
        build_strip(dataclasses.replace(job, images=job.images[:1]))
    with pytest.raises(ValueError, match="GCP or checkpoint|unknown point"):
        build_strip(dataclasses.replace(job, gcp_ids=["nope"]))
    with pytest.raises(ValueError, match="'shared' or 'per-image'"):
        triplet_job(strip, "rich", "both")
    assert isinstance(img, StripImage)


def test_simulated_observations_are_inside_the_image():
    """simulate_triplet_strip emits only measurements inside the image (the readers' rule,
    focal_plane.in_image), also where the noise carries a point imaged near an edge outside
    (seed 1, 200 points: a line 15999.52 of a 16000-line image before the rule)."""
    from pbcal.factors.focal_plane import in_image
    strip = simulate_triplet_strip(1, n_points=200)
    n = 0
    for im in strip.images:
        o = im.observations
        assert np.all(in_image(im.camera, o["C"], o["L"]))
        assert np.array_equal(o["ccd"], im.camera.layout.ccd_of_column(o["C"]))
        n += o["C"].size
    assert n > 400
    build_strip(triplet_job(strip, "poor", "per-image"))            # the builder accepts every row


def test_block_of_parallel_passes():
    """scenarios.block: two parallel passes on their own arcs share the tie points of their side
    overlap; the block job solves through the structured system (schur) with sigma0^2 ~ 1."""
    from collections import defaultdict
    from pbcal.graphs.builders.strip import block_job
    from pbcal.scenarios.block import simulate_block
    job = block_job(simulate_block(0, n_passes=2, n_scenes=2, points_per_pass=300))
    assert [a.name for a in job.arcs] == ["p0.pass", "p1.pass"]
    passes = defaultdict(set)
    for im in job.images:
        for p in im.measurements.point_ids:
            passes[p].add(im.arc)
    assert sum(len(v) == 2 for v in passes.values()) > 50
    asm = build_strip(job)
    assert asm.schur
    res = solve_strip(asm)
    assert res.converged
    assert stats.chi2.ppf(0.001, res.redundancy) < res.sigma0_sq * res.redundancy < stats.chi2.ppf(0.999, res.redundancy)


def test_block_structure_and_footprint_candidates():
    """scenarios.block at a tiny size: 3 passes of 2 triplet scenes (18 images, an arc per
    pass), the middle pass shares tie points with both neighbours and the outer passes none
    with each other (20 % side overlap); the latitude index of triplet.observe gives exactly
    the points of a footprint test of every point in every image; large_block keeps the
    images and scales the tie points."""
    from collections import defaultdict
    from pbcal.graphs.builders.strip import block_job
    from pbcal.scenarios.block import LARGE_BLOCK_PASSES, LARGE_BLOCK_POINTS_PER_PASS, large_block, simulate_block
    from pbcal.scenarios.triplet import _footprint_corners, _in_footprint, _LatitudeIndex
    block = simulate_block(0, n_passes=3, n_scenes=2, points_per_pass=400)
    job = block_job(block)
    assert [a.name for a in job.arcs] == ["p0.pass", "p1.pass", "p2.pass"]
    assert len(job.images) == 18 and {im.arc for im in job.images} == {"p0.pass", "p1.pass", "p2.pass"}
    passes = defaultdict(set)
    for im in job.images:
        for p in im.measurements.point_ids:
            passes[p].add(im.arc)
    shared = defaultdict(int)
    for arcs in passes.values():
        shared[tuple(sorted(arcs))] += 1
    assert shared[("p0.pass", "p1.pass")] > 20 and shared[("p1.pass", "p2.pass")] > 20
    assert shared[("p0.pass", "p2.pass")] == 0 and shared[("p0.pass", "p1.pass", "p2.pass")] == 0
    X = block.passes[0].X_true
    index = _LatitudeIndex(X)
    for s in block.passes:
        for im in s.images:
            corners = _footprint_corners(im.truth_model, im.truth_state)
            cand = index.candidates(corners)
            assert np.array_equal(cand[_in_footprint(corners, X[cand])], np.flatnonzero(_in_footprint(corners, X)))
    with pytest.raises(ValueError, match="scale must be in"):
        large_block(0.0)
    assert LARGE_BLOCK_PASSES * LARGE_BLOCK_POINTS_PER_PASS > 1_500_000         # ~10 M observations at scale 1
