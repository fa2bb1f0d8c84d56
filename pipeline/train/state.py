"""What one rank trains and checkpoints, as one object (torchtitan's ``TrainState``): the nets,
their optimisers and schedules, the game, the EMA, and the step, best validation and resume
history. :meth:`TrainState.build` makes it, :meth:`restore_latest` loads a run's newest
checkpoint into it, :meth:`save` writes one."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import torch

from dasp.config import MethodConfig
from dasp.game import Game
from dasp.schedule import make_discriminator_scheduler, make_scheduler
from dasp.step import build_ema, build_models, build_optimizers, set_memory_format, unwrap
from pipeline import checkpoint as ckpt_io
from pipeline.config import JobConfig
from pipeline.tracking import redact
from pipeline.train.runner import Session

BEST_STEP = "best_step"  # the step of the best validation so far (the best checkpoint's)


@dataclass
class TrainState(ckpt_io.Parts):
    """The checkpoint's parts (:class:`pipeline.checkpoint.Parts`: nets, optimisers, schedules,
    game, EMA) and the loop's own state."""

    step: int = 0  # the next step to train (steps done)
    best: float = math.inf  # the best validation so far (abs_rel@60)
    best_step: int = 0
    resumed_from: list[int] = field(default_factory=list)  # the steps of the checkpoints resumed, oldest first
    loaded: dict | None = None  # the checkpoint restored (None: a fresh start)

    @classmethod
    def build(cls, job: JobConfig, method: MethodConfig, per_epoch: int, rank: int, adversarial: bool) -> TrainState:
        """The nets (the same initial weights on every rank), their optimisers and schedules,
        and for DASP the game (its noise drawn per rank)."""
        if method.model.imagenet_weights and "://" in method.model.imagenet_weights:
            method.model.imagenet_weights = ckpt_io.fetch(method.model.imagenet_weights)  # s3:// ImageNet file
        torch.manual_seed(job.seed)
        depth_net, pose_net, discriminator = build_models(method)
        if method.model.init_from:
            ckpt_io.load_nets(method.model.init_from, depth_net, pose_net, job.tracking.tracking_uri)
        set_memory_format((depth_net, pose_net, discriminator), job.train.memory_format)
        opt_g, opt_d = build_optimizers(depth_net, pose_net, discriminator, method)
        game = Game(method.game, torch.Generator().manual_seed(job.seed * 1000 + rank)) if adversarial else None
        return cls(depth_net, pose_net, discriminator, opt_g, opt_d, make_scheduler(opt_g, per_epoch, method.optim),
                   make_discriminator_scheduler(opt_d, per_epoch, method.optim), game)

    def restore_latest(self, session: Session, stage: str) -> None:
        """The run's newest checkpoint that loads (if any) into the nets, optimisers, schedules
        and game; the step, best and resume history with them."""
        state, restored = ckpt_io.load_latest(session.checkpoints())
        if state is None:
            return
        self.loaded = state
        self.best = float(state["extra"].get("best", math.inf))
        self.best_step = int(state["extra"].get(BEST_STEP, 0))
        self.resumed_from = [*state["extra"].get("resumed_from", []), int(state["step"])]
        self.step = ckpt_io.restore(state, self)
        if session.rank == 0:
            print(f"[{stage}] resumed from step {self.step} on {session.world_size} worker(s) ({restored})", flush=True)

    def prepare(self, session: Session, method: MethodConfig) -> None:
        """The nets as the runner trains them (DDP on Ray Train), and the EMA of the depth net
        on its device (a restored one goes on from the checkpoint's average)."""
        self.depth_net, self.pose_net, self.discriminator = (
            session.prepare(net) if net is not None else None
            for net in (self.depth_net, self.pose_net, self.discriminator))
        self.ema = build_ema(self.depth_net, method)
        if self.ema is not None and self.loaded is not None:
            ckpt_io.restore_ema(self.loaded, self.ema)

    def scored_net(self) -> torch.nn.Module:
        """What validation scores and checkpoints predict with: the EMA's net, or the trained one."""
        return self.ema.module if self.ema is not None else unwrap(self.depth_net)

    def save(self, folder: str, job: JobConfig, extra: dict, resumable: bool = True,
             ranks: list[dict] | None = None) -> Path:
        """``folder``/checkpoint.pt at :attr:`step`, with the job (credentials redacted), the
        best and resume history, and ``extra`` (the run id, steps per epoch)."""
        return ckpt_io.save(
            folder, self, step=self.step, job_config=redact.redact_tree(job.model_dump(mode="json")),
            resumable=resumable, ranks=ranks,
            extra={**extra, "best": self.best, BEST_STEP: self.best_step, "resumed_from": self.resumed_from})
