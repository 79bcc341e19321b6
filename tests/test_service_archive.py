"""The archive of a submitted job (graphs.service.archive): hostile zip and tar archives, built
here in memory, are refused with one line naming the member (or the job file's key) and
leave nothing in the folder they were to be unpacked into; a simulated job's folder, zipped
or tarred, unpacks to the same files and runs."""

import io
import os
import stat
import tarfile
import warnings
import zipfile
import pytest

from pbcal.graphs.cli import main
from pbcal.graphs.jobs.schema import PATH_KEYS, TABLES
from pbcal.graphs.service import ArchiveRefused, Limits, check_job_paths, unpack_job
from pbcal.graphs.service import archive as archive_module

JOB = b'kind = "orientation"\n'


def zip_of(*members, level=6):
    """A zip of (name or ZipInfo, bytes) members (duplicates allowed)."""
    b = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # zipfile warns of a duplicate name: the test wants one
        with zipfile.ZipFile(b, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as z:
            for name, data in members:
                z.writestr(name, data)
    return b.getvalue()


def info(name, mode):
    """A ZipInfo with the Unix file type and permissions `mode`."""
    i = zipfile.ZipInfo(name)
    i.create_system, i.external_attr = 3, mode << 16
    return i


def entry(name, kind=tarfile.REGTYPE, data=b"", link=""):
    t = tarfile.TarInfo(name)
    t.type, t.size, t.linkname = kind, len(data) if kind == tarfile.REGTYPE else 0, link
    return t, data


def tar_of(*members, gz=False):
    """A tar (GNU format: names are raw bytes) of (TarInfo, bytes) members."""
    b = io.BytesIO()
    with tarfile.open(fileobj=b, mode="w:gz" if gz else "w", format=tarfile.GNU_FORMAT, encoding="utf-8",
                      errors="surrogateescape") as t:
        for ti, data in members:
            t.addfile(ti, io.BytesIO(data) if ti.isreg() else None)
    return b.getvalue()


def patched(data, old, new):
    """`data` with every `old` replaced by `new` (same length): a name zipfile cannot write."""
    assert len(old) == len(new) and data.count(old) == 2          # the local and the central header
    return data.replace(old, new)


def encrypted(data):
    """`data`, a zip, with its last member flagged encrypted (general purpose bit 0, local and central header)."""
    local, central = data.rindex(b"PK\x03\x04"), data.rindex(b"PK\x01\x02")
    out = bytearray(data)
    out[local + 6] |= 1
    out[central + 8] |= 1
    return bytes(out)


def zeros_zip(n_mib, level=9):
    """job.toml and n_mib MiB of zeros, streamed into the zip a MiB at a time."""
    b = io.BytesIO()
    with zipfile.ZipFile(b, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as z:
        z.writestr("job.toml", JOB)
        with z.open("zeros.bin", "w") as f:
            for _ in range(n_mib):
                f.write(bytes(1 << 20))
    return b.getvalue()


@pytest.fixture
def into(tmp_path):
    d = tmp_path / "into"
    d.mkdir()
    return d


def refused(archive, into, named, limits=Limits()):
    """unpack_job refuses `archive`: ArchiveRefused, one line naming `named`, nothing left."""
    with pytest.raises(ArchiveRefused) as e:
        unpack_job(archive, into, limits)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(named), msg
    assert list(into.iterdir()) == []
    return msg


BOMB_MIB = 128      # zeros compressed about 1000 : 1, within the member and total limits: only the ratio refuses it

HOSTILE = {
    "zip ../x": (zip_of(("job.toml", JOB), ("../x", b"x")), "../x", "'..' component"),
    "zip a/../../x": (zip_of(("job.toml", JOB), ("a/../../x", b"x")), "a/../../x", "'..' component"),
    "tar ../x": (tar_of(entry("job.toml", data=JOB), entry("../x", data=b"x")), "../x", "'..' component"),
    "zip /etc/x": (zip_of(("job.toml", JOB), ("/etc/x", b"x")), "/etc/x", "absolute path"),
    "tar.gz /etc/x": (tar_of(entry("job.toml", data=JOB), entry("/etc/x", data=b"x"), gz=True), "/etc/x",
                      "absolute path"),
    "tar symlink": (tar_of(entry("job.toml", data=JOB), entry("obs.csv", tarfile.SYMTYPE, link="/etc/passwd")),
                    "obs.csv", "symbolic link"),
    "zip symlink": (zip_of(("job.toml", JOB), (info("obs.csv", stat.S_IFLNK | 0o777), b"/etc/passwd")), "obs.csv",
                    "symbolic link"),
    "tar hard link": (tar_of(entry("job.toml", data=JOB), entry("obs.csv", tarfile.LNKTYPE, link="/etc/passwd")),
                      "obs.csv", "hard link"),
    "tar character device": (tar_of(entry("job.toml", data=JOB), entry("mem", tarfile.CHRTYPE)), "mem",
                             "character device"),
    "tar block device": (tar_of(entry("job.toml", data=JOB), entry("sda", tarfile.BLKTYPE)), "sda", "block device"),
    "tar FIFO": (tar_of(entry("job.toml", data=JOB), entry("pipe", tarfile.FIFOTYPE)), "pipe", "FIFO"),
    "zip FIFO": (zip_of(("job.toml", JOB), (info("pipe", stat.S_IFIFO | 0o644), b"")), "pipe", "FIFO"),
    "zip encrypted": (encrypted(zip_of(("job.toml", JOB), ("secret.csv", b"x"))), "secret.csv", "encrypted"),
    "zip duplicate": (zip_of(("job.toml", JOB), ("obs.csv", b"a"), ("obs.csv", b"b")), "obs.csv", "duplicate"),
    "tar duplicate ./": (tar_of(entry("job.toml", data=JOB), entry("./job.toml", data=JOB)), "./job.toml",
                         "duplicate"),
    "zip file and folder": (zip_of(("job.toml", JOB), ("a", b"x"), ("a/b", b"y")), "a/b", "which is a file"),
    "tar non-UTF-8 name": (tar_of(entry("job.toml", data=JOB), entry("\udcff.csv", data=b"x")), "\\udcff.csv",
                           "not valid UTF-8"),
    "zip non-UTF-8 name": (patched(zip_of(("job.toml", JOB), ("Xa.csv", b"x")), b"Xa.csv", b"\xffa.csv"),
                           "\\xffa.csv", "not valid UTF-8"),
    "zip NUL in name": (patched(zip_of(("job.toml", JOB), ("a_b.csv", b"x")), b"a_b.csv", b"a\0b.csv"),
                        "a\\x00b.csv", "control character"),
    "zip backslash": (zip_of(("job.toml", JOB), ("..\\x", b"x")), "..\\x", "backslash"),
    "zip drive letter": (zip_of(("job.toml", JOB), ("C:/x", b"x")), "C:/x", "drive letter"),
    "no job file": (zip_of(("jobs.toml", JOB)), "archive", "no job file"),
    "job file in a second-level folder": (zip_of(("a/b/job.toml", JOB)), "archive", "no job file"),
    "two job files": (zip_of(("job.toml", JOB), ("job.json", b"{}")), "archive", "two job files"),
    "not an archive": (b"GIF89a" + bytes(600), "archive", "neither a zip nor a tar"),
    "truncated tar.gz": (tar_of(entry("job.toml", data=JOB), entry("x", data=os.urandom(4000)), gz=True)[:-700],
                         "x", "damaged"),
    "job not TOML": (zip_of(("job.toml", b"kind = = 1\n")), "job.toml", "not valid TOML"),
}


@pytest.mark.parametrize("case", HOSTILE)
def test_a_hostile_archive_is_refused_naming_the_member(case, into):
    archive, named, why = HOSTILE[case]
    assert why in refused(archive, into, named)


JOBS = {
    "observations /etc/passwd": ('[[observations]]\nfile = "/etc/passwd"\n', "observations[0].file", "absolute"),
    "ground ../../secret": ('[[ground_control]]\nfile = "../../secret"\ncrs = "EPSG:4978"\n',
                            "ground_control[0].file", "'..' component"),
    "image product ~": ('[[images]]\nid = "a"\nproduct = "~/DIM.XML"\n', "images[0].product", "begins with ~"),
    "second image rpc": ('[[images]]\nid = "a"\n[[images]]\nid = "b"\nrpc = "/etc/x.RPB"\n', "images[1].rpc",
                         "absolute"),
    "image pixels": ('[[images]]\nid = "a"\nimage = "sub/../../x.tif"\n', "images[0].image", "'..' component"),
    "dem geoid": ('[dem]\nfile = "dem.tif"\ngeoid = "/usr/share/proj/egm96_15.gtx"\n', "dem.geoid", "absolute"),
    "result folder": ('[output]\nfolder = "/tmp/elsewhere"\n', "output.folder", "absolute"),
    "history database": ('[history]\ndatabase = "/var/lib/pbcal/history.sqlite"\n', "history.database", "absolute"),
    "priors database": ('[priors]\nfrom_history = "latest"\ndatabase = "..\\\\h.sqlite"\n', "priors.database",
                        "backslash"),
}


@pytest.mark.parametrize("case", JOBS)
def test_a_job_naming_a_file_outside_its_archive_is_refused_by_key(case, into):
    text, key, why = JOBS[case]
    archive = zip_of(("job.toml", b'kind = "calibration"\n' + text.encode()), ("dem.tif", b"x"))
    assert why in refused(archive, into, f"job.toml: {key}")


def test_a_json_job_is_checked_by_key(into):
    archive = tar_of(entry("j/job.json", data=b'{"kind": "strip", "dem": {"file": "/dev/zero"}}'), gz=True)
    assert "absolute" in refused(archive, into, "job.json: dem.file")


def test_a_zip_bomb_is_refused_by_the_ratio_of_the_bytes_that_stream_out(into):
    """128 MiB of zeros in a zip of about 130 kB: every declared size is within the limits
    (1 GiB a member, 2 GiB in all); the bytes as they stream out are not (default ratio)."""
    bomb = zeros_zip(BOMB_MIB)
    assert len(bomb) * Limits().ratio < Limits().ratio_floor_bytes < BOMB_MIB << 20 < Limits().member_bytes
    assert "compression bomb" in refused(bomb, into, "zeros.bin")


def test_a_bomb_whose_header_understates_its_size_is_refused(into):
    """The central directory says 100 bytes for 4 MiB of zeros: zipfile stops at the 100
    bytes and the checksum fails."""
    bomb = zeros_zip(4)
    i = zipfile.ZipFile(io.BytesIO(bomb)).getinfo("zeros.bin")
    assert i.file_size == 4 << 20
    central = bomb.rindex(b"PK\x01\x02")                      # the last central record: zeros.bin's
    assert int.from_bytes(bomb[central + 24:central + 28], "little") == 4 << 20   # its uncompressed size
    patched_bomb = bomb[:central + 24] + (100).to_bytes(4, "little") + bomb[central + 28:]
    assert "damaged" in refused(patched_bomb, into, "zeros.bin")


def test_a_tar_gz_bomb_is_refused(into):
    bomb = tar_of(entry("job.toml", data=JOB), entry("zeros.bin", data=bytes(80 << 20)), gz=True)
    assert "compression bomb" in refused(bomb, into, "zeros.bin")


def test_the_limits_can_be_set(into):
    big = os.urandom(3000)
    members = [("job.toml", JOB)] + [(f"f{i}.bin", big) for i in range(3)]
    assert "per member" in refused(zip_of(*members), into, "f0.bin", Limits(member_bytes=2000))
    assert "bytes, the limit" in refused(zip_of(*members), into, "f2.bin", Limits(total_bytes=8000))
    assert "more than 3 members" in refused(zip_of(*members), into, "f2.bin", Limits(members=3))
    ratio = Limits(ratio=0.5, ratio_floor_bytes=0)
    assert "compression bomb" in refused(zip_of(*members), into, "f1.bin", ratio)
    assert "per member" in refused(tar_of(entry("job.toml", data=JOB), entry("b", data=big)), into, "b",
                                         Limits(member_bytes=2000))
    assert unpack_job(zip_of(*members), into, Limits(member_bytes=3000, total_bytes=10_000, members=4)).is_file()


def test_a_declared_size_beyond_the_limit_is_refused_before_reading(into):
    """A tar header declaring 5 GiB (the archive holds none of it) is refused on its header."""
    t, _ = entry("huge.bin")
    t.size = 5 * 1024 ** 3
    b = io.BytesIO()
    with tarfile.open(fileobj=b, mode="w", format=tarfile.GNU_FORMAT) as tf:
        ti, data = entry("job.toml", data=JOB)
        tf.addfile(ti, io.BytesIO(data))
        b.write(t.tobuf(tarfile.GNU_FORMAT))
    assert "declares 5368709120 bytes" in refused(b.getvalue(), into, "huge.bin")


def test_the_bytes_written_are_counted_whatever_the_header_declared(tmp_path):
    """zipfile and tarfile stop a member at its declared size; the writer does not rely on
    it: a stream that gives more than the limit is refused on the bytes it gives."""
    folder = archive_module._Folder(tmp_path, Limits(member_bytes=1000), 0)
    with pytest.raises(ArchiveRefused, match="^x.bin: unpacks to more than 1000 bytes, the limit per member$"):
        folder.file("x.bin", ("x.bin",), 10, io.BytesIO(bytes(1001)))


def test_an_existing_folder_is_not_replaced(into):
    (into / "job").mkdir()
    with pytest.raises(FileExistsError):
        unpack_job(zip_of(("job.toml", JOB)), into)
    assert [p.name for p in into.iterdir()] == ["job"] and not any((into / "job").iterdir())


def test_a_nested_archive_is_a_file_and_modes_are_the_servers(into):
    inner = zip_of(("../evil", b"x"))
    archive = zip_of(("job.toml", JOB), ("inner.zip", inner), (info("run.sh", stat.S_IFREG | 0o4755), b"#!/bin/sh\n"))
    job = unpack_job(archive, into)
    assert job == into / "job" / "job.toml"
    assert (job.parent / "inner.zip").read_bytes() == inner
    assert sorted(p.name for p in job.parent.iterdir()) == ["inner.zip", "job.toml", "run.sh"]
    assert stat.S_IMODE((job.parent / "run.sh").stat().st_mode) == 0o644
    assert [p.name for p in into.iterdir()] == ["job"]


@pytest.fixture(scope="module")
def prism(tmp_path_factory):
    """A `pbcal simulate prism` folder: {relative name: bytes}."""
    d = tmp_path_factory.mktemp("prism") / "sim"
    assert main(["simulate", "prism", "-o", str(d), "-q"]) == 0
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_a_zipped_simulated_job_unpacks_and_runs(prism, into):
    job = unpack_job(zip_of(*prism.items()), into, name="submitted")
    assert job == into / "submitted" / "job.toml"
    assert {p.relative_to(job.parent).as_posix(): p.read_bytes() for p in job.parent.rglob("*")} == prism
    assert [p.name for p in into.iterdir()] == ["submitted"]
    assert main(["run", str(job), "--no-history", "-q"]) == 0
    assert (job.parent / "result" / "results.json").is_file()


@pytest.mark.parametrize("gz", [False, True])
def test_a_tarred_job_in_a_top_folder_unpacks_from_a_file_of_any_name(prism, into, tmp_path, gz):
    archive = tar_of(entry("prism/", tarfile.DIRTYPE), *(entry(f"prism/{n}", data=b) for n, b in prism.items()),
                     gz=gz)
    path = tmp_path / "upload.zip"                              # the name says zip; the content is told apart
    path.write_bytes(archive)
    job = unpack_job(path, into)
    assert job == into / "job" / "job.toml"
    assert {p.relative_to(job.parent).as_posix(): p.read_bytes() for p in job.parent.rglob("*")} == prism
    assert [p.name for p in into.iterdir()] == ["job"]


def test_a_symbolic_link_in_the_folder_is_an_escape(prism, tmp_path):
    """check_job_paths follows links: a job folder whose data/ is a link to /etc names files outside."""
    d = tmp_path / "job"
    d.mkdir()
    (d / "data").symlink_to("/etc", target_is_directory=True)
    (d / "job.toml").write_bytes(prism["job.toml"].replace(b'"observations.csv"', b'"data/observations.csv"'))
    with pytest.raises(ArchiveRefused, match=r"^job.toml: observations\[0\].file: 'data/observations.csv' resolves "
                                             r"outside the job's folder"):
        check_job_paths(d / "job.toml")
    (d / "job.toml").write_bytes(prism["job.toml"])
    check_job_paths(d / "job.toml")


def test_the_path_keys_are_schema_keys():
    assert all(k in TABLES[t] for t, keys in PATH_KEYS.items() for k in keys)
