"""Invalid strip and product jobs: every new kind and field, refused with exit 2, a message
naming the problem, and nothing written."""

import copy
import tomllib

import pytest

from pbcal.graphs.cli import main
from pbcal.graphs.jobs.write import toml_text


@pytest.fixture(scope="module")
def jobs(simulated_job, tmp_path_factory):
    base = tmp_path_factory.mktemp("kinds")
    for name in ("strip", "pleiades"):
        simulated_job.copy(name, base / name)
    return {n: (base / n, tomllib.loads((base / n / "job.toml").read_text())) for n in ("strip", "pleiades")}


def refused(jobs, which, edit, message, capsys, extra_files=None, named="bad.toml"):
    folder, doc = jobs[which]
    d = copy.deepcopy(doc)
    edit(d)
    path = folder / "bad.toml"
    path.write_text(toml_text(d))
    for name, text in (extra_files or {}).items():
        (folder / name).write_text(text)
    before = sorted(p.name for p in folder.iterdir())
    capsys.readouterr()
    code = main(["run", str(path), "-o", str(folder / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("pbcal: error: ") and str(folder / named) in err and message in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in folder.iterdir()) == before          # nothing written


def _img(d, k=0):
    return d["images"][k]


CASES = {
    "unknown builtin sensor": ("strip", lambda d: d["cameras"][0].update(sensor={"builtin": "prism-side"}),
                               "unknown sensor 'prism-side'"),
    "duplicate camera": ("strip", lambda d: d["cameras"][1].update(name=d["cameras"][0]["name"]),
                         "duplicate camera name"),
    "image of unknown camera": ("strip", lambda d: _img(d).update(camera="side"), "unknown camera 'side'"),
    "arc and platform": ("strip", lambda d: _img(d).update(platform="OA-J2"), "takes its trajectory from the arc"),
    "unknown arc": ("strip", lambda d: _img(d).update(arc="other"), "unknown arc 'other'"),
    "t_first outside the arc": ("strip", lambda d: _img(d).update(t_first_s=5000.0), "lies outside arc pass's span"),
    "t_first missing": ("strip", lambda d: _img(d).pop("t_first_s"), "images[0].t_first_s: missing key"),
    "epoch state length": ("strip", lambda d: d["arcs"][0].update(epoch_state=[1.0, 2.0, 3.0]),
                           "arcs[0].epoch_state: must have 6 numbers"),
    "epoch state not an orbit": ("strip", lambda d: d["arcs"][0].update(epoch_state=[1e3, 0, 0, 0, 7.5e3, 0]),
                                 "not on an orbit"),
    "arc span without epoch": ("strip", lambda d: d["arcs"][0].update(span_s=[10.0, 100.0]),
                               "must contain the epoch"),
    "unused arc": ("strip", lambda d: d["arcs"].append({**d["arcs"][0], "name": "spare"}), "spare have no image"),
    "sensor and cameras": ("strip", lambda d: d.update(sensor={"builtin": "prism-nadir"}), "not both"),
    "attitude value missing": ("strip", lambda d: _img(d)["parameters"]["roll0"].pop("value"),
                               "needs a value for every orbit-attitude parameter; missing roll0"),
    "unknown attitude parameter": ("strip", lambda d: _img(d)["parameters"].update(roll9="free"),
                                   "images[0].parameters.roll9"),
    "unknown robust kernel": ("strip", lambda d: d["solver"].update(robust="lorentz"),
                              "unknown robust kernel 'lorentz'"),
    "robust constant not positive": ("strip", lambda d: d["solver"].update(robust={"kernel": "huber", "c": -1.0}),
                                     "solver.robust.c: must be positive"),
    "camera missing with several": ("strip", lambda d: _img(d).pop("camera"), "several cameras"),
    "ccd out of range": ("strip", lambda d: d["cameras"][0].update(ccd9={"a0": "free"}), "cameras[0].ccd9"),
    "unknown interior parameter": ("strip", lambda d: d["cameras"][0]["interior"].update(f2="free"),
                                   "cameras[0].interior.f2: unknown parameter"),
    "no source": ("strip", lambda d: [_img(d).pop(k) for k in ("arc", "t_first_s")], "needs a source"),
    "arcs in an orientation job": ("pleiades", lambda d: d.update(arcs=[{"name": "a"}]), "belong to strip jobs"),
    "product not found": ("pleiades", lambda d: _img(d).update(product="missing.XML"), "file not found"),
    "product not a product": ("pleiades", lambda d: _img(d).update(product="ground.csv"),
                              "cannot read the product"),
    "product and platform": ("pleiades", lambda d: _img(d).update(platform="K1"),
                             "takes its geometry from the product"),
    "unknown correction": ("pleiades", lambda d: _img(d)["corrections"].update(shear="free"), "unknown key(s) shear"),
    "unknown attitude correction": ("pleiades", lambda d: _img(d)["corrections"]["attitude"].update(rol="free"),
                                    "corrections.attitude.rol: unknown parameter"),
    "weighted scale without sigma": ("pleiades",
                                     lambda d: _img(d)["corrections"]["focal_plane"].update(across_scale="weighted"),
                                     "needs a sigma"),
    "tau_ref far outside": ("pleiades", lambda d: _img(d)["corrections"].update(tau_ref_s=1e4), "far outside"),
    "camera blocks of a look-angle product": ("pleiades", lambda d: _img(d).update(camera={"interior": {}}),
                                              "look angles"),
    "corrections without product": ("strip", lambda d: _img(d).update(corrections={}),
                                    "corrections apply to product images only"),
    "image without camera or product": ("pleiades", lambda d: d["images"].__setitem__(
        0, {"id": "product", "platform": "OA-J2", "parameters": {}}), "only product images bring their own camera"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_invalid_job(case, jobs, capsys):
    which, edit, message = CASES[case]
    refused(jobs, which, edit, message, capsys)


def test_product_observation_on_a_second_ccd(jobs, capsys):
    folder, _ = jobs["pleiades"]
    rows = (folder / "observations.csv").read_text().splitlines()
    head, first = rows[0], rows[1].split(",")
    first[2] = "1"
    refused(jobs, "pleiades", lambda d: d["observations"][0].update(file="obs2.csv"), "unknown CCD 1", capsys,
            {"obs2.csv": "\n".join([head, ",".join(first), *rows[2:]]) + "\n"}, named="obs2.csv, line 2")


def test_strip_without_datum(jobs, capsys):
    def fix_all(d):
        d["ground_control"][0]["file"] = "checks.csv"
        for c in d["cameras"]:
            c.pop("interior", None)
        for a in d["arcs"]:
            a["parameters"] = {}
        for im in d["images"]:
            for v in im["parameters"].values():
                v.update(mode="free")
                v.pop("sigma", None)
    folder, _ = jobs["strip"]
    checks = (folder / "ground.csv").read_text().replace(",GCP", ",checkpoint")
    refused(jobs, "strip", fix_all, "no GCP and no weighted parameter", capsys, {"checks.csv": checks})


def test_observation_file_listed_twice(jobs, capsys):
    refused(jobs, "strip", lambda d: d["observations"].append(dict(d["observations"][0])), "is listed twice",
            capsys)


def test_job_file_that_is_not_a_regular_file(tmp_path, capsys):
    assert main(["run", "/dev/zero", "-o", str(tmp_path / "out"), "-q"]) == 2
    assert "not a regular file" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_product_that_is_a_folder(jobs, capsys):
    refused(jobs, "pleiades", lambda d: d["images"][0].update(product="."), "is not a regular file", capsys)


def test_prior_sigma_outside_sanity_range(jobs, capsys):
    refused(jobs, "strip", lambda d: d["images"][0]["parameters"]["roll0"].update(sigma=1e-300),
            "roll0.sigma: 1e-300 is outside the sanity range", capsys)


def test_sensor_definition_outside_sanity_range(jobs, capsys):
    sensor = {"name": "CAM", "focal_length_m": 1e300, "pixel_size_m": 7.1e-6, "line_period_s": 3.7e-4, "lines": 16000,
              "mosaic": {"ccds": 4, "detectors": 4992, "overlap": 32, "image_columns": 14496}}
    refused(jobs, "strip", lambda d: d["cameras"][0].update(sensor=sensor),
            "cameras[0].sensor.focal_length_m: 1e+300 is outside the sanity range", capsys)


def test_robust_constant_outside_range(jobs, capsys):
    refused(jobs, "strip", lambda d: d["solver"].update(robust={"kernel": "huber", "c": 1e-12}),
            "solver.robust.c: 1e-12 is outside", capsys)


def test_unused_camera(jobs, capsys):
    refused(jobs, "strip", lambda d: d["cameras"].append({**d["cameras"][0], "name": "spare"}),
            "camera(s) spare have no image", capsys)


def test_export_never_replaces_a_job_input(jobs, capsys):
    folder, _ = jobs["pleiades"]
    assert main(["run", str(folder / "job.toml"), "-q", "--force"]) == 0
    product = next(folder.glob("PHRDIMAP_*.XML"))
    before = product.read_bytes()
    capsys.readouterr()
    code = main(["export", str(folder / "result"), "--image", "product", "--rpc", str(product.with_suffix("")),
                 "--force", "-q"])
    assert code == 2 and "the solved model was read from this file" in capsys.readouterr().err
    assert product.read_bytes() == before
