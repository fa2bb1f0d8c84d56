"""Hyperparameter search with Ray Tune over distributed DASP trainings (Ray Train V2).

Read top to bottom: ``TuneConfig`` (the search, in YAML next to the training config it
varies), ``load_tune_config``, then ``run_tune``. Each trial is the function ``_trial``: it
builds the trial's ``JobConfig`` from the sampled values and calls ``pipeline.train.train``
with ``TuneReportCallback`` (``Tuner(TorchTrainer)`` is refused in Ray 2.61). ASHA stops
trials on ``val_abs_rel_60`` (one Tune iteration = one report = one evaluation). MLflow
gets one parent run for the search and one child run per trial; the winner is written as a
complete training YAML, ``best.yaml``, in the search folder.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from dasp.config import StrictModel
from pipeline import runtime
from pipeline.config import (
    ConfigError,
    JobConfig,
    config_relative,
    deep_update,
    derive_job,
    dump_yaml,
    format_validation_error,
    load_yaml,
)

VAL_METRIC = "val_abs_rel_60"  # the scheduler's metric (lower is better); pipeline.train reports it
BEST_METRIC = "best_" + VAL_METRIC  # min over a trial's evaluations so far; ranks the trials
_JSON = "json:"  # prefix of a list/dict choice value, so that Optuna sees a plain string


class Distribution(StrictModel):
    """One searched key: ``{type: loguniform, lower: 1e-5, upper: 1e-3}``, ``{type: choice, values: [...]}``."""

    type: Literal["loguniform", "uniform", "choice", "randint", "quniform"] = Field(
        description="loguniform/uniform/quniform: floats in [lower, upper]; randint: integers in "
        "[lower, upper) (upper excluded, like range); choice: one of values."
    )
    lower: float | None = Field(None, description="Lower bound (all types but choice).")
    upper: float | None = Field(None, description="Upper bound (all types but choice).")
    q: float | None = Field(None, gt=0, description="quniform only: values are rounded to multiples of q.")
    values: list[Any] | None = Field(
        None, description="choice only: the candidates (scalars, or lists/dicts for list fields)."
    )

    @model_validator(mode="after")
    def _consistent(self) -> "Distribution":
        if self.type == "choice":
            if not self.values:
                raise ValueError("choice needs a non-empty `values` list")
            if self.lower is not None or self.upper is not None or self.q is not None:
                raise ValueError("choice takes `values` only (no lower/upper/q)")
            return self
        if self.values is not None:
            raise ValueError(f"{self.type} takes lower/upper, not `values`")
        if self.lower is None or self.upper is None:
            raise ValueError(f"{self.type} needs `lower` and `upper`")
        if not self.lower < self.upper:
            raise ValueError(f"lower ({self.lower}) must be below upper ({self.upper})")
        if self.type == "loguniform" and self.lower <= 0:
            raise ValueError("loguniform needs lower > 0")
        if self.type == "randint" and (self.lower != int(self.lower) or self.upper != int(self.upper)):
            raise ValueError("randint needs integer bounds")
        if self.type == "quniform" and self.q is None:
            raise ValueError("quniform needs `q`")
        if self.type != "quniform" and self.q is not None:
            raise ValueError("only quniform takes `q`")
        return self

    def domain(self):
        """The Ray Tune search-space object."""
        from ray import tune

        if self.type == "choice":
            return tune.choice([_encode(v) for v in self.values])
        if self.type == "randint":
            return tune.randint(int(self.lower), int(self.upper))
        if self.type == "quniform":
            return tune.quniform(self.lower, self.upper, self.q)
        return getattr(tune, self.type)(self.lower, self.upper)

    def extremes(self) -> list[Any]:
        """Values checked against the job config at load time: the bounds, or every choice."""
        if self.type == "choice":
            return list(self.values)
        if self.type == "randint":
            return [int(self.lower), int(self.upper) - 1]
        return [self.lower, self.upper]

    def describe(self) -> str:
        if self.type == "choice":
            return f"choice({json.dumps(self.values)})"
        if self.type == "quniform":
            return f"quniform({self.lower:g}, {self.upper:g}, q={self.q:g})"
        return f"{self.type}({self.lower:g}, {self.upper:g})"


def _log_range(value: float, factor: float = 3.0) -> dict:
    return {"type": "loguniform", "lower": round(value / factor, 6), "upper": round(value * factor, 6)}


# The search: lambda_1..4 around the paper's 0.7/0.1/0.5/0.5, the learning-rate schedule
# (peak, warm-up, decay step and factor) and the adversarial weights, at the paper's scale
# (50 epochs, warm-up 500, halved at 15). jobs/configs/tune.yaml rescales it for the demo.
DEFAULT_SPACE: dict[str, dict] = {
    "method.loss.lambda_photo": _log_range(0.7),
    "method.loss.lambda_smooth": _log_range(0.1),
    "method.loss.lambda_geom": _log_range(0.5),
    "method.loss.lambda_proj": _log_range(0.5),
    "method.optim.lr_peak": {"type": "loguniform", "lower": 3e-5, "upper": 3e-4},
    "method.optim.warmup_steps": {"type": "randint", "lower": 100, "upper": 1001},
    "method.optim.decay_epochs": {"type": "randint", "lower": 10, "upper": 31},
    "method.optim.decay_factor": {"type": "uniform", "lower": 0.2, "upper": 0.8},
    "method.loss.weight_g": _log_range(1.0),
    "method.loss.weight_d": _log_range(1.0),
}


class AshaConfig(StrictModel):
    """ASHA early stopping on val_abs_rel_60 (mode min); time is Tune's training_iteration,
    i.e. the number of evaluations a trial has reported."""

    grace_period: int = Field(1, ge=1, description="Evaluations every trial gets before it can be stopped.")
    reduction_factor: float = Field(2, gt=1, description="Keep the best 1/reduction_factor at each rung.")
    max_t: int | None = Field(
        None, ge=1, description="Evaluations of a full trial; None: total steps / train.eval_every."
    )


class TuneConfig(StrictModel):
    """A hyperparameter search: the training it varies, the space, the algorithm, the budget."""

    name: str = Field("dasp-tune", description="Search name: folder under storage_path and MLflow parent run.")
    base: str | None = Field(
        None, description="Base training YAML, relative to this file's folder; None: JobConfig defaults."
    )
    job: dict[str, Any] = Field(
        default_factory=dict, description="Inline JobConfig overrides applied on the base (nested mapping)."
    )
    space: dict[str, Distribution] = Field(
        default_factory=lambda: {k: Distribution(**v) for k, v in DEFAULT_SPACE.items()},
        description="Dotted JobConfig key -> distribution; a scalar sampled for a list field "
        "(e.g. decay_epochs) becomes a one-element list.",
    )
    search: Literal["optuna", "random"] = Field("optuna", description="optuna: TPE; random: random search.")
    seed: int | None = Field(0, description="Seed of the search algorithm; None: not reproducible.")
    num_samples: int = Field(16, ge=1, description="Trials in all.")
    max_concurrent_trials: int = Field(2, ge=1, description="Trials running at once (see docs/tuning.md).")
    cap_to_cluster: bool = Field(
        True, description="Lower max_concurrent_trials to what the cluster holds now (false when autoscaling)."
    )
    workers_per_trial: int = Field(2, ge=1, description="Ray Train workers (DDP ranks) of every trial.")
    cpus_per_worker: float = Field(1, gt=0, description="Logical CPUs per Train worker.")
    use_gpu: bool = Field(False, description="One GPU per worker: a trial takes workers_per_trial GPUs.")
    driver_cpus: float = Field(
        0.01, gt=0, description="CPUs of the Tune trial function (it only drives the TorchTrainer)."
    )
    driver_resources: dict[str, float] = Field(
        default_factory=dict, description="Custom resources of the trial function, e.g. to pin it to safe nodes."
    )
    max_trial_failures: int = Field(0, ge=-1, description="Tune restarts of a failed trial (-1: forever).")
    asha: AshaConfig = Field(default_factory=AshaConfig, description="The ASHA scheduler.")
    storage_path: str = Field("demo_runs/tune", description="Search storage: local path or s3://.")

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        if not v or "/" in v or v.startswith("."):
            raise ValueError(f"must be a plain folder name, got {v!r}")
        return v

    @field_validator("space", mode="before")
    @classmethod
    def _known_keys(cls, space: Any) -> Any:
        if isinstance(space, dict):  # key paths first: a typo is named before its distribution
            if not space:
                raise ValueError("the search space is empty")
            for key in space:
                check_key_path(str(key))
        return space

    def spec_params(self) -> dict[str, str]:
        """The search spec as flat MLflow params."""
        out = {f"space.{k}": d.describe() for k, d in self.space.items()}
        for k in ("search", "seed", "num_samples", "max_concurrent_trials", "workers_per_trial",
                  "use_gpu", "base"):
            out[k] = getattr(self, k)
        out.update({f"asha.{k}": v for k, v in self.asha.model_dump().items()})
        return out


_RESERVED = {"name", "train.storage_path", "train.num_workers", "train.use_gpu",
             "train.cpus_per_worker", "train.resume"}


def check_key_path(key: str) -> None:
    """Raise ValueError unless ``key`` (``a.b.c``) names a leaf field of JobConfig."""
    if key in _RESERVED:
        raise ValueError(f"{key!r} is set by the search itself (per trial), it cannot be searched")
    model: Any = JobConfig
    parts = key.split(".")
    for i, part in enumerate(parts):
        fields = getattr(model, "model_fields", None)
        where = ".".join(parts[:i]) or "the job config"
        if fields is None:
            raise ValueError(f"unknown key {key!r}: {where} is a value, not a section")
        if part not in fields:
            raise ValueError(f"unknown key {key!r}: {where} has no field {part!r} "
                             f"(fields: {', '.join(sorted(fields))})")
        model = fields[part].annotation
    if isinstance(model, type) and issubclass(model, StrictModel):
        raise ValueError(f"key {key!r} is a section; search one of its fields")


def _encode(value: Any) -> Any:
    return _JSON + json.dumps(value) if isinstance(value, (list, dict)) else value


def _decode(value: Any) -> Any:
    if isinstance(value, str) and value.startswith(_JSON):
        return json.loads(value[len(_JSON):])
    return value


def _set(data: dict, key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    old = node.get(parts[-1])
    value = _decode(value)
    if hasattr(value, "item"):  # numpy scalars from the search algorithms
        value = value.item()
    if isinstance(old, list) and not isinstance(value, list):
        value = [value]  # e.g. decay_epochs: 15 -> [15]
    node[parts[-1]] = value


def apply_sample(base: dict, sample: dict[str, Any]) -> dict:
    """A deep copy of the job dict ``base`` with the sampled dotted keys set."""
    data = json.loads(json.dumps(base))
    for key, value in sample.items():
        _set(data, key, value)
    return data


# ---------------------------------------------------------------------------------------------
# Loading: every key and every bound is checked before Ray starts.
# ---------------------------------------------------------------------------------------------


def _flat_space(space: Any, prefix: str = "") -> Any:
    """Nested or dotted space keys -> dotted keys (a mapping with ``type`` is a distribution)."""
    if not isinstance(space, dict):
        return space
    out: dict[str, Any] = {}
    for k, v in space.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and "type" not in v and all(isinstance(x, dict) or x is None for x in v.values()) \
                and not set(v) & set(Distribution.model_fields):
            out.update(_flat_space(v, key + "."))
        else:
            out[key] = v
    return out


def load_tune_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> TuneConfig:
    """Validate a search YAML and ``key=value`` overrides (``job.train.max_steps=10`` reaches
    the training config); also checks the base job and every space bound against JobConfig."""
    from pipeline.overrides import OverrideError, parse_overrides

    data = load_yaml(path) if path else {}
    source = str(path) if path else "<defaults>"
    if "space" in data:
        data["space"] = _flat_space(data["space"])
    if overrides:
        try:
            extra = parse_overrides(overrides)
        except OverrideError as err:
            raise ConfigError(str(err)) from None
        space_update = _flat_space(extra.pop("space", None) or {})
        data = deep_update(data, extra)
        if space_update:  # space.KEY.upper=3 edits one bound; space.KEY=null drops the key
            space = dict(data.get("space") or {k: dict(v) for k, v in DEFAULT_SPACE.items()})
            for key, value in space_update.items():
                if value is None:
                    space.pop(key, None)
                elif isinstance(value, dict) and isinstance(space.get(key), dict):
                    space[key] = {**space[key], **value}
                else:
                    space[key] = value
            data["space"] = space
        source += " with overrides " + " ".join(overrides)
    if data.get("base") and path:
        data["base"] = config_relative(data["base"], Path(path).resolve().parent)
    try:
        cfg = TuneConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
    check_against_job(cfg, source)
    return cfg


def base_job(cfg: TuneConfig) -> JobConfig:
    """The base training config (file + inline ``job`` overrides), validated."""
    return derive_job(cfg.base, cfg.job, where=f"base job of the search ({cfg.base or 'defaults'} + job)")


def check_against_job(cfg: TuneConfig, source: str = "the search") -> JobConfig:
    """The base job, after checking that every bound of the space gives a valid job."""
    from pipeline.train import stage_settings

    job = base_job(cfg)
    try:
        stage_settings(job)
    except ValueError as err:
        raise ConfigError(f"{source}: base job: {err}") from None
    if job.train.checkpoint_every % job.train.eval_every:
        raise ConfigError(
            f"{source}: base job: train.checkpoint_every ({job.train.checkpoint_every}) must be a multiple of "
            f"train.eval_every ({job.train.eval_every}), so that every report to Tune carries {VAL_METRIC}")
    base = job.model_dump(mode="json")
    for key, dist in cfg.space.items():
        for value in dist.extremes():
            try:
                JobConfig.model_validate(apply_sample(base, {key: value}))
            except ValidationError as err:
                msg = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
                raise ConfigError(f"invalid search space in {source}: space.{key}: value {value!r} "
                                  f"({dist.describe()}) gives an invalid job: {msg}") from None
    return job


# ---------------------------------------------------------------------------------------------
# One trial.
# ---------------------------------------------------------------------------------------------


def trial_job(cfg: TuneConfig, base: dict, sample: dict, trial_id: str, trials_storage: str) -> JobConfig:
    """The JobConfig of one trial: the base + the sample, its own name and storage."""
    # A trial's checkpoints stay in its Ray storage and best.yaml is the search's product;
    # copying ~330 MB per trial into MLflow (and pickling a model) only lengthens the
    # tear-down, during which Tune may already be reclaiming the trial.
    return derive_job(apply_sample(base, sample), {
        "name": f"{cfg.name}-{trial_id}",
        "train": {"storage_path": trials_storage, "num_workers": cfg.workers_per_trial, "use_gpu": cfg.use_gpu,
                  "cpus_per_worker": cfg.cpus_per_worker, "resume": True},
        "tracking": {"log_model": False, "log_checkpoints": False}}, where=f"trial {trial_id} of {cfg.name}")


class _TrainDriver:
    """Runs ``train()`` for one trial in a process that knows its cluster's address.

    Ray Train's PlacementGroupCleaner (which frees the CPUs of a trial ASHA killed) finds the
    cluster through ``RAY_ADDRESS`` and fails where two Ray instances share a machine; Tune's
    trial actor cannot be given that variable, this actor (and so its children) can.
    """

    def run(self, job: dict, parent_run_id: str | None, callbacks: list) -> str | None:
        from pipeline.train import train

        return train(JobConfig.model_validate(job), parent_run_id=parent_run_id, callbacks=callbacks).run_id


def _trial(config: dict, spec: dict) -> None:
    """The Tune function trainable: one distributed training, reported through TuneReportCallback."""
    import ray
    import ray.tune
    from ray.tune.integration.ray_train import TuneReportCallback

    cfg = TuneConfig.model_validate(spec["tune"])
    trial_id = ray.tune.get_context().get_trial_id()
    job = trial_job(cfg, spec["base"], config, trial_id, spec["trials_storage"])
    env = {"RAY_ADDRESS": ray.get_runtime_context().gcs_address}
    driver = ray.remote(num_cpus=0, runtime_env={"env_vars": env})(_TrainDriver).remote()
    # The actor is owned by this trial: when ASHA stops the trial, it and its TorchTrainer go too.
    ray.get(driver.run.remote(job.model_dump(mode="json"), spec["parent_run_id"], [TuneReportCallback()]))


# ---------------------------------------------------------------------------------------------
# The search (driver).
# ---------------------------------------------------------------------------------------------


@dataclass
class TrialRow:
    trial_id: str
    status: str  # completed | stopped early | errored
    iterations: int
    step: int
    best: float
    last: float
    params: dict
    run_id: str | None = None


@dataclass
class TuneOutcome:
    search_dir: str
    best_yaml: str | None
    best_trial: str | None
    best_value: float | None
    parent_run_id: str | None
    rows: list[TrialRow] = field(default_factory=list)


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
    per_trial = {"CPU": cfg.driver_cpus + cfg.workers_per_trial * cfg.cpus_per_worker,
                 **{k: v for k, v in cfg.driver_resources.items()}}
    if cfg.use_gpu:
        per_trial["GPU"] = cfg.workers_per_trial
    fits = min(int(res.get(k, 0) // v) for k, v in per_trial.items() if v > 0)
    if fits < 1:
        raise RuntimeError(f"one trial needs {per_trial}, the cluster has {res}")
    if fits < n:
        print(f"[tune] max_concurrent_trials {n} -> {fits}: the cluster holds {fits} trial(s) of "
              f"{per_trial} (cap_to_cluster=false keeps {n})", flush=True)
    return min(n, fits)


def _trainable(cfg: TuneConfig, spec: dict):
    from ray import tune

    return tune.with_resources(tune.with_parameters(_trial, spec=spec),
                               {"cpu": cfg.driver_cpus, **cfg.driver_resources})


def run_tune(cfg: TuneConfig, resume: bool = False, ray_address: str | None = None,
             callbacks: list | None = None) -> TuneOutcome:
    """Run (or with ``resume``, continue) the search; write and log ``best.yaml``.

    ``callbacks``: extra ``ray.tune.Callback`` objects of a fresh search (benchmarks use one)."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler

    from pipeline import tracking
    from pipeline.train import steps_per_epoch, total_steps

    job = check_against_job(cfg).resolved()  # fail before Ray starts; local paths made absolute once
    folder = search_dir(cfg)
    storage, storage_fs = runtime.ray_storage(folder.rsplit("/", 1)[0])
    trials_storage = f"{folder}/trials"
    base = job.model_dump(mode="json")
    world = cfg.workers_per_trial
    steps = total_steps(job, steps_per_epoch(job, world))
    max_t = cfg.asha.max_t or math.ceil(steps / job.train.eval_every)
    exists = tune.Tuner.can_restore(folder, storage_filesystem=storage_fs)
    if resume and not exists:
        raise ConfigError(f"nothing to resume: no Tune experiment in {folder}")
    if not resume and exists:
        raise ConfigError(f"{folder} already holds a search: pass --resume, or choose another name")

    with tracking.run(job.tracking.tracking_uri, job.tracking.experiment, cfg.name,
                      run_key=f"{job.tracking.experiment}/tune:{folder}", params=cfg.spec_params(),
                      tags={"dasp.tune_search": cfg.name, "stage": job.stage}, resume=resume,
                      artifact_location=job.tracking.artifact_location, enabled=job.tracking.enabled,
                      description=f"Ray Tune search {cfg.name}: {cfg.num_samples} trials ({cfg.search}) of "
                                  f"{job.stage} over {', '.join(cfg.space)}; every trial is a child run.") as parent:
        parent_run_id = parent.run_id
        parent.text(dump_yaml(cfg), "tune.yaml")
        runtime.start_ray(ray_address)
        concurrency = _concurrency(cfg)
        spec = {"tune": cfg.model_dump(mode="json"), "base": base, "trials_storage": trials_storage,
                "parent_run_id": parent_run_id}
        trainable = _trainable(cfg, spec)
        print(f"[tune] {cfg.name}: {cfg.num_samples} trials ({cfg.search}), {concurrency} at once, "
              f"{world} worker(s) each, {steps} steps = {max_t} evaluations per full trial; folder {folder}"
              + (f"; MLflow parent run {parent_run_id}" if parent_run_id else ""), flush=True)
        if resume:
            tuner = tune.Tuner.restore(folder, trainable, resume_unfinished=True, resume_errored=True,
                                       storage_filesystem=storage_fs)
        else:
            scheduler = ASHAScheduler(time_attr="training_iteration", max_t=max_t,
                                      grace_period=min(cfg.asha.grace_period, max_t),
                                      reduction_factor=cfg.asha.reduction_factor,
                                      stop_last_trials=False)  # a full trial ends itself: logs, final checkpoint
            if cfg.search == "optuna":
                from ray.tune.search import ConcurrencyLimiter
                from ray.tune.search.optuna import OptunaSearch

                search_alg = ConcurrencyLimiter(OptunaSearch(seed=cfg.seed), max_concurrent=concurrency)
            else:
                from ray.tune.search.basic_variant import BasicVariantGenerator

                # Tune ignores TuneConfig.max_concurrent_trials for a generator instance: set it here.
                search_alg = BasicVariantGenerator(random_state=cfg.seed, max_concurrent=concurrency)
            max_conc = None
            tuner = tune.Tuner(
                trainable,
                param_space={k: d.domain() for k, d in cfg.space.items()},
                tune_config=tune.TuneConfig(metric=VAL_METRIC, mode="min", search_alg=search_alg,
                                            scheduler=scheduler, num_samples=cfg.num_samples,
                                            max_concurrent_trials=max_conc),
                run_config=tune.RunConfig(name=cfg.name, storage_path=storage, storage_filesystem=storage_fs,
                                          failure_config=tune.FailureConfig(max_failures=cfg.max_trial_failures),
                                          callbacks=callbacks, verbose=1),
            )
        grid = tuner.fit()
        return _summarise(cfg, grid, base, trials_storage, steps, folder, parent_run_id, job)


def _trial_rows(cfg, grid, base, trials_storage, steps, job) -> list[TrialRow]:
    from pipeline import tracking

    rows = []
    for result in grid:
        metrics = result.metrics or {}
        trial_id = metrics.get("trial_id") or Path(result.path).name
        sample = {k: _decode(result.config.get(k)) for k in cfg.space}
        best = metrics.get(BEST_METRIC, float("nan"))
        step = int(metrics.get("step", 0))
        status = "errored" if result.error else ("completed" if step >= steps else "stopped early")
        run_id = None
        if job.tracking.enabled:
            tj = trial_job(cfg, base, sample, trial_id, trials_storage)
            exp = tracking.setup(tj.tracking.tracking_uri, tj.tracking.experiment)
            run_key = f"{tj.tracking.experiment}/{tj.train.storage_path.rstrip('/')}/{tj.name}"
            run_id = tracking.find_run(tj.tracking.tracking_uri, exp, run_key)
        rows.append(TrialRow(trial_id, status, int(metrics.get("training_iteration", 0)), step,
                             float(best) if best is not None else float("nan"),
                             float(metrics.get(VAL_METRIC, float("nan"))), sample, run_id))
    rows.sort(key=lambda r: (math.isnan(r.best), r.best))
    return rows


def _tag_children(rows: list[TrialRow], uri: str, name: str) -> None:
    """Tag the child runs; close the runs of trials that ASHA stopped (their train() never returned)."""
    import mlflow

    client = mlflow.MlflowClient(uri)
    for r in rows:
        if not r.run_id:
            continue
        client.set_tag(r.run_id, "dasp.tune_trial", r.trial_id)
        client.set_tag(r.run_id, "dasp.tune_search", name)
        client.set_tag(r.run_id, "dasp.tune_status", r.status)
        # Tune may stop a trial's actor during its tear-down, after the last step was reported;
        # the stop can then surface in train() as an exception of Ray's, closing the run FAILED
        # before it could record dasp.error (seen once in 2 runs of test_tune). A run that
        # recorded no error is closed by its row's status.
        run = client.get_run(r.run_id)
        unexplained_failure = run.info.status == "FAILED" and "dasp.error" not in run.data.tags
        if run.info.status in ("RUNNING", "KILLED") or unexplained_failure:
            final = {"stopped early": "KILLED", "completed": "FINISHED"}.get(r.status, "FAILED")
            client.set_terminated(r.run_id, status=final)


def format_table(rows: list[TrialRow], keys: list[str]) -> str:
    short = [k.rsplit(".", 1)[-1] for k in keys]
    head = ["trial", "status", "evals", "step", BEST_METRIC, *short]
    lines = [head]
    for r in rows:
        vals = []
        for k in keys:
            v = r.params.get(k)
            vals.append(f"{v:.4g}" if isinstance(v, float) else json.dumps(v) if isinstance(v, list) else str(v))
        lines.append([r.trial_id, r.status, str(r.iterations), str(r.step), f"{r.best:.4f}", *vals])
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in lines)


def plot_trials(rows: list[TrialRow], cfg: TuneConfig, path: str) -> None:
    """Parallel coordinates of the sampled values (each axis scaled to its range), coloured by the metric."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = list(cfg.space)
    scored = [r for r in rows if not math.isnan(r.best)]
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * (len(keys) + 1)), 4.2), dpi=110)
    if scored:
        vals = np.array([r.best for r in scored])
        norm = matplotlib.colors.Normalize(vals.min(), vals.max() if vals.max() > vals.min() else vals.min() + 1e-9)
        cmap = matplotlib.colormaps["viridis_r"]
        cols = []
        for k in keys:
            d = cfg.space[k]
            raw = [r.params.get(k) for r in scored]
            if d.type == "choice":
                enc = [json.dumps(v, sort_keys=True) for v in d.values]
                x = [enc.index(json.dumps(v, sort_keys=True)) / max(1, len(enc) - 1) if json.dumps(v, sort_keys=True) in enc else 0.5 for v in raw]
            else:
                num = [float(v[0] if isinstance(v, list) else v) for v in raw]
                lo, hi = d.lower, d.upper
                if d.type == "loguniform":
                    num, lo, hi = np.log(num), math.log(lo), math.log(hi)
                x = [(v - lo) / (hi - lo) for v in num]
            cols.append(x)
        cols.append(list((vals - vals.min()) / max(vals.max() - vals.min(), 1e-12)))
        data = np.array(cols).T
        for r, y in sorted(zip(scored, data, strict=True), key=lambda t: -t[0].best):
            ax.plot(range(len(keys) + 1), y, color=cmap(norm(r.best)),
                    lw=2.5 if r is scored[0] else 1.2, alpha=0.9, ls="--" if r.status == "stopped early" else "-")
        fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=BEST_METRIC)
    ax.set_xticks(range(len(keys) + 1))
    labels = [f"{k.rsplit('.', 1)[-1]}\n{cfg.space[k].describe()}" for k in keys]
    ax.set_xticklabels(labels + [BEST_METRIC], rotation=25, ha="right", fontsize=7)
    ax.set_yticks([0, 1])
    ax.set_yticklabels(["low", "high"])
    ax.set_title(f"{cfg.name}: {len(rows)} trials (dashed: stopped early; thick: best)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _write(url: str, text: str | bytes) -> None:
    if "://" not in url:
        Path(url).parent.mkdir(parents=True, exist_ok=True)
        Path(url).write_bytes(text if isinstance(text, bytes) else text.encode())
        return
    import fsspec

    with fsspec.open(url, "wb") as f:
        f.write(text if isinstance(text, bytes) else text.encode())


def best_job(cfg: TuneConfig, base: dict, sample: dict) -> JobConfig:
    """The winner as a fresh training: the trial's config under its own name, in the base storage."""
    return derive_job(trial_job(cfg, base, sample, "x", "x").model_dump(mode="json"),
                      {"name": f"{cfg.name}-best", "train": {"storage_path": base["train"]["storage_path"]}},
                      where=f"best job of {cfg.name}")


def _summarise(cfg, grid, base, trials_storage, steps, folder, parent_run_id, job) -> TuneOutcome:
    from pipeline import tracking

    rows = _trial_rows(cfg, grid, base, trials_storage, steps, job)
    uri = job.tracking.tracking_uri
    if job.tracking.enabled:
        _tag_children(rows, uri, cfg.name)
    print(f"\n[tune] {cfg.name}: {len(rows)} trials, best first\n" + format_table(rows, list(cfg.space)), flush=True)
    outcome = TuneOutcome(folder, None, None, None, parent_run_id, rows)
    scored = [r for r in rows if not math.isnan(r.best)]
    if not scored:
        print("[tune] no trial reported a validation score: no best.yaml", file=sys.stderr)
        return outcome
    best = scored[0]
    winner = best_job(cfg, base, best.params)
    text = (f"# Best of search {cfg.name!r}: trial {best.trial_id}, {BEST_METRIC} = {best.best:.4f}.\n"
            f"# Train it: dasp train --config best.yaml\n" + dump_yaml(winner))
    best_url = f"{folder}/best.yaml"
    _write(best_url, text)
    outcome.best_yaml, outcome.best_trial, outcome.best_value = best_url, best.trial_id, best.best
    print(f"\n[tune] best trial {best.trial_id} ({BEST_METRIC} {best.best:.4f}); best config {best_url}:\n"
          + text, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        png = os.path.join(tmp, "trials.png")
        plot_trials(rows, cfg, png)
        _write(f"{folder}/trials.png", Path(png).read_bytes())
        table = format_table(rows, list(cfg.space))
        if parent_run_id:
            logger = tracking.RunLogger(uri, parent_run_id)
            logger.text(text, "best.yaml")
            logger.text(table + "\n", "trials.txt")
            logger.artifact(png, "plots")
            logger.client.log_metric(parent_run_id, BEST_METRIC, best.best)
            logger.client.log_metric(parent_run_id, "num_trials", len(rows))
            logger.client.log_metric(parent_run_id, "num_stopped_early",
                                     sum(r.status == "stopped early" for r in rows))
            logger.tag("dasp.best_trial", best.trial_id)
            if best.run_id:
                logger.tag("dasp.best_run_id", best.run_id)
            for k, v in best.params.items():
                logger.tag(f"best.{k}", json.dumps(v) if isinstance(v, list) else str(v))
    return outcome

