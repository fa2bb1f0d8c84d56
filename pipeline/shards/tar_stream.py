"""The regular files of an uncompressed tar stream, in order: ``(name, bytes)`` pairs.

Why not ``tarfile``: webdataset's ``tar_file_iterator`` wraps ``tarfile.open(mode="r|*")``,
whose stream layer reads a shard in small pieces through several Python calls each. On a
64-sample shard of 96x320 windows (bench_data's) it took 48 ms against 9.6 ms for this
reader, side by side; beside the PNG decode that is a sixth of the loader's time per sample
(before, the writer's pax headers doubled the headers to parse). This reader handles
what the writers of this project and of the field produce (POSIX ustar with its ``prefix``,
pax ``x``/``g`` headers, GNU long names, base-256 sizes), checks every header's checksum,
and raises :class:`TarFormatError` on a truncated or corrupt stream, where ``tarfile`` stops
silently at a bad header after the first.
"""

from __future__ import annotations

import re
from typing import IO, Iterator, Optional

BLOCK = 512
_META = re.compile(r"__[^/]*__($|/)")  # webdataset's skip_meta: "__key__"-like names
_REGULAR = (b"0", b"\0", b"7")  # regular file, old-style regular file, contiguous file


class TarFormatError(ValueError):
    """The stream is not a complete, uncompressed tar."""


def _number(field: bytes, what: str, offset: int) -> int:
    if field[:1] and field[0] & 0x80:  # GNU base-256, for sizes of 8 GiB and more
        return int.from_bytes(field[1:], "big")
    text = field.split(b"\0", 1)[0].strip()
    try:
        return int(text, 8) if text else 0
    except ValueError:
        raise TarFormatError(f"header at byte {offset}: {what} field {field!r} is not a number") from None


def _read_exact(stream: IO[bytes], size: int, what: str, offset: int) -> bytes:
    data = stream.read(size)
    if len(data) != size:
        raise TarFormatError(f"{what} at byte {offset} is cut short: {len(data)} of {size} bytes")
    return data


def _pax_records(data: bytes, offset: int) -> dict[str, str]:
    """``"<len> <key>=<value>\\n"`` records of a pax extended header."""
    records, pos = {}, 0
    while pos < len(data) and data[pos:pos + 1] != b"\0":
        space = data.find(b" ", pos)
        try:
            length = int(data[pos:space])
        except ValueError:
            raise TarFormatError(f"pax header at byte {offset}: bad record length") from None
        key, _, value = data[space + 1 : pos + length - 1].partition(b"=")
        records[key.decode("utf-8")] = value.decode("utf-8")
        pos += length
    return records


def iter_tar_files(stream: IO[bytes]) -> Iterator[tuple[str, bytes]]:
    """``(name, data)`` of every regular file of ``stream`` (directories, links and
    ``__meta__`` names skipped), reading it once from start to end."""
    offset = 0
    long_name: Optional[str] = None
    pax: dict[str, str] = {}
    while True:
        header = stream.read(BLOCK)
        if not header:
            if offset == 0:
                raise TarFormatError("empty stream: not a tar")
            return  # tolerated, like tarfile: an archive without its closing zero blocks
        if len(header) < BLOCK:
            raise TarFormatError(f"header at byte {offset} is cut short: {len(header)} of {BLOCK} bytes")
        if header.count(0) == BLOCK:
            return  # the end-of-archive marker
        if header[:2] == b"\x1f\x8b":
            raise TarFormatError("a gzip stream: shards are uncompressed tars")
        try:
            stored = _number(header[148:156], "checksum", offset)
        except TarFormatError:
            stored = -1
        if stored != sum(header[:148]) + 8 * 32 + sum(header[156:]):
            raise TarFormatError(f"header at byte {offset} has a bad checksum (corrupt, or not a tar)")
        size = _number(header[124:136], "size", offset)
        kind = header[156:157]
        data_offset = offset + BLOCK
        padded = size + (-size) % BLOCK
        if kind in (b"x", b"L", b"g", b"K"):  # headers that describe the next entry, or none
            data = _read_exact(stream, padded, "extended header", data_offset)[:size]
            if kind == b"x":
                pax = _pax_records(data, offset)
            elif kind == b"L":
                long_name = data.split(b"\0", 1)[0].decode("utf-8")
            offset = data_offset + padded
            continue
        if "size" in pax:
            size = int(pax["size"])
            padded = size + (-size) % BLOCK
        if kind in _REGULAR:
            name = pax.get("path") or long_name
            if name is None:
                name = header[:100].split(b"\0", 1)[0].decode("utf-8")
                prefix = header[345:500].split(b"\0", 1)[0] if header[257:263] == b"ustar\0" else b""
                if prefix:
                    name = prefix.decode("utf-8") + "/" + name
            data = _read_exact(stream, size, f"data of {name!r}", data_offset)
            _read_exact(stream, padded - size, f"padding of {name!r}", data_offset + size)
            if not _META.match(name):
                yield name, data
        else:  # directories, links, devices
            _read_exact(stream, padded, "entry", data_offset)
        long_name, pax = None, {}
        offset = data_offset + padded
