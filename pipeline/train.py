"""Distributed training on Ray Train: the three stages share one trainer.

- ``day``: Monodepth2-style L_self on day windows; its final checkpoint is the teacher.
- ``dasp``: L_self on night windows + the adversarial branch against the day priors.
- ``night_baseline``: L_self on night windows only (the paper's "Monodepth2" row).

Read top to bottom: ``train`` (driver) builds a ``TorchTrainer`` that runs
``train_loop_per_worker`` on every rank, which is ``run_loop`` on Ray Train's session (an
in-process run calls ``run_loop`` on a local one); the loop builds the nets, restores the
latest checkpoint if any, streams shards, steps, logs, evaluates and checkpoints. The stage
policy is in :mod:`pipeline.stages`, the final checkpoint's logging in
:mod:`pipeline.final_checkpoint`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dasp.augment import augment_windows, flip_priors
from dasp.game import Game
from dasp.losses import SelfSupervisedLoss
from dasp.step import apply_optimizer_settings, training_step, unwrap
from pipeline import checkpoint as ckpt_io
from pipeline import redact, runtime, storage, tracking
from pipeline.config import VAL_METRIC, ConfigError, JobConfig, dump_yaml, flatten
from pipeline.evaluate import evaluate_depth_net
from pipeline.final_checkpoint import finalise
from pipeline.loop_plan import LoopPlan
from pipeline.progress import Progress
from pipeline.session import LocalSession, RaySession, Session
from pipeline.shards import manifest_sha256, prior_train_loader, train_loader
from pipeline.shards.loaders import SEED_PRIME
from pipeline.stages import (
    per_worker_batch,
    stage_settings,
    steps_per_epoch,
    total_steps,
)
from pipeline.train_state import BEST_STEP, TrainState

# ---------------------------------------------------------------------------------------------
# The loop that runs on every rank.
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
    """Entry point of every Ray Train worker: :func:`run_loop` on Ray Train's session."""
    runtime.quiet_ray_train_logs()
    run_loop(loop_config, RaySession())


def run_loop(loop_config: dict, session: Session) -> None:
    """The loop of one rank (or of the in-process run), reporting through ``session``."""
    started_at = time.time()  # wall clock, to compare with the driver's: see train()
    plan = LoopPlan.from_loop_config(loop_config, session.world_size)
    job, method, rank = plan.job, plan.method, session.rank
    torch.set_num_threads(job.train.torch_threads)
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", str(job.tracking.request_retries))

    state = TrainState.build(job, method, plan.steps_per_epoch, rank, plan.adversarial)
    state.restore_latest(session, job.stage)
    if state.loaded is not None:  # a PBT exploit restores another trial's state under new settings
        apply_optimizer_settings(state.opt_g, state.opt_d, state.scheduler, state.scheduler_d, method)
    else:
        _seed_rank(job.seed, rank, 0)
    state.prepare(session, method)
    autocast, scaler = _autocast(job, session.device)
    loss_fn = SelfSupervisedLoss(method.loss, method.model.min_depth, method.model.max_depth)
    logger = tracking.RunLogger(job.tracking.tracking_uri, plan.run_id, enabled=(rank == 0 and bool(plan.run_id)))
    logger.skip_logged_steps("train/loss_self")  # after a restart, never log a step twice

    exact = state.loaded is None or _resumes_exactly(plan, state.loaded, session.world_size)
    windows, priors = _data_streams(plan, state.step, rank, session.world_size, exact)
    if state.loaded is not None:  # after the streams caught up: their loaders' draws are in the saved state
        _resume_draws(plan, state, rank, session.world_size, exact)
    progress = Progress(plan.total_steps, plan.batch_per_worker, session.world_size, state.step,
                        t_start=time.perf_counter())
    last_val: dict = {}

    for step in range(state.step, plan.total_steps):
        t0 = time.perf_counter()
        batch = augment_windows(_to_device(next(windows), session.device), method.augment)
        prior = flip_priors(next(priors).to(session.device), method.augment) if priors is not None else None
        t_data = time.perf_counter() - t0

        state.depth_net.train()
        state.pose_net.train()
        log_now = plan.logs_at(step + 1)
        losses = training_step(state.depth_net, state.pose_net, state.discriminator, state.opt_g, state.opt_d,
                               batch, prior, method, loss_fn=loss_fn, autocast=autocast, scaler=scaler, step=step,
                               measure_gradients=log_now, game=state.game)
        if state.ema is not None:
            state.ema.update_parameters(unwrap(state.depth_net))
        if state.game is not None and state.game.event and rank == 0:
            _report_guard(job.stage, state.game, step + 1, logger)
        lr, lr_d = _advance_schedules(state.opt_g, state.opt_d, state.scheduler, state.scheduler_d)
        state.step = step + 1
        progress.data_time += t_data
        progress.step_time += time.perf_counter() - t0

        _inject_fault(job, step, rank, session.world_size, plan.fault_marker)
        if log_now:
            _log_step(job.stage, progress, logger, step, losses, lr, lr_d, rank)

        metrics = {"step": state.step, "loss_self": losses["loss_self"], WORKER_STARTED: started_at}
        if plan.validates_at(state.step):
            last_val = _validate(plan, state.scored_net(), session, logger, state.step)
            if last_val.get(VAL_METRIC, float("inf")) < state.best:
                state.best, state.best_step = last_val[VAL_METRIC], state.step
                if rank == 0:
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
    windows = _infinite(lambda epoch: train_loader(
        job.data.windows_url, split=job.data.train_split, domain=plan.domain, batch_size=batch_size,
        steps_per_epoch=per_epoch, reader_cfg=job.data.reader, seed=shuffle_seed + epoch,
        num_workers=job.data.loader_workers, rank=rank, world_size=world), first_epoch)
    priors = None if not plan.adversarial else _infinite(lambda epoch: prior_train_loader(
        job.data.prior_url, batch_size=batch_size, steps_per_epoch=per_epoch,
        num_frames=plan.method.discriminator.num_frames, reader_cfg=job.data.reader, seed=shuffle_seed + epoch + 1,
        num_workers=job.data.loader_workers, rank=rank, world_size=world), first_epoch)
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
        if plan.best_url:
            storage.atomic_write_bytes(plan.best_url, path.read_bytes())
        if plan.job.tracking.log_checkpoints:
            logger.artifact(str(path), "checkpoints/best")


def _validate(plan: LoopPlan, depth_net, session: Session, logger, step: int) -> dict:
    """Validation on every rank (each sample once; the stage's domain unless data.val_domain),
    gathered; pictures from rank 0."""
    job, method = plan.job, plan.method
    result = evaluate_depth_net(
        depth_net, job.data.windows_url, job.data.val_split, method, job.eval,
        rank=session.rank, world_size=session.world_size, device=session.device,
        max_samples=job.eval.max_val_samples, num_pictures=job.eval.num_pictures if session.rank == 0 else 0,
        all_reduce=session.all_reduce, domain=job.data.val_domain or plan.domain,
    )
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


# ---------------------------------------------------------------------------------------------
# The driver.
# ---------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    checkpoint_path: str | None  # local path of the final checkpoint.pt (remote storage: the caller's copy)
    run_id: str | None
    metrics: dict
    run_dir: str
    startup_s: float = 0.0  # Ray's share: from starting Ray and the worker group to rank 0's loop
    best_checkpoint_path: str | None = None  # the best-on-validation checkpoint.pt, local as checkpoint_path


def _manifest_hashes(job: JobConfig) -> dict[str, str]:
    tags = {"windows_manifest_sha256": manifest_sha256(job.data.windows_url)}
    if job.stage == "dasp" and job.data.prior_url:
        tags["prior_manifest_sha256"] = manifest_sha256(job.data.prior_url)
    return tags


def _datasets(job: JobConfig) -> list[tuple[str, str]]:
    """The run's MLflow inputs: the windows it trains and validates on, and the priors."""
    inputs = [(job.data.windows_url, "training")]
    if job.stage == "dasp" and job.data.prior_url:
        inputs.append((job.data.prior_url, "priors"))
    return inputs


def describe(job: JobConfig, steps: int, metrics: dict | None = None) -> str:
    """The run's one-paragraph description (MLflow's note): stage, data, budget, result."""
    domain = stage_settings(job)[0]
    text = (f"Stage {job.stage}: {domain} windows of {job.data.windows_url}"
            + (f", day priors of {job.data.prior_url}" if job.stage == "dasp" else "")
            + f"; {steps} steps at {job.method.model.height}x{job.method.model.width}, "
            f"global batch {job.method.optim.batch_size}, seed {job.seed}.")
    if metrics and VAL_METRIC in metrics:
        const = metrics.get("val_const_abs_rel_60")
        text += f" Final validation abs_rel@60 {metrics[VAL_METRIC]:.4f}" + (
            f" (a constant-depth predictor: {const:.4f}, ratio {metrics[VAL_METRIC] / max(const, 1e-9):.2f})."
            if const else ".")
    return text


def train(job: JobConfig, ray_address: str | None = None, parent_run_id: str | None = None,
          callbacks: list | None = None, session: Session | None = None) -> TrainResult:
    """Run one training job on Ray Train (or in-process when ``train.num_workers == 0``).

    ``callbacks`` go into the trainer's ``RunConfig`` (Tune passes ``TuneReportCallback``);
    ``parent_run_id`` makes the MLflow run a child (one per Tune trial). ``session`` replaces
    the in-process session of ``num_workers == 0`` (a single-worker Tune trial passes a
    :class:`pipeline.tune.seeds.SeedSession`).
    """
    job = job.resolved()
    stage_settings(job)  # fail before any start-up cost
    if job.train.fail_at_step is not None and "://" in job.train.storage_path:
        raise ConfigError(f"train.fail_at_step needs a local train.storage_path (the injected fault's "
                          f"once-only marker is a local file); got {job.train.storage_path}")
    world = max(1, job.train.num_workers)
    if job.train.min_workers:
        if job.train.min_workers > world:
            raise ValueError(f"train.min_workers={job.train.min_workers} exceeds train.num_workers={world}")
        for size in range(job.train.min_workers, world):  # every world size it may shrink to
            per_worker_batch(job, size)
    per_epoch = steps_per_epoch(job, world)
    steps = total_steps(job, per_epoch)
    run_dir = f"{job.train.storage_path.rstrip('/')}/{job.name}"
    storage.check_writable(run_dir)  # checkpoints go there: a refusing destination fails now
    described = {}
    if job.tracking.enabled:  # reading the manifests only when there is a run to describe
        described = {"params": flatten(job.model_dump(mode="json")) | {"batch_per_worker": per_worker_batch(job, world)},
                     "tags": {"stage": job.stage, **_manifest_hashes(job)}, "datasets": _datasets(job),
                     "description": describe(job, steps)}
    with tracking.run(job.tracking.tracking_uri, job.tracking.experiment, job.name,
                      run_key=f"{job.tracking.experiment}/{run_dir}", resume=job.train.resume,
                      parent_run_id=parent_run_id, artifact_location=job.tracking.artifact_location,
                      enabled=job.tracking.enabled, **described) as logger:
        run_id = logger.run_id
        logger.text(dump_yaml(job), "config.yaml")
        print(f"[{job.stage}] {job.name}: {steps} steps ({per_epoch}/epoch) on {world} worker(s), batch "
              f"{job.method.optim.batch_size} ({per_worker_batch(job, world)} per worker); "
              f"storage {redact.redact_text(run_dir)}" + (f"; MLflow run {run_id}" if run_id else ""), flush=True)
        best_url = storage.join(run_dir, "best", ckpt_io.FILENAME)
        loop_config = {"job": job.model_dump(mode="json"), "run_id": run_id, "steps_per_epoch": per_epoch,
                       "total_steps": steps, "fault_marker": _fault_marker(job, run_dir), "best_url": best_url}
        with tracking.system_metrics(job.tracking.tracking_uri, run_id, job.tracking.system_metrics,
                                     job.tracking.system_metrics_interval_s):
            ray_started = time.time()
            if job.train.num_workers == 0:
                final_dir, metrics = _run_in_process(job, loop_config, run_dir, session)
            else:
                final_dir, metrics = _run_on_ray(job, loop_config, ray_address, callbacks)
            worker_started = metrics.pop(WORKER_STARTED, None)
        startup = max(0.0, worker_started - ray_started) if worker_started and job.train.num_workers else 0.0
        logger.note(describe(job, steps, metrics))
    local_ckpt = finalise(job, run_id, final_dir)
    best_ckpt = ckpt_io.fetch(best_url) if storage.exists(best_url) else None
    print(summary_line(job, metrics, time.time() - ray_started, run_id), flush=True)
    return TrainResult(local_ckpt, run_id, metrics, run_dir, startup, best_ckpt)


def summary_line(job: JobConfig, metrics: dict, seconds: float, run_id: str | None) -> str:
    """The stage's closing line: its best validation (ratio to a constant) and at which step,
    its wall time, and where its MLflow run is."""
    best, const = metrics.get("best_" + VAL_METRIC), metrics.get("val_const_abs_rel_60")
    text = f"[{job.stage}] {job.name} done in {seconds:.0f} s"
    if best is not None and best != float("inf"):
        text += f": best validation abs_rel@60 {best:.4f}" + (
            f" ({best / const:.2f}x a constant)" if const else "") + f" at step {metrics.get(BEST_STEP, '?')}"
    if run_id:
        text += f"; MLflow run {tracking.run_url(job.tracking.tracking_uri, job.tracking.experiment, run_id)}"
    return text


def _fault_marker(job: JobConfig, run_dir: str) -> str | None:
    if job.train.fail_at_step is None:
        return None
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    return str(Path(run_dir) / ".fault_injected")


def _run_in_process(job: JobConfig, loop_config: dict, run_dir: str, session: Session | None = None):
    session = session or LocalSession(run_dir, keep=job.train.num_checkpoints_kept)
    run_loop(loop_config, session)
    latest = session.latest_checkpoint()
    return ((latest, None) if latest else None), session.last_metrics


def _run_on_ray(job: JobConfig, loop_config: dict, ray_address: str | None, callbacks=None):
    from ray.train import CheckpointConfig, FailureConfig, LoggingConfig, RunConfig, ScalingConfig
    from ray.train.torch import TorchConfig, TorchTrainer

    runtime.start_ray(ray_address)
    storage_path, storage_fs = runtime.ray_storage(job.train.storage_path)
    trainer = TorchTrainer(
        train_loop_per_worker,
        train_loop_config=loop_config,
        scaling_config=ScalingConfig(
            num_workers=(job.train.min_workers, job.train.num_workers) if job.train.min_workers
            else job.train.num_workers, use_gpu=job.train.use_gpu,
            resources_per_worker={"CPU": job.train.cpus_per_worker},
        ),
        torch_config=TorchConfig(backend="nccl" if job.train.use_gpu else "gloo"),
        run_config=RunConfig(
            name=job.name, storage_path=storage_path, storage_filesystem=storage_fs,
            # A controller failure ends the run instead of retrying forever (docs/DESIGN.md).
            failure_config=FailureConfig(max_failures=job.train.max_failures, controller_failure_limit=1),
            checkpoint_config=CheckpointConfig(num_to_keep=job.train.num_checkpoints_kept),
            logging_config=LoggingConfig(log_level=job.train.ray_log_level),
            callbacks=callbacks or None,
        ),
    )
    result = trainer.fit()
    if result.error:
        raise result.error
    final = result.checkpoint
    return ((final.path, final.filesystem) if final else None), dict(result.metrics or {})
