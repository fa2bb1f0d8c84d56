"""The identity of a dataset: the sha256 of its manifest (which lists every shard's sha256)."""

import hashlib

from pipeline import storage
from pipeline.shards.reader import manifest_url, read_manifest


def manifest_sha256(dataset_url: str) -> str:
    read_manifest(dataset_url)  # the clear "no manifest" error first
    return hashlib.sha256(storage.read_bytes(manifest_url(dataset_url))).hexdigest()
