"""`dasp quickstart`'s config: the demo's data, teacher budget and workers, each with its measured
reason. The students' size, batch and steps are the base job file's (``jobs/configs/demo.yaml``)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from dasp.config import StrictModel
from pipeline.config import load_config


class QuickstartConfig(StrictModel):
    """The demo chain for a 2-core laptop: 23-24 minutes a seed on a quiet 2-core AMD EPYC on
    2026-12-25 (1393 s and 1422 s, seeds 1 and 2, with L_proj on). ``--tiny`` (:data:`TINY`) checks the chain in under 2
    minutes: its test, a run and a rerun that reuses it, took 105 s on the EPYC on 2026-12-23."""

    root: str = Field("demo_runs", description="Local folder for runs, checkpoints and the MLflow store.")
    base: str = Field(
        "jobs/configs/demo.yaml",
        description="Job config (relative to the repository) every stage trains: the small-protocol "
        "recipe that learns from random weights (docs/learning.md), with the demo's size, batch, "
        "steps and validation cadence; the synthetic data is rendered at its method.model size.",
    )
    job: dict[str, Any] = Field(
        default_factory=dict,
        description="JobConfig overrides of every stage's job, on top of base (e.g. "
        "job.train.max_steps=300: the steps of DASP and of the baseline; the teacher's are teacher_steps).")
    seed: int = Field(0, description="Seed of every stage (weights, data order, augmentation).")
    data_root: str | None = Field(
        None, description="Where the shards go: a local folder or s3://bucket/prefix; None: <root>/data."
    )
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
    num_workers: int = Field(2, description="Ray Train workers for DASP.")
    baseline_workers: int = Field(2, description="Ray Train workers for the night-only baseline (0: in-process); "
                                  "the same layout as DASP's by default, so the two rows differ in the method only.")
    teacher_workers: int = Field(2, description="Ray Train workers for the day teacher (0: in-process).")
    priors_executor: Literal["ray", "local"] = Field(
        "ray", description="Who writes the prior shards (the teacher job's executor): a Ray Data actor pool, "
        "or a loop in this process.")
    experiment: str = Field("dasp-quickstart", description="MLflow experiment.")
    checkpoints_kept: int = Field(
        1, ge=1, description="Checkpoints each stage keeps in its Ray storage (train.num_checkpoints_kept): the "
        "demo resumes from its latest only, and each is ~330 MB at the demo's size with Adam's state.")
    log_checkpoints: bool = Field(
        False, description="Copy each stage's best and final checkpoints into MLflow too (tracking.log_checkpoints; "
        "110-180 MB each): the demo keeps them in <root>/ray/<stage>/ and <root>/<stage>/checkpoint.pt, and "
        "MLflow gets the depth model of the stages in models_logged.")
    models_logged: list[Literal["day", "dasp", "night_baseline"]] = Field(
        default_factory=lambda: ["dasp"], description="Stages whose depth net MLflow logs as a model (tracking.log_model; "
        "~120 MB each, the pt2 graph and its checkpoint): DASP's, the demo's product, by default.")


# --tiny checks the chain, not the method: only DASP goes through Ray, as each other stage's Ray
# start-up (15-19 s here, 2026-12-23) costs more than its work.
TINY = dict(frames_per_sequence=10, day_sequences=1, night_sequences=1, test_sequences=1, teacher_steps=4,
            teacher_workers=0, baseline_workers=0, priors_executor="local",
            job={"method": {"model": {"height": 64, "width": 96}, "optim": {"batch_size": 2, "warmup_steps": 2}},
                 "train": {"max_steps": 4, "eval_every": 2, "checkpoint_every": 2, "log_every": 1}})


def load_quickstart_config(path=None, overrides=None, tiny=False) -> QuickstartConfig:
    return load_config(QuickstartConfig, path, overrides, extra=TINY if tiny else None)
