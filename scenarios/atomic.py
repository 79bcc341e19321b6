"""Atomic files: `atomic_write_text` writes to a temporary file in the same folder
(``.tmp-XXXXXXXX<name>``) and renames it over the target, so that a file appears complete or
not at all; `atomic_create_text` does the same for a file that must not exist yet, and never
replaces one (the temporary file is hard-linked to the target, which fails if the target
exists, even one created meanwhile by another process). Whole folders: scenarios.outputs (with their manifests, scenarios.manifest).
Files are not fsync'ed: the guarantee holds for killed processes, not for power loss.
"""

import os
import tempfile


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path, text, create_folder=True):
    """Write `text` to `path` (UTF-8, no newline translation) atomically; without
    `create_folder` a missing folder is an error (OSError)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if create_folder:
        os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_create_text(path, text):
    """Write `text` to the new file `path` atomically; FileExistsError if `path` exists (it
    is never replaced). The folder must exist."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.link(tmp, path)
    finally:
        os.unlink(tmp)


# ---------------------------------------------------------------------------- manifest
