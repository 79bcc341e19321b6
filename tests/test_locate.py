"""``pbcal locate``: pixel <-> ground for real products, in each product's pixel convention."""

import json

import numpy as np
import pytest

from pbcal.graphs.cli import build_parser, main
from pbcal.graphs.products.locate import locate, locate_inverse
from pbcal.scenarios.readers.pleiades import read_pleiades
from pbcal.scenarios.readers.worldview import read_worldview
from pbcal.scenarios.rpc import write_rpb

from realdata import PLEIADES, REAL  # noqa: E402
WV1 = REAL / "worldview" / "WV1.XML"


def _run(argv, capsys):
    """The subcommand in process through pbcal's main (ValueError -> exit 2); its stdout and
    stderr together."""
    code = main(argv)
    captured = capsys.readouterr()
    return code, (captured.out + captured.err).strip()


def test_pleiades_locate_matches_vendor_rpc_and_round_trips():
    path = PLEIADES[0]
    im = read_pleiades(path)
    row = np.array([1.0, 24913.5, 49826.0, 1000.0])       # 1-based pixel centres
    col = np.array([1.0, 19976.0, 39951.0, 30000.25])
    h = np.array([160.0, 200.0, 240.0, 0.0])
    lon, lat = locate(path, row, col, h)
    lon_r, lat_r = im.rpc.evaluate_direct(col, row, h)  # the vendor's own direct model, its pixels
    d = np.max(np.abs(np.r_[lon - lon_r, lat - lat_r])) * 111e3
    r2, c2 = locate_inverse(path, lon, lat, h)
    print(f"\nPleiades locate vs vendor RPC direct model: max {d * 100:.2f} cm; round trip "
          f"{np.abs(np.r_[r2 - row, c2 - col]).max():.1e} px")
    assert d < 0.05
    np.testing.assert_allclose(np.r_[r2, c2], np.r_[row, col], atol=1e-6)
    c_v, r_v = im.rpc.evaluate_inverse(lon, lat, h)     # vendor ground-to-image, 1-based
    assert np.abs(np.r_[c_v - col, r_v - row]).max() < 0.02
    assert isinstance(locate(path, 1.0, 1.0, 200.0)[0], float)


def test_worldview_and_rpb_are_zero_based(tmp_path):
    im = read_worldview(WV1)
    lon, lat = locate(WV1, 0.0, 0.0, im.rpc.h_off)                   # first pixel centre
    c, r = im.rpc.evaluate_inverse(lon, lat, im.rpc.h_off)           # vendor RPB, 0-based
    assert abs(c[0]) < 0.3 and abs(r[0]) < 0.3
    rpb = tmp_path / "wv.RPB"
    write_rpb(im.rpc, rpb)                                           # RPB text: RPC evaluation
    row, col = locate_inverse(rpb, lon, lat, im.rpc.h_off)
    assert abs(row - r[0]) < 1e-6 and abs(col - c[0]) < 1e-6
    lon2, lat2 = locate(rpb, row, col, im.rpc.h_off)
    assert abs(lon2 - lon) < 1e-9 and abs(lat2 - lat) < 1e-9


def test_cli_in_process(capsys):
    path = str(PLEIADES[0])
    code, out = _run(["locate", path, "100", "200", "180", "--json"], capsys)
    assert code == 0
    lon, lat = (json.loads(out)[k] for k in ("lon_deg", "lat_deg"))
    code, out = _run(["locate", path, "--inverse", f"{lon!r}", f"{lat!r}", "180", "--json"], capsys)
    assert code == 0
    row, col = (json.loads(out)[k] for k in ("row", "col"))
    assert abs(row - 100) < 1e-5 and abs(col - 200) < 1e-5
    code, out = _run(["locate", path, "0", "-5000", "180"], capsys)   # outside the image
    assert code == 2 and out.startswith("pbcal: error: ") and "outside the image" in out and "\n" not in out
    code, out = _run(["locate", path, "--inverse", "57.3", "95", "0"], capsys)
    assert code == 2 and "latitude" in out
    code, out = _run(["locate", "/nonexistent.XML", "1", "1", "0"], capsys)
    assert code == 2 and "/nonexistent.XML: cannot read" in out
    with pytest.raises(SystemExit) as e:                             # argparse: not a number
        _run(["locate", path, "1", "x", "0"], capsys)
    assert e.value.code == 2


def test_help_states_pixel_conventions(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["locate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "1-based" in text and "0-based" in text and "--inverse" in text
