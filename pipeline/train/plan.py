"""What a run knows before its first step: the job and the method its stage trains, the stage's
domain and whether the adversarial branch is on, the batch per worker, the step budget, and
the cadences (log, validate, checkpoint) as one set of rules. The driver derives it once
(:meth:`LoopPlan.derive`, which reads the windows' manifest for the epoch size); an in-process run
trains on that plan, and each Ray worker group derives its own once per start from the driver's
``loop_config`` (its world may be smaller, on an elastic run)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from dasp.config import MethodConfig
from pipeline.config import JobConfig
from pipeline.train.stages import (
    method_for_stage,
    per_worker_batch,
    stage_settings,
    steps_per_epoch,
    total_steps,
)


@dataclass(frozen=True)
class LoopPlan:
    job: JobConfig
    method: MethodConfig
    run_id: str | None
    domain: str
    adversarial: bool
    batch_per_worker: int
    steps_per_epoch: int
    total_steps: int
    fault_marker: str | None
    best_url: str | None
    logger: Any = None  # the run's RunLogger where the driver's process trains (in-process); a Ray worker builds its own

    @classmethod
    def derive(cls, job: JobConfig, world: int) -> LoopPlan:
        """The driver's plan of ``job`` on ``world`` ranks (no run id or paths yet: :meth:`for_run`)."""
        domain, adversarial = stage_settings(job)
        per_epoch = steps_per_epoch(job, world)
        return cls(job=job, method=method_for_stage(job), run_id=None, domain=domain, adversarial=adversarial,
                   batch_per_worker=per_worker_batch(job, world), steps_per_epoch=per_epoch,
                   total_steps=total_steps(job, per_epoch), fault_marker=None, best_url=None)

    def for_run(self, logger, fault_marker: str | None, best_url: str | None) -> LoopPlan:
        """The plan of the run ``logger`` logs (its run id; the logger itself for an in-process loop)."""
        return replace(self, run_id=logger.run_id, logger=logger, fault_marker=fault_marker, best_url=best_url)

    def loop_config(self) -> dict:
        """What a Ray worker group gets (plain data): :meth:`from_loop_config` reads it back."""
        return {"job": self.job.model_dump(mode="json"), "run_id": self.run_id, "steps_per_epoch": self.steps_per_epoch,
                "total_steps": self.total_steps, "fault_marker": self.fault_marker, "best_url": self.best_url}

    @classmethod
    def from_loop_config(cls, loop_config: dict, world: int) -> LoopPlan:
        job = JobConfig.model_validate(loop_config["job"])
        domain, adversarial = stage_settings(job)
        return cls(job=job, method=method_for_stage(job), run_id=loop_config.get("run_id"), domain=domain,
                   adversarial=adversarial, batch_per_worker=per_worker_batch(job, world),
                   steps_per_epoch=loop_config["steps_per_epoch"], total_steps=loop_config["total_steps"],
                   fault_marker=loop_config.get("fault_marker"), best_url=loop_config.get("best_url"))

    def checkpoint_extra(self) -> dict:
        """What every checkpoint of the run records besides the train state."""
        return {"mlflow_run_id": self.run_id or "", "steps_per_epoch": self.steps_per_epoch}

    # The cadences, for ``done`` steps finished (1-based); each fires at the last step too.
    def is_last(self, done: int) -> bool:
        return done == self.total_steps

    def logs_at(self, done: int) -> bool:
        return done % self.job.train.log_every == 0 or self.is_last(done)

    def validates_at(self, done: int) -> bool:
        return done % self.job.train.eval_every == 0 or self.is_last(done)

    def checkpoints_at(self, done: int) -> bool:
        return done % self.job.train.checkpoint_every == 0 or self.is_last(done)
