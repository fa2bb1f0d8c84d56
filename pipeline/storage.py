"""URLs and filesystems: every side effect on storage goes through here (fsspec/s3fs).

A URL is anything fsspec understands: a local path (absolute or relative), ``file://``,
``s3://bucket/key``, ``gs://``, ``memory://`` and so on.

S3 settings come ONLY from the environment and the standard AWS chain, as the AWS tools
take them (nothing here reads a config file of ours, and credentials are never logged):

- ``AWS_ENDPOINT_URL_S3`` or ``AWS_ENDPOINT_URL``: the endpoint (MinIO, moto, Ceph, ...);
- ``AWS_REGION`` or ``AWS_DEFAULT_REGION``: the region;
- credentials: botocore's chain (``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``/
  ``AWS_SESSION_TOKEN``, ``AWS_PROFILE`` and ``~/.aws``, instance or pod roles);
- ``DASP_S3_ANON=1``: anonymous (unsigned) access to public buckets;
- ``DASP_S3_CONNECT_TIMEOUT`` (s, default 5), ``DASP_S3_READ_TIMEOUT`` (s, default 60) and
  ``DASP_S3_MAX_ATTEMPTS`` (default 3): how long an unreachable endpoint is retried before
  the error names the URL;
- ``DASP_S3_STREAM_RETRY_S`` (s, default 60): how long a shard stream that fails mid-way
  (connections dropped, 503s beyond botocore's own retries) keeps reopening at the byte it
  reached, with exponential backoff, before the error names the shard.

Shards are read through :func:`open_read_stream`: any fsspec URL, with object-store reads
prefetched in a thread. Streaming through s3fs beats ``pipe:aws s3 cp`` about 8x
(docs/DESIGN.md). Nothing is registered with webdataset, so DataLoader workers need no setup.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import posixpath
import queue
import re
import threading
import time
import uuid
import warnings
from typing import IO, Any, Callable, Iterator

import fsspec

# Object stores where a single PUT (or a completed multipart upload) is atomic.
_OBJECT_STORES = {"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "adl"}

# Read-ahead block for streaming shards from object storage: the tar reader reads 512-byte
# headers, so a large read-ahead block turns them into few ranged GETs.
STREAM_BLOCK_SIZE = 8 * 2**20

# Chunk of a whole-file copy through pyarrow (a checkpoint of ~360 MB, DASP at 64x96), the
# size Ray Train's own checkpoint transfers use. pyarrow's default of 1 MiB makes one ranged GET
# per MiB: a DASP checkpoint took 94 s to copy off moto against 2.8 s at 64 MiB (2026-12-22).
COPY_CHUNK_SIZE = 64 * 2**20


class StorageError(OSError):
    """A storage operation failed; the message names the URL."""


class DestinationError(StorageError):
    """A destination that refuses writes (no such bucket, access denied, a read-only or full
    filesystem); the message names it. :func:`check_writable` raises it before any work."""


def _env_float(name: str, default: float) -> float:
    value = os.environ.get(name)
    if value in (None, ""):
        return default
    try:
        return float(value)
    except ValueError as err:
        raise ValueError(f"environment variable {name}={value!r} is not a number") from err


def s3_endpoint() -> str | None:
    """The S3 endpoint override: ``AWS_ENDPOINT_URL_S3``, else ``AWS_ENDPOINT_URL`` (None: AWS)."""
    return os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")


def s3_region() -> str | None:
    """The S3 region: ``AWS_REGION``, else ``AWS_DEFAULT_REGION`` (None: the client's default)."""
    return os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION")


def s3_storage_options() -> dict[str, Any]:
    """s3fs options from the environment (see the module docstring). No credentials are put
    here: botocore's own chain finds them, so they never pass through our code or logs."""
    options: dict[str, Any] = {}
    client_kwargs: dict[str, Any] = {}
    endpoint = s3_endpoint()
    if endpoint:
        client_kwargs["endpoint_url"] = endpoint
    region = s3_region()
    if region:
        client_kwargs["region_name"] = region
    if client_kwargs:
        options["client_kwargs"] = client_kwargs
    if os.environ.get("DASP_S3_ANON", "0").strip().lower() in ("1", "true", "yes"):
        options["anon"] = True
    # Other processes (Ray workers, the teacher's actors, a second job) write the same bucket:
    # a listings cache in a long-lived process would report their deletions and writes late.
    options["use_listings_cache"] = False
    options["config_kwargs"] = {
        "connect_timeout": _env_float("DASP_S3_CONNECT_TIMEOUT", 5.0),
        "read_timeout": _env_float("DASP_S3_READ_TIMEOUT", 60.0),
        "retries": {"max_attempts": int(_env_float("DASP_S3_MAX_ATTEMPTS", 3))},
    }
    return options


def protocol_of(url: str) -> str:
    """The fsspec protocol of a URL ("file" for plain paths)."""
    proto = fsspec.core.split_protocol(str(url))[0]
    return proto or "file"


def is_local(url: str) -> bool:
    return protocol_of(url) in ("file", "local")


def storage_options_for(url: str) -> dict[str, Any]:
    """fsspec options for a URL: S3 settings from the environment; nothing for others."""
    if protocol_of(url) in ("s3", "s3a"):
        return s3_storage_options()
    return {}


def fs_for(url: str) -> tuple[fsspec.AbstractFileSystem, str]:
    """The filesystem for a URL and the path within it. Instances are cached by fsspec
    (keyed by the options, so a changed environment gives a fresh client)."""
    url = str(url)
    fs, path = fsspec.core.url_to_fs(url, **storage_options_for(url))
    return fs, path


def join(url: str, *parts: str) -> str:
    """Join URL parts with "/" (works for paths and for scheme://bucket/key URLs)."""
    out = str(url)
    for part in parts:
        part = str(part)
        if not part:
            continue
        if "://" in part or part.startswith("/"):
            raise ValueError(f"cannot join {part!r} onto {out!r}: it is absolute")
        out = out.rstrip("/") + "/" + part.lstrip("/") if out else part
    return out


def basename(url: str) -> str:
    return posixpath.basename(str(url).rstrip("/"))


# Errors of a destination that refuses writes, rather than of a flaky connection.
_REFUSED_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT}


def storage_error(err: Exception, url: str, what: str) -> StorageError:
    """``err`` as a StorageError naming ``url`` (a DestinationError when a write is refused)."""
    if isinstance(err, StorageError):
        return err
    refused = what == "write" and (isinstance(err, (PermissionError, FileNotFoundError))
                                   or getattr(err, "errno", None) in _REFUSED_ERRNOS)
    return (DestinationError if refused else StorageError)(f"cannot {what} {url}: {type(err).__name__}: {err}")


def exists(url: str) -> bool:
    """Whether a file (or folder) exists at the URL. An unreachable store raises
    StorageError naming the URL (it is not reported as "absent")."""
    fs, path = fs_for(url)
    try:
        return bool(fs.exists(path))
    except FileNotFoundError:
        return False
    except Exception as err:  # noqa: BLE001 - anything from the store is re-raised with the URL
        raise storage_error(err, url, "reach") from err


def open_url(url: str, mode: str = "rb", **kwargs: Any) -> IO:
    """Open a URL through fsspec. Reads from object stores stream with a large read-ahead
    block. Errors name the URL (FileNotFoundError stays a FileNotFoundError)."""
    fs, path = fs_for(url)
    if "r" in mode and not is_local(url):
        kwargs.setdefault("block_size", STREAM_BLOCK_SIZE)
        kwargs.setdefault("cache_type", "readahead")
    try:
        return fs.open(path, mode, **kwargs)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"no such file: {url}") from err
    except Exception as err:  # noqa: BLE001
        raise storage_error(err, url, "open") from err


def read_bytes(url: str) -> bytes:
    with open_url(url, "rb") as f:
        return f.read()


def list_urls(url: str) -> list[str]:
    """URLs of the entries directly under a folder URL (sorted); [] if it does not exist."""
    fs, path = fs_for(url)
    try:
        entries = fs.ls(path, detail=False)
    except FileNotFoundError:
        return []
    except Exception as err:  # noqa: BLE001
        raise storage_error(err, url, "list") from err
    names = sorted(basename(e) for e in entries)
    return [join(url, n) for n in names if n]


def remove(url: str, missing_ok: bool = True) -> None:
    fs, path = fs_for(url)
    try:
        fs.rm(path)
    except FileNotFoundError:
        if not missing_ok:
            raise
    except Exception as err:  # noqa: BLE001
        raise storage_error(err, url, "remove") from err


def makedirs(url: str) -> None:
    """Create a folder (a no-op on object stores)."""
    if protocol_of(url) in _OBJECT_STORES:
        return
    fs, path = fs_for(url)
    try:
        fs.makedirs(path, exist_ok=True)
    except Exception as err:  # noqa: BLE001
        raise storage_error(err, url, "create folder") from err


def check_writable(url: str) -> None:
    """Write and remove a small probe object under ``url``, so that a destination that
    refuses writes fails now, naming the location, rather than after the work is done."""
    probe = join(url, f".dasp-write-probe-{uuid.uuid4().hex[:12]}")
    try:
        makedirs(url)
        atomic_write_bytes(probe, b"dasp write probe\n")
    except Exception as err:  # noqa: BLE001 - NoSuchBucket, AccessDenied, EROFS, ENOSPC, ...
        cause = err.__cause__ or err
        reason = (str(cause).strip().splitlines() or [""])[0][:200]
        raise DestinationError(f"cannot write to {url}: {type(cause).__name__}: {reason}") from err
    remove(probe)


_TMP_PATTERN = re.compile(r"^\..+\.tmp-[0-9a-f]{12}$")


def _tmp_name(path: str) -> str:
    head, tail = posixpath.split(path)
    return posixpath.join(head, f".{tail}.tmp-{uuid.uuid4().hex[:12]}")


def remove_temporaries(url: str) -> list[str]:
    """Remove the temporary files that a killed writer left in the folder ``url`` (the hidden
    names of :func:`atomic_writer`; object stores leave none). Returns their URLs. Call it
    only where no other writer is writing into the same folder."""
    found = [u for u in list_urls(url) if _TMP_PATTERN.match(basename(u))]
    for u in found:
        remove(u)
    return found


@contextlib.contextmanager
def atomic_writer(url: str) -> Iterator[IO[bytes]]:
    """A binary file that appears at ``url`` complete or not at all.

    - local (and other non-object-store filesystems): written to a hidden temporary name in
      the same folder, flushed, then renamed over the target (``os.replace`` is atomic);
    - object stores: one upload that completes only when the block exits normally (an S3
      object appears only once its PUT or multipart upload completes); on error the
      multipart upload is aborted and the buffer dropped, so nothing appears.
    """
    fs, path = fs_for(url)
    proto = protocol_of(url)
    if proto in _OBJECT_STORES:
        try:
            f = fs.open(path, "wb")
        except Exception as err:  # noqa: BLE001
            raise storage_error(err, url, "write") from err
        try:
            yield f
        except BaseException:
            with contextlib.suppress(Exception):
                f.discard()
            with contextlib.suppress(Exception):
                f.closed = True
            raise
        try:
            f.close()  # completes the PUT / multipart upload: the object appears now
        except Exception as err:  # noqa: BLE001
            with contextlib.suppress(Exception):
                f.discard()
            raise storage_error(err, url, "write") from err
        return
    if is_local(url):
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        tmp = _tmp_name(path)
        f = open(tmp, "wb")  # noqa: SIM115
        try:
            yield f
            f.flush()
            os.fsync(f.fileno())
            f.close()
            os.replace(tmp, path)
        except BaseException:
            f.close()
            with contextlib.suppress(FileNotFoundError):
                os.remove(tmp)
            raise
        return
    # Other fsspec filesystems: temporary name, then a move.
    tmp = _tmp_name(path)
    try:
        f = fs.open(tmp, "wb")
    except Exception as err:  # noqa: BLE001
        raise storage_error(err, url, "write") from err
    try:
        yield f
        f.close()
        fs.mv(tmp, path)
    except BaseException:
        with contextlib.suppress(Exception):
            f.close()
        with contextlib.suppress(Exception):
            fs.rm(tmp)
        raise


def atomic_write_bytes(url: str, data: bytes) -> None:
    """Write a small file atomically (temporary name + rename; one PUT on object stores)."""
    fs, path = fs_for(url)
    if protocol_of(url) in _OBJECT_STORES:
        try:
            fs.pipe_file(path, data)
        except Exception as err:  # noqa: BLE001
            raise storage_error(err, url, "write") from err
        return
    with atomic_writer(url) as f:
        f.write(data)


def place_local_file(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """``dst`` becomes ``src``'s content, complete or not at all: a hard link where both are on
    one filesystem (a checkpoint kept twice costs its bytes once), else a copy; either goes to
    a temporary name first, then is renamed."""
    import shutil

    tmp = f"{os.fspath(dst)}.partial"
    with contextlib.suppress(FileNotFoundError):
        os.remove(tmp)
    try:
        os.link(src, tmp)
    except OSError:  # another filesystem, or one without hard links
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


# ---------------------------------------------------------------------------------------
# streaming reads


def open_read_stream(url: str) -> IO[bytes]:
    """A sequential byte stream of any fsspec URL (a shard). Object store reads are
    prefetched a few blocks ahead in a thread (:class:`PrefetchReader`); FileNotFoundError
    when the object does not exist."""
    try:
        if protocol_of(url) in _OBJECT_STORES:
            return io.BufferedReader(PrefetchReader(lambda: open_url(url, "rb"), url), buffer_size=2**20)
        return open_url(url, "rb")
    except FileNotFoundError:
        raise
    except StorageError:
        raise
    except Exception as err:  # noqa: BLE001
        raise storage_error(err, url, "open") from err


class PrefetchReader(io.RawIOBase):
    """Sequential reader that fetches the next blocks of ``opener()``'s file in a background
    thread, so that network transfer overlaps decoding. At most ``depth`` blocks are buffered
    (memory stays bounded: streaming, not loading). Errors of the fetch thread are raised by
    read().

    A stream that fails mid-way (a dropped connection, a 503 burst) is reopened at the byte
    it reached, with exponential backoff, for up to ``retry_s`` seconds
    (``DASP_S3_STREAM_RETRY_S``); so a short outage costs time, not samples, and a long one
    fails with an error naming the URL. A missing file is not retried."""

    def __init__(self, opener: Callable[[], IO[bytes]], url: str, block_size: int = 4 * 2**20, depth: int = 2,
                 retry_s: float | None = None):
        super().__init__()
        self._open, self.url, self._bs = opener, url, block_size
        self.retry_s = _env_float("DASP_S3_STREAM_RETRY_S", 60.0) if retry_s is None else retry_s
        self.retries = 0
        self._offset = 0
        self._f: IO[bytes] | None = None
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._buf = memoryview(b"")  # the current block; a view, so handing it out copies nothing twice
        self._eof = False
        self._stop = threading.Event()
        self._retrying(lambda: None)  # open now: a missing or unreachable file fails at open
        self._thread = threading.Thread(target=self._run, name="dasp-prefetch", daemon=True)
        self._thread.start()

    def _retrying(self, read: Callable[[], bytes | None]):
        """``read()`` on the open file (reopened at ``_offset`` after a failure), retried."""
        deadline, delay = None, 0.25
        while True:
            try:
                if self._f is None:
                    self._f = self._open()
                    if self._offset:
                        self._f.seek(self._offset)
                return read()
            except FileNotFoundError:
                raise
            except Exception as err:  # noqa: BLE001 - whatever the store and its client raise
                now = time.monotonic()
                deadline = deadline or now + self.retry_s
                with contextlib.suppress(Exception):
                    self._f.close()
                self._f = None
                if now >= deadline or self._stop.is_set():
                    raise StorageError(f"cannot read {self.url} at byte {self._offset} after retrying for "
                                       f"{self.retry_s:g} s: {type(err).__name__}: {err}") from err
                if not self.retries:
                    warnings.warn(f"{self.url}: read failed at byte {self._offset} ({type(err).__name__}); "
                                  f"retrying for up to {self.retry_s:g} s", stacklevel=2)
                self.retries += 1
                self._stop.wait(min(delay, max(deadline - now, 0.0)))
                delay = min(2 * delay, 8.0)

    def _read_block(self) -> bytes:
        block = self._f.read(self._bs)
        self._offset += len(block)
        return block

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                block = self._retrying(self._read_block)
                self._put(block)
                if not block:
                    return
        except BaseException as err:  # noqa: BLE001 - handed to the reader
            self._put(err)

    def _put(self, item) -> None:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        while not self._buf and not self._eof:
            item = self._q.get()
            if isinstance(item, StorageError):
                raise item
            if isinstance(item, BaseException):
                raise StorageError(f"cannot read {self.url}: {type(item).__name__}: {item}") from item
            if not item:
                self._eof = True
            self._buf = memoryview(item)
        n = min(len(b), len(self._buf))
        b[:n] = self._buf[:n]
        self._buf = self._buf[n:]
        return n

    def close(self) -> None:
        if not self.closed:
            self._stop.set()
            self._thread.join(timeout=5)
            with contextlib.suppress(Exception):
                if self._f is not None:
                    self._f.close()
        super().close()
