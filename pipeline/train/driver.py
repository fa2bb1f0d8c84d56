"""Training's driver: the three stages share one trainer.

- ``day``: Monodepth2-style L_self on day windows; its final checkpoint is the teacher.
- ``dasp``: L_self on night windows + the adversarial branch against the day priors.
- ``night_baseline``: L_self on night windows only (the paper's "Monodepth2" row).

Read top to bottom: ``train`` opens the run's MLflow run, then runs the loop in process
(``num_workers: 0``, :func:`pipeline.train.loop.run_loop` on a local runner) or builds a
``TorchTrainer`` of :func:`pipeline.train.loop.train_loop_per_worker`, and finally logs the
final checkpoint (:mod:`pipeline.train.finalise`). The stage policy is in
:mod:`pipeline.train.stages`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from pipeline import checkpoint as ckpt_io
from pipeline import storage
from pipeline.cluster import runtime
from pipeline.config import VAL_METRIC, ConfigError, JobConfig, dump_yaml, flatten
from pipeline.shards import manifest_sha256
from pipeline.tracking import RunSpec, redact, run_url, system_metrics
from pipeline.tracking import run as mlflow_run  # resolved here, once: the driver always logs
from pipeline.train.finalise import finalise
from pipeline.train.loop import BEST_STEP, WORKER_STARTED, LoopPlan, run_loop, train_loop_per_worker
from pipeline.train.runner import LocalSession, Session
from pipeline.train.stages import per_worker_batch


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


def describe(plan: LoopPlan, metrics: dict | None = None) -> str:
    """The run's one-paragraph description (MLflow's note): stage, data, budget, result."""
    job = plan.job
    text = (f"Stage {job.stage}: {plan.domain} windows of {job.data.windows_url}"
            + (f", day priors of {job.data.prior_url}" if job.stage == "dasp" else "")
            + f"; {plan.total_steps} steps at {job.method.model.height}x{job.method.model.width}, "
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
    if job.train.fail_at_step is not None and "://" in job.train.storage_path:
        raise ConfigError(f"train.fail_at_step needs a local train.storage_path (the injected fault's "
                          f"once-only marker is a local file); got {job.train.storage_path}")
    world = max(1, job.train.num_workers)
    if job.train.min_workers:
        if job.train.min_workers > world:
            raise ValueError(f"train.min_workers={job.train.min_workers} exceeds train.num_workers={world}")
        for size in range(job.train.min_workers, world):  # every world size it may shrink to
            per_worker_batch(job, size)
    plan = LoopPlan.derive(job, world)  # the stage, batch and budget, derived once (fails before any start-up cost)
    per_epoch, steps = plan.steps_per_epoch, plan.total_steps
    run_dir = f"{job.train.storage_path.rstrip('/')}/{job.name}"
    storage.check_writable(run_dir)  # checkpoints go there: a refusing destination fails now
    described = {}
    if job.tracking.enabled:  # reading the manifests only when there is a run to describe
        described = {"params": flatten(job.model_dump(mode="json")) | {"batch_per_worker": plan.batch_per_worker},
                     "tags": {"stage": job.stage, **_manifest_hashes(job)}, "datasets": _datasets(job),
                     "description": describe(plan)}
    spec = RunSpec(job.name, f"{job.tracking.experiment}/{run_dir}", resume=job.train.resume,
                   parent_run_id=parent_run_id, **described)
    with mlflow_run(job.tracking.tracking_uri, job.tracking.experiment, spec,
                    artifact_location=job.tracking.artifact_location, enabled=job.tracking.enabled) as logger:
        run_id = logger.run_id
        logger.text(dump_yaml(job), "config.yaml")
        print(f"[{job.stage}] {job.name}: {steps} steps ({per_epoch}/epoch) on {world} worker(s), batch "
              f"{job.method.optim.batch_size} ({plan.batch_per_worker} per worker); "
              f"storage {redact.redact_text(run_dir)}" + (f"; MLflow run {run_id}" if run_id else ""), flush=True)
        best_url = storage.join(run_dir, "best", ckpt_io.FILENAME) if job.train.keep_best else None
        plan = plan.for_run(logger, _fault_marker(job, run_dir), best_url)
        with system_metrics(job.tracking.tracking_uri, run_id, job.tracking.system_metrics,
                            job.tracking.system_metrics_interval_s):
            ray_started = time.time()
            if job.train.num_workers == 0:
                final_dir, metrics = _run_in_process(plan, run_dir, session)
            else:
                final_dir, metrics = _run_on_ray(plan, ray_address, callbacks)
            worker_started = metrics.pop(WORKER_STARTED, None)
        startup = max(0.0, worker_started - ray_started) if worker_started and job.train.num_workers else 0.0
        logger.note(describe(plan, metrics))
    local_ckpt = finalise(job, logger, final_dir)
    best_ckpt = ckpt_io.fetch(best_url) if best_url and storage.exists(best_url) else None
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
        text += f"; MLflow run {run_url(job.tracking.tracking_uri, job.tracking.experiment, run_id)}"
    return text


def _fault_marker(job: JobConfig, run_dir: str) -> str | None:
    if job.train.fail_at_step is None:
        return None
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    return str(Path(run_dir) / ".fault_injected")


def _run_in_process(plan: LoopPlan, run_dir: str, session: Session | None = None):
    session = session or LocalSession(run_dir, keep=plan.job.train.num_checkpoints_kept)
    run_loop(plan, session)
    latest = session.latest_checkpoint()
    return ((latest, None) if latest else None), session.last_metrics


def _run_on_ray(plan: LoopPlan, ray_address: str | None, callbacks=None):
    from ray.train import CheckpointConfig, FailureConfig, LoggingConfig, RunConfig, ScalingConfig
    from ray.train.torch import TorchConfig, TorchTrainer

    job = plan.job
    runtime.start_ray(ray_address)
    storage_path, storage_fs = runtime.ray_storage(job.train.storage_path)
    trainer = TorchTrainer(
        train_loop_per_worker,
        train_loop_config=plan.loop_config(),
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
