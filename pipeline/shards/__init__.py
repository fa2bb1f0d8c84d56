"""WebDataset shards on any fsspec URL: the data contract, the writer and the readers.

See docs/DESIGN.md ("The data contract") and docs/INTERFACES.md. Import from here::

    from pipeline.shards import ShardWriter, read_manifest, train_loader, eval_loader
"""

from pipeline.shards.reader import (
    DatasetError,
    EvalLoader,
    ManifestNotFound,
    ReaderConfig,
    SkipCounter,
    SkipLimitExceeded,
    TrainLoader,
    decode_prior,
    decode_window,
    eval_loader,
    iter_samples,
    iter_tar_samples,
    manifest_url,
    prior_train_loader,
    read_manifest,
    select_shards,
    sha256_of,
    train_loader,
    verify_dataset,
)
from pipeline.shards.schema import (
    SCHEMA_VERSION,
    Manifest,
    PriorMeta,
    ShardError,
    ShardInfo,
    WindowMeta,
    validate_prior_sample,
    validate_window_sample,
)
from pipeline.shards.writer import (
    MANIFEST_NAME,
    ShardWriter,
    encode_sample,
    write_manifest,
    write_shard,
)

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
