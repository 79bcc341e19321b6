"""The archive of a submitted job: a zip or tar archive of the job's folder, as ``pbcal serve``
receives it, unpacked into a job folder that reads and writes only its own files (issue 26,
"a submitted job can read only the files inside its own archive").

``unpack_job(archive, into)`` -> the path of the job file. The archive is bytes or a file;
its format is told by its content, not its name: zip (``PK``), gzip-compressed tar
(``.tar.gz``, ``.tgz``) or plain POSIX/GNU tar (``ustar`` at byte 257). Every member is
checked as it is reached, and the archive is refused, with an ArchiveRefused naming the
member on one line, for:

- a name that is not valid UTF-8 (zip: a name without the UTF-8 flag must still decode as
  UTF-8; tar: a byte the decoder could not read), holds NUL or another control character
  or a backslash, begins with a drive letter (``C:``), is absolute (``/etc/x``) or has a
  ``..`` component (``.`` components and repeated slashes are dropped: ``./job.toml`` is
  ``job.toml``);
- a symbolic or hard link, a character or block device, a FIFO, or any other member that is
  neither a regular file nor a folder (zip: the Unix file type in the external attributes);
  an encrypted zip member;
- a name given twice (after the dropping above), or a file that is also a folder
  (``a`` and ``a/b``);
- more than ``Limits.members`` members (default 10,000; folders count);
- a member whose declared size (zip and tar headers) or unpacked bytes exceed
  ``Limits.member_bytes`` (default 1 GiB);
- a total of unpacked bytes beyond ``Limits.total_bytes`` (default 2 GiB);
- a total of unpacked bytes beyond ``Limits.ratio`` times the archive's size (default 100),
  or ``Limits.ratio_floor_bytes`` (default 64 MiB) when that is more: a zip bomb. The bytes
  are counted as they stream out of the decompressor, 1 MiB at a time, before each write,
  so neither a header's claimed sizes nor a member the decompressor expands far beyond
  them gets more than one chunk past a limit;
- a damaged archive (the decompressor's or reader's error);
- no job file, or two: exactly one of ``job.toml``, ``job.json`` at the archive's top, or in
  its single top folder when every member lies in one folder;
- a job file that names a file outside the job's folder (check_job_paths), or that cannot
  be parsed at all (graphs.jobs.schema.parse_document's message).

An archive inside the archive is a file like any other: it is not opened. Files are written
with mode 0644 and folders 0755, whatever the archive says (no set-user-id, no executable),
each file created anew (``O_EXCL | O_NOFOLLOW``). Everything is unpacked into a temporary
folder inside ``into`` and renamed to ``into/<name>`` once every check has passed; on a
refusal (or any other error) the temporary folder is removed, and nothing is left in
``into``.

``check_job_paths(job_file)``: every value of a path key of the job
(graphs.jobs.schema.PATH_KEYS: observation and ground-control files, product, RPC and image
files, the DEM and its geoid grid, the result folder, the history and priors databases) must
be a relative name without ``..``, not begin with ``~`` (graphs.jobs expands it: the server's
home folder), and resolve (symbolic links followed) inside the job's folder. The document is
read with graphs.jobs' own parser; keys of the wrong type are left to load_job, which refuses
them with its own message when the job is validated.
"""

from __future__ import annotations

import gzip
import os
import re
import shutil
import stat
import tarfile
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import IO, Any

from ..jobs.schema import PATH_KEYS, JobError, parse_document

JOB_FILES = ("job.toml", "job.json")
CHUNK = 1 << 20                 # bytes read from the decompressor between two checks of the limits
MiB, GiB = 1 << 20, 1 << 30
ZIP_UTF8_FLAG, ZIP_ENCRYPTED_FLAG = 0x800, 0x1
DRIVE = re.compile(r"[A-Za-z]:")
TAR_KINDS = {tarfile.SYMTYPE: "symbolic link", tarfile.LNKTYPE: "hard link", tarfile.CHRTYPE: "character device",
             tarfile.BLKTYPE: "block device", tarfile.FIFOTYPE: "FIFO"}
FILE_KINDS = {stat.S_IFLNK: "symbolic link", stat.S_IFCHR: "character device", stat.S_IFBLK: "block device",
              stat.S_IFIFO: "FIFO", stat.S_IFSOCK: "socket"}
ONLY_OWN = "a submitted job reads and writes only the files of its own folder"


class ArchiveRefused(ValueError):
    """An archive a job may not be unpacked from, or a job file that names a file outside its
    folder: the member (or job file and key) and why, on one line. A ValueError, so that the
    command line answers it with exit code 2 and the HTTP layer with 422."""

    def __init__(self, member: str, message: str) -> None:
        self.member = member
        super().__init__(f"{_shown(member)}: {message}")


@dataclass(frozen=True)
class Limits:
    """What an archive may unpack to (module docstring); the defaults fit a job of real
    products with a DEM and its images, far beyond what the built-in jobs need."""

    member_bytes: int = 1 * GiB       # one member, declared or unpacked
    total_bytes: int = 2 * GiB        # every member together
    members: int = 10_000             # files and folders
    ratio: float = 100.0              # unpacked bytes per byte of the archive ...
    ratio_floor_bytes: int = 64 * MiB  # ... or this many, when that is more (small archives of text compress well)


def _shown(name: str) -> str:
    """`name` on one line: control characters and undecodable bytes escaped as by repr."""
    return name if name.isprintable() else repr(name)[1:-1]


def _parts(name: str) -> tuple[str, ...]:
    """The path components of a member name (module docstring's name rules; () for the top
    folder itself, "./")."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        raise ArchiveRefused(name, "the name is not valid UTF-8") from None
    why = ("holds NUL or another control character" if not name.isprintable()
           else "holds a backslash (a Windows path)" if "\\" in name
           else "begins with a drive letter (a Windows path)" if DRIVE.match(name)
           else "is an absolute path" if name.startswith("/") else None)
    parts = tuple(p for p in name.split("/") if p not in ("", "."))
    if why is None and ".." in parts:
        why = "has a '..' component"
    if why:
        raise ArchiveRefused(name, f"{why}; {ONLY_OWN}")
    return parts


class _Folder:
    """The temporary folder an archive is unpacked into: the names claimed so far, the member
    count and the bytes written, checked against the limits before every write."""

    def __init__(self, root: Path, limits: Limits, archive_bytes: int) -> None:
        self.root, self.limits = root, limits
        self.ratio_bytes = max(int(limits.ratio * archive_bytes), limits.ratio_floor_bytes)
        self.total = 0
        self.count = 0
        self.kinds: dict[tuple[str, ...], str] = {}     # components -> "file" | "folder" | "parent" (implied)

    def member(self, name: str) -> tuple[str, ...]:
        """Count one more member named `name` -> its components."""
        self.count += 1
        if self.count > self.limits.members:
            raise ArchiveRefused(name, f"more than {self.limits.members} members in the archive (the limit)")
        return _parts(name)

    def _claim(self, name: str, parts: tuple[str, ...], kind: str) -> None:
        for i in range(1, len(parts)):
            if self.kinds.setdefault(parts[:i], "parent") == "file":
                raise ArchiveRefused(name, f"lies under {'/'.join(parts[:i])}, which is a file")
        before = self.kinds.get(parts)
        if before == "parent" and kind == "file":
            raise ArchiveRefused(name, "is a file and a folder")
        if before is not None and before != "parent":
            raise ArchiveRefused(name, "a duplicate name (given twice in the archive)")
        self.kinds[parts] = kind

    def folder(self, name: str, parts: tuple[str, ...]) -> None:
        if parts:
            self._claim(name, parts, "folder")
            self.root.joinpath(*parts).mkdir(0o755, parents=True, exist_ok=True)

    def file(self, name: str, parts: tuple[str, ...], declared: int, stream: IO[bytes]) -> None:
        """Write the member's bytes, `stream`, to its file, counting them against the limits."""
        if not parts:
            raise ArchiveRefused(name, "a file without a name")
        if declared > self.limits.member_bytes:
            raise ArchiveRefused(name, f"declares {declared} bytes, beyond the limit of {self.limits.member_bytes} "
                                 f"bytes per member")
        self._claim(name, parts, "file")
        path = self.root.joinpath(*parts)
        path.parent.mkdir(0o755, parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        written = 0
        with os.fdopen(fd, "wb") as out:
            while chunk := stream.read(CHUNK):
                written += len(chunk)
                self.total += len(chunk)
                self._check(name, written)
                out.write(chunk)

    def _check(self, name: str, written: int) -> None:
        """The limits on the bytes written so far: the member's own count does not rely on the
        readers stopping at its declared size (zipfile and tarfile do)."""
        lim = self.limits
        if written > lim.member_bytes:
            raise ArchiveRefused(name, f"unpacks to more than {lim.member_bytes} bytes, the limit per member")
        if self.total > lim.total_bytes:
            raise ArchiveRefused(name, f"the archive unpacks to more than {lim.total_bytes} bytes, the limit")
        if self.total > self.ratio_bytes:
            raise ArchiveRefused(name, f"the archive unpacks to more than {self.ratio_bytes} bytes, beyond "
                                 f"{lim.ratio:g} times its size: a compression bomb")

    def job_file(self) -> tuple[str, ...]:
        """The components of the archive's one job file (module docstring)."""
        tops = {p[0] for p in self.kinds}
        root: tuple[str, ...] = ()
        if len(tops) == 1 and self.kinds[(next(iter(tops)),)] != "file":
            root = (next(iter(tops)),)
        found = [root + (n,) for n in JOB_FILES if self.kinds.get(root + (n,)) == "file"]
        where = f"in the top folder {root[0]}/" if root else "at the archive's top"
        if len(found) != 1:
            raise ArchiveRefused("archive", f"{'two job files' if found else 'no job file'} ({' or '.join(JOB_FILES)}) "
                                 f"{where}; a job archive holds exactly one")
        return found[0]


def _zip_name(info: zipfile.ZipInfo) -> str:
    """The member's name as written (zipfile's `filename` is cut at a NUL): UTF-8, flagged or not."""
    if info.flag_bits & ZIP_UTF8_FLAG:
        return info.orig_filename
    raw = info.orig_filename.encode("cp437")            # how zipfile decoded the unflagged name
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ArchiveRefused(raw.decode("utf-8", "backslashreplace"), "the name is not valid UTF-8") from None


def _unzip(source: IO[bytes], into: _Folder) -> None:
    current = "archive"
    try:
        with zipfile.ZipFile(source) as z:
            infos = z.infolist()
            for info in infos:
                current = info.orig_filename
                name = _zip_name(info)
                current = name
                parts = into.member(name)
                kind = stat.S_IFMT(info.external_attr >> 16)
                if kind in FILE_KINDS:
                    raise ArchiveRefused(name, f"is a {FILE_KINDS[kind]}; {ONLY_OWN}")
                if info.flag_bits & ZIP_ENCRYPTED_FLAG:
                    raise ArchiveRefused(name, "is encrypted")
                if info.is_dir():
                    into.folder(name, parts)
                else:
                    with z.open(info) as stream:
                        into.file(name, parts, info.file_size, stream)
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, UnicodeDecodeError) as exc:
        raise ArchiveRefused(current, f"a damaged or unsupported zip archive ({exc})") from None


def _untar(source: IO[bytes], compressed: bool, into: _Folder) -> None:
    current = "archive"
    try:
        with tarfile.open(fileobj=source, mode="r|gz" if compressed else "r|", encoding="utf-8",
                          errors="surrogateescape") as t:
            for m in t:
                current = m.name
                parts = into.member(m.name)
                if m.isdir():
                    into.folder(m.name, parts)
                elif m.isreg():
                    stream = t.extractfile(m)
                    assert stream is not None                   # a regular member has its bytes
                    into.file(m.name, parts, m.size, stream)
                else:
                    raise ArchiveRefused(m.name, f"is a {TAR_KINDS.get(m.type, 'special member')}; {ONLY_OWN}")
    except (tarfile.TarError, gzip.BadGzipFile, zlib.error, EOFError) as exc:
        raise ArchiveRefused(current, f"a damaged tar archive ({exc})") from None


def _format(head: bytes) -> str:
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        return "zip"
    if head.startswith(b"\x1f\x8b"):
        return "tar.gz"
    if head[257:262] == b"ustar":
        return "tar"
    raise ArchiveRefused("archive", "neither a zip nor a tar archive (zip, tar, tar.gz; told by the content)")


def _unpack(archive: bytes | str | os.PathLike[str], root: Path, limits: Limits) -> _Folder:
    """Every member of `archive` checked and written into the empty folder `root` (module docstring)."""
    with BytesIO(archive) if isinstance(archive, bytes) else open(archive, "rb") as source:
        folder = _Folder(root, limits, source.seek(0, os.SEEK_END))
        source.seek(0)
        kind = _format(source.read(512))
        source.seek(0)
        if kind == "zip":
            _unzip(source, folder)
        else:
            _untar(source, kind == "tar.gz", folder)
    return folder


def unpack_folder(archive: bytes | str | os.PathLike[str], into: str | os.PathLike[str],
                  limits: Limits = Limits()) -> None:
    """Unpack `archive` into the empty folder `into` by the rules of the module docstring,
    without looking for a job file: how ``pbcal fetch`` unpacks the result archive a server
    sent (the server is not trusted more than a client). ArchiveRefused as unpack_job; the
    caller removes `into` on an error (``pbcal fetch`` unpacks into scenarios.outputs'
    temporary folder)."""
    _unpack(archive, Path(into), limits)


def unpack_job(archive: bytes | str | os.PathLike[str], into: str | os.PathLike[str], limits: Limits = Limits(),
               name: str = "job") -> Path:
    """Unpack the job archive `archive` (its bytes, or the path of the file) into the new
    folder `into`/`name` -> the path of its job file. ArchiveRefused, with nothing left in
    `into`, when the archive or its job file breaks a rule of the module docstring;
    FileExistsError when `into`/`name` exists."""
    final = Path(into) / name
    if os.path.lexists(final):
        raise FileExistsError(f"{final}: already exists")
    tmp = Path(tempfile.mkdtemp(prefix=".unpack-", dir=into))
    try:
        job = _unpack(archive, tmp, limits).job_file()
        try:
            check_job_paths(tmp.joinpath(*job), tmp.joinpath(*job[:-1]))
        except JobError as exc:                          # not a job file at all: its message, named in the archive
            raise ArchiveRefused("/".join(job), str(exc).removeprefix(f"{exc.path}: ")) from None
        os.rename(tmp.joinpath(*job[:-1]), final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if tmp.exists():                                     # the job was in a top folder: tmp is empty now
        tmp.rmdir()
    return final / job[-1]


def _path_values(d: dict[str, Any]) -> Iterator[tuple[str, object]]:
    """(key path as in JobError messages, value) of every path key (PATH_KEYS) the document gives."""
    for table, keys in PATH_KEYS.items():
        nodes: list[tuple[str, object]] = [("", d)]
        for seg in table.strip("[]").split("."):
            found: list[tuple[str, object]] = []
            for where, node in nodes:
                if isinstance(node, dict) and seg in node:
                    w, v = f"{where}.{seg}" if where else seg, node[seg]
                    found += [(f"{w}[{i}]", x) for i, x in enumerate(v)] if isinstance(v, list) else [(w, v)]
            nodes = found
        for where, node in nodes:
            if isinstance(node, dict):
                yield from ((f"{where}.{k}", node[k]) for k in keys if k in node)


def check_job_paths(job_file: str | os.PathLike[str], folder: str | os.PathLike[str] | None = None) -> None:
    """ArchiveRefused naming the job file and the key when a path key of the job
    (PATH_KEYS) names a file outside `folder` (default: the job file's folder; module
    docstring); a JobError when the job file cannot be parsed."""
    job = Path(job_file)
    top = os.path.realpath(job.parent if folder is None else folder)
    d, _ = parse_document(job)
    for where, value in _path_values(d):
        if not isinstance(value, str):
            continue                                     # load_job refuses it, naming the key
        why = ("holds NUL or another control character" if not value.isprintable()
               else "holds a backslash (a Windows path)" if "\\" in value
               else "begins with ~ (the home folder of the server)" if value.startswith("~")
               else "is an absolute path" if os.path.isabs(value)
               else "has a '..' component" if ".." in value.split("/")
               else "resolves outside the job's folder (a symbolic link?)"
               if os.path.commonpath([os.path.realpath(os.path.join(top, value)), top]) != top else None)
        if why:
            raise ArchiveRefused(f"{job.name}: {where}", f"{value!r} {why}; {ONLY_OWN}")
