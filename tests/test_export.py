"""``pbcal export RESULT --image ID --rpc PREFIX`` and ``pbcal locate RESULT --image ID``.

Independent reader: GDAL (``gdaltransform -rpc``, Debian package gdal-bin; CI's .ci/run
installs it; the GDAL tests FAIL when it is missing). GDAL finds PREFIX.RPB next to a dummy
1 x 1 GeoTIFF PREFIX.tif. GDAL pixel/line coordinates put (0, 0) at the outer corner of the
first pixel, so a pixel centre of the RPB's 0-based convention c is GDAL c + 0.5:

    GDAL x = pbcal C + 0.5 = vendor col - pixel_origin + 0.5   (rows likewise)

(pixel_origin 1 for the Pleiades DIMAP product, 0 for the simulated PRISM sensor).
Image-to-ground through GDAL: ``-to RPC_HEIGHT=h`` (every input point at ellipsoidal height
h), ``RPC_PIXEL_ERROR_THRESHOLD`` lowered from its 0.1 px default so that GDAL's iterative
inversion of the ground-to-image RPC converges far below a centimetre.
"""

import csv
import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pbcal.factors.frames import geodetic_to_ecef
from pbcal.graphs.cli import main
from pbcal.graphs.products.locate import locate, locate_inverse
from pbcal.scenarios.rpc import read_dimap_global_rfm, read_rpb

GDAL_OPTIONS = ["-to", "RPC_PIXEL_ERROR_THRESHOLD=1e-9", "-to", "RPC_MAX_ITERATIONS=100"]


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def _gdal(tool):
    exe = shutil.which(tool)
    if exe is None:
        pytest.fail(f"{tool} (GDAL) is not installed: apt-get install gdal-bin (CI's .ci/run installs it)")
    return exe


def _gdal_raster(prefix):
    """A 1 x 1 GeoTIFF PREFIX.tif, so that GDAL reads the RPC of PREFIX.RPB."""
    tif = f"{prefix}.tif"
    if not os.path.exists(tif):
        subprocess.run([_gdal("gdal_create"), "-q", "-of", "GTiff", "-outsize", "1", "1", "-bands", "1", tif],
                       check=True, capture_output=True)
    return tif


def _gdaltransform(prefix, points, *options):
    """gdaltransform -rpc of `points` (N, 2) through PREFIX.RPB; its first two output columns."""
    text = "".join(f"{float(a)!r} {float(b)!r}\n" for a, b in points)
    p = subprocess.run([_gdal("gdaltransform"), "-rpc", *GDAL_OPTIONS, *options, _gdal_raster(prefix)],
                       input=text, capture_output=True, text=True, check=True)
    out = np.array([[float(v) for v in line.split()[:2]] for line in p.stdout.splitlines() if line.strip()])
    assert out.shape == (len(points), 2), p.stdout + p.stderr
    return out


@pytest.fixture(scope="module")
def pleiades(simulated_job, tmp_path_factory):
    """The simulated Pleiades job solved, and its product image exported to out/P.RPB, P.XML."""
    base = tmp_path_factory.mktemp("export")
    d = simulated_job.copy("pleiades", base / "pleiades", solved=True)
    (base / "out").mkdir()
    prefix = base / "out" / "P"
    assert main(["export", str(d / "result"), "--image", "product", "--rpc", str(prefix), "-q"]) == 0
    return d, prefix


@pytest.fixture(scope="module")
def prism(simulated_job, tmp_path_factory):
    return simulated_job.copy("prism", tmp_path_factory.mktemp("export_prism") / "prism", solved=True)


def _heights(prefix):
    """Three heights inside the exported RPC's height range: low, middle, high."""
    r = read_rpb(f"{prefix}.RPB")
    return [r.h_off - 0.8 * r.h_scale, r.h_off, r.h_off + 0.8 * r.h_scale]


def _cli_locate(result, image, row, col, h, capsys, inverse=False):
    argv = ["locate", result, "--image", image, row, col, h, "--json"] + (["--inverse"] if inverse else [])
    rc, out, err = _run([str(a) for a in argv], capsys)
    assert rc == 0, err
    doc = json.loads(out)
    return [doc["row"], doc["col"]] if inverse else [doc["lon_deg"], doc["lat_deg"]]


def _metres(lon1, lat1, lon2, lat2, h):
    lon1, lat1, lon2, lat2, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float))
                                                      for a in (lon1, lat1, lon2, lat2, h)))
    return np.linalg.norm(geodetic_to_ecef(lon1, lat1, h) - geodetic_to_ecef(lon2, lat2, h), axis=-1)


def _image_size(product_xml):
    from pbcal.scenarios.readers import read_product
    p = read_product(product_xml)
    return p.n_lines, p.n_columns


def test_gdal_reads_the_rpb_and_agrees_with_locate_to_a_centimetre(pleiades, capsys):
    d, prefix = pleiades
    result = str(d / "result")
    n_lines, n_columns = _image_size(next(d.glob("PHRDIMAP_*.XML")))
    rows = np.linspace(1, n_lines, 4)                   # DIMAP 1-based pixel centres, edge to edge
    cols = np.linspace(1, n_columns, 4)
    R, K = (a.ravel() for a in np.meshgrid(rows, cols, indexing="ij"))
    worst = 0.0
    for h in _heights(prefix):
        gdal = _gdaltransform(prefix, np.c_[K - 1 + 0.5, R - 1 + 0.5], "-to", f"RPC_HEIGHT={float(h)!r}")
        ours = np.array([_cli_locate(result, "product", r, c, h, capsys) for r, c in zip(R, K)])
        dist = _metres(gdal[:, 0], gdal[:, 1], ours[:, 0], ours[:, 1], h)
        worst = max(worst, float(dist.max()))
    print(f"\nGDAL gdaltransform -rpc of {prefix}.RPB vs pbcal locate {result} --image product: "
          f"max {worst * 1000:.3f} mm over {R.size} pixels x 3 heights")
    assert worst < 0.01


def test_gdal_ground_to_image_agrees_with_locate_inverse(pleiades, capsys):
    d, prefix = pleiades
    result = str(d / "result")
    n_lines, n_columns = _image_size(next(d.glob("PHRDIMAP_*.XML")))
    R = np.array([1.0, n_lines / 3, n_lines])
    K = np.array([n_columns, 1.0, n_columns / 2])
    worst = 0.0
    for h in _heights(prefix):
        lon, lat = locate(result, R, K, np.full(3, h), image="product")
        gdal = _gdaltransform(prefix, np.c_[lon, lat], "-i", "-to", f"RPC_HEIGHT={float(h)!r}")
        ours = np.array([_cli_locate(result, "product", a, b, h, capsys, inverse=True) for a, b in zip(lon, lat)])
        np.testing.assert_allclose(ours, np.c_[R, K], atol=1e-4)           # the rigorous inverse round trip
        worst = max(worst, float(np.abs(gdal - 0.5 + 1 - ours[:, ::-1]).max()))
    print(f"\nGDAL gdaltransform -rpc -i vs pbcal locate --inverse: max {worst:.2e} px")
    assert worst < 0.01


def test_export_reports_the_fit_error_and_heights(pleiades, tmp_path, capsys):
    d, _ = pleiades
    rc, out, err = _run(["export", d / "result", "--image", "product", "--rpc", tmp_path / "Q"], capsys)
    assert rc == 0, err
    print(out)
    assert "heights" in out and "ground point(s) observed in the image" in out
    lines = [ln for ln in out.splitlines() if "max" in ln and "RMS" in ln]
    assert len(lines) == 2
    for ln in lines:
        fields = ln.split()
        mx, rms = float(fields[fields.index("max") + 1]), float(fields[fields.index("RMS") + 1])
        assert 0 <= rms <= mx < 1e-3
    assert sorted(os.listdir(tmp_path)) == ["Q.RPB", "Q.XML"]               # no temporary left behind
    rc, out, err = _run(["export", d / "result", "--image", "product", "--rpc", tmp_path / "H",
                         "--heights", "-100", "1500"], capsys)
    assert rc == 0, err
    assert "heights -100.0 .. 1500.0 m (ellipsoidal; --heights)" in out
    r = read_rpb(tmp_path / "H.RPB")
    assert (r.h_off, r.h_scale) == (700.0, 800.0)


def test_xml_is_dimap_and_reads_back(pleiades):
    d, prefix = pleiades
    root = ET.parse(f"{prefix}.XML").getroot()                             # well-formed
    assert root.tag == "PHR_Dimap_Document"
    assert root.find("Geoposition/Rational_Sensor_Model/Global_RFM/Direct_Model/F_LON") is not None
    xml = read_dimap_global_rfm(f"{prefix}.XML")                           # 1-based pixel centres
    rpb = read_rpb(f"{prefix}.RPB")                                        # 0-based
    n_lines, n_columns = _image_size(next(d.glob("PHRDIMAP_*.XML")))
    rng = np.random.default_rng(1)
    R, K = rng.uniform(1, n_lines, 40), rng.uniform(1, n_columns, 40)
    h = rng.uniform(rpb.h_off - rpb.h_scale, rpb.h_off + rpb.h_scale, 40)
    lon, lat = locate(str(d / "result"), R, K, h, image="product")
    lo, la = xml.image_to_ground(K - 1, R - 1, h)                           # the direct model, pbcal pixels
    assert _metres(lo, la, lon, lat, h).max() < 0.01
    np.testing.assert_allclose(np.r_[xml.ground_to_image(lon, lat, h)], np.r_[rpb.ground_to_image(lon, lat, h)],
                               atol=1e-8)
    np.testing.assert_allclose(np.r_[rpb.ground_to_image(lon, lat, h)], np.r_[K - 1, R - 1], atol=0.01)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _checkpoint_errors(result, image, ground_lonlat_h, capsys):
    """(pbcal locate of each checkpoint's observed pixel at its surveyed height) minus the
    surveyed point, east and north [m], against checkpoints.csv of the run."""
    obs = {(r["image_id"], r["point_id"]): r for r in _rows(os.path.join(result, "..", "observations.csv"))}
    rows = _rows(os.path.join(result, "checkpoints.csv"))
    assert rows
    worst = 0.0
    for r in rows:
        o = obs[(image, r["point_id"])]
        lon0, lat0, h = ground_lonlat_h[r["point_id"]]
        lon, lat = _cli_locate(result, image, o["line"], o["column"], h, capsys)
        p, q = np.radians(lat0), np.radians(lon0)
        east, north = np.array([-np.sin(q), np.cos(q), 0.0]), np.array([-np.sin(p) * np.cos(q),
                                                                          -np.sin(p) * np.sin(q), np.cos(p)])
        dX = geodetic_to_ecef(lon, lat, h) - geodetic_to_ecef(lon0, lat0, h)
        worst = max(worst, abs(float(dX @ east) - float(r["de_m"])), abs(float(dX @ north) - float(r["dn_m"])))
    return worst


def test_locate_result_is_the_run_in_the_products_pixels(pleiades, capsys):
    """The observation file is 1-based (pixel_origin = 1): a checkpoint's observed pixel
    located at its surveyed height misses the point by the run's own checkpoint error."""
    d, _ = pleiades
    ground = {r["point_id"]: (float(r["x"]), float(r["y"]), float(r["z"])) for r in _rows(d / "ground.csv")}
    assert _checkpoint_errors(str(d / "result"), "product", ground, capsys) < 0.01


def test_locate_result_of_a_simulated_sensor_is_zero_based(prism, tmp_path, capsys):
    from pyproj import Transformer
    result = str(prism / "result")
    t = Transformer.from_crs("EPSG:31982", "EPSG:4326", always_xy=True)     # the job's ground CRS
    ground = {}
    for r in _rows(prism / "ground.csv"):
        lon, lat = t.transform(float(r["x"]), float(r["y"]))
        ground[r["point_id"]] = (lon, lat, float(r["z"]))
    assert _checkpoint_errors(result, "nadir", ground, capsys) < 0.01
    lon, lat = _cli_locate(result, "nadir", 0, 0, 400.0, capsys)
    row, col = _cli_locate(result, "nadir", lon, lat, 400.0, capsys, inverse=True)
    assert abs(row) < 1e-4 and abs(col) < 1e-4
    # exported, GDAL's image-to-ground of the 0-based pixel (0, 0) is GDAL (0.5, 0.5)
    rc, out, err = _run(["export", result, "--image", "nadir", "--rpc", tmp_path / "N"], capsys)
    assert rc == 0 and "0-based" in out, err
    gdal = _gdaltransform(tmp_path / "N", [(0.5, 0.5)], "-to", "RPC_HEIGHT=400")
    assert _metres(gdal[0, 0], gdal[0, 1], lon, lat, 400.0) < 0.01


def test_locate_result_folder_refusals(pleiades, tmp_path, capsys):
    d, _ = pleiades
    result = str(d / "result")
    cases = [(["locate", result, "1", "1", "0"], "needs --image ID (the image to locate in; images: product)"),
             (["locate", result, "--image", "nope", "1", "1", "0"], "no image 'nope'; images: product"),
             (["locate", str(d / "job.toml"), "--image", "product", "1", "1", "0"], "--image needs a result folder"),
             (["locate", str(tmp_path / "none"), "--image", "product", "1", "1", "0"], "no such result folder"),
             (["locate", result, "--image", "product", "0", "1", "0"], "outside the image")]
    for argv, message in cases:
        rc, out, err = _run(argv, capsys)
        assert rc == 2 and message in err, (argv, err)
    # negative values with --image ID: a negative height is a value, not an option
    lon, lat = _cli_locate(result, "product", 10, 20, -50, capsys)
    assert (lon, lat) == tuple(_cli_locate(result, "product", 10, 20, -5e1, capsys))
    assert np.isfinite(lon) and np.isfinite(lat)


def test_export_refusals(pleiades, tmp_path, capsys):
    d, prefix = pleiades
    result = d / "result"
    damaged = tmp_path / "damaged"
    shutil.copytree(result, damaged)
    (damaged / "results.json").write_text('{"run": {"job_file": ')
    (tmp_path / "E.XML").write_text("mine")
    (tmp_path / "dir.RPB").mkdir()
    F = tmp_path / "F"

    def argv(folder=result, image="product", rpc=F, *extra):
        return ["export", folder, "--image", image, "--rpc", rpc, *extra]

    cases = [(argv(result, "nope"), "no image 'nope'; images: product"),
             (argv(tmp_path / "missing"), "no such result folder"),
             (argv(tmp_path), "no results.json (not a pbcal result folder)"),
             (argv(damaged), "damaged, not a results document"),
             (argv(result, "product", prefix), f"{prefix}.RPB: exists; pass --force to replace it"),
             (argv(result, "product", tmp_path / "E"), f"{tmp_path / 'E.XML'}: exists; pass --force"),
             (argv(result, "product", tmp_path / "dir", "--force"), "exists and is not a regular file"),
             (argv(result, "product", tmp_path / "nofolder" / "P"), "does not exist"),
             (argv(result, "product", F, "--heights", "500", "100"), "--heights: MAX must exceed MIN"),
             (argv(result, "product", F, "--heights", "0", "1e6"), "outside the physical range")]
    before = sorted(os.listdir(tmp_path))
    for args, message in cases:
        rc, out, err = _run(args, capsys)
        assert rc == 2 and message in err, (args, err)
        assert sorted(os.listdir(tmp_path)) == before          # nothing written
    assert (tmp_path / "E.XML").read_text() == "mine"
    # --force replaces only an earlier export of pbcal (its DIMAP profile), atomically; never another file
    rc, out, err = _run(["export", result, "--image", "product", "--rpc", tmp_path / "E", "--force", "-q"], capsys)
    assert rc == 2 and "E.XML: exists and is not part of an RPC that pbcal export wrote" in err, err
    assert (tmp_path / "E.XML").read_text() == "mine" and sorted(os.listdir(tmp_path)) == before
    os.remove(tmp_path / "E.XML")
    (tmp_path / "E.RPB").write_text("a vendor's RPB")
    rc, out, err = _run(["export", result, "--image", "product", "--rpc", tmp_path / "E", "--force", "-q"], capsys)
    assert rc == 2 and "E.RPB: exists and is not part of an RPC that pbcal export wrote" in err, err
    os.remove(tmp_path / "E.RPB")
    for force in ((), ("--force",)):
        rc, out, err = _run(["export", result, "--image", "product", "--rpc", tmp_path / "E", *force, "-q"], capsys)
        assert rc == 0 and out == "", err
    assert ET.parse(tmp_path / "E.XML").getroot().tag == "PHR_Dimap_Document"
    assert sorted(os.listdir(tmp_path)) == sorted(set(before) | {"E.RPB", "E.XML"})


def test_export_help_and_console_script(pleiades, tmp_path):
    d, _ = pleiades
    p = subprocess.run([sys.executable, "-m", "pbcal.graphs.cli", "export", "--help"], capture_output=True, text=True)
    assert p.returncode == 0 and "--rpc PREFIX" in p.stdout and "--heights MIN MAX" in p.stdout
    p = subprocess.run([sys.executable, "-m", "pbcal.graphs.cli", "export", str(d / "result"), "--image", "x",
                        "--rpc", str(tmp_path / "P")], capture_output=True, text=True)
    assert p.returncode == 2 and "no image 'x'" in p.stderr and "Traceback" not in p.stderr


def test_export_writes_both_files_or_neither(pleiades, tmp_path, capsys, monkeypatch):
    d, _ = pleiades
    import pbcal.graphs.products.export as export
    real = export.atomic_write_text
    calls = []

    def failing(path, text, create_folder=True):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(28, "No space left on device", path)
        return real(path, text, create_folder=create_folder)

    monkeypatch.setattr(export, "atomic_write_text", failing)
    rc, out, err = _run(["export", d / "result", "--image", "product", "--rpc", tmp_path / "P"], capsys)
    assert rc == 2 and "No space left on device" in err
    assert os.listdir(tmp_path) == []
    monkeypatch.setattr(export, "atomic_write_text", real)
    # --rpc PREFIX.RPB names the same prefix
    rc, out, err = _run(["export", d / "result", "--image", "product", "--rpc", tmp_path / "P.RPB", "-q"], capsys)
    assert rc == 0 and sorted(os.listdir(tmp_path)) == ["P.RPB", "P.XML"], err


def test_locate_reads_its_own_exported_dimap_rpc(simulated_job, tmp_path, capsys):
    """pbcal locate on the DIMAP XML that pbcal export wrote (an RPC without a sensor model):
    1-based pixels, the same ground as the RPB and the solved model to a centimetre."""
    d = simulated_job.copy("pleiades", tmp_path / "pl", solved=True)
    rc, _, err = _run(["export", d / "result", "--image", "product", "--rpc", tmp_path / "P", "-q"], capsys)
    assert rc == 0, err

    def lonlat(*argv):
        rc, out, err = _run(["locate", "--json", *argv], capsys)
        assert rc == 0, err
        doc = json.loads(out)
        return np.array([doc["lon_deg"], doc["lat_deg"]])
    xml, solved = lonlat(tmp_path / "P.XML", 1000, 2000, 500), lonlat(d / "result", "--image", "product", 1000, 2000, 500)
    rpb = lonlat(tmp_path / "P.RPB", 999, 1999, 500)                  # RPB: 0-based
    assert np.abs(xml - solved).max() < 1e-7 and np.abs(rpb - solved).max() < 1e-7   # deg: ~1 cm
