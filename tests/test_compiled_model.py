"""The compiled model evaluation (factors.compiled_model, numba) against the numpy path:
residuals and every Jacobian block to 1e-12 relative, for each platform and interior the
kernels cover (orbit arc, orbit-attitude Kepler / J2 / polynomial trajectories, lever arm
and boresight, the staggered CCD mosaic, the reference band of a multi-band camera), the
`need` column selection, the domain errors, the transparent numpy fallback (jitter, a
further band, position-rotation models), the switch, the lazy import of numba and its
cache folder."""

import os
import subprocess
import sys

import numpy as np
import pytest

from pbcal.factors import compiled_model
from pbcal.factors.domain import ModelDomainError
from pbcal.factors.focal_plane import Camera
from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.jitter import JitteredPlatform
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.sensor_model import ATTITUDE, POINT, TRAJECTORY, ImageModel
from pbcal.scenarios.jitter import sinusoid, staggered_camera
from pbcal.scenarios.multispectral import simulate_band_field
from pbcal.scenarios.prism import place_view
from pbcal.scenarios.triplet import arc_platform

from test_orbit_attitude import oa_state

RTOL = 1e-12


@pytest.fixture(scope="module")
def nadir():
    return place_view("nadir")


def both(model, st, ccd, C, L, X, need=None, band=None):
    """(numpy, compiled) residuals and Jacobians of the same evaluation."""
    old = compiled_model.ENABLED
    try:
        compiled_model.ENABLED = False
        ref = model.residuals(st, ccd, C, L, X, need, band)
        compiled_model.ENABLED = True
        out = model.residuals(st, ccd, C, L, X, need, band)
    finally:
        compiled_model.ENABLED = old
    return ref, out


def assert_same(ref, out, scale):
    """Residuals to RTOL of the focal-plane coordinates' scale (a residual is a difference of
    two coordinates), each Jacobian block to RTOL of its largest entry; the same roles."""
    (r0, J0), (r1, J1) = ref, out
    assert list(J1) == list(J0)
    assert np.max(np.abs(r1 - r0)) <= RTOL * scale
    for role in J0:
        assert J1[role].shape == J0[role].shape, role
        assert np.max(np.abs(J1[role] - J0[role])) <= RTOL * np.max(np.abs(J0[role])), role


def observations(model, st, n=400, seed=0, offset=(20.0, -35.0, 12.0)):
    """n observations spread over the image and ground points near them (residuals not zero)."""
    rng = np.random.default_rng(seed)
    cam = model.camera
    C = rng.uniform(0, cam.layout.n_image_columns - 1, n)
    L = rng.uniform(0, cam.n_lines - 1, n)
    ccd = cam.layout.ccd_of_column(C)
    X = model.image_to_ground(st, ccd, C, L, height=400.0) + np.asarray(offset)
    return ccd, C, L, X


def coordinate_scale(model, st, ccd, C):
    x, y, _ = model.interior.correct(st, ccd, C)
    return float(np.max(np.abs(np.stack([x, y]))))


def arc_model(camera, st_oa):
    """An image on a shared orbit arc (scenarios.triplet.arc_platform) with the state of st_oa."""
    arc = OrbitArcPropagator(-20.0, 60.0)
    model = ImageModel(camera, arc_platform(arc, 5.0, camera))
    return model, st_oa


NEEDS = [None,
         {TRAJECTORY: np.arange(6), ATTITUDE: np.array([0, 1, 3, 4, 6, 7]), MOUNTING: np.zeros(0, dtype=int),
          INTERIOR: np.array([0, 1, 2, 3])},
         {TRAJECTORY: np.array([3, 0]), ATTITUDE: np.zeros(0, dtype=int), MOUNTING: np.array([5, 0, 3]),
          INTERIOR: np.zeros(0, dtype=int)},
         {role: () for role in (TRAJECTORY, ATTITUDE, MOUNTING)}]


@pytest.mark.parametrize("name", ["OA-P", "OA-K", "OA-J2", "arc"])
@pytest.mark.parametrize("need", range(len(NEEDS)))
def test_compiled_equals_numpy(name, need, nadir):
    model, st = oa_state("OA-J2" if name == "arc" else name, nadir)
    if name == "arc":
        model, st = arc_model(nadir.camera, st)
    assert compiled_model.covers(model)
    ccd, C, L, X = observations(model, st)
    assert_same(*both(model, st, ccd, C, L, X, NEEDS[need]), coordinate_scale(model, st, ccd, C))


def test_every_role_is_differentiated(nadir):
    """With need=None every block comes whole, the mounting (boresight and lever arm) too."""
    model, st = arc_model(nadir.camera, oa_state("OA-J2", nadir)[1])
    ccd, C, L, X = observations(model, st, n=50)
    (_, J0), (_, J1) = both(model, st, ccd, C, L, X)
    assert list(J1) == [POINT, TRAJECTORY, ATTITUDE, MOUNTING, INTERIOR, CCD]
    assert [J1[r].shape[2] for r in J1] == [3, 6, 9, 6, 10, 7]
    assert np.all(np.any(J1[MOUNTING] != 0, axis=(0, 1)))


def test_staggered_mosaic(nadir):
    cam = staggered_camera(16000)
    model, st = oa_state("OA-J2", nadir)
    model = ImageModel(cam, model.platform)
    st = {**st, CCD: st[CCD][: cam.layout.n_ccd]}
    ccd, C, L, X = observations(model, st, n=300, seed=4)
    assert compiled_model.covers(model)
    assert_same(*both(model, st, ccd, C, L, X), coordinate_scale(model, st, ccd, C))


def test_bands_reference_compiled_others_numpy():
    """A multi-band camera: the reference band's rows in the kernels, the other bands'
    (BandInterior) in numpy, the Jacobians assembled as before."""
    bf = simulate_band_field(0)
    p = bf.field.passes[0]
    model, st = ImageModel(bf.camera, p.platform), dict(p.truth)
    assert compiled_model.covers(model) and not compiled_model.covers(model.band_model(1))
    X = bf.X_features[:40]
    band = np.arange(40) % len(bf.camera.band_names)
    obs = [model.band_model(b).ground_to_image(st, X[i:i + 1]) for i, b in enumerate(band)]
    ccd = np.concatenate([o[0] for o in obs])
    C, L = np.concatenate([o[1] for o in obs]), np.concatenate([o[2] for o in obs])
    Xm = X + np.array([15.0, -20.0, 9.0])
    ref, out = both(model, st, ccd, C, L, Xm, band=band)
    assert_same(ref, out, 1e-2)


def test_fallback_to_numpy(nadir):
    """Platforms the kernels do not cover are evaluated by the numpy path (same numbers)."""
    model, st = oa_state("OA-J2", nadir)
    jittered = ImageModel(nadir.camera, JitteredPlatform(model.platform, sinusoid(30.0, [0.1, 0.2, 0.0], [0, 90, 0])))
    assert not compiled_model.covers(jittered)
    ccd, C, L, X = observations(model, st, n=30)
    (r0, J0), (r1, J1) = both(jittered, st, ccd, C, L, X)
    assert np.array_equal(r0, r1) and all(np.array_equal(J0[k], J1[k]) for k in J0)


def test_domain_errors(nadir):
    model, st = arc_model(nadir.camera, oa_state("OA-J2", nadir)[1])
    ccd, C, L, X = observations(model, st, n=20)
    behind = X.copy()
    behind[3] = 2 * model.pose(st, L[3:4]).XS[0] - X[3]          # mirrored through the camera
    bent = {**st, CCD: st[CCD].copy()}
    bent[CCD][ccd[0], 4] = 0.02
    late = L.copy()
    late[5] = 1e7
    for args, message in (((st, ccd, C, L, behind), "behind the camera"), ((bent, ccd, C, L, X), "bending angle"),
                          ((st, ccd, C, late, X), "outside the orbit arc span")):
        for enabled in (False, True):
            compiled_model.ENABLED = enabled
            try:
                with pytest.raises(ModelDomainError, match=message):
                    model.residuals(*args)
            finally:
                compiled_model.ENABLED = True


def test_position_rotation_models_are_not_covered(nadir):
    from pbcal.factors.platforms import platform
    cam: Camera = nadir.camera
    assert not compiled_model.covers(ImageModel(cam, platform("J2-1")))


def _python(code, **env):
    e = {k: v for k, v in os.environ.items() if k not in ("PBCAL_NUMPY", "NUMBA_CACHE_DIR")}
    e.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, check=True).stdout


def test_switch_and_lazy_import(tmp_path):
    """PBCAL_NUMPY=1 selects the numpy path; importing the model imports no numba; the first
    compiled evaluation puts numba's cache under $XDG_CACHE_HOME/pbcal/numba."""
    assert _python("import pbcal.factors.compiled_model as c; print(c.ENABLED)", PBCAL_NUMPY="1").strip() == "False"
    code = ("import sys, os; import pbcal.factors.sensor_model, pbcal.factors.compiled_model as c; "
            "print('numba' in sys.modules); c.kernels(); print('numba' in sys.modules, os.environ['NUMBA_CACHE_DIR'])")
    out = _python(code, XDG_CACHE_HOME=str(tmp_path)).split()
    assert out == ["False", "True", str(tmp_path / "pbcal" / "numba")]
    # the structured solve's kernels, imported first (a job with no compiled model), use the same folder
    code = "import os; import pbcal.graphs.adjustment.schur_kernels; print(os.environ['NUMBA_CACHE_DIR'])"
    assert _python(code, XDG_CACHE_HOME=str(tmp_path)).strip() == str(tmp_path / "pbcal" / "numba")


def test_images_of_one_arc_evaluated_together(strip_assembly):
    """The batches of one camera on one orbit arc form one ArcImages group (one kernel call
    per Values); each batch's evaluate() equals its own numpy evaluation, block by block."""
    import gtsam
    batches = [b for _, b, _ in strip_assembly.batches]
    groups = {id(b.group): b.group for b in batches}
    assert None not in groups.values() and len(groups) < len(batches)
    assert sum(len(g.members) for g in groups.values()) == len(batches)
    values = gtsam.Values(strip_assembly.values)
    rng = np.random.default_rng(1)
    for key in strip_assembly.nonpoint_keys:            # away from the start values
        v = values.atVector(key)
        values.update(key, v + 1e-6 * rng.normal(size=v.size) * np.maximum(np.abs(v), 1e-3))
    old = compiled_model.ENABLED
    try:
        compiled_model.ENABLED = False
        ref = [b.evaluate(values) for b in batches]
        compiled_model.ENABLED = True
        fresh = gtsam.Values(values)                    # a new Values object: evaluated again
        out = [b.evaluate(fresh) for b in batches]
    finally:
        compiled_model.ENABLED = old
    for b, (r0, (img0, fam0, Jp0, k0)), (r1, (img1, fam1, Jp1, k1)) in zip(batches, ref, out):
        x, y, _ = b.model.interior.correct(b.state(values), b.ccd, b.C)
        assert np.max(np.abs(r1 - r0)) <= RTOL * np.max(np.abs(np.stack([x, y])))
        for J0, J1 in zip(img0 + [Jp0], img1 + [Jp1]):
            assert J1.shape == J0.shape and J1.flags.c_contiguous
            assert np.max(np.abs(J1 - J0)) <= RTOL * np.max(np.abs(J0))
        assert fam0.keys() == fam1.keys() and k0 is None and k1 is None
        for f in fam0:
            assert (fam0[f] is None) == (fam1[f] is None)
            if fam0[f] is not None:
                assert np.max(np.abs(fam1[f] - fam0[f])) <= RTOL * np.max(np.abs(fam0[f]))


def test_point_table_bulk_read():
    """PointTable.at reads the points in bulk (gtsam.utilities.extractPoint3) once the first
    Values of a key set proved it gives the table's points; a Values with a Point3 or a
    3-vector outside the table is read key by key: always the points of the table's keys."""
    import gtsam
    from pbcal.factors.collinearity_factor import PointTable
    rng = np.random.default_rng(2)
    keys = [gtsam.symbol("p", i) for i in (5, 1, 9, 3)]
    table = PointTable(keys)

    def values_with(P, extra=()):
        v = gtsam.Values()
        v.insert(gtsam.symbol("x", 0), np.arange(6.0))
        for k, p in zip(keys, P):
            v.insert(k, gtsam.Point3(*p))
        for k, p in extra:
            v.insert(k, gtsam.Point3(*p))
        return v

    for extra in ((), ((gtsam.symbol("p", 2), (7.0, 8.0, 9.0)),), ((gtsam.symbol("a", 0), np.ones(3)),)):
        for _ in range(3):                              # the first Values checks, the later ones read in bulk
            P = rng.normal(size=(4, 3))
            assert np.array_equal(table.at(values_with(P, extra)), P)


def test_prepare_loads_what_an_evaluation_uses():
    """compiled_model.prepare() loads the kernels with the argument types of a real
    evaluation: the evaluation after it adds no compiled signature."""
    code = ("import sys; sys.path.insert(0, 'tests'); import numpy as np\n"
            "from pbcal.factors import compiled_model, model_kernels as mk\n"
            "from test_compiled_model import arc_model, observations\n"
            "from test_orbit_attitude import oa_state\n"
            "from pbcal.scenarios.prism import place_view\n"
            "nadir = place_view('nadir'); model, st = arc_model(nadir.camera, oa_state('OA-J2', nadir)[1])\n"
            "compiled_model.ENABLED = False; ccd, C, L, X = observations(model, st, n=20); compiled_model.ENABLED = True\n"
            "compiled_model.prepare(); n = [len(mk.arc_states.signatures), len(mk.oa_rows.signatures)]\n"
            "model.residuals(st, ccd, C, L, X, {'mounting': ()})\n"
            "print(n, [len(mk.arc_states.signatures), len(mk.oa_rows.signatures)])\n")
    out = _python(code).strip()
    assert out == "[1, 1] [1, 1]"
