"""A dataset's manifest: reading it, selecting its shards, hashing and verifying them.

A reader trusts only ``manifest.json`` (docs/DESIGN.md, "The data contract"): the shard URLs
come from the manifest, never from listing the folder, so a half-written dataset (no manifest)
is never read.
"""

from __future__ import annotations

import hashlib
import json
from typing import Optional

from pipeline import storage
from pipeline.shards.schema import (
    MANIFEST_NAME,
    Manifest,
    ShardError,
    ShardInfo,
    check_schema_version,
)


class DatasetError(RuntimeError):
    """A dataset-level problem (no manifest, unreachable store, nothing to read)."""


class ManifestNotFound(DatasetError, FileNotFoundError):
    pass


def manifest_url(dataset_url: str) -> str:
    return storage.join(str(dataset_url).rstrip("/"), MANIFEST_NAME)


def read_manifest(dataset_url: str) -> Manifest:
    """The dataset's manifest. Raises ManifestNotFound ("no manifest.json at <url>: the
    dataset is incomplete or not a dataset") or DatasetError naming the URL."""
    return _parse_manifest(*_manifest_bytes(dataset_url))


def identified_manifest(dataset_url: str) -> tuple[Manifest, str]:
    """The dataset's manifest and its identity (:func:`manifest_sha256`), from one read."""
    url, data = _manifest_bytes(dataset_url)
    return _parse_manifest(url, data), hashlib.sha256(data).hexdigest()


def _manifest_bytes(dataset_url: str) -> tuple[str, bytes]:
    url = manifest_url(dataset_url)
    try:
        return url, storage.read_bytes(url)
    except FileNotFoundError as err:
        raise ManifestNotFound(
            f"no manifest.json at {dataset_url}: the dataset is incomplete or not a dataset"
        ) from err
    except Exception as err:  # noqa: BLE001
        raise DatasetError(f"cannot read {url}: {err}") from err


def _parse_manifest(url: str, data: bytes) -> Manifest:
    try:
        raw = json.loads(data)
    except ValueError as err:
        raise DatasetError(f"{url} is not valid JSON: {err}") from err
    if not isinstance(raw, dict):
        raise DatasetError(f"{url} is not a JSON object")
    try:
        check_schema_version(raw.get("schema_version"), url, None)
        return Manifest.model_validate(raw)
    except ShardError as err:
        raise DatasetError(f"{url}: {err.reason}") from err
    except Exception as err:  # noqa: BLE001 - pydantic names the field
        raise DatasetError(f"{url} is not a valid manifest: {err}") from err


def shard_url(dataset_url: str, shard: ShardInfo) -> str:
    return storage.join(str(dataset_url).rstrip("/"), shard.name)


def select_shards(
    dataset_url: str,
    manifest: Manifest,
    split: Optional[str] = None,
    domain: Optional[str] = None,
) -> list[tuple[str, ShardInfo]]:
    """(URL, ShardInfo) of the manifest's non-empty shards of a split/domain (None = any)."""
    return [
        (shard_url(dataset_url, s), s)
        for s in manifest.select(split, domain)
        if s.num_samples > 0
    ]


def require_samples(selected: list, dataset_url: str, split, domain) -> None:
    if not selected:
        raise DatasetError(
            f"{dataset_url}: the manifest lists no samples for split={split!r} domain={domain!r}"
        )


def sha256_of(url: str, chunk: int = 2**20) -> tuple[str, int]:
    """sha256 hex digest and byte count of a file, streamed."""
    h = hashlib.sha256()
    n = 0
    with storage.open_url(url, "rb") as f:
        while True:
            block = f.read(chunk)
            if not block:
                break
            h.update(block)
            n += len(block)
    return h.hexdigest(), n


def verify_dataset(dataset_url: str) -> list[str]:
    """Re-hash every shard against the manifest; returns the problems ([] = all good)."""
    manifest = read_manifest(dataset_url)
    problems = []
    for s in manifest.shards:
        url = shard_url(dataset_url, s)
        try:
            digest, n = sha256_of(url)
        except FileNotFoundError:
            problems.append(f"{url}: missing")
            continue
        except Exception as err:  # noqa: BLE001
            problems.append(f"{url}: cannot read: {err}")
            continue
        if n != s.bytes:
            problems.append(f"{url}: {n} bytes, the manifest says {s.bytes}")
        if digest != s.sha256:
            problems.append(f"{url}: sha256 {digest[:16]}..., the manifest says {s.sha256[:16]}...")
    return problems


def manifest_sha256(dataset_url: str) -> str:
    """The identity of a dataset: the sha256 of its manifest (which lists every shard's sha256)."""
    return identified_manifest(dataset_url)[1]
