"""The shard data contract (docs/DESIGN.md, "The data contract"): sample json, prior json, the
manifest, and the checks that turn bad input into a :class:`ShardError` naming the shard URL
and the sample key.

The sample json models allow extra fields (a converter may add e.g. poses or a source
path); every listed field is required and typed. The manifest forbids unknown fields.
"""

from __future__ import annotations

import json
import re
from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from dasp.config import StrictModel

SCHEMA_VERSION = 1
MANIFEST_NAME = "manifest.json"  # written last: a dataset without it is incomplete
SUPPORTED_SCHEMA_VERSIONS = (1,)

SPLITS = ("train", "val", "test")
DOMAINS = ("day", "night")
KINDS = ("windows", "priors")

#: The file extensions a frame image may have inside a sample ("frame-1.png", ...).
IMAGE_EXTENSIONS = ("png", "jpg", "jpeg")

# webdataset splits "<key>.<ext>" at the first dot of the last path component.
_KEY_RE = re.compile(r"^[^.\s]+(/[^.\s/]+)*$")
_SHARD_NAME_RE = re.compile(r"^(?:.*?)(train|val|test)-(day|night)-(\d{6})\.tar$")


class ShardError(RuntimeError):
    """Bad input in a shard. ``url`` is the shard (or manifest) URL, ``key`` the sample key
    (None when the shard could not be opened at all)."""

    def __init__(self, url: str, key: Optional[str] = None, message: Optional[str] = None):
        if message is None and key is None:
            # Re-raised in the main process by torch's DataLoader, which rebuilds an
            # exception from its formatted message alone (that message names URL and key).
            self.url, self.key, self.reason = None, None, url
            super().__init__(url)
            return
        self.url = url
        self.key = key
        self.reason = message or ""
        where = f"shard {url}" + (f", sample {key!r}" if key is not None else "")
        super().__init__(f"{where}: {message}")

    def __reduce__(self):  # survives pickling out of DataLoader workers
        return (ShardError, (self.url, self.key, self.reason))


class _Model(BaseModel):
    # Sample json, not config: the contract lets a source add keys of its own (``poses`` began
    # as one), so unknown keys are kept rather than refused.
    model_config = ConfigDict(extra="allow")


class WindowMeta(_Model):
    """The ``json`` entry of a window sample."""

    schema_version: int
    dataset: str
    split: Literal["train", "val", "test"]
    domain: Literal["day", "night"]
    sequence: str
    frame_ids: list[int] = Field(min_length=1)
    timestamps: list[float]
    K: list[list[float]]
    image_size: tuple[int, int]
    poses: Optional[list[list[list[float]]]] = Field(
        None, description="Optional camera-to-world 4x4 pose per frame, in frame_ids order "
        "(metres): GT ego-motion for loss.lambda_velocity and pose evaluation.",
    )

    @field_validator("poses")
    @classmethod
    def _poses_are_4x4(cls, v):
        if v is not None and any(len(m) != 4 or any(len(row) != 4 for row in m) for m in v):
            raise ValueError("poses must be a list of 4x4 matrices")
        return v

    @model_validator(mode="after")
    def _one_pose_per_frame(self):
        if self.poses is not None and len(self.poses) != len(self.frame_ids):
            raise ValueError(f"poses has {len(self.poses)} matrices, frame_ids has {len(self.frame_ids)}")
        return self

    @field_validator("K")
    @classmethod
    def _k_is_3x3(cls, v: list[list[float]]) -> list[list[float]]:
        if len(v) != 3 or any(len(row) != 3 for row in v):
            raise ValueError("K must be a 3x3 matrix")
        return v

    @field_validator("image_size")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] <= 0 or v[1] <= 0:
            raise ValueError("image_size must be positive [H, W]")
        return v


class PriorMeta(_Model):
    """The ``json`` entry of a prior sample (written by the teacher job)."""

    schema_version: int
    teacher_sha256: str
    source_shard: str
    frame_ids: list[int] = Field(min_length=1)


class ShardInfo(StrictModel):
    name: str  # relative to the dataset folder
    split: str
    domain: str
    num_samples: int = Field(ge=0)
    sha256: str
    bytes: int = Field(ge=0)


class Manifest(StrictModel):
    """``manifest.json``: the dataset's commit, written last."""

    schema_version: int = SCHEMA_VERSION
    kind: Literal["windows", "priors"]
    shards: list[ShardInfo]
    config: dict[str, Any] = Field(default_factory=dict)
    created: str

    @property
    def num_samples(self) -> int:
        return sum(s.num_samples for s in self.shards)

    def select(self, split: Optional[str] = None, domain: Optional[str] = None) -> list[ShardInfo]:
        """Shards of a split and domain (None = any), in manifest order."""
        return [
            s
            for s in self.shards
            if (split is None or s.split == split) and (domain is None or s.domain == domain)
        ]

    def counts(self) -> dict[tuple[str, str], int]:
        out: dict[tuple[str, str], int] = {}
        for s in self.shards:
            out[(s.split, s.domain)] = out.get((s.split, s.domain), 0) + s.num_samples
        return out


def parse_shard_name(name: str) -> tuple[str, str]:
    """``"train-night-000003.tar"`` -> ``("train", "night")``."""
    m = _SHARD_NAME_RE.match(name.rsplit("/", 1)[-1])
    if not m:
        raise ValueError(f"shard name {name!r} is not <split>-<domain>-NNNNNN.tar")
    return m.group(1), m.group(2)


def check_key(key: Any, url: str = "<writer>") -> str:
    if not isinstance(key, str) or not _KEY_RE.match(key) or key.startswith("_"):
        raise ShardError(
            url,
            str(key),
            "bad sample key: expected '<dataset>/<sequence>/<timestamp>' without dots or spaces",
        )
    return key


def check_schema_version(version: Any, url: str, key: Optional[str]) -> None:
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        raise ShardError(
            url,
            key,
            f"unknown schema version {version!r} (this reader knows {list(SUPPORTED_SCHEMA_VERSIONS)})",
        )


def _format_validation(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "<root>"
        parts.append(f"json.{loc}: {e['msg']}")
    return "; ".join(parts)


def load_json(sample: dict[str, Any], url: str) -> dict[str, Any]:
    key = sample.get("__key__")
    if "json" not in sample:
        raise ShardError(url, key, f"missing entry 'json' (has {sorted(_entries(sample))})")
    raw = sample["json"]
    if isinstance(raw, dict):
        return raw
    try:
        data = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as err:
        raise ShardError(url, key, f"'json' is not valid JSON: {err}") from err
    if not isinstance(data, dict):
        raise ShardError(url, key, "'json' is not a JSON object")
    return data


def _entries(sample: dict[str, Any]) -> list[str]:
    return [k for k in sample if not k.startswith("__")]


def frame_entry(sample: dict[str, Any], frame_id: int) -> Optional[str]:
    """The name of the image entry for a frame id ("frame-1.png" / ".jpg"), or None."""
    for ext in IMAGE_EXTENSIONS:
        name = f"frame{frame_id}.{ext}"
        if name in sample:
            return name
    return None


def _sample_meta(sample: dict[str, Any], url: str, model):
    """A sample's json, its schema version checked, validated as ``model``; a ShardError naming
    the shard and the key otherwise."""
    key = sample.get("__key__")
    data = load_json(sample, url)
    check_schema_version(data.get("schema_version"), url, key)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ShardError(url, key, _format_validation(err)) from err


def validate_window_sample(sample: dict[str, Any], url: str) -> WindowMeta:
    """Check a raw window sample's json and entries (not the image contents)."""
    key = sample.get("__key__")
    meta = _sample_meta(sample, url, WindowMeta)
    if len(meta.timestamps) != len(meta.frame_ids):
        raise ShardError(
            url, key, f"json.timestamps has {len(meta.timestamps)} entries for {len(meta.frame_ids)} frame_ids"
        )
    for fid in meta.frame_ids:
        if frame_entry(sample, fid) is None:
            raise ShardError(
                url, key, f"missing entry 'frame{fid}.png' (has {sorted(_entries(sample))})"
            )
    return meta


def validate_prior_sample(sample: dict[str, Any], url: str) -> PriorMeta:
    """Check a raw prior sample's json and its prior.npy entry (not the array)."""
    key = sample.get("__key__")
    meta = _sample_meta(sample, url, PriorMeta)
    if "prior.npy" not in sample:
        raise ShardError(url, key, f"missing entry 'prior.npy' (has {sorted(_entries(sample))})")
    return meta
