"""The shard tar reader against Python's tarfile and webdataset's writer: the same files in
the same order for every tar format, and a clear error for every kind of damage."""

from __future__ import annotations

import io
import tarfile

import pytest
import webdataset as wds

from pipeline.shards.tar_stream import TarFormatError, iter_tar_files

LONG = "seq/" + "d" * 120 + "/000001.frame0.png"  # past ustar's 100-character name field


def _tar(fmt: int, files: list[tuple[str, bytes]], extras: bool = True, mtime: float = 1.5) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=fmt) as tar:
        if extras:
            folder = tarfile.TarInfo("a-folder")
            folder.type = tarfile.DIRTYPE
            tar.addfile(folder)
            link = tarfile.TarInfo("a-link")
            link.type, link.linkname = tarfile.SYMTYPE, "l" * 150  # a GNU/pax long link name
            tar.addfile(link)
        for name, data in files:
            info = tarfile.TarInfo(name)
            info.size, info.mtime = len(data), mtime
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


FILES = [
    ("k000/000000.json", b'{"a": 1}'),
    ("k000/000000.frame0.png", bytes(range(256)) * 2),  # exactly one block
    ("k000/000000.empty", b""),
    ("nächte/000001.frame-1.png", b"x" * 1000),  # a non-ASCII name: a pax path header
    ("__meta__", b"skipped, as webdataset skips it"),
    (LONG, b"y" * 513),
]
EXPECTED = [f for f in FILES if f[0] != "__meta__"]


@pytest.mark.parametrize("fmt", [tarfile.PAX_FORMAT, tarfile.GNU_FORMAT], ids=["pax", "gnu"])
def test_same_files_as_tarfile_in_every_format(fmt):
    data = _tar(fmt, FILES)
    assert list(iter_tar_files(io.BytesIO(data))) == EXPECTED
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:  # the reference agrees on what is there
        ref = [(m.name, tar.extractfile(m).read()) for m in tar if m.isreg() and m.name != "__meta__"]
    assert ref == EXPECTED


def test_ustar_prefix_field_joins_the_name():
    name = "p" * 90 + "/" + "n" * 60  # > 100 characters, splittable at the slash: prefix + name
    data = _tar(tarfile.USTAR_FORMAT, [(name, b"z")], extras=False, mtime=0)
    assert data[345:435] == b"p" * 90  # stored in the prefix field, not as a pax header
    assert list(iter_tar_files(io.BytesIO(data))) == [(name, b"z")]


def test_reads_what_webdatasets_writer_writes():
    buf = io.BytesIO()
    with wds.TarWriter(buf, encoder=False) as writer:  # float time.time() mtimes: pax headers
        for i in range(3):
            writer.write({"__key__": f"s{i}", "json": b"{}", "frame0.png": bytes([i]) * 700})
    buf.seek(0)
    ref = [(e["fname"], e["data"]) for e in wds.tariterators.tar_file_iterator(io.BytesIO(buf.getvalue()))]
    assert list(iter_tar_files(buf)) == ref and len(ref) == 6


def test_missing_end_of_archive_blocks_are_tolerated():
    data = _tar(tarfile.GNU_FORMAT, FILES, extras=False)
    end = data.rindex(b"y" * 513) + 1024  # the last entry's data and padding, no zero blocks
    assert list(iter_tar_files(io.BytesIO(data[:end]))) == EXPECTED


@pytest.mark.parametrize("cut", ["header", "data", "padding"])
def test_truncation_raises_naming_the_byte(cut):
    data = _tar(tarfile.GNU_FORMAT, FILES, extras=False)
    at = data.index(b"x" * 1000)
    end = {"header": at - 200, "data": at + 500, "padding": at + 1010}[cut]
    with pytest.raises(TarFormatError, match="cut short"):
        list(iter_tar_files(io.BytesIO(data[:end])))


def test_corrupt_header_mid_stream_raises_where_tarfile_stops_silently():
    data = bytearray(_tar(tarfile.GNU_FORMAT, FILES, extras=False))
    at = data.index(b"x" * 1000) - 512  # the header of the fourth file
    data[at + 10] ^= 0xFF
    with tarfile.open(fileobj=io.BytesIO(bytes(data))) as tar:
        assert len([m for m in tar if m.isreg()]) == 3  # tarfile: fewer files, no error
    with pytest.raises(TarFormatError, match=f"header at byte {at} has a bad checksum"):
        list(iter_tar_files(io.BytesIO(bytes(data))))


@pytest.mark.parametrize("data, message", [
    (b"", "empty stream"),
    (b"\x1f\x8b" + b"\0" * 600, "gzip"),
    (b"this is not a tar file at all" * 40, "bad checksum"),
])
def test_what_is_not_a_tar_is_named(data, message):
    with pytest.raises(TarFormatError, match=message):
        list(iter_tar_files(io.BytesIO(data)))
