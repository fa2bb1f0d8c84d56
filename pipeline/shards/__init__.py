"""WebDataset shards on any fsspec URL: the data contract, the writer and the readers.

See docs/DESIGN.md ("The data contract") and docs/INTERFACES.md. Import from here::

    from pipeline.shards import ShardWriter, read_manifest, train_loader, eval_loader
"""

# Where each public name lives; imported on first use (PEP 562), so that importing the config
# model alone pulls in no torch, webdataset or PIL.
_HOME = {
    "DatasetError": "pipeline.shards.reader",
    "EvalLoader": "pipeline.shards.reader",
    "MANIFEST_NAME": "pipeline.shards.writer",
    "Manifest": "pipeline.shards.schema",
    "ManifestNotFound": "pipeline.shards.reader",
    "PriorMeta": "pipeline.shards.schema",
    "ReaderConfig": "pipeline.shards.reader_config",
    "SCHEMA_VERSION": "pipeline.shards.schema",
    "ShardError": "pipeline.shards.schema",
    "ShardInfo": "pipeline.shards.schema",
    "ShardWriter": "pipeline.shards.writer",
    "SkipCounter": "pipeline.shards.reader",
    "SkipLimitExceeded": "pipeline.shards.reader",
    "TrainLoader": "pipeline.shards.reader",
    "WindowMeta": "pipeline.shards.schema",
    "decode_prior": "pipeline.shards.reader",
    "decode_window": "pipeline.shards.reader",
    "encode_sample": "pipeline.shards.writer",
    "eval_loader": "pipeline.shards.reader",
    "iter_samples": "pipeline.shards.reader",
    "iter_tar_samples": "pipeline.shards.reader",
    "manifest_url": "pipeline.shards.reader",
    "prior_train_loader": "pipeline.shards.reader",
    "read_manifest": "pipeline.shards.reader",
    "select_shards": "pipeline.shards.reader",
    "sha256_of": "pipeline.shards.reader",
    "train_loader": "pipeline.shards.reader",
    "validate_prior_sample": "pipeline.shards.schema",
    "validate_window_sample": "pipeline.shards.schema",
    "verify_dataset": "pipeline.shards.reader",
    "write_manifest": "pipeline.shards.writer",
    "write_shard": "pipeline.shards.writer",
}

__all__ = [
    "SCHEMA_VERSION",
    "MANIFEST_NAME",
    "DatasetError",
    "EvalLoader",
    "Manifest",
    "ManifestNotFound",
    "PriorMeta",
    "ReaderConfig",
    "ShardError",
    "ShardInfo",
    "ShardWriter",
    "SkipCounter",
    "SkipLimitExceeded",
    "TrainLoader",
    "WindowMeta",
    "decode_prior",
    "decode_window",
    "encode_sample",
    "eval_loader",
    "iter_samples",
    "iter_tar_samples",
    "manifest_url",
    "prior_train_loader",
    "read_manifest",
    "select_shards",
    "sha256_of",
    "train_loader",
    "validate_prior_sample",
    "validate_window_sample",
    "verify_dataset",
    "write_manifest",
    "write_shard",
]


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'pipeline.shards' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(_HOME[name]), name)
