"""Atomic files: `atomic_write_text` (and `atomic_write_bytes`, for binary files such as
GeoTIFF chips) writes to a temporary file in the same folder (``.tmp-XXXXXXXX<name>``) and
renames it over the target, so that a file appears complete or not at all; `atomic_create_text` does the same for a file that must not exist yet, and never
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


def _temporary(folder: str, path: str, text: str | bytes) -> str:
    """The temporary file (.tmp-XXXXXXXX<name> in `folder`) holding `text` (a str as UTF-8,
    no newline translation; bytes as they are) with the permissions of a new file; removed
    again if writing fails.
    An OSError names `path`, the file the user asked for, not the temporary one."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, path) from None
    try:
        with (os.fdopen(fd, "wb") if isinstance(text, bytes) else
              os.fdopen(fd, "w", encoding="utf-8", newline="")) as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def atomic_write_text(path, text, create_folder=True):
    """Write `text` to `path` (UTF-8, no newline translation; bytes as they are) atomically;
    without `create_folder` a missing folder is an error (OSError)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if create_folder:
        os.makedirs(folder, exist_ok=True)
    tmp = _temporary(folder, path, text)
    try:
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data, create_folder=True):
    """Write the bytes `data` to `path` atomically (atomic_write_text)."""
    atomic_write_text(path, bytes(data), create_folder)


def atomic_create_text(path, text):
    """Write `text` to the new file `path` atomically; FileExistsError if `path` exists (it
    is never replaced). The folder must exist."""
    path = os.fspath(path)
    tmp = _temporary(os.path.dirname(os.path.abspath(path)), path, text)
    try:
        os.link(tmp, path)
    finally:
        os.unlink(tmp)


# ---------------------------------------------------------------------------- manifest
