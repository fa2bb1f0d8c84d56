"""The search's config: ``TuneConfig`` (the search, in YAML next to the training config it
varies), its space of ``Distribution``s, ``load_tune_config``, and how a trial's and the
winner's training configs are derived from the base job and a sample (``trial_job``,
``best_job``). No Ray here: a search config validates without starting anything.
"""

from __future__ import annotations

import itertools
import json
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from dasp.config import StrictModel
from pipeline.config import (
    VAL_METRIC,
    ConfigError,
    JobConfig,
    config_relative,
    deep_update,
    derive_job,
    flatten,
    format_validation_error,
    load_yaml,
)
from pipeline.overrides import OverrideError, parse_overrides
from pipeline.train.stages import stage_settings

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


# The search of jobs/configs/tune.yaml at the paper's scale (50 epochs, warm-up 500, halved at
# epoch 15): lambda_1..4 around the paper's 0.7/0.1/0.5/0.5, the terms' switches, the adversarial
# weight where depth was measured to learn (a few 1e-3 to 0.3: at 1.0 an untrained D flattened
# night depth), both learning rates, D's beta1, the schedule and the EMA.
DEFAULT_SPACE: dict[str, dict] = {
    "method.loss.lambda_photo": _log_range(0.7),
    "method.loss.lambda_smooth": {"type": "loguniform", "lower": 0.0005, "upper": 0.2},
    "method.loss.lambda_geom": _log_range(0.5),
    "method.loss.lambda_proj": _log_range(0.5),
    "method.loss.use_geom": {"type": "choice", "values": [True, False]},
    "method.loss.use_proj": {"type": "choice", "values": [True, False]},
    "method.loss.proj_trains_pose": {"type": "choice", "values": [True, False]},
    "method.loss.weight_g": {"type": "loguniform", "lower": 0.003, "upper": 0.3},
    "method.optim.lr_peak": {"type": "loguniform", "lower": 3e-5, "upper": 3e-4},
    "method.optim.lr_d": {"type": "loguniform", "lower": 3e-5, "upper": 3e-4},
    "method.optim.beta1_d": {"type": "uniform", "lower": 0.3, "upper": 0.9},
    "method.optim.warmup_steps": {"type": "randint", "lower": 100, "upper": 1001},
    "method.optim.decay_epochs": {"type": "choice", "values": [[], [10], [15], [20], [30]]},
    "method.optim.decay_factor": {"type": "uniform", "lower": 0.2, "upper": 0.8},
    "method.optim.ema_decay": {"type": "uniform", "lower": 0.99, "upper": 0.9999},
}


class AshaConfig(StrictModel):
    """ASHA early stopping on val_abs_rel_60 (mode min); time is Tune's training_iteration,
    i.e. the number of evaluations a trial has reported."""

    grace_period: int = Field(1, ge=1, description="Evaluations every trial gets before it can be stopped.")
    reduction_factor: float = Field(2, gt=1, description="Keep the best 1/reduction_factor at each rung.")
    max_t: int | None = Field(
        None, ge=1, description="Evaluations of a full trial; None: total steps / train.eval_every."
    )


class PbtConfig(StrictModel):
    """Population Based Training (``scheduler: pbt``): each trial is a member; at every
    ``perturbation_interval`` evaluations the bottom ``quantile_fraction`` copy a top member's
    checkpoint and perturb its values (Ray's ``PopulationBasedTraining``)."""

    perturbation_interval: int = Field(
        2, ge=1, description="Evaluations between exploits; train.checkpoint_every must be this many "
        "evaluations (a member's checkpoint is what the others copy).")
    quantile_fraction: float = Field(0.25, gt=0, le=0.5, description="Bottom share that exploits the top share.")
    resample_probability: float = Field(
        0.25, ge=0, le=1, description="Chance a value is drawn afresh from its distribution instead of perturbed.")
    synch: bool = Field(
        False, description="Wait for every member at each perturbation (reproducible; idles the early "
        "members) instead of exploiting as each arrives (Ray's default).")
    perturbation_factors: tuple[float, float] = Field(
        (1.2, 0.8), description="Factors a continuous value is multiplied by when perturbed (Ray's default).")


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
    search: Literal["optuna", "random"] = Field(
        "optuna", description="optuna: TPE; random: random search (the only one PBT takes: it searches itself).")
    scheduler: Literal["asha", "pbt"] = Field(
        "asha", description="asha: stop poor trials early (asha below); pbt: Population Based Training (pbt below).")
    seeds_per_trial: int = Field(
        1, ge=1, description="Seeds each sampled config trains on: the base job's seed, seed + 1, ... One "
        "after another in the trial's process, switching at every evaluation, so Tune sees all K at each "
        "step. More than 1 needs trials trained in their own process (trial_in_process, one worker).")
    objective: Literal["mean", "worst", "mean_plus_std"] = Field(
        "mean", description="What Tune minimises over a trial's seed scores: their mean, the worst, or "
        "mean + objective_std_weight x their (population) std.")
    objective_std_weight: float = Field(1.0, ge=0, description="The multiple of the spread mean_plus_std adds.")
    seed_score: Literal["best", "last", "best_and_last"] = Field(
        "best_and_last", description="A seed's score at an evaluation, as a ratio to the constant-depth "
        "predictor on the same validation frames: its best so far, its latest, or the mean of the two (so "
        "that a run that drifts late counts against its config).")
    flat_penalty: float = Field(
        1.0, gt=0, description="A seed's score when its validation is not finite (NaN, inf): the constant "
        "predictor's ratio, so a collapsed seed counts against its config instead of vanishing.")
    pbt: PbtConfig = Field(default_factory=PbtConfig, description="Population Based Training (scheduler: pbt).")
    seed: int | None = Field(0, description="Seed of the search algorithm; None: not reproducible.")
    num_samples: int = Field(16, ge=1, description="Trials in all.")
    max_concurrent_trials: int = Field(2, ge=1, description="Trials running at once (see docs/tuning.md).")
    cap_to_cluster: bool = Field(
        True, description="Lower max_concurrent_trials to what the cluster holds now (false when autoscaling)."
    )
    workers_per_trial: int = Field(2, ge=1, description="Ray Train workers (DDP ranks) of every trial.")
    trial_in_process: bool = Field(
        True, description="With workers_per_trial=1, train in the trial's own process: the same loop, "
        "checkpoints (persisted by Tune) and MLflow run, without starting a TorchTrainer worker group "
        "(benchmarks/bench_tune.py measures the start-up saved). false: Ray Train for every trial.")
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
    trials_storage_path: str | None = Field(
        None, description="Where the trials' trainings keep their run folders (best checkpoints); None: "
        "<storage_path>/<name>/trials. Set apart from a search folder that is committed or copied.")
    report_dir: str | None = Field(
        None, description="A folder that also gets the search's report (report.md, trials.json, figures, "
        "best.yaml), e.g. docs/search; None: the search folder and the MLflow parent run only.")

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

    @model_validator(mode="after")
    def _scheduler_fits(self) -> "TuneConfig":
        if self.scheduler == "pbt" and self.search != "random":
            raise ValueError(f"scheduler: pbt cannot be combined with search: {self.search} (PBT searches by "
                             "itself; Ray refuses a search algorithm beside it): set search: random")
        if self.seeds_per_trial > 1 and not self.trains_in_trial:
            raise ValueError(f"seeds_per_trial: {self.seeds_per_trial} needs trials trained in their own process "
                             f"(trial_in_process: true, workers_per_trial: 1; got {self.workers_per_trial} worker(s))")
        return self

    def trial_seeds(self, base_seed: int) -> list[int]:
        """The seeds every trial trains: the base job's and the next ones."""
        return [base_seed + i for i in range(self.seeds_per_trial)]

    @property
    def trains_in_trial(self) -> bool:
        """Whether a trial trains in its own process (see ``trial_in_process``)."""
        return self.trial_in_process and self.workers_per_trial == 1

    def trial_resources(self) -> dict[str, float]:
        """What one trial holds: its function's CPUs, plus its workers' (in the trial, or Ray Train's)."""
        if self.trains_in_trial:
            return {"CPU": self.cpus_per_worker, **({"GPU": 1.0} if self.use_gpu else {}), **self.driver_resources}
        return {"CPU": self.driver_cpus + self.workers_per_trial * self.cpus_per_worker,
                **({"GPU": float(self.workers_per_trial)} if self.use_gpu else {}), **self.driver_resources}

    def spec_params(self) -> dict[str, str]:
        """The search spec as flat MLflow params."""
        out = {f"space.{k}": d.describe() for k, d in self.space.items()}
        for k in ("search", "scheduler", "seed", "num_samples", "max_concurrent_trials", "workers_per_trial",
                  "use_gpu", "base", "seeds_per_trial", "objective", "seed_score", "flat_penalty"):
            out[k] = getattr(self, k)
        if self.objective == "mean_plus_std":
            out["objective_std_weight"] = self.objective_std_weight
        scheduler = self.asha if self.scheduler == "asha" else self.pbt
        out.update({f"{self.scheduler}.{k}": v for k, v in scheduler.model_dump().items()})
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


def decode_choice(value: Any) -> Any:
    if isinstance(value, str) and value.startswith(_JSON):
        return json.loads(value[len(_JSON):])
    return value


def _set(data: dict, key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    old = node.get(parts[-1])
    value = decode_choice(value)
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
        raise ConfigError(format_validation_error(err, source, TuneConfig)) from None
    check_against_job(cfg, source)
    return cfg


def base_job(cfg: TuneConfig) -> JobConfig:
    """The base training config (file + inline ``job`` overrides), validated."""
    return derive_job(cfg.base, cfg.job, where=f"base job of the search ({cfg.base or 'defaults'} + job)")


def check_against_job(cfg: TuneConfig, source: str = "the search") -> JobConfig:
    """The base job, after checking that every bound of the space gives a valid job."""
    job = base_job(cfg)
    try:
        stage_settings(job)
    except ValueError as err:
        raise ConfigError(f"{source}: base job: {err}") from None
    if job.train.checkpoint_every % job.train.eval_every:
        raise ConfigError(
            f"{source}: base job: train.checkpoint_every ({job.train.checkpoint_every}) must be a multiple of "
            f"train.eval_every ({job.train.eval_every}), so that every report to Tune carries {VAL_METRIC}")
    if cfg.scheduler == "pbt" and (cfg.pbt.perturbation_interval * job.train.eval_every) % job.train.checkpoint_every:
        raise ConfigError(
            f"{source}: scheduler pbt: train.checkpoint_every ({job.train.checkpoint_every}) must divide "
            f"pbt.perturbation_interval x train.eval_every ({cfg.pbt.perturbation_interval} x {job.train.eval_every}): "
            "a member is copied from its checkpoint at every perturbation")
    base = job.model_dump(mode="json")
    for key, dist in cfg.space.items():
        for value in dist.extremes():
            try:
                JobConfig.model_validate(apply_sample(base, {key: value}))
            except ValidationError as err:
                msg = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
                raise ConfigError(f"invalid search space in {source}: space.{key}: value {value!r} "
                                  f"({dist.describe()}) gives an invalid job: {msg}") from None
    for key in cfg.space:
        why = dead_key(cfg, base, key)
        if why:
            raise ConfigError(f"dead key in the search space of {source}: space.{key} {why}")
    return job


# Searched keys that act only where a switch turns their term on (key -> the switch), and the
# keys of the adversarial branch, which act in stage dasp only.
SWITCHED_BY = {
    "method.loss.lambda_geom": "method.loss.use_geom",
    "method.loss.lambda_proj": "method.loss.use_proj",
    "method.loss.proj_normalize": "method.loss.use_proj",
    "method.loss.proj_trains_pose": "method.loss.use_proj",
}
ADVERSARIAL_KEYS = ("method.loss.weight_g", "method.loss.weight_d", "method.loss.adversarial_warmup_steps",
                    "method.optim.lr_d", "method.optim.beta1_d", "method.optim.lr_d_schedule",
                    "method.discriminator.", "method.game.")


def _effective(job: JobConfig) -> dict:
    """What a job trains, flat: the job with the stage's method (pipeline.train.stages.method_for_stage)
    and the settings of switched-off terms blanked, so that two jobs that train alike compare equal."""
    from pipeline.train.stages import method_for_stage

    flat = flatten({**job.model_dump(mode="json"), "method": method_for_stage(job).model_dump(mode="json")})
    for key, switch in SWITCHED_BY.items():
        if flat.get(switch) is False:
            flat[key] = None
    if not stage_settings(job)[1]:
        flat = {k: (None if k.startswith(ADVERSARIAL_KEYS) else v) for k, v in flat.items()}
    return flat


def dead_key(cfg: TuneConfig, base: dict, key: str) -> str | None:
    """Why a searched key changes no trial's training (None when it is live): its term is switched
    off in every trial (the switch not searched, or searched to off only), or its stage ignores it.
    Searched switches (choice over true/false) are tried in every combination."""
    switches = {k: d.values for k, d in cfg.space.items() if d.type == "choice" and k in SWITCHED_BY.values()}
    combos = [dict(zip(switches, values, strict=True)) for values in itertools.product(*switches.values())] or [{}]
    values = cfg.space[key].extremes()
    for combo in combos:
        jobs = [JobConfig.model_validate(apply_sample(base, {**combo, key: v})) for v in values]
        if any(_effective(j) != _effective(jobs[0]) for j in jobs[1:]):
            return None
    job = JobConfig.model_validate(base)
    adversarial = stage_settings(job)[1]
    if key.startswith(ADVERSARIAL_KEYS) and not adversarial:
        return f"does nothing: stage {job.stage} has no adversarial branch (stage dasp has)"
    if key.startswith("method.loss.") and not adversarial and job.method.loss.baseline_loss == "monodepth2":
        return (f"does nothing: stage {job.stage} trains Monodepth2's own loss "
                "(method.loss.baseline_loss: monodepth2; set it to dasp to search DASP's terms)")
    switch = SWITCHED_BY.get(key)
    if switch:
        return (f"does nothing: {switch} is {json.dumps(_get(base, switch))} in the base job and not searched "
                f"as on; set {switch}: true in the base, search it too, or drop the key")
    return f"does nothing: no value in {cfg.space[key].describe()} changes what stage {job.stage} trains"


def _get(data: dict, key: str):
    for part in key.split("."):
        data = data.get(part, {}) if isinstance(data, dict) else None
    return data


# ---------------------------------------------------------------------------------------------
# One trial.
# ---------------------------------------------------------------------------------------------


def trial_run_key(experiment: str, folder: str, trial_id: str) -> str:
    """The MLflow run key of one trial's run (a child of the search's run)."""
    return f"{experiment}/tune-trial:{folder}/{trial_id}"


def trial_job(cfg: TuneConfig, base: dict, sample: dict, trial_id: str, trials_storage: str,
              seed: int | None = None) -> JobConfig:
    """The JobConfig of one seed of a trial: the base + the sample, its seed (default the base's),
    and its own name (``<search>-<trial>-s<seed>``) and storage."""
    seed = base.get("seed", 0) if seed is None else seed
    # A trial's checkpoints stay in its Ray storage and best.yaml is the search's product;
    # copying ~330 MB per trial into MLflow (and pickling a model) only lengthens the
    # tear-down, during which Tune may already be reclaiming the trial.
    return derive_job(apply_sample(base, sample), {
        "name": f"{cfg.name}-{trial_id}-s{seed}", "seed": seed,
        "train": {"storage_path": trials_storage, "num_workers": 0 if cfg.trains_in_trial else cfg.workers_per_trial,
                  "use_gpu": cfg.use_gpu,
                  "cpus_per_worker": cfg.cpus_per_worker, "resume": True},
        "tracking": {"log_model": False, "log_checkpoints": False}}, where=f"trial {trial_id} of {cfg.name}")


def best_job(cfg: TuneConfig, base: dict, sample: dict) -> JobConfig:
    """The winner as a fresh training: the trial's config under its own name, in the base storage,
    on ``workers_per_trial`` Ray Train workers (a trial trained in its own process ran with 0)."""
    return derive_job(trial_job(cfg, base, sample, "x", "x").model_dump(mode="json"),
                      {"name": f"{cfg.name}-best", "train": {"storage_path": base["train"]["storage_path"],
                                                             "num_workers": cfg.workers_per_trial}},
                      where=f"best job of {cfg.name}")
