"""Safe outputs: a file or a whole folder appears complete or not at all, and pbcal replaces
only what it wrote itself.

Files (`atomic_write_text`) are written to a temporary file in the same folder and renamed
over the target.

Folders (`atomic_folder`) are filled under a temporary name next to the target
(``.NAME.tmp-XXXXXXXX``), given a manifest (``.pbcal-manifest.json``: the writer, the UTC
date and every file with its size and sha256) and then swapped into place in one atomic
step (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere the old folder is first moved into
``.NAME.old-XXXXXXXX``). A folder therefore either holds pbcal's complete output with its
manifest or holds what it held before.

What may be replaced (`check_replaceable`), checked before any work and again just before
the swap; every refusal is an `OutputRefused` (a ValueError) naming the path and the reason,
and nothing is touched:
- a missing path or an empty folder: always;
- a folder whose manifest accounts for every file in it (folders nested inside it that carry
  their own manifest, and pbcal's own leftovers of interrupted runs, count as pbcal's): only
  with ``force``; the content of the listed files does not matter;
- never: a file, a symbolic link, a folder without a manifest or holding any other file, the
  root folder, the home folder or the current folder or a folder containing them, a path
  that is or contains one of the ``protect`` paths (a job file and its inputs), a folder in
  which another pbcal process is writing.

One writer at a time (`reserve_output`): an exclusive ``flock`` on ``.NAME.lock`` next to
the target is taken before the work starts and held until the new folder is in place; a
second process asking for the same target gets `OutputBusy` at once. Holding the lock, the
leftovers of killed runs (``.NAME.tmp-*``, ``.NAME.old-*``) are removed and reported; a
previous folder that a killed run had moved aside but not yet replaced is put back first.
Files are not fsync'ed: the guarantees hold for killed processes, not for power loss.
"""

import contextlib
import ctypes
import datetime
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile

MANIFEST = ".pbcal-manifest.json"
MANIFEST_FORMAT = 1
_RANDOM = r"[a-z0-9_]{8}"                       # tempfile's random part
_LEFTOVER = re.compile(rf"^\..+\.(tmp|old)-{_RANDOM}$")          # a folder's temporary / old copy
_TEMP_FILE = re.compile(rf"^\.tmp-{_RANDOM}.+$")                # atomic_write_text's temporary
_LOCK = re.compile(r"^\..+\.lock$")
_HELD = {}                                      # real target path -> its _Reservation (this process)


class OutputRefused(ValueError):
    """pbcal refuses to write or replace an output path; the message names it and says why."""

    def __init__(self, path, reason):
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason}")


class OutputBusy(OutputRefused):
    """Another live pbcal process is writing the same output."""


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


# ---------------------------------------------------------------------------- manifest

def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _walk_files(folder):
    """Relative paths ('/'-separated) of the files under `folder`, the manifest excluded."""
    out = []
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        rel = os.path.relpath(root, folder)
        for name in sorted(files):
            r = name if rel == "." else f"{rel}/{name}".replace(os.sep, "/")
            if r != MANIFEST:
                out.append(r)
    return out


def manifest_entries(folder, names=None):
    """{relative path: {size, sha256}} of the files under `folder` (or of `names`)."""
    names = _walk_files(folder) if names is None else names
    return {n: {"size": os.path.getsize(os.path.join(folder, n)), "sha256": _sha256(os.path.join(folder, n))}
            for n in names}


def write_manifest(folder, writer):
    """Write `folder`'s manifest listing every file now in it; `writer` says what wrote it
    (e.g. 'pbcal 0.1.0 run')."""
    doc = {"pbcal_manifest": MANIFEST_FORMAT, "written_by": writer,
           "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "files": manifest_entries(folder)}
    atomic_write_text(os.path.join(folder, MANIFEST), json.dumps(doc, indent=1) + "\n")


def read_manifest(folder):
    """The manifest document of `folder`, or None when it has none or it is not a valid
    pbcal manifest."""
    try:
        with open(os.path.join(folder, MANIFEST), encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("pbcal_manifest") != MANIFEST_FORMAT:
        return None
    files = doc.get("files")
    if not isinstance(files, dict) or not all(isinstance(v, dict) for v in files.values()):
        return None
    return doc


def verify_manifest(folder):
    """Problems (list of text, empty when complete) of a pbcal folder: no valid manifest, a
    listed file missing or with another size or sha256."""
    doc = read_manifest(folder)
    if doc is None:
        return [f"no valid {MANIFEST}"]
    problems = []
    for name, e in doc["files"].items():
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            problems.append(f"{name} missing")
        elif os.path.getsize(path) != e.get("size") or _sha256(path) != e.get("sha256"):
            problems.append(f"{name} differs from the manifest")
    return problems


def refresh_manifest(folder, names):
    """Record the new size and sha256 of `names` in `folder`'s manifest after pbcal rewrote
    them in place (pbcal report); a folder without a manifest is left as it is."""
    doc = read_manifest(folder)
    if doc is None:
        return
    doc["files"].update(manifest_entries(folder, names))
    atomic_write_text(os.path.join(folder, MANIFEST), json.dumps(doc, indent=1) + "\n")


# ---------------------------------------------------------------------------- what may be replaced

def _is_locked(path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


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
            elif read_manifest(e.path) is not None:       # a pbcal folder nested inside
                nested = set(read_manifest(e.path)["files"])
                f, b = _foreign(e.path, nested, "")
                f, b = [f"{rel}/{x}" for x in f], [f"{rel}/{x}" for x in b]
            elif _LEFTOVER.match(e.name):                  # a killed run's copy: pbcal's own
                f, b = [], []
            else:
                f, b = [rel + "/"], []
            foreign += f
            busy += b
        elif _LOCK.match(e.name) and e.is_file():
            if _is_locked(e.path):
                busy.append(rel)
        elif not (_TEMP_FILE.match(e.name) and e.is_file()):
            foreign.append(rel)
    return foreign, busy


def _inside(path, folder):
    """`path` is `folder` or lies under it (both real paths)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _cwd():
    try:
        return os.getcwd()
    except OSError:                 # the current folder was removed
        return None


def check_replaceable(folder, force=False, protect=()):
    """Raise OutputRefused unless pbcal may write a new folder at `folder` (see the module
    docstring); reads only."""
    path = os.path.abspath(os.fspath(folder))
    if os.path.islink(path):
        raise OutputRefused(path, "is a symbolic link; give the folder itself")
    real = os.path.realpath(path)
    if real == os.path.realpath(os.sep):
        raise OutputRefused(path, "is the root folder; not replaced")
    if os.path.lexists(path) and not os.path.isdir(path):
        raise OutputRefused(path, "is a file, not a folder; not replaced (give a folder path)")
    for what, p in (("current folder", _cwd()), ("home folder", os.path.expanduser("~"))):
        if not p:
            continue
        p = os.path.realpath(p)
        if p == real:
            raise OutputRefused(path, f"is the {what}; not replaced (give a new folder path)")
        if _inside(p, real):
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
    foreign, busy = _foreign(path, set(doc["files"]))
    if busy:
        raise OutputBusy(path, f"another pbcal process is writing inside it ({busy[0]} is locked)")
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise OutputRefused(path, f"holds {len(foreign)} file(s) pbcal did not write ({', '.join(foreign[:3])}"
                            f"{more}); not replaced: move them out or choose another folder")
    if not force:
        raise OutputRefused(path, "exists (use --force to replace it)")


# ---------------------------------------------------------------------------- one writer at a time

def _notice(text):
    print(f"pbcal: {text}", file=sys.stderr, flush=True)


class _Reservation:
    def __init__(self, path, force, protect, notice):
        self.path, self.force, self.protect, self.notice = path, force, tuple(protect), notice
        self.parent, self.name = os.path.dirname(path), os.path.basename(path)
        self.lock_path = os.path.join(self.parent, f".{self.name}.lock")
        self.fd, self.created = None, []

    def check(self):
        check_replaceable(self.path, self.force, self.protect)

    def acquire(self):
        self.check()
        p = self.parent
        while not os.path.isdir(p):
            self.created.append(p)
            p = os.path.dirname(p)
        os.makedirs(self.parent, exist_ok=True)
        for _ in range(20):
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise OutputBusy(self.path, f"another pbcal process is writing it (lock {self.lock_path} is "
                                 "held); wait for it to finish or choose another folder") from None
            try:
                same = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:                # not a lock file that its last holder unlinked meanwhile
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self.fd = fd
                break
            os.close(fd)
        else:
            raise OutputBusy(self.path, f"could not take the lock {self.lock_path}")
        self.check()                # again, now that no other pbcal process can change it
        if self.clean_leftovers():
            self.check()            # a folder was put back: the rules apply to it

    def clean_leftovers(self):
        """Holding the lock: put back a folder a killed run moved aside (returns True then),
        remove the rest."""
        pattern = re.compile(rf"^{re.escape('.' + self.name)}\.(tmp|old)-{_RANDOM}$")
        found = sorted((e for e in os.scandir(self.parent) if pattern.match(e.name) and e.is_dir(follow_symlinks=False)),
                       key=lambda e: e.stat(follow_symlinks=False).st_mtime)
        restored = False
        for e in reversed(found):
            previous = os.path.join(e.path, "previous")
            if ".old-" in e.name and not os.path.lexists(self.path) and os.path.isdir(previous):
                os.rename(previous, self.path)
                restored = True
                self.notice(f"note: restored {self.path} from {e.path}, left by an interrupted run")
        for e in found:
            shutil.rmtree(e.path, ignore_errors=True)
            self.notice(f"note: removed {e.path}, left by an interrupted run")
        return restored

    def release(self, failed):
        if self.fd is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.lock_path)          # unlinked while still locked (see acquire)
            os.close(self.fd)
            self.fd = None
        if failed:
            for p in self.created:             # parents made for this output, innermost first
                with contextlib.suppress(OSError):
                    os.rmdir(p)


@contextlib.contextmanager
def reserve_output(folder, force=False, protect=(), notice=_notice):
    """Hold `folder` for this process until the block ends: check that it may be written
    (OutputRefused otherwise, nothing touched), take its lock (OutputBusy when another live
    process holds it), remove the leftovers of interrupted runs (reported through `notice`).
    Missing parent folders are created, and removed again if the block fails. Nested
    reservations of the same folder share the outermost one and its rules."""
    path = os.path.abspath(os.fspath(folder))
    key = os.path.realpath(path)
    if key in _HELD:
        yield _HELD[key]
        return
    res = _Reservation(path, force, protect, notice)
    failed = True
    try:
        res.acquire()
        _HELD[key] = res
        yield res
        failed = False
    finally:
        _HELD.pop(key, None)
        res.release(failed)


def hold_output(args, folder, protect=()):
    """Reserve `folder` (reserve_output, with ``args.force``) until the command that got
    the parsed command line `args` returns: pbcal's main sets ``args.hold`` to an ExitStack's
    enter_context. Without it (a command function called directly) `folder` is only checked;
    the writer's atomic_folder then takes the lock for the write."""
    force = getattr(args, "force", False)
    hold = getattr(args, "hold", None)
    if hold is None:
        check_replaceable(folder, force, protect)
    else:
        hold(reserve_output(folder, force, protect))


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
        old = tempfile.mkdtemp(dir=os.path.dirname(folder), prefix=f".{os.path.basename(folder)}.old-")
        os.rename(folder, os.path.join(old, "previous"))
        os.rename(tmp, folder)
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def atomic_folder(folder, overwrite=False, protect=(), writer="pbcal"):
    """Context manager yielding an empty temporary folder whose content replaces `folder`
    on success, with a manifest naming `writer`. `folder` is reserved for the block (see
    reserve_output; `overwrite` is its force); on an error the temporary folder is removed
    and `folder` is left as it was."""
    with reserve_output(folder, overwrite, protect) as res:
        tmp = tempfile.mkdtemp(dir=res.parent, prefix=f".{res.name}.tmp-")
        try:
            yield tmp
            os.chmod(tmp, 0o777 & ~_umask())
            write_manifest(tmp, writer)
            res.check()             # the user may have put a file into it during the work
            _replace(tmp, res.path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
