"""Parameter identity (graphs.adjustment.keys): labels made by block_label only, read back by
parse_label only, with the free-string ids of job files; results.json and the history keep
kind, owner, ccd and band beside each label."""

import json
import sqlite3

import numpy as np
import pytest

from pbcal.graphs.adjustment.keys import Label, block_label, parameter_label, parse_label
from pbcal.graphs.cli import main

AWKWARD = ["img.1", "cam.a [1]", "a]b", "[x]", "a.b]c[d", " spaced  id ", "", "pass0"]


def run(*argv):
    return main([*map(str, argv)])


@pytest.mark.parametrize("owner", AWKWARD)
@pytest.mark.parametrize("kind, ccd, band", [("attitude", None, None), ("ccd", 3, None), ("jitter", 12, None),
                                             ("band", None, "NIR"), ("band", None, "N.I]R"),
                                             ("focal_plane_correction", None, None)])
def test_parse_label_round_trips_block_label(owner, kind, ccd, band):
    for show in (True, False):
        label = parameter_label(block_label(kind, owner, show, ccd, band), "yaw1")
        p = parse_label(label)
        assert p == Label(kind, owner if show else None, ccd, band, "yaw1")
        assert parameter_label(p.block, p.name) == label


def test_parse_label_reads_from_the_right():
    assert parse_label("attitude[img.1].yaw1") == Label("attitude", "img.1", None, None, "yaw1")
    assert parse_label("ccd1[cam.a].a0") == Label("ccd", "cam.a", 1, None, "a0")
    assert parse_label("ccd2.b0") == Label("ccd", None, 2, None, "b0")
    assert parse_label("band_NIR[nadir].shift_x") == Label("band", "nadir", None, "NIR", "shift_x")
    for bad in ("interior", "interior.", "ccd1[cam.a", "Interior.K1", "ccd1[a].b]"):
        with pytest.raises(ValueError, match="not a parameter label"):
            parse_label(bad)


def test_band_names_that_labels_cannot_hold_are_refused(tmp_path):
    from pbcal.graphs.jobs.schema import Doc, JobError, _band_name
    with pytest.raises(JobError, match=r"sensor.bands\[0\].name.*no '\['"):
        _band_name(Doc(str(tmp_path / "job.toml")), "N[IR", "sensor.bands[0].name")


def _rename_images(folder, names):
    """The simulated calibration job of `folder` with its image ids renamed ({old: new})."""
    job = (folder / "job.toml").read_text()
    obs = (folder / "observations.csv").read_text().splitlines()
    for old, new in names.items():
        job = job.replace(f'id = "{old}"', f"id = {json.dumps(new)}")
    head, rows = obs[0].split(","), [r.split(",") for r in obs[1:]]
    col = head.index("image_id")
    for r in rows:
        r[col] = names.get(r[col], r[col])
    (folder / "job.toml").write_text(job)
    (folder / "observations.csv").write_text("\n".join(",".join(r) for r in [head, *rows]) + "\n")


def test_awkward_ids_from_the_job_file_to_the_history_and_back(tmp_path):
    """A calibration job whose image ids hold '.', '[', ']' and blanks runs, is recorded, and a
    second job takes its joint priors from that record; results.json carries the identities."""
    from pbcal.graphs.history.store import History
    from pbcal.graphs.jobs import load_job
    d, db = tmp_path / "cal", tmp_path / "h.sqlite"
    assert run("simulate", "prism-calibration", "-o", d, "-q") == 0
    names = {"pass0": "img.1", "pass1": "cam.a [1]"}
    _rename_images(d, names)
    assert run("run", d / "job.toml", "-q", "--history", db) == 0
    doc = json.loads((d / "result" / "results.json").read_text())
    est = doc["estimates"]
    assert {k: est["attitude[img.1].yaw1"][k] for k in ("kind", "owner", "ccd", "band")} == {
        "kind": "attitude", "owner": "img.1", "ccd": None, "band": None}
    assert est["trajectory[cam.a [1]].X0"]["owner"] == "cam.a [1]"
    assert est["ccd2.b0"]["kind"] == "ccd" and est["ccd2.b0"]["ccd"] == 2
    assert est["interior.K1"]["kind"] == "interior" and isinstance(est["interior.K1"]["owner"], str)
    for label, e in est.items():
        p = parse_label(label)
        assert (p.kind, p.ccd, p.band) == (e["kind"], e["ccd"], e["band"]) and p.owner in (None, e["owner"])

    rec = History(str(db)).get_run(doc["run"]["sensor"])
    assert rec["parameters"] and all(rec["identity"][n]["kind"] in ("interior", "ccd", "mounting")
                                     for n in rec["parameters"])
    assert not any("[" in n for n in rec["parameters"])                 # image blocks are not kept

    (d / "again.toml").write_text((d / "job.toml").read_text().replace('folder = "result"', 'folder = "again"')
                                  + '\n[priors]\nfrom_history = "latest"\n')
    loaded = load_job(d / "again.toml", history=str(db))
    (joint, mean, cov), = loaded.adjustment.joint_priors
    idx = [rec["parameters"].index(n) for n in joint]
    np.testing.assert_allclose(mean, np.asarray(rec["values"])[idx], rtol=0)
    np.testing.assert_allclose(cov, np.asarray(rec["covariance"])[np.ix_(idx, idx)], rtol=1e-12)
    assert run("run", d / "again.toml", "-q", "--history", db) == 0
    again = json.loads((d / "again" / "results.json").read_text())
    assert again["run"]["priors"]["run"] == rec["id"] and "attitude[img.1].yaw1" in again["estimates"]
    with sqlite3.connect(db) as con:
        kinds = {r[0] for r in con.execute("SELECT DISTINCT kind FROM estimates")}
    assert kinds == {"interior", "ccd", "mounting"}
