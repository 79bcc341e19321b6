"""Monte-Carlo consistency: NEES per block, parallel == serial, Dask LocalCluster."""

import numpy as np
import pytest

from pbcal.graphs.experiments import montecarlo as M
from pbcal.graphs.experiments.uncertainty_runs import CONSISTENCY_COLUMNS, write_consistency


def _same(a, b):
    assert [t.seed for t in a] == [t.seed for t in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.error, y.error)
        assert x.nees == y.nees


def test_nees_band():
    lo, hi = M.nees_band(100, 6)
    assert lo < 6 < hi and hi - lo < 3


def test_parallel_equals_serial(tmp_path):
    seeds = range(3)
    serial = M.consistency(seeds, "prism:ON1", workers=1)
    parallel = M.consistency(seeds, "prism:ON1", workers=2)
    _same(serial, parallel)
    path = write_consistency(str(tmp_path), M.consistency_table(serial))
    lines = open(path).read().splitlines()
    assert lines[0] == ",".join(CONSISTENCY_COLUMNS) and len(lines) == 3      # trajectory, attitude


def test_dask_local_cluster_equals_serial():
    import distributed          # a test dependency (pyproject [test])
    seeds = range(3)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        on_dask = M.consistency(seeds, "prism:ON1", scheduler=client)
    _same(M.consistency(seeds, "prism:ON1", workers=1), on_dask)


def test_field_nees_per_block_inside_band():
    """Calibration field (platform = trajectory[pass*], attitude[pass*], interior, CCD,
    mounting blocks): mean NEES per block inside the 99 % band (few seeds here; the
    report gives >= 100)."""
    trials = M.consistency(range(12), "field", workers=2)
    rows = M.consistency_table(trials)
    for r in rows:
        print(f"{r['block']:18s} dof {r['dof']} mean NEES {r['mean_nees']:6.2f} "
              f"band [{r['lower']:.2f}, {r['upper']:.2f}] {'inside' if r['inside'] else 'OUTSIDE'}")
    assert sum(r["inside"] for r in rows) >= len(rows) - 1


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown Monte-Carlo scenario"):
        M.scenario_function("moon")
