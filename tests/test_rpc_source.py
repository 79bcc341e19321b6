"""RPC products as an image source (factors.rpc_image, scenarios.rpc_source,
graphs.builders.rpc_product): the Jacobians of the RPC image model against central
differences, and a simulated RPC strip whose along-track bias (60 lines on one image) is
recovered within its reported sigma, by the Python API and through `pbcal run`.

The RPCs are fitted (scenarios.rpc_fit.fit_rpc, as `pbcal export` does) to the two rigorous
images of a simulated triplet strip (nadir, forward; fit error below 1e-6 px), so the truth
is known exactly: the ground points are projected by the RPCs themselves and the measurements
get Gaussian noise of SIGMA_PX and the known bias.
"""

import numpy as np
import pytest

from pbcal.factors.frames import TopocentricFrame, ecef_to_geodetic
from pbcal.factors.parameters import FIXED, FREE, WEIGHTED
from pbcal.factors.rpc_image import (BIAS_NAMES, POINT, RPC_BIAS, RpcImageModel, RpcSensor, bias_block,
                                     geodetic_jacobian_inverse, rpc_camera)
from pbcal.factors.frames import geodetic_to_ecef
from pbcal.graphs.adjustment.assembler import assemble
from pbcal.graphs.adjustment.problem import Adjustment
from pbcal.graphs.adjustment.ground import GroundPoints, ImageMeasurements
from pbcal.graphs.adjustment.result import solve_adjustment
from pbcal.graphs.builders.rpc_product import rpc_image
from pbcal.scenarios.rpc_fit import fit_rpc
from pbcal.scenarios.rpc_source import RpcProjection
from pbcal.scenarios.triplet import simulate_triplet_strip

BIAS_LINES = 60.0       # the known along-track bias of the forward image [px]
SIGMA_PX = 0.3


@pytest.fixture(scope="module")
def strip():
    """Two RPCs fitted to the simulated nadir and forward images, and ground points seen by both."""
    s = simulate_triplet_strip(seed=0, n_scenes=1, views=("nadir", "forward"), n_points=200)
    h = ecef_to_geodetic(s.X_true)[2]
    hr = (float(h.min()) - 200.0, float(h.max()) + 200.0)
    rpcs = {im.view: fit_rpc(im.truth_model, im.truth_state, hr, source=f"fitted RPC {im.view}") for im in s.images}
    return s, rpcs


def _model(rpc, frame=None):
    p = RpcProjection(rpc)
    return RpcImageModel(rpc_camera("rpc", *p.image_size()), RpcSensor(p), frame)


def test_geodetic_jacobian_inverse_against_central_differences(strip):
    s, _ = strip
    lon, lat, h = (np.atleast_1d(a) for a in ecef_to_geodetic(s.X_true[:5]))
    G = geodetic_jacobian_inverse(lon, lat, h)
    steps = np.array([1e-6, 1e-6, 1e-2])                          # deg, deg, m
    J = np.stack([(geodetic_to_ecef(*(np.stack([lon, lat, h]) + d[:, None])) -
                   geodetic_to_ecef(*(np.stack([lon, lat, h]) - d[:, None]))) / (2 * d.max())
                  for d in np.diag(steps)], -1)
    assert np.allclose(np.linalg.inv(G), J, rtol=1e-7, atol=1e-7 * np.abs(J).max())


@pytest.mark.parametrize("local", [False, True])
def test_rpc_image_jacobians_against_central_differences(strip, local):
    s, rpcs = strip
    frame = TopocentricFrame(s.X_true.mean(axis=0)) if local else None
    m = _model(rpcs["forward"], frame)
    X = m.frame.from_ecef(s.X_true[:20])
    state = {RPC_BIAS: np.array([3.0, 2e-4, -1e-4, -2.0, 1e-4, 3e-4])}
    _, C, L = m.ground_to_image(state, X)
    C, L = C + 0.7, L - 0.4
    ccd = np.zeros(C.shape, dtype=int)
    r, J = m.residuals(state, ccd, C, L, X)
    for k in range(3):
        d = np.zeros(3)
        d[k] = 0.5                                              # m
        num = (m.residuals(state, ccd, C, L, X + d)[0] - m.residuals(state, ccd, C, L, X - d)[0]) / 1.0
        assert np.allclose(J[POINT][:, :, k], num, rtol=1e-6, atol=1e-9)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-3 if k in (0, 3) else 1e-7
        sp, sm = {RPC_BIAS: state[RPC_BIAS] + d}, {RPC_BIAS: state[RPC_BIAS] - d}
        num = (m.residuals(sp, ccd, C, L, X)[0] - m.residuals(sm, ccd, C, L, X)[0]) / (2 * d[k])
        assert np.allclose(J[RPC_BIAS][:, :, k], num, rtol=1e-7, atol=1e-9)
    _, Jn = m.residuals(state, ccd, C, L, X, need={RPC_BIAS: np.array([0, 3])})
    assert np.array_equal(Jn[RPC_BIAS], J[RPC_BIAS][:, :, [0, 3]])
    # ground_to_image inverts the biased model: zero residual there
    _, C0, L0 = m.ground_to_image(state, X)
    assert np.max(np.abs(m.residuals(state, ccd, C0, L0, X)[0])) < 1e-8
    # image_to_ground at the point's own height gives the point back
    G = m.frame.to_ecef(m.image_to_ground(state, ccd, C0, L0, height=ecef_to_geodetic(s.X_true[:20])[2]))
    assert np.max(np.linalg.norm(G - s.X_true[:20], axis=1)) < 1e-4


def _measurements(rpc, X, ids, rng, line_bias=0.0):
    lon, lat, h = ecef_to_geodetic(X)
    C, L = RpcProjection(rpc).project(np.atleast_1d(lon), np.atleast_1d(lat), np.atleast_1d(h))[:2]
    n = len(ids)
    return ImageMeasurements(list(ids), np.zeros(n, dtype=int), C + rng.normal(0, SIGMA_PX, n),
                             L + line_bias + rng.normal(0, SIGMA_PX, n), np.full(n, SIGMA_PX))


def simulated_rpc_job(strip, n_gcp=4, seed=1):
    """(RPC fits, point ids, ECEF truth, measurements per view, GCP ids): GCPs with 0.5 m sigmas,
    every other point a tie point."""
    s, rpcs = strip
    rng = np.random.default_rng(seed)
    inside = []
    for i, X in enumerate(s.X_true):
        ok = True
        for v, rpc in rpcs.items():
            lon, lat, h = ecef_to_geodetic(X[None])
            C, L = RpcProjection(rpc).project(lon, lat, h)[:2]
            ncol, nlin = RpcProjection(rpc).image_size()
            ok &= bool(50 < C[0] < ncol - 50 and 50 + BIAS_LINES < L[0] < nlin - 50 - BIAS_LINES)
        if ok:
            inside.append(i)
    ids = [f"p{i}" for i in inside]
    X = s.X_true[inside]
    meas = {v: _measurements(rpc, X, ids, rng, BIAS_LINES if v == "forward" else 0.0) for v, rpc in rpcs.items()}
    return rpcs, ids, X, meas, ids[:n_gcp]


def test_simulated_rpc_strip_recovers_the_line_bias(strip):
    rpcs, ids, X, meas, gcps = simulated_rpc_job(strip)
    cams, imgs = [], []
    for v, rpc in rpcs.items():
        bias = bias_block("offset")
        if v == "nadir":                         # the reference image: its offsets fixed at zero
            bias = bias.with_mode("a0", FIXED, 0.0, None).with_mode("b0", FIXED, 0.0, None)
        c, i = rpc_image(v, rpc, meas[v], bias)
        cams.append(c)
        imgs.append(i)
    sig = np.tile([0.5, 0.5, 0.5], (len(gcps), 1))
    ground = GroundPoints(gcps, X[:len(gcps)], sig)
    res = solve_adjustment(assemble(Adjustment(cams, imgs, ground, gcps, [], what="RPC strip")))
    est, sig = res.estimates(), res.sigmas()
    a0, s_a0 = est["rpc_bias[forward].a0"][0], sig["rpc_bias[forward].a0"]
    b0, s_b0 = est["rpc_bias[forward].b0"][0], sig["rpc_bias[forward].b0"]
    print(f"\nRPC strip, {len(ids)} points ({len(gcps)} GCPs): a0 = {a0:.3f} +- {s_a0:.3f} px (truth "
          f"{BIAS_LINES:g}), b0 = {b0:.3f} +- {s_b0:.3f} px (truth 0), sigma0 = {np.sqrt(res.sigma0_sq):.3f}")
    assert abs(a0 - BIAS_LINES) < 3 * s_a0 and abs(b0) < 3 * s_b0
    assert 0.01 < s_a0 < 0.5                         # a real, small sigma (4 GCPs of 0.5 m carry the datum)
    assert est["rpc_bias[nadir].a0"] == (0.0, FIXED)
    assert res.block_ids["rpc_bias[forward]"].kind == RPC_BIAS


def _write_rpc_job(tmp_path, strip, bias_table=None, rpc_names=None):
    """A strip job file with the two RPCs as RPB files (tmp_path/job.toml)."""
    from pbcal.graphs.jobs.write import toml_text
    from pbcal.scenarios.files import write_ground, write_observations
    from pbcal.scenarios.rpc import write_rpb
    rpcs, ids, X, meas, gcps = simulated_rpc_job(strip)
    for v, rpc in rpcs.items():
        write_rpb(rpc, tmp_path / f"{v}.RPB")
    write_observations(str(tmp_path / "obs.csv"), [p for v in rpcs for p in meas[v].point_ids],
                       [v for v in rpcs for _ in meas[v].point_ids], [0] * sum(len(m.point_ids) for m in meas.values()),
                       [c for v in rpcs for c in meas[v].C], [l for v in rpcs for l in meas[v].L],
                       [SIGMA_PX] * sum(len(m.point_ids) for m in meas.values()))
    write_ground(str(tmp_path / "ground.csv"), gcps, X[:len(gcps)], np.full((len(gcps), 3), 0.5), ["GCP"] * len(gcps))
    names = rpc_names or {v: f"{v}.RPB" for v in rpcs}
    fixed = {"a0": "fixed", "b0": "fixed"}
    images = [{"id": "nadir", "rpc": names["nadir"], "bias": {"model": "offset", **fixed}},
              {"id": "forward", "rpc": names["forward"], "bias": bias_table or {"model": "offset"}}]
    doc = {"kind": "strip", "name": "rpc-strip", "images": images, "observations": [{"file": "obs.csv"}],
           "ground_control": [{"file": "ground.csv", "crs": "EPSG:4978"}], "output": {"folder": "result"}}
    (tmp_path / "job.toml").write_text(toml_text(doc))
    return tmp_path / "job.toml"


def _run(args, capsys):
    from pbcal.graphs.cli import main
    code = main(args)
    return code, capsys.readouterr().err


def test_rpc_strip_job_through_pbcal_run(strip, tmp_path, capsys):
    import json
    job = _write_rpc_job(tmp_path, strip)
    code, err = _run(["run", str(job), "-q"], capsys)
    assert code in (0, None), err
    est = json.loads((tmp_path / "result" / "results.json").read_text())["estimates"]
    a0 = est["rpc_bias[forward].a0"]
    assert a0["mode"] == "free" and a0["unit"] == "px"
    assert abs(a0["value"] - BIAS_LINES) < 3 * a0["sigma"]
    assert est["rpc_bias[nadir].a0"]["mode"] == "fixed"


def _bad_xml(tmp_path):
    """A DIMAP Global_RFM without its Inverse_Model (ground-to-image) coefficients."""
    from pbcal.scenarios.rpc import format_dimap_rfm
    import re
    text = re.sub(r"<Inverse_Model>.*?</Inverse_Model>", "", format_dimap_rfm(_STRIP_RPC[0]))
    (tmp_path / "no_inverse.XML").write_text(text)
    return "no_inverse.XML"


_STRIP_RPC = []


@pytest.mark.parametrize("case, needle", [
    ("model", "images[1].bias.model: unknown bias model 'quadratic'; models: offset, drift, affine"),
    ("missing", "missing.RPB: RPC file not found"),
    ("no_inverse", "no_inverse.XML: missing element Inverse_Model"),
    ("parameter", "images[1].bias: unknown key(s) c0"),
])
def test_bad_rpc_input_is_one_line_naming_the_file_and_key(strip, tmp_path, capsys, case, needle):
    _STRIP_RPC[:] = [strip[1]["forward"]]
    bias, names = None, None
    if case == "model":
        bias = {"model": "quadratic"}
    elif case == "parameter":
        bias = {"model": "offset", "c0": "free"}
    elif case == "missing":
        names = {"nadir": "nadir.RPB", "forward": "missing.RPB"}
    else:
        names = {"nadir": "nadir.RPB", "forward": _bad_xml(tmp_path)}
    job = _write_rpc_job(tmp_path, strip, bias, names)
    code, err = _run(["run", str(job), "-q"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("pbcal: error: "), err
    assert str(job) in lines[0] and needle in lines[0], err
