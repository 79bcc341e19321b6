"""Atomic outputs: a file or a whole folder appears complete or not at all.

Files are written to a temporary file in the same folder and renamed over the target;
folders are filled under a temporary name next to the target and renamed into place (an
existing target is moved aside first and removed only after the rename). Both get the
usual permissions (0666 / 0777 less the umask) rather than mkstemp's private ones.
"""

import contextlib
import os
import shutil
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


@contextlib.contextmanager
def atomic_folder(folder):
    """Context manager yielding a temporary folder that replaces `folder` on success; on
    an error the temporary folder is removed and `folder` is left as it was."""
    folder = os.path.abspath(os.fspath(folder))
    parent = os.path.dirname(folder)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(folder)}.tmp-")
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if os.path.exists(folder):
            old = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(folder)}.old-")
            os.rename(folder, os.path.join(old, "previous"))
        os.rename(tmp, folder)
        if old:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
