"""Parameter identity (graphs.adjustment.keys): labels made by block_label only, read back by
parse_label only, with the free-string ids of job files; results.json and the history keep
kind, owner, ccd and band beside each label."""

import json
import sqlite3

import numpy as np
import pytest

from pbcal.graphs.adjustment.keys import Label, block_label, interior_key, parameter_label, parse_label
from pbcal.graphs.cli import main
from pbcal.scenarios.manifest import refresh_manifest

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


def test_awkward_camera_and_arc_ids_through_a_strip_run(simulated_job, tmp_path):
    """A strip job (3 cameras, one arc: every camera and arc block shows its owner) whose camera,
    arc and image ids hold '.', '[', ']' and blanks runs; every label of results.json reads
    back to its stored kind and owner, the report re-renders, and a joint prior of a camera
    block named by such a label enters the graph."""
    import dataclasses

    from pbcal.graphs.adjustment.assembler import assemble
    from pbcal.graphs.jobs import load_job
    d = simulated_job.copy("strip", tmp_path / "strip")
    cameras = {"forward": "fw.d]", "nadir": "cam.a [1]", "backward": "[b.w]"}
    job = (d / "job.toml").read_text()
    for old, new in cameras.items():
        job = job.replace(f'name = "{old}"', f"name = {json.dumps(new)}").replace(
            f'camera = "{old}"', f"camera = {json.dumps(new)}")
    job = job.replace('name = "pass"', 'name = "arc.1 [x]"').replace('arc = "pass"', 'arc = "arc.1 [x]"')
    (d / "job.toml").write_text(job)
    _rename_images(d, {"nadir0": "img.1", "backward1": "b.1]"})
    assert run("run", d / "job.toml", "-q") == 0
    doc = json.loads((d / "result" / "results.json").read_text())
    est = doc["estimates"]
    assert est["interior[cam.a [1]].df"]["owner"] == "cam.a [1]" and est["interior[cam.a [1]].df"]["kind"] == "interior"
    assert est["orbit[arc.1 [x]].X0"]["owner"] == "arc.1 [x]" and est["attitude[b.1]].pitch0"]["owner"] == "b.1]"
    for label, e in est.items():
        p = parse_label(label)
        assert (p.kind, p.owner, p.ccd, p.band) == (e["kind"], e["owner"], e["ccd"], e["band"])
    assert run("report", d / "result", "-q") == 0 and "interior[cam.a [1]].df" in (d / "result" / "report.md").read_text()

    loaded = load_job(d / "job.toml")
    names = ["interior[cam.a [1]].df", "interior[fw.d]].df"]
    adj = dataclasses.replace(loaded.adjustment, joint_priors=[(names, [0.0, 0.0], np.diag([1e-8, 1e-8]))])
    asm = assemble(adj)
    cams = [c.name for c in adj.cameras]
    joint = [asm.priors.at(i) for i in range(asm.priors.size()) if len(asm.priors.at(i).keys()) == 2]
    assert [sorted(f.keys()) for f in joint] == [sorted(interior_key(cams.index(n)) for n in ("cam.a [1]", "fw.d]"))]
    assert joint[0].dim() == 2


def test_result_folders_of_earlier_versions_stay_readable(simulated_job, tmp_path, capsys):
    """results.json written before it kept kind, owner, ccd and band: the identities come from
    the labels (owner null where the label shows none), pbcal report re-renders; an estimate
    with some of the four and not all is damaged."""
    from pbcal.graphs.output.result_folder import read_results
    d = simulated_job.copy("strip", tmp_path / "strip", solved=True) / "result"
    doc = json.loads((d / "results.json").read_text())
    for e in doc["estimates"].values():
        for k in ("kind", "owner", "ccd", "band"):
            del e[k]
    (d / "results.json").write_text(json.dumps(doc))
    refresh_manifest(str(d), ["results.json"])               # as the earlier version wrote it
    est = read_results(str(d))["estimates"]
    assert {k: est["interior[nadir].df"][k] for k in ("kind", "owner", "ccd", "band")} == {
        "kind": "interior", "owner": "nadir", "ccd": None, "band": None}
    assert run("report", d, "-q") == 0
    doc["estimates"]["interior[nadir].df"].update(owner="nadir", ccd=None, band=None)
    (d / "results.json").write_text(json.dumps(doc))
    assert run("report", d, "-q") == 2
    assert "damaged: missing 'estimates.interior[nadir].df.kind'" in capsys.readouterr().err


def test_an_image_id_with_outer_blanks_is_refused(simulated_job, tmp_path, capsys):
    """Observation CSV values are read stripped, so ' right' could never be matched: refused
    by name (it once let pbcal match write a CSV that pbcal run refused)."""
    d = simulated_job.copy("strip", tmp_path / "strip")
    job = (d / "job.toml").read_text()
    (d / "job.toml").write_text(job.replace('id = "nadir0"', 'id = " nadir0"', 1))
    assert run("run", d / "job.toml", "-q") == 2
    err = capsys.readouterr().err
    assert "id: ' nadir0' begins or ends with blanks" in err and err.count("\n") == 1
