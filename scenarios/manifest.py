"""Manifests of the folders pbcal writes as a whole (``.pbcal-manifest.json``): the kind of
folder (the command that wrote it: run, simulate, analyze, experiments, orient), the pbcal
version, the UTC date and every file with its size and sha256. scenarios.outputs replaces
only a folder whose manifest accounts for every file in it, and one holding a file edited
since (`edited_files`: another size or sha256) only when asked twice (--force --force).
"""

import datetime
import hashlib
import json
import os

from pbcal import __version__

from .atomic import atomic_write_text

MANIFEST = ".pbcal-manifest.json"
PARTIAL = ".pbcal-partial"          # marks a temporary folder of scenarios.outputs; never in a manifest
MANIFEST_FORMAT = 1


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def manifest_entries(folder, names=None):
    """{relative path ('/'-separated): {size, sha256}} of the files under `folder` but its
    manifest (or of `names`)."""
    if names is None:
        names = [os.path.relpath(os.path.join(root, f), folder).replace(os.sep, "/")
                 for root, _, files in os.walk(folder) for f in files]
        names = sorted(n for n in names if n not in (MANIFEST, PARTIAL))
    return {n: {"size": os.path.getsize(os.path.join(folder, n)), "sha256": _sha256(os.path.join(folder, n))}
            for n in names}


def write_manifest(folder, kind, detail=""):
    """Write `folder`'s manifest listing every file now in it; `kind` is the command that
    wrote it (run, simulate, experiments), `detail` e.g. the scenario."""
    doc = {"pbcal_manifest": MANIFEST_FORMAT, "kind": kind,
           "written_by": " ".join(filter(None, ("pbcal", __version__, kind, detail))),
           "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "files": manifest_entries(folder)}
    _dump_manifest(folder, doc)


def _dump_manifest(folder, doc):
    atomic_write_text(os.path.join(folder, MANIFEST), json.dumps(doc, indent=1) + "\n")


def read_manifest(folder):
    """The manifest document of `folder`, or None when it has none or it is not a valid
    pbcal manifest."""
    try:
        with open(os.path.join(folder, MANIFEST), encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, ValueError, RecursionError):       # RecursionError: nested too deeply to be a manifest
        return None
    if not isinstance(doc, dict) or doc.get("pbcal_manifest") != MANIFEST_FORMAT:
        return None
    files = doc.get("files")
    ok = isinstance(doc.get("kind"), str) and isinstance(files, dict)
    return doc if ok and all(isinstance(v, dict) for v in files.values()) else None


def verify_manifest(folder):
    """Problems (list of text, empty when complete) of a pbcal folder: no valid manifest, a
    listed file missing or with another size or sha256."""
    doc = read_manifest(folder)
    if doc is None:
        return [f"no valid {MANIFEST}"]
    missing = [name for name in doc["files"] if not os.path.isfile(os.path.join(folder, name))]
    return [f"{name} missing" for name in missing] + [f"{name} differs from the manifest"
                                                      for name in edited_files(folder, doc)]


def edited_files(folder, doc=None):
    """The files of `folder`'s manifest (`doc`, read if not given) that are there with another
    size or sha256 than pbcal wrote: edited since (none without a valid manifest). A file in a
    pbcal folder nested inside (one with its own manifest, e.g. the result folder of an orient
    folder) is judged by that folder's manifest, which pbcal report refreshes."""
    doc = read_manifest(folder) if doc is None else doc
    files = (doc or {"files": {}})["files"]
    nested = {d for n in files for d in _parents(n) if read_manifest(os.path.join(folder, d)) is not None}
    nested = sorted(d for d in nested if not any(d.startswith(o + "/") for o in nested))     # the outermost
    out = [f"{d}/{n}" for d in nested for n in edited_files(os.path.join(folder, d))]
    for name, e in files.items():
        path = os.path.join(folder, name)
        if any(name.startswith(d + "/") for d in nested):
            continue
        if os.path.isfile(path) and (os.path.getsize(path) != e.get("size") or _sha256(path) != e.get("sha256")):
            out.append(name)
    return out


def _parents(name):
    """The folders of a manifest name ('a/b/c' -> 'a', 'a/b')."""
    parts = name.split("/")[:-1]
    return ["/".join(parts[:i + 1]) for i in range(len(parts))]


def refresh_manifest(folder, names):
    """Record the new size and sha256 of `names` in `folder`'s manifest after pbcal rewrote
    them in place (pbcal report); a folder without a manifest is left as it is."""
    doc = read_manifest(folder)
    if doc is not None:
        doc["files"].update(manifest_entries(folder, names))
        _dump_manifest(folder, doc)
