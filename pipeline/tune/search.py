"""Hyperparameter search with Ray Tune over distributed DASP trainings (Ray Train V2).

The search's config and the trials' job derivation are in :mod:`pipeline.tune.config`, what
is made of a finished search in :mod:`pipeline.tune.report`; this file runs it: ``run_tune``.
Each trial is the function ``_trial``: it builds the trial's ``JobConfig`` from the sampled
values and calls ``pipeline.train.driver.train``, in the trial's own process with a
``SeedSession`` per seed (:mod:`pipeline.tune.seeds`) when it has one worker (``trial_in_process``), otherwise on Ray Train with
``TuneReportCallback`` (``Tuner(TorchTrainer)`` is refused in Ray 2.61). ASHA stops trials
on ``val_abs_rel_60`` (one Tune iteration = one report = one evaluation). MLflow gets one
parent run for the search and one child run per trial; the winner is written as a complete
training YAML, ``best.yaml``, in the search folder.
"""

from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path

from pipeline import tracking
from pipeline.cluster import runtime
from pipeline.config import ConfigError, JobConfig, dump_yaml
from pipeline.train.driver import train
from pipeline.train.stages import steps_per_epoch, total_steps
from pipeline.tune.config import (
    TuneConfig,
    check_against_job,
    decode_choice,
    trial_job,
    trial_run_key,
)
from pipeline.tune.objective import OBJECTIVE, trial_metrics
from pipeline.tune.report import TuneOutcome, summarise
from pipeline.tune.seeds import TRIAL_FILE, SeedGroup, restored_copy


class _TrainDriver:
    """Runs ``train()`` for one trial in a process that knows its cluster's address.

    Ray Train's PlacementGroupCleaner (which frees the CPUs of a trial ASHA killed) finds the
    cluster through ``RAY_ADDRESS`` and fails where two Ray instances share a machine; Tune's
    trial actor cannot be given that variable, this actor (and so its children) can.
    """

    def run(self, job: dict, parent_run_id: str | None, callbacks: list) -> str | None:
        return train(JobConfig.model_validate(job), parent_run_id=parent_run_id, callbacks=callbacks).run_id


def _objective_callback(cfg: TuneConfig, seed: int):
    """Ray Train's TuneReportCallback that adds the objective (one seed) to every report."""
    from ray.tune.integration.ray_train import TuneReportCallback

    class ObjectiveReport(TuneReportCallback):
        def after_report(self, run_context, metrics, checkpoint):
            first = {**metrics[0], **trial_metrics(cfg, [seed], [metrics[0]])}
            super().after_report(run_context, [first, *metrics[1:]], checkpoint)

    return ObjectiveReport()


def _trial(config: dict, spec: dict) -> None:
    """The Tune function trainable: one sampled config on ``seeds_per_trial`` seeds, in this
    process (see :mod:`pipeline.tune.seeds`), or on one seed on Ray Train. Its MLflow run is a
    child of the search's; each seed's training is a child of it."""
    import ray
    import ray.tune

    cfg = TuneConfig.model_validate(spec["tune"])
    trial_id = ray.tune.get_context().get_trial_id()
    seeds = cfg.trial_seeds(spec["base"]["seed"])
    jobs = [trial_job(cfg, spec["base"], config, trial_id, spec["trials_storage"], seed=s) for s in seeds]
    tracking_cfg = jobs[0].tracking
    sample = {k: decode_choice(v) for k, v in config.items()}
    checkpoint = ray.tune.get_checkpoint() if cfg.trains_in_trial else None
    run_spec = tracking.RunSpec(
        f"{cfg.name}-{trial_id}", trial_run_key(tracking_cfg.experiment, spec["folder"], trial_id),
        params=sample, tags={"dasp.tune_search": cfg.name, "dasp.tune_trial": trial_id},
        parent_run_id=spec["parent_run_id"],
        description=f"Trial {trial_id} of search {cfg.name}: seeds {seeds}; each seed's training is a child run.")
    with restored_copy(checkpoint) as restored, \
            tracking.run(tracking_cfg.tracking_uri, tracking_cfg.experiment, run_spec, enabled=tracking_cfg.enabled,
                         artifact_location=tracking_cfg.artifact_location) as trial_run:
        if cfg.trains_in_trial:
            _log_exploit(restored, trial_id, sample, trial_run)
            _train_seeds(cfg, jobs, seeds, trial_id, sample, trial_run, restored)
            return
        env = {"RAY_ADDRESS": ray.get_runtime_context().gcs_address}
        driver = ray.remote(num_cpus=0, runtime_env={"env_vars": env})(_TrainDriver).remote()
        # The actor is owned by this trial: when ASHA stops the trial, it and its TorchTrainer go too.
        ray.get(driver.run.remote(jobs[0].model_dump(mode="json"), trial_run.run_id,
                                  [_objective_callback(cfg, seeds[0])]))


def _train_seeds(cfg: TuneConfig, jobs: list[JobConfig], seeds: list[int], trial_id: str, sample: dict,
                 trial_run, restored: str | None) -> None:
    """Every evaluation round of the seeds: logged to the trial's run, then reported to Tune with a
    checkpoint of every seed at the checkpoint steps before the last (PBT copies those; a final one
    is not needed: the search's product is best.yaml)."""
    import ray.tune

    last_step = total_steps(jobs[0], steps_per_epoch(jobs[0], 1))
    group = SeedGroup(jobs, trial_run.run_id, restored)
    for reports in group.rounds():
        metrics = trial_metrics(cfg, seeds, [r.metrics for r in reports])
        step = metrics["step"]
        trial_run.metrics({f"tune/{k}": v for k, v in metrics.items() if k != "step"}, step=step)
        trial_run.flush()  # before the report: Tune may stop the trial inside it
        folder = group.checkpoint(reports, {"trial_id": trial_id, "config": sample, "step": step}) \
            if step < last_step else None
        ray.tune.report(metrics, checkpoint=ray.tune.Checkpoint.from_directory(folder) if folder else None)


def _log_exploit(restored: str | None, trial_id: str, sample: dict, trial_run) -> None:
    """A PBT exploit: this trial restarts from another trial's checkpoint with new values; the
    trial's run gets a tag per exploit (which trial, at which step, which values changed)."""
    if restored is None or not (Path(restored) / TRIAL_FILE).exists():
        return
    origin = json.loads((Path(restored) / TRIAL_FILE).read_text())
    if origin["trial_id"] == trial_id and origin["config"] == sample:
        return  # this trial's own checkpoint (a restart)
    changed = {k: (origin["config"].get(k), v) for k, v in sample.items() if origin["config"].get(k) != v}
    what = ", ".join(f"{k.rsplit('.', 1)[-1]} {a!r} -> {b!r}" for k, (a, b) in changed.items()) or "no value changed"
    line = f"from trial {origin['trial_id']} at step {origin['step']}: {what}"
    print(f"[tune] trial {trial_id}: PBT exploit {line}", flush=True)
    trial_run.tag(f"dasp.pbt_exploit.step_{origin['step']:06d}", line[:4000])


# ---------------------------------------------------------------------------------------------
# The search (driver).
# ---------------------------------------------------------------------------------------------


def search_dir(cfg: TuneConfig) -> str:
    root = cfg.storage_path.rstrip("/")
    if "://" not in root:
        root = str(Path(root).resolve())
    return f"{root}/{cfg.name}"


def _concurrency(cfg: TuneConfig) -> int:
    import ray

    n = cfg.max_concurrent_trials
    if not cfg.cap_to_cluster:
        return n
    res = ray.cluster_resources()
    per_trial = cfg.trial_resources()
    fits = min(int(res.get(k, 0) // v) for k, v in per_trial.items() if v > 0)
    if fits < 1:
        raise RuntimeError(f"one trial needs {per_trial}, the cluster has {res}")
    if fits < n:
        print(f"[tune] max_concurrent_trials {n} -> {fits}: the cluster holds {fits} trial(s) of "
              f"{per_trial} (cap_to_cluster=false keeps {n})", flush=True)
    return min(n, fits)


def _trainable(cfg: TuneConfig, spec: dict):
    from ray import tune

    held = cfg.trial_resources() if cfg.trains_in_trial else {"CPU": cfg.driver_cpus, **cfg.driver_resources}
    return tune.with_resources(tune.with_parameters(_trial, spec=spec),
                               {{"CPU": "cpu", "GPU": "gpu"}.get(k, k): v for k, v in held.items()})


def clamp_to_space(config: dict, bounds: dict[str, tuple[float, float, bool]]) -> dict:
    """PBT's explore step, then every perturbed number back inside its distribution's bounds
    (Ray multiplies by 1.2 or 0.8 without looking at them: beta1_d could pass 1)."""
    for key, (lower, upper, integer) in bounds.items():
        if key in config:
            value = min(max(config[key], lower), upper)
            config[key] = int(round(value)) if integer else value
    return config


def _scheduler(cfg: TuneConfig, max_t: int):
    from ray.tune.schedulers import ASHAScheduler, PopulationBasedTraining

    if cfg.scheduler == "asha":
        return ASHAScheduler(time_attr="training_iteration", max_t=max_t,
                             grace_period=min(cfg.asha.grace_period, max_t),
                             reduction_factor=cfg.asha.reduction_factor,
                             stop_last_trials=False)  # a full trial ends itself: logs, final checkpoint
    mutations, bounds = {}, {}
    for key, dist in cfg.space.items():
        if dist.type == "choice":
            mutations[key] = [d for d in dist.domain().categories]  # a list: PBT shifts to a neighbour
        else:
            mutations[key] = dist.domain()
            bounds[key] = (dist.lower, dist.upper - 1 if dist.type == "randint" else dist.upper,
                           dist.type == "randint")
    return PopulationBasedTraining(
        time_attr="training_iteration", perturbation_interval=cfg.pbt.perturbation_interval,
        hyperparam_mutations=mutations, quantile_fraction=cfg.pbt.quantile_fraction,
        resample_probability=cfg.pbt.resample_probability, perturbation_factors=cfg.pbt.perturbation_factors,
        synch=cfg.pbt.synch,
        custom_explore_fn=functools.partial(clamp_to_space, bounds=bounds))


def _search_alg(cfg: TuneConfig, concurrency: int):
    if cfg.search == "optuna":
        from ray.tune.search import ConcurrencyLimiter
        from ray.tune.search.optuna import OptunaSearch

        return ConcurrencyLimiter(OptunaSearch(seed=cfg.seed), max_concurrent=concurrency)
    from ray.tune.search.basic_variant import BasicVariantGenerator

    # Tune ignores TuneConfig.max_concurrent_trials for a generator instance: set it here.
    return BasicVariantGenerator(random_state=cfg.seed, max_concurrent=concurrency)


def trials_storage(cfg: TuneConfig, folder: str) -> str:
    """Where the trials' trainings keep their run folders."""
    if not cfg.trials_storage_path:
        return f"{folder}/trials"
    root = cfg.trials_storage_path.rstrip("/")
    return f"{root if '://' in root else str(Path(root).resolve())}/{cfg.name}"


def run_tune(cfg: TuneConfig, resume: bool = False, ray_address: str | None = None,
             callbacks: list | None = None, report_only: bool = False) -> TuneOutcome:
    """Run (or with ``resume``, continue) the search; write and log ``best.yaml`` and the report.
    ``report_only``: write the report of the search as its folder holds it now, running nothing.

    ``callbacks``: extra ``ray.tune.Callback`` objects of a fresh search (benchmarks use one)."""
    from ray import tune

    started = time.time()
    job = check_against_job(cfg).resolved()  # fail before Ray starts; local paths made absolute once
    folder = search_dir(cfg)
    storage, storage_fs = runtime.ray_storage(folder.rsplit("/", 1)[0])
    trials = trials_storage(cfg, folder)
    base = job.model_dump(mode="json")
    world = cfg.workers_per_trial
    steps = total_steps(job, steps_per_epoch(job, world))
    max_t = cfg.asha.max_t or math.ceil(steps / job.train.eval_every)
    exists = tune.Tuner.can_restore(folder, storage_filesystem=storage_fs)
    if (resume or report_only) and not exists:
        raise ConfigError(f"nothing to {'report' if report_only else 'resume'}: no Tune experiment in {folder}")
    if not resume and not report_only and exists:
        raise ConfigError(f"{folder} already holds a search: pass --resume, or choose another name")

    if report_only:  # files only: the search may be running, and its MLflow runs are its own
        grid = tune.ResultGrid(tune.ExperimentAnalysis(folder, storage_filesystem=storage_fs,
                                                       default_metric=OBJECTIVE, default_mode="min"))
        return summarise(cfg, grid, job, steps, folder, None, session_seconds=time.time() - started,
                         tag_runs=False)

    run_spec = tracking.RunSpec(
        cfg.name, f"{job.tracking.experiment}/tune:{folder}", params=cfg.spec_params(),
        tags={"dasp.tune_search": cfg.name, "stage": job.stage}, resume=resume,
        description=f"Ray Tune search {cfg.name}: {cfg.num_samples} trials ({cfg.search}, {cfg.scheduler}) of "
                    f"{job.stage} over {', '.join(cfg.space)}, {cfg.seeds_per_trial} seed(s) each; every trial is "
                    "a child run.")
    with tracking.run(job.tracking.tracking_uri, job.tracking.experiment, run_spec,
                      artifact_location=job.tracking.artifact_location, enabled=job.tracking.enabled) as parent:
        parent_run_id = parent.run_id
        parent.text(dump_yaml(cfg), "tune.yaml")
        runtime.start_ray(ray_address)
        concurrency = _concurrency(cfg)
        spec = {"tune": cfg.model_dump(mode="json"), "base": base, "trials_storage": trials,
                "parent_run_id": parent_run_id, "folder": folder}
        trainable = _trainable(cfg, spec)
        print(f"[tune] {cfg.name}: {cfg.num_samples} trials ({cfg.search}, {cfg.scheduler}), {concurrency} at once, "
              f"{world} worker(s) and {cfg.seeds_per_trial} seed(s) ({cfg.objective} of {cfg.seed_score}) each, "
              f"{steps} steps = {max_t} evaluations per full trial; folder {folder}"
              + (f"; MLflow parent run {parent_run_id}" if parent_run_id else ""), flush=True)
        if resume:
            tuner = tune.Tuner.restore(folder, trainable, resume_unfinished=True, resume_errored=True,
                                       storage_filesystem=storage_fs)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space={k: d.domain() for k, d in cfg.space.items()},
                tune_config=tune.TuneConfig(metric=OBJECTIVE, mode="min", search_alg=_search_alg(cfg, concurrency),
                                            scheduler=_scheduler(cfg, max_t), num_samples=cfg.num_samples),
                run_config=tune.RunConfig(
                    name=cfg.name, storage_path=storage, storage_filesystem=storage_fs,
                    # A trial that reported its last step is done: no exploit restarts it (PBT).
                    stop={"step": steps},
                    failure_config=tune.FailureConfig(max_failures=cfg.max_trial_failures),
                    # PBT: keep every member checkpoint (one per perturbation interval): Ray warns
                    # that num_to_keep <= 2 lets a checkpoint be deleted while another member clones
                    # it, and on 2026-12-25 one was (a FileNotFoundError in Tune's bookkeeping).
                    checkpoint_config=tune.CheckpointConfig(num_to_keep=None if cfg.scheduler == "pbt" else 1),
                    callbacks=callbacks, verbose=1),
            )
        grid = tuner.fit()
        return summarise(cfg, grid, job, steps, folder, parent_run_id, session_seconds=time.time() - started)
