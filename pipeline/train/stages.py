"""The stage policy: what each training stage trains on, with which method, and how its
global batch and step budget split over the workers. The trainer, Tune and the benchmarks
all read it here."""

from __future__ import annotations

from dataclasses import dataclass

from dasp.config import MethodConfig, monodepth2_loss
from pipeline.config import JobConfig
from pipeline.shards import read_manifest


@dataclass(frozen=True)
class Stage:
    """What a stage trains on: its window domain, and whether the adversarial branch is on
    (which needs the teacher's priors, ``data.prior_url``)."""

    domain: str
    adversarial: bool


STAGES = {
    "day": Stage(domain="day", adversarial=False),  # the teacher: Monodepth2 on day windows
    "night_baseline": Stage(domain="night", adversarial=False),  # the paper's "Monodepth2" row
    "dasp": Stage(domain="night", adversarial=True),  # L_self + L_G against the day priors
}


def stage_settings(job: JobConfig) -> tuple[str, bool]:
    """(training domain, adversarial branch on) for the job's stage."""
    stage = STAGES[job.stage]
    if stage.adversarial and not job.data.prior_url:
        raise ValueError(f"stage {job.stage} needs data.prior_url (run the teacher job first)")
    return stage.domain, stage.adversarial


def method_for_stage(job: JobConfig) -> MethodConfig:
    """The method a stage trains: the discriminator on for ``dasp`` only; the stages without it
    (the day teacher, "another Monodepth2", and the "Monodepth2" night row) get Monodepth2's own
    L_self unless ``method.loss.baseline_loss`` is ``dasp``."""
    _, adversarial = stage_settings(job)
    method = job.method.model_copy(deep=True)
    method.discriminator.enabled = adversarial
    if not adversarial and method.loss.baseline_loss == "monodepth2":
        method.loss = monodepth2_loss(method.loss)
    return method


def per_worker_batch(job: JobConfig, world_size: int) -> int:
    """``optim.batch_size`` is the global batch; each of ``world_size`` workers takes its share."""
    bs, world = job.method.optim.batch_size, max(1, world_size)
    if bs % world:
        raise ValueError(
            f"method.optim.batch_size={bs} (the global batch) must be divisible by "
            f"train.num_workers={world}"
        )
    return bs // world


def steps_per_epoch(job: JobConfig, world_size: int) -> int:
    if job.train.steps_per_epoch:
        return job.train.steps_per_epoch

    domain, _ = stage_settings(job)
    manifest = read_manifest(job.data.windows_url)
    count = sum(
        s.num_samples for s in manifest.shards if s.split == job.data.train_split and s.domain == domain
    )
    if count == 0:
        raise ValueError(
            f"{job.data.windows_url} has no {job.data.train_split}/{domain} windows for stage {job.stage}"
        )
    per_worker_batch(job, world_size)
    return max(1, count // job.method.optim.batch_size)


def total_steps(job: JobConfig, per_epoch: int) -> int:
    return job.train.max_steps or job.method.optim.epochs * per_epoch
