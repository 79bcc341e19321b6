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


# ---------------------------------------------------------------------------- named arguments, a file of points

def test_named_arguments_are_the_positional_form(capsys):
    """--line/--column/--height (and --lon/--lat/--height) name what ROW COL HEIGHT (LON LAT
    HEIGHT with --inverse) give: the same point, the same output."""
    path = str(PLEIADES[0])
    _, positional = _run(["locate", path, "100", "200", "180", "--json"], capsys)
    code, named = _run(["locate", path, "--column", "200", "--line", "100", "--height", "180", "--json"], capsys)
    assert code == 0 and named == positional
    doc = json.loads(named)
    code, inverse = _run(["locate", path, "--lon", repr(doc["lon_deg"]), "--lat", repr(doc["lat_deg"]), "--height",
                          "180", "--json"], capsys)
    back = json.loads(inverse)
    assert code == 0 and back["direction"] == "ground-to-image"
    assert (back["row"], back["col"]) == pytest.approx((100, 200), abs=1e-5)
    _, old = _run(["locate", path, "--inverse", repr(doc["lon_deg"]), repr(doc["lat_deg"]), "180", "--json"], capsys)
    assert old == inverse


@pytest.mark.parametrize("argv, message", [
    (["--column", "200", "--height", "180"], "missing --line"),
    (["--column", "200", "--line", "100"], "missing --height"),
    ([], "give the pixel (--column C --line L --height H), the ground point (--lon LON --lat LAT --height H)"),
    (["100", "200"], "the positional form takes 3 values"),
    (["100", "200", "180", "--height", "5"], "either as ROW COL HEIGHT or with the named options"),
    (["--column", "1", "--lon", "57", "--lat", "22", "--height", "0"], "exclude each other"),
    (["--inverse", "--column", "1", "--line", "1", "--height", "0"], "--inverse applies to the positional form"),
    (["100", "200", "180", "-o", "x.csv"], "-o/--out and --force go with --points"),
    (["--points", "p.csv"], "give -o OUT.csv"),
    (["--points", "p.csv", "-o", "o.csv", "--json"], "drop --json")])
def test_one_form_at_a_time(argv, message, capsys):
    code, out = _run(["locate", str(PLEIADES[0]), *argv], capsys)
    assert code == 2 and out.startswith("pbcal: error: locate") and message in out and "\n" not in out


def _write(path, text):
    path.write_text(text)
    return str(path)


def test_a_file_of_points_both_ways(tmp_path, capsys):
    """--points: every row located as the one-point form locates it, the product read once;
    the output (point_id, column, line, lon_deg, lat_deg, height_m) read back the other way
    gives the pixels again."""
    import csv
    path = str(PLEIADES[0])
    line, col, h = np.array([100.0, 24913.5, 3000.25]), np.array([200.0, 19976.0, 1.0]), np.array([180.0, -50.0, 0.0])
    pts = _write(tmp_path / "pix.csv", "point_id,line,column,height_m\n" + "".join(
        f"{p},{float(a)!r},{float(b)!r},{float(c)!r}\n" for p, a, b, c in zip(("A", "", "C"), line, col, h)))
    out = tmp_path / "ground.csv"
    code, text = _run(["locate", path, "--points", pts, "-o", str(out)], capsys)
    assert code == 0 and "located 3 point(s)" in text
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["point_id", "column", "line", "lon_deg", "lat_deg", "height_m"]
    assert [r["point_id"] for r in rows] == ["A", "2", "C"]                # no id: the row's number
    lon, lat = locate(path, line, col, h)
    assert np.array([[float(r["lon_deg"]), float(r["lat_deg"])] for r in rows]) == pytest.approx(np.c_[lon, lat],
                                                                                                  abs=1e-12)
    ground = _write(tmp_path / "lonlat.csv", "lon_deg,lat_deg,height_m\n" + "".join(
        f"{r['lon_deg']},{r['lat_deg']},{r['height_m']}\n" for r in rows))
    code, _ = _run(["locate", path, "--points", ground, "-o", str(tmp_path / "pix_back.csv")], capsys)
    back = list(csv.DictReader((tmp_path / "pix_back.csv").open()))
    assert code == 0 and np.array([[float(r["line"]), float(r["column"])] for r in back]) == pytest.approx(
        np.c_[line, col], abs=1e-5)


def test_a_file_of_points_names_each_bad_row_and_writes_nothing(tmp_path, capsys):
    path = str(PLEIADES[0])
    pts = _write(tmp_path / "p.csv", "column,line,height_m\n200,100,180\n200,x,180\n1e9,5,0\n200,100,1e9\n200,100\n")
    out = tmp_path / "o.csv"
    code, text = _run(["locate", path, "--points", pts, "-o", str(out)], capsys)
    lines = text.splitlines()
    assert code == 2 and not out.exists() and not list(tmp_path.glob(".tmp-*"))
    assert [m.split(": ")[1] for m in lines[:-1]] == [f"{pts}, line {n}" for n in (3, 4, 5, 6)]
    assert "must be numbers" in lines[0] and "outside the image" in lines[1] and "physical range" in lines[2]
    assert "wrong number of fields" in lines[3]
    assert lines[-1] == f"pbcal: error: {pts}: 4 row(s) cannot be located (listed above); nothing written"
    swapped = _write(tmp_path / "g.csv", "lon_deg,lat_deg,height_m\n22.03,57.35,100\n57.3,95,0\n")
    code, text = _run(["locate", path, "--points", swapped, "-o", str(out)], capsys)
    assert code == 2 and "line 2: ground point (lon 22.03, lat 57.35) lies" in text and "look swapped" in text
    assert "line 3: latitude 95 deg is outside [-90, 90]" in text and not out.exists()
    code, text = _run(["locate", path, "--points", _write(tmp_path / "h.csv", "x,y,z\n1,2,3\n"), "-o", str(out)],
                      capsys)
    assert code == 2 and "the header must hold column, line, height_m" in text and "\n" not in text


def test_a_file_of_points_replaces_only_its_own_output(tmp_path, capsys):
    path = str(PLEIADES[0])
    pts = _write(tmp_path / "p.csv", "column,line,height_m\n200,100,180\n")
    out = tmp_path / "o.csv"
    assert _run(["locate", path, "--points", pts, "-o", str(out)], capsys)[0] == 0
    first = out.read_text()
    code, text = _run(["locate", path, "--points", pts, "-o", str(out)], capsys)
    assert code == 2 and "exists (use --force" in text and out.read_text() == first
    _write(tmp_path / "p.csv", "column,line,height_m\n300,100,180\n")
    assert _run(["locate", path, "--points", pts, "-o", str(out), "--force"], capsys)[0] == 0
    assert out.read_text() != first and out.read_text().startswith("point_id,column,line,lon_deg")
    code, text = _run(["locate", path, "--points", pts, "-o", pts, "--force"], capsys)     # its own input
    assert code == 2 and "is an input of this command" in text and (tmp_path / "p.csv").read_text().startswith("col")
    mine = _write(tmp_path / "mine.csv", "id,lon,lat\n1,2,3\n")
    code, text = _run(["locate", path, "--points", pts, "-o", mine, "--force"], capsys)
    assert code == 2 and "is not a file pbcal locate wrote" in text and (tmp_path / "mine.csv").read_text() == "id,lon,lat\n1,2,3\n"


def test_a_missing_image_lists_the_images_of_the_result(simulated_job, tmp_path, capsys):
    result = simulated_job.copy("strip", tmp_path / "strip", solved=True) / "result"
    ids = json.loads((result / "results.json").read_text())["run"]["images"]
    code, text = _run(["locate", str(result), "--column", "10", "--line", "10", "--height", "0"], capsys)
    assert len(ids) == 6 and code == 2 and text.endswith(f"needs --image ID (the image to locate in; images: "
                                                         f"{', '.join(ids)})")
    code, text = _run(["locate", str(result), "--image", ids[1], "--column", "10", "--line", "10", "--height", "0"],
                      capsys)
    assert code == 0 and text.startswith("lon_deg=")
