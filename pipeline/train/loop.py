"""One rank's training loop (or the in-process run's), in named steps.

Top to bottom: the :class:`LoopPlan` (what a run knows before its first step), the
:class:`TrainState` (what a rank trains and checkpoints), then ``run_loop``, which reads its run
from a plan, builds or restores one train state, streams shards, and per step augments, trains
(``dasp.step.training_step``), advances the schedules, logs, validates, keeps the best and
checkpoints. ``train_loop_per_worker`` is the same loop on Ray Train's session.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import signal
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dasp.augment import augment_windows, flip_priors
from dasp.config import MethodConfig
from dasp.game import Game
from dasp.losses import SelfSupervisedLoss
from dasp.schedule import make_discriminator_scheduler, make_scheduler
from dasp.step import (
    apply_optimizer_settings,
    build_ema,
    build_models,
    build_optimizers,
    set_memory_format,
    training_step,
    unwrap,
)
from pipeline import checkpoint as ckpt_io
from pipeline import storage, tracking
from pipeline.cluster import runtime
from pipeline.config import VAL_METRIC, JobConfig
from pipeline.evaluate import EvalFrames, evaluate_depth_net
from pipeline.shards import StreamShape, prior_train_loader, train_loader
from pipeline.shards.loaders import SEED_PRIME
from pipeline.tracking import redact
from pipeline.train.progress import Progress
from pipeline.train.runner import RaySession, Session
from pipeline.train.stages import (
    method_for_stage,
    per_worker_batch,
    stage_settings,
    steps_per_epoch,
    total_steps,
)

# ---------------------------------------------------------------------------------------------
# The plan: what a run knows before its first step.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopPlan:
    """What a run knows before its first step: the job and the method its stage trains, the
    stage's domain and whether the adversarial branch is on, the batch per worker, the step
    budget, and the cadences (log, validate, checkpoint) as one set of rules. The driver derives
    it once (:meth:`derive`, which reads the windows' manifest for the epoch size); an in-process
    run trains on that plan, and each Ray worker group derives its own once per start from the
    driver's ``loop_config`` (its world may be smaller, on an elastic run)."""

    job: JobConfig
    method: MethodConfig
    run_id: str | None
    domain: str
    adversarial: bool
    batch_per_worker: int
    steps_per_epoch: int
    total_steps: int
    fault_marker: str | None
    best_url: str | None  # None: train.keep_best is off
    logger: Any = None  # the run's RunLogger where the driver's process trains (in-process); a Ray worker builds its own

    @classmethod
    def derive(cls, job: JobConfig, world: int) -> LoopPlan:
        """The driver's plan of ``job`` on ``world`` ranks (no run id or paths yet: :meth:`for_run`)."""
        per_epoch = steps_per_epoch(job, world)
        return cls._of(job, world, per_epoch, total_steps(job, per_epoch))

    @classmethod
    def _of(cls, job: JobConfig, world: int, per_epoch: int, steps: int, *, run_id: str | None = None,
            fault_marker: str | None = None, best_url: str | None = None) -> LoopPlan:
        """The stage's method, domain, adversarial switch and batch per worker, derived from ``job``."""
        domain, adversarial = stage_settings(job)
        return cls(job=job, method=method_for_stage(job), run_id=run_id, domain=domain, adversarial=adversarial,
                   batch_per_worker=per_worker_batch(job, world), steps_per_epoch=per_epoch, total_steps=steps,
                   fault_marker=fault_marker, best_url=best_url)

    def for_run(self, logger, fault_marker: str | None, best_url: str | None) -> LoopPlan:
        """The plan of the run ``logger`` logs (its run id; the logger itself for an in-process loop)."""
        return replace(self, run_id=logger.run_id, logger=logger, fault_marker=fault_marker, best_url=best_url)

    def loop_config(self) -> dict:
        """What a Ray worker group gets (plain data): :meth:`from_loop_config` reads it back."""
        return {"job": self.job.model_dump(mode="json"), "run_id": self.run_id, "steps_per_epoch": self.steps_per_epoch,
                "total_steps": self.total_steps, "fault_marker": self.fault_marker, "best_url": self.best_url}

    @classmethod
    def from_loop_config(cls, loop_config: dict, world: int) -> LoopPlan:
        """A Ray worker group's plan: the driver's numbers, the batch per worker of its own ``world``."""
        return cls._of(JobConfig.model_validate(loop_config["job"]), world, loop_config["steps_per_epoch"],
                       loop_config["total_steps"], run_id=loop_config.get("run_id"),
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


# ---------------------------------------------------------------------------------------------
# The train state: what one rank trains and checkpoints.
# ---------------------------------------------------------------------------------------------


BEST_STEP = "best_step"  # the step of the best validation so far (the best checkpoint's)


@dataclass
class TrainState(ckpt_io.Parts):
    """What one rank trains and checkpoints, as one object (torchtitan's ``TrainState``): the
    checkpoint's parts (:class:`pipeline.checkpoint.Parts`: nets, optimisers, schedules, game,
    EMA) and the step, best validation and resume history. :meth:`build` makes it,
    :meth:`restore_latest` loads a run's newest checkpoint into it, :meth:`save` writes one."""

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


# ---------------------------------------------------------------------------------------------
# The loop.
# ---------------------------------------------------------------------------------------------


def _autocast(job: JobConfig, device: torch.device):
    if job.train.amp == "off" or device.type != "cuda":
        return contextlib.nullcontext(), None
    dtype = torch.bfloat16 if job.train.amp == "bf16" else torch.float16
    scaler = torch.amp.GradScaler("cuda") if dtype == torch.float16 else None
    return torch.autocast(device_type=device.type, dtype=dtype), scaler


def _infinite(make_loader, epoch: int = 0):
    """Re-create the (epoch-sized) loader forever from ``epoch`` on, so the step counter alone
    ends training."""
    while True:
        yield from make_loader(epoch)
        epoch += 1


def _to_device(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


# Reported with every step's metrics: when rank 0 entered the loop (Unix time; after a
# restart, the last start), so that the driver can tell Ray's start-up from the training.
WORKER_STARTED = "worker_started_unix"


def train_loop_per_worker(loop_config: dict) -> None:
    """Entry point of every Ray Train worker: :func:`run_loop` on Ray Train's session, with the
    plan its worker group derives from the driver's ``loop_config``."""
    runtime.quiet_ray_train_logs()
    session = RaySession()
    run_loop(LoopPlan.from_loop_config(loop_config, session.world_size), session)


def run_loop(plan: LoopPlan, session: Session) -> None:
    """The loop of one rank (or of the in-process run), reporting through ``session``."""
    started_at = time.time()  # wall clock, to compare with the driver's: see train()
    job, method = plan.job, plan.method
    torch.set_num_threads(job.train.torch_threads)
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", str(job.tracking.request_retries))

    state = TrainState.build(job, method, plan.steps_per_epoch, session.rank, plan.adversarial)
    state.restore_latest(session, job.stage)
    if state.loaded is not None:  # a PBT exploit restores another trial's state under new settings
        apply_optimizer_settings(state.opt_g, state.opt_d, state.scheduler, state.scheduler_d, method)
    else:
        _seed_rank(job.seed, session.rank, 0)
    state.prepare(session, method)
    autocast, scaler = _autocast(job, session.device)
    train_step = functools.partial(  # what every step's training_step shares
        training_step, cfg=method, autocast=autocast, scaler=scaler, game=state.game,
        loss_fn=SelfSupervisedLoss(method.loss, method.model.min_depth, method.model.max_depth))
    logger = plan.logger or tracking.RunLogger(job.tracking.tracking_uri, plan.run_id,
                                               enabled=(session.rank == 0 and bool(plan.run_id)))
    logger.skip_logged_steps("train/loss_self")  # after a restart, never log a step twice

    exact = state.loaded is None or _resumes_exactly(plan, state.loaded, session.world_size)
    windows, priors = _data_streams(plan, state.step, session.rank, session.world_size, exact)
    if state.loaded is not None:  # after the streams caught up: their loaders' draws are in the saved state
        _resume_draws(plan, state, session.rank, session.world_size, exact)
    progress = Progress(plan.total_steps, plan.batch_per_worker, session.world_size, state.step,
                        t_start=time.perf_counter())
    last_val: dict = {}

    for step in range(state.step, plan.total_steps):
        t0 = time.perf_counter()
        batch = augment_windows(_to_device(next(windows), session.device), method.augment)
        prior = flip_priors(next(priors).to(session.device), method.augment) if priors is not None else None
        progress.data_time += time.perf_counter() - t0

        state.depth_net.train()
        state.pose_net.train()
        losses = train_step(state.depth_net, state.pose_net, state.discriminator, state.opt_g, state.opt_d,
                            batch, prior, step=step, measure_gradients=plan.logs_at(step + 1))
        if state.ema is not None:
            state.ema.update_parameters(unwrap(state.depth_net))
        if state.game is not None and state.game.event and session.rank == 0:
            _report_guard(job.stage, state.game, step + 1, logger)
        lrs = _advance_schedules(state.opt_g, state.opt_d, state.scheduler, state.scheduler_d)
        state.step = step + 1
        progress.step_time += time.perf_counter() - t0

        _inject_fault(job, step, session.rank, session.world_size, plan.fault_marker)
        if plan.logs_at(state.step):
            _log_step(job.stage, progress, logger, step, losses, *lrs, session.rank)

        metrics = {"step": state.step, "loss_self": losses["loss_self"], WORKER_STARTED: started_at}
        if plan.validates_at(state.step):
            last_val = _validate(plan, state.scored_net(), session, logger, state.step)
            if last_val.get(VAL_METRIC, float("inf")) < state.best:
                state.best, state.best_step = last_val[VAL_METRIC], state.step
                if session.rank == 0 and plan.best_url:
                    _keep_best(state, plan, logger)
        metrics.update(last_val)
        metrics["best_" + VAL_METRIC] = state.best
        metrics[BEST_STEP] = state.best_step
        _checkpoint_and_report(plan, metrics, state, session, logger)


def _seed_rank(seed: int, rank: int, start_step: int) -> None:
    """Each rank draws its own noise; a restart at step s that cannot restore the ranks' own
    states draws seeds no earlier start drew."""
    rank_seed = seed * 1000 + rank + SEED_PRIME * start_step
    torch.manual_seed(rank_seed)
    np.random.seed(rank_seed % 2**32)


def _resumes_exactly(plan: LoopPlan, checkpoint: dict, world: int) -> bool:
    """Whether a resume from ``checkpoint`` can go on as the uninterrupted run: written by as
    many ranks, with every rank's state, at the same epoch size (else the data stream's place
    and the draws are not the ones it would have had)."""
    ranks = checkpoint.get("ranks") or []
    per_epoch = checkpoint["extra"].get("steps_per_epoch")
    return len(ranks) == world and per_epoch in (None, plan.steps_per_epoch)


def _resume_draws(plan: LoopPlan, state: TrainState, rank: int, world: int, exact: bool) -> None:
    """Every rank's random state and game as the checkpoint saved them, so that the run goes on
    as the uninterrupted one would; where it cannot (another number of ranks, an elastic
    restart, or another epoch size), fresh seeds instead, said once."""
    if exact and ckpt_io.restore_rank_state(state.loaded, rank, world, state.game):
        return
    _seed_rank(plan.job.seed, rank, state.step)
    if rank == 0:
        ranks = len(state.loaded.get("ranks") or [])
        print(f"[{plan.job.stage}] the checkpoint of step {state.step} was written by {ranks} rank(s) at "
              f"{state.loaded['extra'].get('steps_per_epoch')} steps an epoch, this run has {world} at "
              f"{plan.steps_per_epoch}: the data and random draws from here differ from an uninterrupted run's",
              flush=True)


def _gather_rank_states(game, world: int) -> list[dict]:
    """Every rank's :func:`checkpoint.rank_state`, in rank order (a collective on Ray Train)."""
    local = ckpt_io.rank_state(game)
    if world == 1 or not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return [local]
    everyone: list = [None] * world
    torch.distributed.all_gather_object(everyone, local)
    return everyone


def _data_streams(plan: LoopPlan, start_step: int, rank: int, world: int, exact: bool):
    """Endless window batches, and for DASP prior batches; a run restarted at step s goes on
    with the batches the uninterrupted run read from step s (epoch s // steps_per_epoch, its
    first s % steps_per_epoch batches read again and dropped)."""
    job, per_epoch, batch_size = plan.job, plan.steps_per_epoch, plan.batch_per_worker
    shuffle_seed = job.seed if exact else job.seed + SEED_PRIME * start_step  # not exact: seeds no start drew
    first_epoch, done = divmod(start_step, per_epoch) if exact else (0, 0)

    def shape(seed: int) -> StreamShape:
        return StreamShape(batch_size, per_epoch, seed, rank, world, job.data.loader_workers)

    windows = _infinite(lambda epoch: train_loader(
        job.data.windows_url, job.data.train_split, plan.domain, shape(shuffle_seed + epoch), job.data.reader),
        first_epoch)
    priors = None if not plan.adversarial else _infinite(lambda epoch: prior_train_loader(
        job.data.prior_url, shape(shuffle_seed + epoch + 1), plan.method.discriminator.num_frames, job.data.reader),
        first_epoch)
    for _ in range(done):
        next(windows)
        if priors is not None:
            next(priors)
    return windows, priors


def _advance_schedules(opt_g, opt_d, scheduler, scheduler_d) -> tuple[float, float | None]:
    """Step the learning-rate schedules; the rates the step just used (G's, and D's or None)."""
    lr = opt_g.param_groups[0]["lr"]
    lr_d = opt_d.param_groups[0]["lr"] if opt_d is not None else None
    scheduler.step()
    if scheduler_d is not None:
        scheduler_d.step()
    return lr, lr_d


def _inject_fault(job: JobConfig, step: int, rank: int, world: int, fault_marker: str | None) -> None:
    """The one fault hook (train.fail_at_step / fail_mode, for the restart tests): once per
    run, marked by ``fault_marker``, on rank 1 (rank 0 alone)."""
    if job.train.fail_at_step is None or step != job.train.fail_at_step or not fault_marker:
        return
    if rank == min(1, world - 1) and not os.path.exists(fault_marker):
        Path(fault_marker).write_text(f"injected at step {step} ({job.train.fail_mode})\n")
        if job.train.fail_mode == "sigkill":
            os.kill(os.getpid(), signal.SIGKILL)
        raise RuntimeError(f"fault injected at step {step} (train.fail_at_step)")


def _log_step(stage: str, progress: Progress, logger, step: int, losses: dict, lr: float,
              lr_d: float | None, rank: int) -> None:
    """The progress line (rank 0) and the step's train/ metrics."""
    if rank == 0:
        print(progress.line(stage, step, losses, lr), flush=True)
    logger.metrics({f"train/{k}": v for k, v in losses.items()} | ({} if lr_d is None else {"train/lr_d": lr_d}) | {
        "train/lr": lr,
        "train/samples_per_s": progress.samples_per_s(step),
        "train/data_wait_frac": progress.data_wait_frac(),
    }, step=step + 1)


def _checkpoint_and_report(plan: LoopPlan, metrics: dict, state: TrainState, session: Session, logger) -> None:
    """A checkpoint (rank 0 writes it) with the report every ``checkpoint_every`` steps and at
    the end; a report alone at the other validations.

    Points reach MLflow before each report: Tune may stop a trial inside the report (ASHA,
    max_t), and a flush after it lost a trial's last points. After a restart from an older
    checkpoint, skip_logged_steps drops the steps already logged: none is logged twice."""
    if plan.checkpoints_at(state.step):
        ranks = _gather_rank_states(state.game, session.world_size)  # on every rank
        logger.flush()
        with tempfile.TemporaryDirectory() as tmp:
            if session.rank == 0:
                state.save(tmp, plan.job, plan.checkpoint_extra(), ranks=ranks)
            session.report(metrics, tmp if session.rank == 0 else None)
    elif plan.validates_at(state.step):
        logger.flush()
        session.report(metrics, None)


def _report_guard(stage: str, game: Game, step: int, logger) -> None:
    """The game-health guard changed state: a console line and the MLflow tag dasp.game_guard."""
    what = ("D wins outright: its steps are skipped until the gap falls back" if game.event == "engaged"
            else "the gap fell back: D steps again")
    print(f"[{stage}] game guard {game.event} at step {step}: mean d_real - d_fake over "
          f"{game.guard.window} steps {game.guard.mean_gap():.2f}; {what} "
          f"({game.guard.skipped} D steps skipped so far)", flush=True)
    logger.tag("dasp.game_guard", f"{game.event} at step {step} (gap {game.guard.mean_gap():.2f}, "
               f"{game.guard.skipped} D steps skipped)")


def _keep_best(state: TrainState, plan: LoopPlan, logger) -> None:
    """The best checkpoint on validation (abs_rel@60), kept beside the final one: written to
    ``plan.best_url`` (the run folder's best/checkpoint.pt) and logged as MLflow's checkpoints/best,
    each replaced as validation improves. It is for scoring, not resuming (runs resume from
    their latest checkpoint), so it holds the nets without the optimisers' and schedules'
    state: a third of the bytes (Adam keeps two tensors per weight), written at every gain."""
    with tempfile.TemporaryDirectory() as tmp:
        path = state.save(tmp, plan.job, plan.checkpoint_extra(), resumable=False)
        storage.atomic_write_bytes(plan.best_url, path.read_bytes())
        if plan.job.tracking.log_checkpoints:
            logger.artifact(str(path), "checkpoints/best")


def _validate(plan: LoopPlan, depth_net, session: Session, logger, step: int) -> dict:
    """Validation on every rank (each sample once; the stage's domain unless data.val_domain),
    gathered; pictures from rank 0."""
    job, method = plan.job, plan.method
    frames = EvalFrames(job.data.windows_url, job.data.val_split, job.data.val_domain or plan.domain,
                        job.eval.max_val_samples)
    result = evaluate_depth_net(depth_net, frames, method, job.eval, session, session.device,
                                num_pictures=job.eval.num_pictures if session.rank == 0 else 0)
    flat = result.flat_metrics(prefix="val_")
    if session.rank == 0:
        logger.metrics({k.replace("val_", "val/", 1): v for k, v in flat.items()}, step=step)
        if result.picture is not None:
            logger.image(result.picture, f"depth/val_step_{step:06d}.png")
        nan = float("nan")
        const = flat.get("val_const_abs_rel_60", nan)
        print(f"[{job.stage}] validation at step {step}: abs_rel@60 {flat.get(VAL_METRIC, nan):.4f} "
              f"(constant depth {const:.4f}, ratio {flat.get(VAL_METRIC, nan) / max(const, 1e-9):.2f}) "
              f"a1@60 {flat.get('val_a1_60', nan):.3f} | log-corr {flat.get('val_log_corr', nan):.2f} "
              f"spread {flat.get('val_spread', nan):.3f} saturated {flat.get('val_saturated', nan):.2f} "
              f"over {result.count} images", flush=True)
        collapse = result.collapse()
        if collapse and step > method.optim.warmup_steps:
            print(f"[{job.stage}] WARNING: the predicted depth has collapsed ({collapse}) at step {step}: "
                  f"see docs/learning.md", flush=True)
            logger.tag("dasp.collapse", f"{collapse} at step {step}")
    return flat
