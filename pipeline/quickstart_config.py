"""`dasp quickstart`'s config: the demo's sizes and budgets, each with its measured reason."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from dasp.config import StrictModel
from pipeline.config import load_config


class QuickstartConfig(StrictModel):
    """Sizes chosen for a 2-core laptop: 16.4 minutes measured here on 2026-12-18, quiet (``--tiny``: 2-4 minutes, mostly Ray start-up)."""

    root: str = Field("demo_runs", description="Local folder for runs, checkpoints and the MLflow store.")
    base: str = Field(
        "jobs/configs/demo.yaml",
        description="Job config (relative to the repository) whose method tree every stage trains: "
        "the small-protocol recipe that learns from random weights (docs/learning.md).",
    )
    seed: int = Field(0, description="Seed of every stage (weights, data order, augmentation).")
    data_root: str | None = Field(
        None, description="Where the shards go: a local folder or s3://bucket/prefix; None: <root>/data."
    )
    height: int = Field(64, description="Training and rendering height.")
    width: int = Field(160, description="Training and rendering width.")
    frames_per_sequence: int = Field(60, description="Frames per synthetic sequence.")
    day_sequences: int = Field(4, description="Synthetic day training sequences.")
    night_sequences: int = Field(4, description="Synthetic night training sequences.")
    test_sequences: int = Field(2, description="Synthetic night test sequences.")
    teacher_steps: int = Field(150, description="Steps of the day teacher (0.44x a constant predictor on "
                               "day validation at step 150 of a 200-step demo run, 2026-12-15).")
    teacher_overrides: dict[str, Any] = Field(
        default_factory=lambda: {"method": {"optim": {"ema_decay": None}}},
        description="JobConfig overrides of the day teacher's job only (as the study's "
        "data.teacher_overrides). Default: no EMA, which lagged the still-improving teacher "
        "(0.55-0.59x a constant on day against 0.44x without, 2026-12-18).")
    steps: int = Field(160, description="Steps of DASP and of the baseline (equal budget).")
    batch_size: int = Field(8, description="Global batch, split over the workers (4 each on 2).")
    num_workers: int = Field(2, description="Ray Train workers for DASP and the baseline.")
    teacher_workers: int = Field(2, description="Ray Train workers for the day teacher (0: in-process).")
    warmup_steps: int = Field(20, description="Learning-rate warm-up (the paper's 500 is for 50 epochs).")
    eval_every: int = Field(40, description="Validation cadence.")
    experiment: str = Field("dasp-quickstart", description="MLflow experiment.")


TINY = dict(height=64, width=96, frames_per_sequence=10, day_sequences=1, night_sequences=1,
            test_sequences=1, teacher_steps=4, steps=4, batch_size=2, warmup_steps=2, eval_every=2,
            teacher_workers=0)


def load_quickstart_config(path=None, overrides=None, tiny=False) -> QuickstartConfig:
    return load_config(QuickstartConfig, path, overrides, extra=TINY if tiny else None)
