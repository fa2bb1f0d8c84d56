"""How the shard readers treat bad input, shuffle and decode: a config model of its own, so
that loading a job config imports no torch, webdataset or PIL."""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from dasp.config import StrictModel


class ReaderConfig(StrictModel):
    """How readers treat bad input, shuffle and decode."""

    on_error: Literal["fail", "skip"] = Field(
        "fail", description="A bad sample fails the run (fail), or is counted and skipped (skip).")
    max_skip_fraction: float = Field(
        0.01, ge=0.0, le=1.0, description="Skip policy: fail once more than this fraction of samples was bad.")
    min_samples_for_fraction: int = Field(
        100, ge=1, description="The fraction is taken of at least this many samples, so that one early bad "
        "sample does not fail a run but a store that yields nothing good fails fast.")
    shuffle_buffer: int = Field(
        256, ge=0, description="Training shuffle buffer (encoded samples, per DataLoader worker); 0 or 1: no "
        "shuffle. It starts yielding once a quarter full.")
    num_workers: int = Field(2, ge=0, description="DataLoader workers (per rank) when a loader is not given num_workers.")
    expected_size: Optional[tuple[int, int]] = Field(
        None, description="If set, every image must be exactly [H, W] (besides matching its json image_size).")
    frame_ids: Optional[list[int]] = Field(
        None, description="If set, read these frame ids (in this order) instead of the sample's own frame_ids.")
