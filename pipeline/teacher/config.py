"""The teacher job's config (``dasp teacher``, ``jobs/configs/teacher.yaml``): no torch or Ray
here, so that it validates without starting anything."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dasp.config import StrictModel
from pipeline.config import TrackingConfig, absolute_url, load_config


class TeacherConfig(StrictModel):
    """The teacher job: which windows, which teacher, where the priors go."""

    windows_url: str = Field("demo_runs/data/synthetic", description="Source window dataset.")
    split: str = Field("train", description="Split of the source windows.")
    domain: str = Field("day", description="Domain of the source windows (the teacher sees day).")
    checkpoint: str = Field(
        "demo_runs/teacher/checkpoint.pt",
        description="Day-stage checkpoint (file or folder) or a folder of Monodepth2 release files; "
        "local or s3:// (then the driver and every actor fetch it), or a registered model "
        "models:/NAME/VERSION or models:/NAME@ALIAS of tracking.tracking_uri.",
    )
    out_url: str = Field("demo_runs/data/priors", description="Prior dataset written by the job.")
    batch_size: int = Field(16, ge=1, description="Frames per teacher forward pass.")
    executor: Literal["ray", "local"] = Field(
        "ray", description="Who writes the prior shards: a Ray Data actor pool (ray), or a loop in this "
        "process (local: no Ray start-up, which on a small job costs more than the priors).")
    concurrency: int = Field(2, ge=1, description="Ray Data actors holding the teacher.")
    num_gpus_per_actor: float = Field(0, ge=0, description="GPUs per actor (0: CPU).")
    num_cpus_per_actor: float = Field(1, gt=0, description="Logical CPUs per actor.")
    torch_threads: int = Field(1, ge=1, description="torch threads per actor.")
    overwrite: bool = Field(False, description="Replace a complete prior dataset made by another teacher.")
    sheet_samples: int = Field(4, ge=0, description="Windows in the MLflow contact sheet.")
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)

    def resolved(self) -> "TeacherConfig":
        """Absolute local paths: Ray actors run in other working directories."""
        update = {key: absolute_url(getattr(self, key)) for key in ("windows_url", "checkpoint", "out_url")}
        return self.model_copy(update={**update, "tracking": self.tracking.resolved()})


def load_teacher_config(path=None, overrides=None, extra=None) -> TeacherConfig:
    return load_config(TeacherConfig, path, overrides, extra)
