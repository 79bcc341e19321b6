"""Input files are regular files: `open_input` is the ``open()`` of every reader of an input
pbcal is given (observation, ground, chip-list and points CSVs, product metadata, images,
RPCs, DEMs).

A FIFO without a writer blocks ``open()`` for ever, a device yields endless bytes, and a
socket cannot be opened: each is refused by name (NotRegularFile, a ValueError: exit code 2)
before anything is read. The file is opened non-blocking and checked on the descriptor
(fstat), so that no FIFO can hang the open and no path swapped between a check and the open
can slip through; reads then block as usual. Job files (jobs.schema.parse_document), the
history (history.store) and results.json (output.result_folder) check the same with
os.path.isfile before they are opened.
"""

import errno
import os
import stat
from typing import IO, Any

_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class NotRegularFile(ValueError):
    """An input path that names a FIFO, a device or a socket, not a regular file."""

    def __init__(self, path: str | os.PathLike[str], kind: str) -> None:
        self.path = os.fspath(path)
        super().__init__(f"{self.path}: is {kind}, not a regular file; pbcal reads its inputs from regular files only")


def _refuse(path: str | os.PathLike[str], mode: int) -> None:
    """NotRegularFile for a stat mode that is neither a regular file nor a folder."""
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), os.fspath(path))
    if not stat.S_ISREG(mode):
        raise NotRegularFile(path, next((k for test, k in _KINDS if test(mode)), "not a file"))


def open_input(path: str | os.PathLike[str], mode: str = "rb", **kw: Any) -> IO[Any]:
    """`path` opened for reading like ``open(path, mode, **kw)`` when it is a regular file
    (a symbolic link to one included). A FIFO, device or socket: NotRegularFile, nothing
    read; a folder: IsADirectoryError and a missing file FileNotFoundError, as from open()."""
    if "r" not in mode or any(c in mode for c in "wax+"):
        raise ValueError(f"open_input reads; mode {mode!r} writes")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ENXIO and os.path.exists(path):       # a socket: it cannot be opened
            _refuse(path, os.stat(path).st_mode)
        raise
    try:
        _refuse(path, os.fstat(fd).st_mode)
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return open(fd, mode, **kw)
