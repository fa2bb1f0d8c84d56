"""WebDataset shards on any fsspec URL: the data contract, the writer and the readers.

See docs/DESIGN.md ("The data contract") and docs/INTERFACES.md. One module per concern:
``schema`` (the contract), ``writer`` (the commit protocol), ``manifest`` (reading, selecting,
verifying), ``decode`` (bytes to tensors), ``loaders`` (training and evaluation streams), ``skips``
(the bad-sample budget), ``reader_config`` (the reader's settings, no torch). Import from here::

    from pipeline.shards import ShardWriter, read_manifest, train_loader, eval_loader
"""

# Where each public name lives; imported on first use (PEP 562), so that importing the config
# model alone pulls in no torch, webdataset or PIL.
_HOME = {
    "DatasetError": "pipeline.shards.manifest",
    "EvalLoader": "pipeline.shards.loaders",
    "MANIFEST_NAME": "pipeline.shards.schema",
    "Manifest": "pipeline.shards.schema",
    "ManifestNotFound": "pipeline.shards.manifest",
    "PriorMeta": "pipeline.shards.schema",
    "ReaderConfig": "pipeline.shards.reader_config",
    "SCHEMA_VERSION": "pipeline.shards.schema",
    "ShardError": "pipeline.shards.schema",
    "ShardInfo": "pipeline.shards.schema",
    "ShardWriter": "pipeline.shards.writer",
    "SkipCounter": "pipeline.shards.skips",
    "StreamShape": "pipeline.shards.loaders",
    "SkipLimitExceeded": "pipeline.shards.skips",
    "TrainLoader": "pipeline.shards.loaders",
    "WindowMeta": "pipeline.shards.schema",
    "decode_prior": "pipeline.shards.decode",
    "decode_window": "pipeline.shards.decode",
    "encode_sample": "pipeline.shards.writer",
    "eval_loader": "pipeline.shards.loaders",
    "identified_manifest": "pipeline.shards.manifest",
    "iter_samples": "pipeline.shards.loaders",
    "iter_tar_samples": "pipeline.shards.decode",
    "manifest_sha256": "pipeline.shards.manifest",
    "manifest_url": "pipeline.shards.manifest",
    "prior_train_loader": "pipeline.shards.loaders",
    "read_manifest": "pipeline.shards.manifest",
    "select_shards": "pipeline.shards.manifest",
    "sha256_of": "pipeline.shards.manifest",
    "train_loader": "pipeline.shards.loaders",
    "validate_prior_sample": "pipeline.shards.schema",
    "validate_window_sample": "pipeline.shards.schema",
    "verify_dataset": "pipeline.shards.manifest",
    "write_manifest": "pipeline.shards.writer",
    "write_shard": "pipeline.shards.writer",
}

__all__ = sorted(_HOME)  # one listing: the table above


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'pipeline.shards' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_HOME[name]), name)
    globals()[name] = value  # found once: later lookups are plain attributes
    return value
