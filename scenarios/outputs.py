"""Safe output folders: a folder appears complete or not at all, and pbcal replaces only
what it wrote itself (files: scenarios.atomic; manifests: scenarios.manifest).

Folders (`atomic_folder`) are filled under a temporary name next to the target
(``.NAME.tmp-XXXXXXXX``), given a manifest (``.pbcal-manifest.json``: the kind of folder,
i.e. the command that wrote it, run, simulate or experiments; the pbcal version, the UTC
date and every file with its size and sha256) and then swapped into place in one atomic
step (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere the old folder is first moved into
``.NAME.old-XXXXXXXX``). A folder therefore either holds pbcal's complete output with its
manifest or holds what it held before. Both temporary folders carry pbcal's marker file
(``.pbcal-partial``, removed from the new folder after its manifest is written): a non-empty
folder of that name without the marker or a manifest is not pbcal's and is never touched.

What may be replaced (`check_replaceable`), checked before any work and again just before
the swap; every refusal is an `OutputRefused` (a ValueError) naming the path and the reason,
and nothing is touched:
- a missing path or an empty folder: always;
- a folder of the same kind whose manifest accounts for every file in it (pbcal's own
  leftovers of interrupted runs count as listed): only with ``force``, and a listed file whose
  size or sha256 differs from the manifest (the user edited it since pbcal wrote it) only
  with ``force`` of 2 or more (``--force --force``);
- never: a file, a symbolic link, a folder without a manifest, of another kind, or holding
  any other file (a pbcal folder of its own nested inside included: `simulate --force` does
  not delete the results of the job), the root folder, the home folder or the current
  folder or a folder containing them, a path that is or contains one of the ``protect``
  paths (a job file and its inputs), a folder in which another pbcal process is writing.

One writer at a time (`reserve_output`): an exclusive ``flock`` on ``.NAME.lock`` next to
the target is taken before the work starts and held until the new folder is in place; a
second process asking for the same target gets `OutputBusy` at once. A lock file is born
holding ``pbcal PID`` (created by a hard link, never empty); any other file of that name is not
pbcal's and the target is refused. Holding the lock, the leftovers of killed runs of this
target only (``.NAME.tmp-*``, ``.NAME.old-*`` carrying pbcal's marker) are removed and
reported; a previous folder that a killed run had moved aside but not yet replaced is put
back first. A run that fails or is interrupted (SIGINT, SIGTERM) does the same, silently,
before it drops the lock: its own temporaries go even when the signal landed between the
creation of a temporary folder and the code that guards it (the window a test signalling at
the folder's first appearance hit). Nothing of another name in the parent folder is touched.
Files are not fsync'ed: the guarantees hold for killed processes, not for power loss.
"""

import contextlib
import ctypes
import errno
import fcntl
import os
import re
import shutil
import sys
import tempfile
import time

from .atomic import _umask, atomic_create_text, atomic_write_text
from .manifest import MANIFEST, PARTIAL, edited_files, read_manifest, write_manifest

_RANDOM = r"[a-z0-9_]{8}"                       # tempfile's random part
_LEFTOVER = re.compile(rf"^\.(?P<name>.+)\.(?P<kind>tmp|old)-{_RANDOM}$")   # a folder's temporary / old copy
_LOCK = re.compile(r"^\.(?P<name>.+)\.lock$")                                # a folder's lock file
_TEMP_FILE = re.compile(rf"^\.tmp-{_RANDOM}(?P<name>.+)$")                   # atomic_write_text's temporary of NAME
_LOCK_TEXT = b"pbcal "                                                     # a lock file's content: pbcal PID
_HELD = {}                                      # real target path -> its _Reservation (this process)


class OutputRefused(ValueError):
    """pbcal refuses to write or replace an output path; the message names it and says why."""

    def __init__(self, path, reason):
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason}")


class OutputBusy(OutputRefused):
    """Another live pbcal process is writing the same output."""


# ---------------------------------------------------------------------------- what may be replaced

_LOCK_CONTENT = re.compile(rb"pbcal [0-9]{1,10}\n")          # the whole of a lock file as pbcal writes it


def _is_pbcal_lock(path):
    """`path` is a regular file holding exactly ``pbcal PID`` and a line break, a lock file as
    pbcal writes it (anything more, e.g. a line a user added, makes it not pbcal's)."""
    if os.path.islink(path):
        return False
    try:
        with open(path, "rb") as f:
            return _LOCK_CONTENT.fullmatch(f.read(32)) is not None
    except OSError:
        return False


def _is_leftover(path):
    """`path` (named ``.NAME.tmp-*`` or ``.NAME.old-*``) is a temporary folder pbcal made: a
    real folder holding pbcal's marker, a valid manifest (a new folder killed just before its
    rename) or nothing (killed before the marker was written: removing it loses nothing)."""
    if os.path.islink(path) or not os.path.isdir(path):
        return False
    try:
        empty = not os.listdir(path)
    except OSError:
        return False
    return empty or os.path.isfile(os.path.join(path, PARTIAL)) or read_manifest(path) is not None


def _is_lock_temporary(path, name):
    """`path` is the temporary of target `name`'s lock file that a killed _take_lock left
    (``.tmp-XXXXXXXX.NAME.lock``, a regular file empty or holding ``pbcal PID``)."""
    base = os.path.basename(path)
    if not ((t := _TEMP_FILE.match(base)) and t["name"] == f".{name}.lock") or os.path.islink(path):
        return False
    try:
        with open(path, "rb") as f:
            return f.read(len(_LOCK_TEXT)) in (b"", _LOCK_TEXT)
    except OSError:
        return False


def _temporary_folder(parent, name, kind):
    """A new ``.NAME.KIND-XXXXXXXX`` folder in `parent` (KIND tmp or old) holding pbcal's marker."""
    path = tempfile.mkdtemp(dir=parent, prefix=f".{name}.{kind}-")
    with open(os.path.join(path, PARTIAL), "w", encoding="utf-8") as f:
        f.write("a temporary folder of pbcal; removed by its next run\n")
    return path


def _is_locked(path):
    """A live process holds the lock file `path` (probed by taking and dropping it)."""
    try:
        with open(path, "rb") as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        pass
    return False


def _foreign(folder, listed, prefix=""):
    """(files not written by pbcal, locks held by live processes) under `folder`, relative
    paths; `listed` are the manifest's names relative to the manifest's folder."""
    foreign, busy = [], []
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError as exc:
        return [f"{prefix} (unreadable: {exc.strerror})"], busy
    for e in entries:
        rel = prefix + e.name
        if rel == MANIFEST or rel in listed:
            if e.is_symlink() or not e.is_file():
                foreign.append(rel)
            continue
        if e.is_symlink():
            foreign.append(rel)
        elif e.is_dir():
            if any(n.startswith(rel + "/") for n in listed):
                f, b = _foreign(e.path, listed, rel + "/")
            elif (nested := read_manifest(e.path)) is not None:       # pbcal's, but not this folder's
                f, b = [f"{rel}/, a pbcal {nested.get('kind')} folder"], []
            elif (m := _LEFTOVER.match(e.name)) and _is_leftover(e.path) and m["kind"] == "old" and \
                    os.path.isdir(f"{e.path}/previous"):
                f, b = [f"{rel}/, a folder an interrupted run moved aside"], []     # put back by a run of it
            elif m and _is_leftover(e.path):               # a killed run's partial copy: pbcal's own
                f, b = [], []
            else:
                f, b = [rel + "/"], []
            foreign += f
            busy += b
        elif (lk := _LOCK.match(e.name)) and e.is_file() and _is_pbcal_lock(e.path):
            if _is_locked(e.path):
                busy.append(rel)
            elif prefix + lk["name"] not in listed:
                foreign.append(rel)         # a stale lock is pbcal's only as the lock of a listed entry
        elif not ((t := _TEMP_FILE.match(e.name)) and e.is_file() and prefix + t["name"] in listed):
            foreign.append(rel)     # a temporary of a listed file (a killed pbcal report) is pbcal's
    return foreign, busy


def _inside(path, folder):
    """`path` is `folder` or lies under it (both real paths)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def check_replaceable(folder, kind, force=False, protect=()):
    """Raise OutputRefused unless pbcal may write a new folder of `kind` at `folder` (see
    the module docstring); reads only."""
    path = os.path.abspath(os.fspath(folder))
    if os.path.islink(path):
        raise OutputRefused(path, "is a symbolic link; give the folder itself")
    real = os.path.realpath(path)
    if real == os.path.realpath(os.sep):
        raise OutputRefused(path, "is the root folder; not replaced")
    if os.path.lexists(path) and not os.path.isdir(path):
        raise OutputRefused(path, "is a file, not a folder; not replaced (give a folder path)")
    cwd = ""
    with contextlib.suppress(OSError):          # the current folder may have been removed
        cwd = os.getcwd()
    for what, p in (("current folder", cwd), ("home folder", os.path.expanduser("~"))):
        p = os.path.realpath(p) if p else ""
        if p == real:
            raise OutputRefused(path, f"is the {what}; not replaced (give a new folder path)")
        if p and _inside(p, real):
            raise OutputRefused(path, f"contains the {what} {p}; not replaced")
    for p in protect:
        if p and _inside(os.path.realpath(p), real):
            raise OutputRefused(path, f"{'is' if os.path.realpath(p) == real else 'contains'} {p}, "
                                "which this run reads; not replaced")
    if not os.path.isdir(path):
        return
    try:
        if not os.listdir(path):
            return
    except OSError as exc:
        raise OutputRefused(path, f"cannot be read ({exc.strerror})") from None
    doc = read_manifest(path)
    if doc is None:
        raise OutputRefused(path, f"exists and was not written by pbcal (no valid {MANIFEST}); "
                            "not replaced: remove it yourself or choose another folder")
    if doc.get("kind") != kind:
        raise OutputRefused(path, f"is a pbcal {doc.get('kind')} folder, not a pbcal {kind} folder; "
                            "not replaced: choose another folder")
    foreign, busy = _foreign(path, set(doc["files"]))
    if busy:
        raise OutputBusy(path, f"another pbcal process is writing inside it ({busy[0]} is locked)")
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise OutputRefused(path, f"holds {len(foreign)} item(s) pbcal did not write as part of it "
                            f"({', '.join(foreign[:3])}{more}); not replaced: move them out or choose another folder")
    if not force:
        raise OutputRefused(path, "exists (use --force to replace it)")
    edited = edited_files(path)
    if edited and force < 2:
        more = f" and {len(edited) - 3} more" if len(edited) > 3 else ""
        raise OutputRefused(path, f"{', '.join(edited[:3])}{more} changed since pbcal wrote it (its sha256 differs from "
                            f"{MANIFEST}); not replaced: give --force twice to replace it anyway")


# ---------------------------------------------------------------------------- one writer at a time

def _notice(text):
    print(f"pbcal: {text}", file=sys.stderr, flush=True)


def _take_lock(lock_path, path, patience=10):
    """The descriptor of `lock_path`, exclusively flock'ed; OutputBusy when another process
    keeps it for `patience` tries 50 ms apart (brief probes by other pbcal processes, see
    _is_locked, do not count as a writer)."""
    for attempt in range(max(patience, 1) + 20):
        with contextlib.suppress(FileExistsError):      # born holding pbcal PID: never an empty lock file
            atomic_create_text(lock_path, f"{_LOCK_TEXT.decode()}{os.getpid()}\n")
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_NOFOLLOW)
        except FileNotFoundError:                       # its last holder unlinked it meanwhile
            continue
        except OSError:
            raise OutputRefused(path, f"{lock_path} exists and is not a pbcal lock file; not touched") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            if attempt + 1 >= patience:
                raise OutputBusy(path, f"another pbcal process is writing it (lock {lock_path} is held); "
                                 "wait for it to finish or choose another folder") from None
            time.sleep(0.05)
            continue
        try:
            same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same and not _is_pbcal_lock(lock_path):
            os.close(fd)
            raise OutputRefused(path, f"{lock_path} exists and is not a pbcal lock file; not touched")
        if same:                    # not a lock file that its last holder unlinked meanwhile
            os.ftruncate(fd, 0)
            os.write(fd, _LOCK_TEXT + f"{os.getpid()}\n".encode())
            return fd
        os.close(fd)
    raise OutputBusy(path, f"could not take the lock {lock_path}")


def _drop_lock(lock_path, fd):
    with contextlib.suppress(FileNotFoundError):
        os.unlink(lock_path)        # while still locked: see the inode check in _take_lock
    os.close(fd)


def clean_leftovers(parent, name, notice=_notice):
    """With the lock of target `name` in `parent` held: put back a folder a killed run had
    moved aside (True then), remove the other leftovers of that target (``.NAME.tmp-*``,
    ``.NAME.old-*`` carrying pbcal's marker, see _is_leftover; the temporary of its lock file,
see _is_lock_temporary), reporting each. Nothing else
    in `parent` is touched: another target's leftovers are cleaned by a run writing it."""
    target = os.path.join(parent, name)
    found = []
    for e in os.scandir(parent):
        m = _LEFTOVER.match(e.name)
        if m and m["name"] == name and _is_leftover(e.path):
            found.append((e.stat(follow_symlinks=False).st_mtime, e.path, m["kind"]))
        elif e.is_file(follow_symlinks=False) and _is_lock_temporary(e.path, name):
            os.unlink(e.path)
            notice(f"note: removed {e.path}, left by an interrupted run")
    restored = False
    for _, path, kind in sorted(found, reverse=True):
        previous = os.path.join(path, "previous")
        if kind == "old" and not os.path.lexists(target) and os.path.isdir(previous):
            os.rename(previous, target)
            restored = True
            notice(f"note: restored {target} from {path}, left by an interrupted run")
    for _, path, _ in sorted(found):
        shutil.rmtree(path, ignore_errors=True)
        notice(f"note: removed {path}, left by an interrupted run")
    return restored


class _Reservation:
    def __init__(self, path, kind, force, protect, notice):
        self.path, self.kind, self.force, self.protect, self.notice = path, kind, force, tuple(protect), notice
        self.parent, self.name = os.path.dirname(path), os.path.basename(path)
        self.lock_path = os.path.join(self.parent, f".{self.name}.lock")
        self.fd, self.created = None, []

    def check(self):
        check_replaceable(self.path, self.kind, self.force, self.protect)

    def acquire(self):
        self.check()
        p = self.parent
        while not os.path.isdir(p):
            self.created.append(p)
            p = os.path.dirname(p)
        os.makedirs(self.parent, exist_ok=True)
        self.fd = _take_lock(self.lock_path, self.path)
        self.check()                # again, now that no other pbcal process can change it
        if clean_leftovers(self.parent, self.name, self.notice):
            self.check()            # a folder was put back: the rules apply to it

    def release(self, failed):
        if self.fd is not None:
            try:
                if failed:          # with the lock still held: this run's own temporaries, wherever the
                    # failure (or a signal) landed, even between creating a temporary and guarding it;
                    # best effort (the next run's acquire cleans what this cannot), the lock dropped anyway
                    with contextlib.suppress(OSError):
                        clean_leftovers(self.parent, self.name, notice=lambda text: None)
            finally:
                _drop_lock(self.lock_path, self.fd)
                self.fd = None
        if failed:
            for p in self.created:             # parents made for this output, innermost first
                with contextlib.suppress(OSError):
                    os.rmdir(p)


@contextlib.contextmanager
def reserve_output(folder, kind, force=False, protect=(), notice=_notice):
    """Hold `folder` for this process until the block ends: check that a `kind` folder may
    be written there (OutputRefused otherwise, nothing touched), take its lock (OutputBusy when another live
    process holds it), remove the leftovers of interrupted runs (reported through `notice`).
    Missing parent folders are created, and removed again if the block fails. Nested
    reservations of the same folder share the outermost one and its rules."""
    path = os.path.abspath(os.fspath(folder))
    key = os.path.realpath(path)
    if key in _HELD:
        yield _HELD[key]
        return
    res = _Reservation(path, kind, force, protect, notice)
    failed = True
    try:
        res.acquire()
        _HELD[key] = res
        yield res
        failed = False
    finally:
        _HELD.pop(key, None)
        res.release(failed)


def hold_output(args, folder, kind, protect=()):
    """Reserve `folder` for a `kind` folder (reserve_output, with ``args.force``) until the command that got
    the parsed command line `args` returns: pbcal's main sets ``args.hold`` to an ExitStack's
    enter_context. Without it (a command function called directly) `folder` is only checked;
    the writer's atomic_folder then takes the lock for the write."""
    force = getattr(args, "force", False)
    hold = getattr(args, "hold", None)
    if hold is None:
        check_replaceable(folder, kind, force, protect)
    else:
        hold(reserve_output(folder, kind, force, protect))


_AT_FDCWD, _RENAME_EXCHANGE = -100, 2


def _exchange(a, b):
    """Swap the paths `a` and `b` atomically; False where the system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), b)


def _replace(tmp, folder):
    if not os.path.lexists(folder):
        os.rename(tmp, folder)
    elif _exchange(tmp, folder):                # tmp now holds the previous folder
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        old = _temporary_folder(os.path.dirname(folder), os.path.basename(folder), "old")
        os.rename(folder, os.path.join(old, "previous"))
        os.rename(tmp, folder)
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def atomic_folder(folder, kind, overwrite=False, protect=(), detail=""):
    """Context manager yielding an empty temporary folder whose content replaces `folder`
    on success, with a manifest of `kind` (and `detail`, see write_manifest). `folder` is
    reserved for the block (see reserve_output; `overwrite` is its force); on an error the
    temporary folder is removed and `folder` is left as it was."""
    with reserve_output(folder, kind, overwrite, protect) as res:
        tmp = _temporary_folder(res.parent, res.name, "tmp")
        try:
            yield tmp
            os.chmod(tmp, 0o777 & ~_umask())
            write_manifest(tmp, res.kind, detail)
            os.unlink(os.path.join(tmp, PARTIAL))   # the manifest marks it pbcal's from here on
            res.check()             # the user may have put a file into it during the work
            _replace(tmp, res.path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


# ---------------------------------------------------------------------------- single CSV files

def _csv_header(path):
    """The first line of a regular file (not a link), or None when it is not one or unreadable."""
    if os.path.islink(path) or not os.path.isfile(path):
        return None
    try:
        with open(path, encoding="utf-8", newline="") as f:
            return f.readline()
    except (OSError, UnicodeDecodeError):
        return None


def check_file_output(out, command, is_ours, force=False, protect=(), what="it"):
    """The absolute path of the single file `out` that `command` (e.g. "pbcal measure") writes:
    refused (OutputRefused) when it is one of the `protect` paths (the command's inputs, compared
    as real paths) or its folder does not exist; an existing `out` is replaced only with `force`
    and only when it is a regular file (not a link) that `is_ours(path)` recognises as what
    `command` writes (`what` says how, for the message): pbcal replaces only what it wrote."""
    path = os.path.abspath(out)
    if any(p and os.path.realpath(p) == os.path.realpath(path) for p in protect):
        raise OutputRefused(path, "is an input of this command")
    if os.path.lexists(path) and not force:
        raise OutputRefused(path, f"exists (use --force to replace a file {command} wrote)")
    if os.path.lexists(path) and (os.path.islink(path) or not os.path.isfile(path) or not is_ours(path)):
        raise OutputRefused(path, f"exists and is not a file {command} wrote ({what} differs, or it is not a "
                            "regular file); pbcal will not replace it")
    if not os.path.isdir(os.path.dirname(path)):
        raise OutputRefused(path, f"its folder {os.path.dirname(path)} does not exist")
    return path


def write_file_output(out, data, command, is_ours, force=False, protect=(), what="it"):
    """Write `data` (text or bytes) to `out` atomically under check_file_output's rule, checked
    again just before the write (the file may have appeared meanwhile)."""
    path = check_file_output(out, command, is_ours, force, protect, what)
    try:
        if os.path.lexists(path):
            atomic_write_text(path, data)
        else:
            atomic_create_text(path, data)
    except FileExistsError:
        raise OutputRefused(path, "was created by another process meanwhile; not replaced") from None
    return path


def _has_header(columns):
    line = ",".join(columns) + "\n"
    return lambda path: _csv_header(path) == line


def check_csv_output(out, columns, command, force=False, protect=()):
    """The absolute path of the CSV file `out` that `command` writes with the header `columns`
    (check_file_output: with `force` only a file whose header is `columns` is replaced)."""
    return check_file_output(out, command, _has_header(columns), force, protect, "its header")


def write_csv_output(out, text, columns, command, force=False, protect=()):
    """Write `text` (a CSV with the header `columns`) to `out` (write_file_output)."""
    return write_file_output(out, text, command, _has_header(columns), force, protect, "its header")
