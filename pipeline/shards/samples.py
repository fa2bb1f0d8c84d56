"""The sample builders of the data contract (:mod:`pipeline.shards.schema`): one for window
samples (the converters and the synthetic renderer) and one for prior samples (the teacher).

Both return the sample dict that :class:`pipeline.shards.ShardWriter` and
:func:`pipeline.shards.write_shard` take, with every entry already in its stored form
(``.npy`` bytes for arrays), as a reader sees it before decoding.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from pipeline.shards.schema import SCHEMA_VERSION


def npy_bytes(array: np.ndarray) -> bytes:
    """An array as ``.npy`` bytes (no pickles: readers load with ``allow_pickle=False``)."""
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


@dataclass(frozen=True)
class WindowPlace:
    """Where a window is from: its dataset, sequence, split and domain (in its key and json)."""

    dataset: str
    sequence: str
    split: str
    domain: str


@dataclass(frozen=True)
class WindowFrames:
    """A window's encoded frames, one per frame id (``frame<id>.<ext>``), each with its timestamp."""

    frame_ids: Sequence[int]
    timestamps: Sequence[int]
    encoded: Sequence[bytes]
    ext: str = "png"


def window_sample(place: WindowPlace, frames: WindowFrames, *, K: Any, image_size: Sequence[int],
                  depth: np.ndarray | None = None, poses: Sequence[Any] | None = None,
                  key_timestamp: str | None = None) -> dict[str, Any]:
    """A window sample: the encoded ``frames``, its json and, if given, ``depth.npy`` (float32
    H x W metres, for frame 0) and ``poses`` (camera-to-world 4x4 per frame, metres, rounded to
    1e-6). The key is ``<dataset>/<sequence>/<key_timestamp>``, by default the timestamp of frame 0."""
    dataset, sequence, timestamps = place.dataset, place.sequence, frames.timestamps
    frame_ids = [int(f) for f in frames.frame_ids]
    if len(frames.encoded) != len(frame_ids) or len(timestamps) != len(frame_ids):
        raise ValueError("one frame and one timestamp per frame id")
    stamp = key_timestamp if key_timestamp is not None else str(int(timestamps[frame_ids.index(0)]))
    meta: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "dataset": dataset,
        "split": place.split,
        "domain": place.domain,
        "sequence": sequence,
        "frame_ids": frame_ids,
        "timestamps": [int(t) for t in timestamps],
        "K": np.asarray(K, dtype=np.float64)[:3, :3].tolist(),
        "image_size": [int(image_size[0]), int(image_size[1])],
    }
    if poses is not None:
        if len(poses) != len(frame_ids):
            raise ValueError("one pose per frame id")
        meta["poses"] = [np.round(np.asarray(p, dtype=np.float64), 6).tolist() for p in poses]
    sample: dict[str, Any] = {"__key__": f"{dataset}/{sequence}/{stamp}", "json": meta}
    for fid, data in zip(frame_ids, frames.encoded, strict=True):
        sample[f"frame{fid}.{frames.ext}"] = data
    if depth is not None:
        sample["depth.npy"] = npy_bytes(np.ascontiguousarray(depth, dtype=np.float32))
    return sample


def prior_sample(*, key: str, teacher_sha256: str, source_shard: str, frame_ids: Sequence[int],
                 prior: np.ndarray) -> dict[str, Any]:
    """A prior sample: the teacher's depth for every frame of window ``key``, float16 T x H x W."""
    return {
        "__key__": key,
        "json": {"schema_version": SCHEMA_VERSION, "teacher_sha256": teacher_sha256,
                 "source_shard": source_shard, "frame_ids": [int(f) for f in frame_ids]},
        "prior.npy": npy_bytes(np.asarray(prior, dtype=np.float16)),
    }
