"""Writing WebDataset tar shards and the manifest to any fsspec URL.

The commit protocol (docs/DESIGN.md, "The data contract"), one implementation,
:class:`DatasetCommit`, used by :class:`ShardWriter` (the synthetic writer), the converters'
``convert_to_shards`` and the teacher job:

1. Before any work: the destination must accept writes, and temporaries left by a killed
   writer are removed.
2. Each shard is written through :func:`pipeline.storage.atomic_writer`: a local shard is
   written under a hidden temporary name and renamed when complete; an S3 shard appears only
   when its upload completes. Its sha256 and byte count are computed while it is written.
3. ``manifest.json`` is written LAST, atomically, listing every shard. Readers trust only
   the manifest, so a dataset whose writer failed (no manifest) is never read.
4. A dataset that already has a manifest is refused unless ``overwrite=True``. With
   overwrite, the old manifest is removed FIRST (so no reader trusts a half-replaced
   dataset), and new shards replace old ones as each completes.
5. After the manifest is written, every ``.tar`` in the folder that it does not list (old
   shards, shards of a killed run), and the files named after them, are removed: a dataset
   folder belongs to its dataset.
6. An exception inside ``with ShardWriter(...)`` aborts the open shards and writes no
   manifest.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import logging
from typing import Any, Iterable, Optional

import numpy as np
import webdataset as wds

from pipeline import storage
from pipeline.shards.samples import npy_bytes
from pipeline.shards.schema import (
    DOMAINS,
    KINDS,
    MANIFEST_NAME,
    SCHEMA_VERSION,
    SPLITS,
    Manifest,
    ShardError,
    ShardInfo,
    check_key,
    parse_shard_name,
    validate_prior_sample,
    validate_window_sample,
)

log = logging.getLogger(__name__)


class _HashingWriter(io.RawIOBase):
    """Passes writes through to ``f`` while computing sha256 and the byte count."""

    def __init__(self, f, url: str):
        super().__init__()
        self._f, self.url = f, url
        self.sha = hashlib.sha256()
        self.nbytes = 0
        self.dropped = False  # after an abort, late writes (tarfile's __del__) go nowhere

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.dropped:
            return len(b)
        mv = memoryview(b)
        self.sha.update(mv)
        self.nbytes += mv.nbytes
        try:
            self._f.write(b)
        except OSError as err:  # e.g. ENOSPC: name the shard (the OSError names no file)
            raise storage.storage_error(err, self.url, "write") from err
        return mv.nbytes


def encode_sample(sample: dict[str, Any]) -> dict[str, Any]:
    """Entries to bytes: dict/list -> JSON, numpy arrays -> .npy, str -> UTF-8."""
    key = sample.get("__key__")
    out: dict[str, Any] = {"__key__": key}
    for name, value in sample.items():
        if name.startswith("__"):
            continue
        if isinstance(value, (bytes, bytearray, memoryview)):
            out[name] = bytes(value)
        elif isinstance(value, np.ndarray):
            out[name] = npy_bytes(value)
        elif isinstance(value, (dict, list)):
            out[name] = json.dumps(value, sort_keys=True).encode("utf-8")
        elif isinstance(value, str):
            out[name] = value.encode("utf-8")
        else:
            raise TypeError(f"sample {key!r}: entry {name!r} has unsupported type {type(value).__name__}")
    return out


def _validate(sample: dict[str, Any], kind: Optional[str], where: str) -> None:
    if kind == "windows":
        validate_window_sample(sample, where)
    elif kind == "priors":
        validate_prior_sample(sample, where)


class _OpenShard:
    def __init__(self, url: str, name: str, split: str, domain: str):
        self.url, self.name, self.split, self.domain = url, name, split, domain
        self._cm = storage.atomic_writer(url)
        self._file = self._cm.__enter__()
        self._hash = _HashingWriter(self._file, url)
        # An int mtime: tarfile writes a pax header before every entry whose mtime is a
        # float, which doubles the headers a reader parses (bench_data measured it).
        self._tar = wds.TarWriter(self._hash, encoder=False, mtime=0)
        self.num_samples = 0

    @property
    def nbytes(self) -> int:
        return self._hash.nbytes

    def write(self, encoded: dict[str, Any]) -> None:
        self._tar.write(encoded)
        self.num_samples += 1

    def finish(self) -> ShardInfo:
        self._tar.close()  # writes the tar end-of-archive blocks through the hash
        self._cm.__exit__(None, None, None)
        return ShardInfo(
            name=self.name,
            split=self.split,
            domain=self.domain,
            num_samples=self.num_samples,
            sha256=self._hash.sha.hexdigest(),
            bytes=self._hash.nbytes,
        )

    def abort(self, exc: BaseException) -> None:
        self._hash.dropped = True
        try:
            self._cm.__exit__(type(exc), exc, exc.__traceback__)
        except BaseException:  # noqa: BLE001 - the original error is what matters
            pass


def write_shard(
    url: str,
    samples: Iterable[dict[str, Any]],
    split: Optional[str] = None,
    domain: Optional[str] = None,
    kind: Optional[str] = None,
) -> ShardInfo:
    """Write one complete shard at ``url`` (atomically) and return its ShardInfo, whose
    ``name`` is the URL's basename. ``split``/``domain`` default to those parsed from a
    ``<split>-<domain>-NNNNNN.tar`` name. ``kind`` ("windows"|"priors") validates samples.
    Used by the teacher job (one output shard per input shard), followed by
    :func:`write_manifest`."""
    name = storage.basename(url)
    if split is None or domain is None:
        parsed = parse_shard_name(name)
        split = split or parsed[0]
        domain = domain or parsed[1]
    shard = _OpenShard(url, name, split, domain)
    try:
        for sample in samples:
            check_key(sample.get("__key__"), url)
            _validate(sample, kind, url)
            shard.write(encode_sample(sample))
        return shard.finish()
    except BaseException as exc:
        shard.abort(exc)
        raise


def write_manifest(dataset_url: str, manifest: Manifest) -> str:
    """Write ``manifest.json`` atomically (the dataset's commit). Returns its URL."""
    url = storage.join(dataset_url, MANIFEST_NAME)
    data = manifest.model_dump_json(indent=2).encode("utf-8")
    storage.atomic_write_bytes(url, data)
    return url


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class DatasetCommit:
    """The commit protocol of one dataset folder (steps 1, 4 and 5 of the module docstring).

    ``DatasetCommit(dataset_url, kind, overwrite)`` checks the destination, removes left
    temporaries and, if a manifest is there, refuses or (``overwrite``) removes it.
    ``commit(shards, config)`` writes the manifest and removes the shards it does not list."""

    def __init__(self, dataset_url: str, kind: str, overwrite: bool = False):
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
        self.dataset_url = str(dataset_url).rstrip("/") or str(dataset_url)
        self.kind = kind
        self.manifest_url = storage.join(self.dataset_url, MANIFEST_NAME)
        storage.check_writable(self.dataset_url)  # a refusing destination fails before any work
        self.removed_temporaries = storage.remove_temporaries(self.dataset_url)  # of a killed writer
        if storage.exists(self.manifest_url):
            if not overwrite:
                raise FileExistsError(
                    f"a dataset already exists at {self.dataset_url} (it has {MANIFEST_NAME}); "
                    "pass overwrite=True (--overwrite on the command line) to replace it"
                )
            # Remove the commit first: from now on no reader trusts this folder until the
            # new manifest is written.
            storage.remove(self.manifest_url)
            log.info("overwriting dataset at %s: old manifest removed", self.dataset_url)

    def shard_url(self, name: str) -> str:
        return storage.join(self.dataset_url, name)

    def commit(self, shards: Iterable[ShardInfo], config: dict[str, Any]) -> Manifest:
        """Write the manifest (shards in split, domain, name order), then remove orphans."""
        order = {s: i for i, s in enumerate(SPLITS)}
        listed = sorted(shards, key=lambda s: (order.get(s.split, 9), s.domain, s.name))
        manifest = Manifest(schema_version=SCHEMA_VERSION, kind=self.kind,  # type: ignore[arg-type]
                            shards=listed, config=dict(config), created=_now())
        write_manifest(self.dataset_url, manifest)
        keep = {s.name for s in listed}
        entries = [storage.basename(u) for u in storage.list_urls(self.dataset_url)]
        orphans = {e for e in entries if e.endswith(".tar") and e not in keep}
        for entry in entries:
            if any(entry == o or entry.startswith(o + ".") for o in orphans):
                storage.remove(storage.join(self.dataset_url, entry))
        return manifest


class ShardWriter:
    """Write a dataset of window or prior samples as shards plus a manifest.

    ``ShardWriter(dataset_url, kind, config, max_samples_per_shard=256, max_bytes=None,
    overwrite=False, shard_prefix=None)``; ``.write(sample, split, domain)``;
    ``.close() -> Manifest``. Use it as a context manager. Shards are named
    ``[shard_prefix]<split>-<domain>-NNNNNN.tar``; one shard per (split, domain) is open at a
    time, and it is closed when it holds ``max_samples_per_shard`` samples or (if set)
    ``max_bytes`` bytes.
    """

    def __init__(
        self,
        dataset_url: str,
        kind: str,
        config: Optional[dict[str, Any]] = None,
        max_samples_per_shard: int = 256,
        max_bytes: Optional[int] = None,
        overwrite: bool = False,
        shard_prefix: Optional[str] = None,
    ):
        if max_samples_per_shard < 1:
            raise ValueError("max_samples_per_shard must be >= 1")
        self.dataset_url = str(dataset_url).rstrip("/") or str(dataset_url)
        self.kind = kind
        self.config = dict(config or {})
        self.max_samples = max_samples_per_shard
        self.max_bytes = max_bytes
        self.shard_prefix = shard_prefix or ""
        self._open: dict[tuple[str, str], _OpenShard] = {}
        self._next_index: dict[tuple[str, str], int] = {}
        self._done: list[ShardInfo] = []
        self._keys: set[str] = set()
        self._closed = False
        self._commit = DatasetCommit(self.dataset_url, kind, overwrite)
        self.manifest_url = self._commit.manifest_url

    # -- writing --------------------------------------------------------------------------
    def _shard_for(self, split: str, domain: str) -> _OpenShard:
        sk = (split, domain)
        shard = self._open.get(sk)
        if shard is None:
            index = self._next_index.get(sk, 0)
            self._next_index[sk] = index + 1
            name = f"{self.shard_prefix}{split}-{domain}-{index:06d}.tar"
            shard = _OpenShard(self._commit.shard_url(name), name, split, domain)
            self._open[sk] = shard
        return shard

    def write(self, sample: dict[str, Any], split: str, domain: str) -> None:
        if self._closed:
            raise RuntimeError("ShardWriter is closed")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
        if domain not in DOMAINS:
            raise ValueError(f"domain must be one of {DOMAINS}, not {domain!r}")
        where = f"{self.dataset_url} ({split}-{domain})"
        key = check_key(sample.get("__key__"), where)
        if key in self._keys:
            raise ShardError(where, key, "duplicate sample key in this dataset")
        if self.kind == "windows":
            meta = validate_window_sample(sample, where)
            if (meta.split, meta.domain) != (split, domain):
                raise ShardError(
                    where, key, f"json says split={meta.split!r} domain={meta.domain!r}, written as {split}/{domain}"
                )
        else:
            validate_prior_sample(sample, where)
        encoded = encode_sample(sample)
        shard = self._shard_for(split, domain)
        shard.write(encoded)
        self._keys.add(key)
        if shard.num_samples >= self.max_samples or (
            self.max_bytes is not None and shard.nbytes >= self.max_bytes
        ):
            self._done.append(shard.finish())
            del self._open[(split, domain)]

    # -- commit / abort -------------------------------------------------------------------
    def close(self) -> Manifest:
        """Finish the open shards, then write the manifest (last). Returns the Manifest."""
        if self._closed:
            raise RuntimeError("ShardWriter is already closed")
        try:
            for sk in list(self._open):
                self._done.append(self._open.pop(sk).finish())
        except BaseException as exc:
            self.abort(exc)
            raise
        self._closed = True
        manifest = self._commit.commit(self._done, self.config)
        return manifest

    def abort(self, exc: Optional[BaseException] = None) -> None:
        """Drop the open shards and write no manifest."""
        exc = exc or RuntimeError("aborted")
        for sk in list(self._open):
            self._open.pop(sk).abort(exc)
        self._closed = True

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is not None:
            if not self._closed:
                self.abort(exc)
            return False
        if not self._closed:
            self.close()
        return False
