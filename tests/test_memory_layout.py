"""The compact holders of a large run (issue 25, the memory of a large run; bench/memory.py):
each holds what the dict or per-observation array it replaced held, looked up the same way,
with the memory the layout promises (one copy of a group's observations, a broadcast for a
value shared by every observation, no name list per point until one is looked up)."""

import gtsam
import numpy as np
import pytest

from pbcal.factors import compiled_model
from pbcal.factors.collinearity_factor import PointTable
from pbcal.graphs.adjustment.optimizer import KeyDimensions, key_dimensions
from pbcal.graphs.adjustment.solve import ParameterNames


def test_group_holds_its_members_observations_once(strip_assembly):
    """After an ArcImages evaluation every member's CCD, column, line and point-table rows
    are views of the group's one concatenation, with the values the member had; evaluating
    again gives the same residuals."""
    batches = [b for _, b, _ in strip_assembly.batches]
    before = [tuple(np.array(getattr(b, a)) for a in ("ccd", "C", "L", "table_rows")) for b in batches]
    old = compiled_model.ENABLED
    try:
        compiled_model.ENABLED = True
        r0 = [b.residuals(gtsam.Values(strip_assembly.values)).copy() for b in batches]
        r1 = [b.residuals(gtsam.Values(strip_assembly.values)) for b in batches]
    finally:
        compiled_model.ENABLED = old
    groups = {id(b.group): b.group for b in batches}
    assert None not in groups.values()
    for g in groups.values():
        _, ccd, C, L, rows = g._rows
        for b in g.members:
            for mine, whole in ((b.ccd, ccd), (b.C, C), (b.L, L), (b.table_rows, rows)):
                assert mine.base is whole and np.shares_memory(mine, whole)
            assert b.selector["ccd"] is b.ccd
    for b, kept, a, c in zip(batches, before, r0, r1):
        for x, y in zip(kept, (b.ccd, b.C, b.L, b.table_rows)):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a, c)


def test_shared_values_are_broadcasts(strip_assembly):
    """A single-band image measured at one sigma holds its band, pixel size, sigma and read
    masks as read-only broadcasts (stride 0) of the values a per-observation array held."""
    _, b, _ = strip_assembly.batches[0]
    n = b.C.size
    for name, arr, value in (("band", b.band, 0), ("pixel_size", b.pixel_size, b.model.camera.pixel_size),
                             ("reads ccd", b.reads["ccd"], True), ("reads band", b.reads["band"], False)):
        assert arr.shape == (n,) and arr.strides == (0,) and not arr.flags.writeable, name
        assert np.all(arr == value), name
    assert b.sigma.strides == (0,) and b.sigma[0] > 0
    assert b.selector["band"] is b.band


def test_uneven_sigmas_stay_per_observation():
    """Observations with different sigmas keep one sigma each (no broadcast)."""
    from test_factor_batch import setup_batch
    from pbcal.factors.collinearity_factor import ImageObservations
    model, _, batch, _, _, (ccd, C, L, _) = setup_batch()
    sigma = np.linspace(1.0, 2.0, C.size) * 7.1e-6
    other = ImageObservations(model, {**batch.blocks, "ccd": batch.family_blocks["ccd"]}, ccd, C, L,
                              batch.point_keys, sigma)
    np.testing.assert_array_equal(other.sigma, sigma)
    assert other.sigma.strides == (8,)


def test_point_table_rows_by_binary_search():
    """PointTable.rows gives the row of each key in the order the table was given, for
    unsorted keys; a key it does not hold is a KeyError."""
    keys = [gtsam.symbol("P", i) for i in (7, 2, 9, 4)] + [gtsam.symbol("Q", 1)]
    table = PointTable(keys)
    ask = [keys[3], keys[0], keys[4], keys[3]]
    np.testing.assert_array_equal(table.rows(ask), [3, 0, 4, 3])
    with pytest.raises(KeyError):
        table.rows([gtsam.symbol("P", 3)])
    with pytest.raises(KeyError):
        PointTable([]).rows([keys[0]])


def test_key_dimensions_is_the_dict_it_replaced():
    """key_dimensions(values): the {key: dimension} of every variable, in the Values' key
    order, equal to the dict; unknown keys (and numpy keys) looked up like a dict's."""
    v = gtsam.Values()
    v.insert(gtsam.symbol("x", 3), np.zeros(6))
    v.insert(gtsam.symbol("P", 1), gtsam.Point3(1.0, 2.0, 3.0))
    v.insert(gtsam.symbol("a", 0), np.zeros(9))
    dims = key_dimensions(v)
    ref = {k: v.zeroVectors().at(k).size for k in v.keys()}
    assert isinstance(dims, KeyDimensions)
    assert dims == ref and list(dims) == list(ref) and list(dims.values()) == list(ref.values())
    assert list(dims.items()) == list(ref.items()) and sum(dims.values()) == 18 and len(dims) == 3
    assert dims[np.uint64(gtsam.symbol("x", 3))] == 6 and gtsam.symbol("P", 1) in dims
    assert gtsam.symbol("P", 2) not in dims and -1 not in dims and 2 ** 70 not in dims
    with pytest.raises(KeyError):
        dims[gtsam.symbol("b", 0)]


@pytest.mark.parametrize("by_id", [True, False])
def test_parameter_names_are_the_dict_they_replaced(by_id):
    """ParameterNames: the non-point names, then <point id>.X/Y/Z (or <key name>.X/Y/Z for
    points given by key only), equal to the dict solve used to build; a point's names are
    made when looked up (no per-point inverse before the first look-up of a point)."""
    nonpoint = {gtsam.symbol("a", 0): ["a0.roll0", "a0.pitch0"]}
    keys = [gtsam.symbol("P", n) for n in range(3)]
    ids = {"T7": keys[0], "G1": keys[1], "T2": keys[2]}
    names = ParameterNames(nonpoint, ids if by_id else keys)
    label = {k: p for p, k in ids.items()} if by_id else {k: f"P{n}" for n, k in enumerate(keys)}
    ref = {**nonpoint, **{k: [f"{label[k]}.{a}" for a in "XYZ"] for k in keys}}
    if by_id:
        assert names._ids is None                       # nothing per point made yet
        assert names[gtsam.symbol("a", 0)] == nonpoint[gtsam.symbol("a", 0)] and names._ids is None
    assert dict(names) == ref and list(names) == list(ref) and len(names) == 4
    with pytest.raises(KeyError):
        names[gtsam.symbol("P", 5)]


def test_group_windows_give_the_whole_group_evaluation(strip_assembly, monkeypatch):
    """ArcImages evaluates a batch with the members after it up to WINDOW_ROWS observations
    (at least the batch): windows of any size give each batch the residuals and Jacobians of
    one pass over the whole group, and a window never exceeds its bound unless it is one batch."""
    batches = [b for _, b, _ in strip_assembly.batches]
    old = compiled_model.ENABLED
    try:
        compiled_model.ENABLED = True
        whole = []
        for b in batches:
            r, (img, _, Jp, _) = b.evaluate(gtsam.Values(strip_assembly.values))
            whole.append((r.copy(), [J.copy() for J in img + [Jp]]))
            b.release_jacobians()
        sizes = [b.C.size for b in batches]
        for rows in (1, min(sizes) + 1, max(sizes) * 2):
            monkeypatch.setattr(type(batches[0].group), "WINDOW_ROWS", rows)
            values = gtsam.Values(strip_assembly.values)
            for b, (r0, J0) in zip(batches, whole):
                a, e = b.group.window(b)
                n = sum(m.C.size for m in b.group.members[a:e])
                assert b.group.members[a] is b and (n <= rows or e == a + 1)
                r, (img, _, Jp, _) = b.evaluate(values)
                np.testing.assert_array_equal(r, r0)
                for x, y in zip(img + [Jp], J0):
                    np.testing.assert_array_equal(x, y)
                np.testing.assert_array_equal(b.residuals(gtsam.Values(values)), r0)
    finally:
        compiled_model.ENABLED = old
