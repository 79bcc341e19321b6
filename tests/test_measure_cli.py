"""`pbcal measure` and `pbcal experiments targets` from the command line: the round trip
(chips of the simulated calibration field -> measure -> run recovers the truth within its
covariance), chips that cannot be measured reported by name and left out, bad chips refused
with nothing written, outputs replaced only with --force and only when pbcal measure wrote them."""

import pbcal  # noqa: F401

import csv
import json
import warnings

import numpy as np
import pytest

from pbcal.graphs.cli import main
from pbcal.measure import min_chip_side
from pbcal.scenarios.chip_files import CHIP_COLUMNS, write_chip
from pbcal.scenarios.chips import ChipTarget, render_chip
from pbcal.scenarios.files import read_observations


def run(*argv):
    return main([*map(str, argv)])


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    d = tmp_path_factory.mktemp("chips") / "job"
    assert run("simulate", "prism-calibration", "--chips", "-o", d, "-q") == 0
    return d


def test_round_trip_recovers_the_truth(field):
    assert run("measure", field / "chips.csv", "-o", field / "measured.csv", "-q") == 0
    obs = read_observations(str(field / "measured.csv"))
    with open(field / "chips.csv") as f:
        listed = list(csv.DictReader(f))
    assert len(obs.point_ids) == len(listed) > 400                     # every chip measured
    assert 0.005 < float(np.median(obs.sigma_px)) < 0.1
    assert run("run", field / "job.toml", "-q", "--no-history") == 0
    r = json.loads((field / "result" / "results.json").read_text())
    t = json.loads((field / "truth.json").read_text())
    z = {k: (e["value"] - t[k]) / e["sigma"] for k, e in r["estimates"].items() if e["mode"] != "fixed"}
    assert len(z) >= 40 and {"interior.df", "interior.K1", "mounting.bX"} <= set(z)
    assert max(abs(v) for v in z.values()) < 4.0, sorted(z.items(), key=lambda kv: -abs(kv[1]))[:3]
    assert 0.4 < np.mean([v * v for v in z.values()]) < 1.8
    assert r["statistics"]["chi2_pass"]


def _chip_list(folder, rows):
    path = folder / "chips.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CHIP_COLUMNS)
        w.writerows(rows)
    return path


def _good(folder, name, rng, kind="circle", size=14.0, width=0.0, ext="tif", **render):
    side = min_chip_side(kind, size, width)
    c = (side - 1) / 2 + 0.3
    write_chip(folder / f"{name}.{ext}", render_chip(ChipTarget(kind, c, c - 0.2, size, width), (side, side), 50,
                                                     rng=rng, **render))
    return [f"{name}.{ext}", name, "img", 1, 1000 + c + 0.8, 2000 + c - 0.5, 1000, 2000, kind, size, width or ""]


def test_failed_chips_are_named_and_left_out(tmp_path, capsys):
    rng = np.random.default_rng(0)
    rows = [_good(tmp_path, "P1", rng), _good(tmp_path, "P2", rng, "cross", 28.0, 3.5, ext="png"),
            _good(tmp_path, "P3", rng, contrast=1e-3),                       # no target
            _good(tmp_path, "P4", rng, contrast=9e4)]                        # saturated
    out = tmp_path / "obs.csv"
    assert run("measure", _chip_list(tmp_path, rows), "-o", out) == 0
    err = capsys.readouterr().err
    assert "left out P3.tif (point P3, image img): no target" in err
    assert "left out P4.tif (point P4, image img): saturated" in err
    assert "measured 2 of 4 chip(s) (2 left out)" in err
    obs = read_observations(str(out))
    assert obs.point_ids == ["P1", "P2"] and list(obs.ccd) == [1, 1]
    assert abs(obs.C[0] - (1000 + (min_chip_side("circle", 14) - 1) / 2 + 0.3)) < 0.1
    assert run("measure", tmp_path / "chips.csv", "-o", out) == 2          # not replaced without --force
    assert "exists (use --force" in capsys.readouterr().err and len(read_observations(str(out)).point_ids) == 2


def test_force_replaces_only_an_observation_file_measure_wrote(tmp_path, capsys):
    """--force, as in the other commands, replaces what pbcal wrote: an observation file of
    pbcal measure (its header); a CSV of the user's, the chip list itself or a symbolic link stay."""
    rng = np.random.default_rng(5)
    lst = _chip_list(tmp_path, [_good(tmp_path, "P1", rng)])
    out = tmp_path / "obs.csv"
    assert run("measure", lst, "-o", out, "-q") == 0
    first = out.read_text()
    _chip_list(tmp_path, [_good(tmp_path, "P1", rng), _good(tmp_path, "P2", rng)])
    assert run("measure", lst, "-o", out, "-q", "--force") == 0
    assert read_observations(str(out)).point_ids == ["P1", "P2"] and out.read_text() != first
    mine = tmp_path / "mine.csv"
    mine.write_text("point_id,image_id,ccd,column,line,sigma_px\nA,img,1,1.0,2.0,0.5\n")   # a job's own file
    assert run("measure", lst, "-o", mine, "--force") == 2
    err = capsys.readouterr().err
    assert "is not a file pbcal measure wrote" in err and len(err.strip().splitlines()) == 1
    assert mine.read_text().startswith("point_id,image_id,ccd,column,line,sigma_px\nA,")
    (tmp_path / "link.csv").symlink_to(out)
    assert run("measure", lst, "-o", tmp_path / "link.csv", "--force") == 2
    assert run("measure", lst, "-o", lst, "--force") == 2 and "is an input of this command" in capsys.readouterr().err
    assert not list(tmp_path.glob(".tmp-*"))


def _bad_chip_message(tmp_path, capsys, name, write, size=14.0):
    rng = np.random.default_rng(1)
    rows = [_good(tmp_path, "ok", rng)]
    write(tmp_path / name)
    rows.append([name, "bad", "img", 1, 1010.0, 2010.0, 1000, 2000, "circle", size, ""])
    out = tmp_path / "obs.csv"
    assert run("measure", _chip_list(tmp_path, rows), "-o", out) == 2
    assert not out.exists() and not list(tmp_path.glob(".tmp-*"))             # nothing partial
    err = capsys.readouterr().err
    assert err.startswith("pbcal: error: ") and name in err and len(err.strip().splitlines()) == 1
    return err


def _write_empty_tiff(path):
    import tifffile
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                     # "writing zero-size array to nonconformant TIFF"
        tifffile.imwrite(path, np.zeros((0, 0), np.uint16))


def _write_truncated_png(path):
    side = min_chip_side("circle", 14)
    write_chip(path, np.random.default_rng(0).integers(0, 60000, (side, side)).astype(np.uint16))
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def test_bad_chips_refused_with_nothing_written(tmp_path, capsys):
    import tifffile
    side = min_chip_side("circle", 14)
    cases = {
        "corrupt.tif": (lambda p: p.write_bytes(b"II*\x00" + bytes(range(256)) * 3), "cannot read the image"),
        "empty.tif": (_write_empty_tiff, "is an empty chip (0 x 0 pixels)"),
        "truncated.png": (_write_truncated_png, "cannot read the image (corrupt, truncated or not a PNG file)"),
        "small.tif": (lambda p: tifffile.imwrite(p, np.full((20, 20), 500, np.uint16)), "smaller than its circle target"),
        "nan.tif": (lambda p: tifffile.imwrite(p, np.where(np.eye(side) > 0, np.nan, 500.0).astype(np.float32)),
                    f"has {side} NaN or infinite pixel(s)"),
        "onebit.png": (lambda p: __import__("imageio.v3").v3.imwrite(p, np.eye(side, dtype=bool)), "1-bit samples"),
        "int32.tif": (lambda p: tifffile.imwrite(p, np.full((side, side), 500, np.int32)), "int32 samples"),
        "colour.png": (lambda p: __import__("imageio.v3").v3.imwrite(p, np.zeros((side, side, 3), np.uint8)),
                       "has 3 bands"),
        "chip.jpg": (lambda p: p.write_bytes(b"x"), "unsupported image format '.jpg'"),
    }
    for name, (write, wanted) in cases.items():
        assert wanted in _bad_chip_message(tmp_path, capsys, name, write), name
        for f in tmp_path.iterdir():
            f.unlink()


def test_bad_chip_lists_and_options(tmp_path, capsys):
    rng = np.random.default_rng(2)
    row = _good(tmp_path, "ok", rng)
    lst = _chip_list(tmp_path, [row[:8] + ["L", 28.0, ""]])
    assert run("measure", lst, "-o", tmp_path / "o.csv") == 2
    assert "needs width_px" in capsys.readouterr().err
    lst = _chip_list(tmp_path, [row[:8] + ["L", 28.0, 3.5]])
    assert run("measure", lst, "-o", tmp_path / "o.csv", "--method", "centroid") == 2
    assert "line 2: method centroid does not measure L targets" in capsys.readouterr().err
    lst = _chip_list(tmp_path, [row])
    assert run("measure", lst, "-o", tmp_path / "o.csv", "--line-gsd-ratio", "0") == 2
    assert run("measure", lst, "-o", tmp_path / "nofolder" / "o.csv") == 2
    assert "does not exist" in capsys.readouterr().err
    assert run("measure", lst, "-o", lst) == 2                             # the list itself: exists
    assert not (tmp_path / "o.csv").exists()
    assert run("simulate", "strip", "--chips", "-o", tmp_path / "s") == 2
    assert "--chips applies to the prism-calibration scenario only" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_experiments_targets_command(tmp_path, monkeypatch):
    from pbcal.graphs.experiments import targets as te
    monkeypatch.setattr(te, "CASES", (("lines", "cross", (28,)),))
    monkeypatch.setattr(te, "SNRS", (50,))
    out = tmp_path / "t"
    assert run("experiments", "targets", "-o", out, "--n", "10", "-q") == 0
    with open(out / "targets.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], int(r["snr"]), float(r["size_px"])) for r in rows] == [("lines", 50, 28.0)]
    assert {"method", "snr", "size_px", "n", "bias_px", "rms_px", "mean_sigma_px"} <= set(rows[0])
    assert "Requirement: bias <= 0.05 px" in (out / "targets.md").read_text()
    assert run("experiments", "targets", "-o", out, "--n", "10", "-q") == 2       # exists: --force needed
    assert run("experiments", "targets", "-o", tmp_path / "u", "--n", "3") == 2


def test_every_option_has_help():
    from pbcal.graphs.cli import build_parser, experiments_parser
    subs = {}
    for parser, name in ((build_parser(), "measure"), (experiments_parser(), "targets")):
        action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        subs[name] = action.choices[name]
    for name, p in subs.items():
        opts = [a for a in p._actions if a.option_strings and a.dest != "help"]
        assert opts and all(a.help for a in opts), name
        assert "-o" in next(a for a in opts if a.dest == "out").option_strings
