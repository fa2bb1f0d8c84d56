"""The job configuration: one pydantic tree (``extra="forbid"``), the single source of truth.

YAML files in ``jobs/configs/`` hold it, overridable as ``key.sub=value``; it is logged whole
to MLflow with every run. A wrong key or value fails at once, naming the field's path.
"""

from __future__ import annotations

import difflib
import json
import os
import textwrap
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError
from pydantic_core import PydanticUndefined, to_jsonable_python

from dasp.config import MethodConfig, StrictModel
from pipeline.overrides import parse_overrides
from pipeline.shards.reader_config import ReaderConfig


class ConfigError(ValueError):
    """A configuration file or override that does not validate; the message names the field."""


class DataConfig(StrictModel):
    """Where the shards are (any fsspec URL: a local path or s3://...)."""

    windows_url: str = Field(
        "demo_runs/data/synthetic", description="Window dataset (day and night, train/val/test)."
    )
    prior_url: str | None = Field(
        None, description="Prior dataset from the teacher job; required by stage dasp."
    )
    train_split: str = Field("train", description="Split trained on.")
    val_split: str = Field("val", description="Split evaluated during training.")
    test_split: str = Field("test", description="Split of the final evaluation.")
    val_domain: Literal["day", "night"] | None = Field(
        None, description="Domain validated during training; None: the stage's own (day for the teacher)."
    )
    loader_workers: int = Field(1, ge=0, description="DataLoader worker processes per rank.")
    reader: ReaderConfig = Field(default_factory=ReaderConfig, description="Decoding and error policy.")


class TrainConfig(StrictModel):
    """Ray Train: workers, checkpoints, cadence."""

    num_workers: int = Field(2, ge=0, description="Ray Train workers (DDP ranks); 0 runs in-process.")
    min_workers: int | None = Field(
        None, ge=1, description="Elastic training: after a worker or node is lost, go on from the last "
        "checkpoint with as few as this many workers (Ray Train's ScalingConfig(num_workers=(min, max))); "
        "None: wait until all num_workers fit again. The global batch stays method.optim.batch_size.")
    use_gpu: bool = Field(False, description="One GPU per worker; NCCL instead of gloo.")
    cpus_per_worker: float = Field(1, gt=0, description="Logical CPUs reserved per worker.")
    torch_threads: int = Field(1, ge=1, description="torch intra-op threads per worker.")
    ray_log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = Field(
        "WARNING", description="Ray Train's own console lines (ray.train.LoggingConfig): WARNING hides its "
        "per-stage INFO lines (resources requested, worker group started); every level still goes to the "
        "ray-train-sys-*.log files in Ray's session folder.")
    max_steps: int | None = Field(None, ge=1, description="Total steps; None uses method.optim.epochs.")
    steps_per_epoch: int | None = Field(
        None, ge=1, description="None: night (or day) train samples // (batch_size x workers)."
    )
    amp: Literal["off", "bf16", "fp16"] = Field("off", description="Mixed precision on GPU only.")
    memory_format: Literal["contiguous", "channels_last"] = Field(
        "contiguous", description="Layout of the nets' weights, which their convolutions follow. "
        "channels_last, in one process at 64x160: the DASP step 1.26x and the night step 1.05x on one "
        "2-core AMD EPYC VM, 0.96x and 1.01x on another (benchmarks/results/bench_step*.json); the "
        "default stays until the learning benchmark judges it.")
    checkpoint_every: int = Field(200, ge=1, description="Steps between checkpoints.")
    num_checkpoints_kept: int = Field(2, ge=1, description="Checkpoints kept in storage.")
    keep_best: bool = Field(
        True, description="Keep the best checkpoint on validation (abs_rel@60) too, as <run>/best/checkpoint.pt "
        "(and MLflow's checkpoints/best where tracking.log_checkpoints): the one a student is reported at. "
        "false where only the final one is read: the quickstart's day teacher (112 MB less on disk).")
    eval_every: int = Field(200, ge=1, description="Steps between validation evaluations.")
    log_every: int = Field(10, ge=1, description="Steps between progress lines and metric points.")
    storage_path: str = Field("demo_runs/ray", description="Ray RunConfig storage: local path or s3://.")
    max_failures: int = Field(0, ge=-1, description="Worker-group restarts from the latest checkpoint.")
    resume: bool = Field(
        True, description="Continue a run of the same name from its latest checkpoint if one exists."
    )
    fail_at_step: int | None = Field(
        None, description="Test-only fault injection: rank 1 (or 0) fails once at this step."
    )
    fail_mode: Literal["raise", "sigkill"] = Field(
        "raise", description="Test-only: how the injected fault fails: a Python exception, or the "
        "worker process killed with SIGKILL (as the OOM killer does).",
    )


# The validation metric every stage reports, keeps its best checkpoint on and Tune schedules
# on (lower is better): abs_rel at the 60 m cap, as EvalResult.flat_metrics("val_") names it.
VAL_METRIC = "val_abs_rel_60"


class EvalConfig(StrictModel):
    """The RNW/STEPS evaluation protocol (docs/DESIGN.md)."""

    min_depth: float = Field(1e-3, gt=0, description="Valid ground truth is above this (metres).")
    caps: list[float] = Field([40.0, 60.0], description="Max-depth caps reported (metres).")
    batch_size: int = Field(4, ge=1, description="Test windows per inference batch.")
    max_val_samples: int | None = Field(
        64, ge=1, description="Validation samples per periodic evaluation; None uses all."
    )
    num_pictures: int = Field(4, ge=0, description="Fixed test frames logged as depth pictures.")


def absolute_url(url: str | None, base: str | os.PathLike | None = None) -> str | None:
    """A local path made absolute against ``base`` (default: the working directory); URLs (and
    MLflow's ``models:/`` URIs) as they are."""
    if url is None or "://" in url or url.startswith(("models:/", "runs:/")):
        return url
    return str((Path(base or os.getcwd()) / url).resolve())


DEFAULT_TRACKING_URI = "sqlite:///demo_runs/mlflow.db"


def default_tracking_uri() -> str:
    """MLflow's convention: ``$MLFLOW_TRACKING_URI`` where set, else the local demo store."""
    return os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI


class TrackingConfig(StrictModel):
    """MLflow."""

    tracking_uri: str = Field(
        default_factory=default_tracking_uri,
        description="MLflow tracking URI (sqlite:///, http://...). Unset in every config file: "
        "$MLFLOW_TRACKING_URI, else sqlite:///demo_runs/mlflow.db (a file under the working folder). "
        "A key=value override or --mlflow-uri wins over both.")
    experiment: str = Field("dasp", description="MLflow experiment name.")
    artifact_location: str | None = Field(
        None, description="Artifact root of a new experiment (local path or s3://); None: next to the db."
    )
    log_model: bool = Field(True, description="Log the final depth net as an MLflow model.")
    registered_model: str | None = Field(
        None, description="Register the logged model under this Model Registry name (e.g. dasp-night); "
        "models:/NAME/VERSION or models:/NAME@ALIAS then works wherever a checkpoint is taken.")
    log_checkpoints: bool = Field(
        True, description="Copy the final and best checkpoints into MLflow, without the optimisers' state "
        "(for scoring; 110-190 MB at ResNet-18; a run resumes from train.storage_path)."
    )
    enabled: bool = Field(True, description="Log to MLflow at all.")
    system_metrics: bool = Field(
        True, description="Log MLflow's system metrics (CPU, memory, disk, network; GPU where there is one) "
        "beside the training curves, as system/* metrics.")
    system_metrics_interval_s: float = Field(10.0, gt=0, description="Seconds between system-metric samples.")
    request_retries: int = Field(
        2, ge=0, le=10, description="HTTP retries per MLflow request in the training process "
        "(MLFLOW_HTTP_REQUEST_MAX_RETRIES, unless set; MLflow's own default, 7, stalls each call ~4 min "
        "while a server is down). The points wait in the logger until the server is back.")

    def resolved(self, base: str | os.PathLike | None = None) -> "TrackingConfig":
        """Absolute sqlite database and artifact paths (Ray workers run elsewhere)."""
        uri = self.tracking_uri
        if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
            uri = "sqlite:///" + absolute_url(uri[len("sqlite:///"):], base)
        return self.model_copy(update={"tracking_uri": uri,
                                       "artifact_location": absolute_url(self.artifact_location, base)})


class JobConfig(StrictModel):
    """One training (or evaluation) job."""

    name: str = Field("dasp-demo", description="Run name: Ray run folder and MLflow run name.")
    stage: Literal["day", "dasp", "night_baseline"] = Field(
        "dasp", description="day: teacher; dasp: night + priors; night_baseline: Monodepth2 on night."
    )
    seed: int = Field(0, description="Seed of nets, data order and augmentation.")
    method: MethodConfig = Field(default_factory=MethodConfig)
    data: DataConfig = Field(default_factory=DataConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    eval: EvalConfig = Field(default_factory=EvalConfig)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)

    def resolved(self, base: str | os.PathLike | None = None) -> "JobConfig":
        """A copy whose local paths are absolute: Ray workers run in another directory."""
        data = self.model_dump()
        for key in ("windows_url", "prior_url"):
            data["data"][key] = absolute_url(data["data"][key], base)
        data["train"]["storage_path"] = absolute_url(data["train"]["storage_path"], base)
        data["tracking"] = self.tracking.resolved(base).model_dump()
        return JobConfig.model_validate(data)


def _did_you_mean(model: type[BaseModel] | None, loc: tuple) -> str:
    """For a key the model does not have: the closest known key at that place, if one is close."""
    node = model
    for part in loc[:-1]:
        field = (getattr(node, "model_fields", None) or {}).get(part)
        node = field.annotation if field is not None else None
    known = list(getattr(node, "model_fields", None) or {})
    close = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
    return f" (did you mean {'.'.join(map(str, (*loc[:-1], close[0])))}?)" if close else ""


def format_validation_error(err: ValidationError, source: str, model: type[BaseModel] | None = None) -> str:
    """One line for one error (the field and what is wrong), one line per field for several; an
    unknown key of ``model`` gets the closest known key."""
    found = [f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}"
             + (_did_you_mean(model, e["loc"]) if e["type"] == "extra_forbidden" and model else "")
             for e in err.errors()]
    if len(found) == 1:
        return f"invalid configuration in {source}: {found[0]}"
    return "\n".join([f"invalid configuration in {source}:", *(f"  {line}" for line in found)])


def deep_update(base: dict, update: dict) -> dict:
    out = dict(base)
    for k, v in update.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_update(out[k], v)
        else:
            out[k] = v
    return out


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    try:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"config file {path} is not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    return data


def load_config(
    model: type[StrictModel],
    path: str | os.PathLike | None = None,
    overrides: list[str] | None = None,
    extra: dict | None = None,
):
    """Validate YAML (optional) + ``key.sub=value`` overrides into ``model``."""
    data = load_yaml(path) if path else {}
    if extra:
        data = deep_update(data, extra)
    if overrides:
        data = deep_update(data, parse_overrides(overrides))
    source = str(path) if path else "<defaults>"
    if overrides:
        source += " with overrides " + " ".join(overrides)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source, model)) from None


def config_relative(path: str | None, folder: str | os.PathLike) -> str | None:
    """A path named inside a config file (a search's or a study's ``base``): URLs and absolute
    paths as they are; a relative path against ``folder``, the folder of the file naming it."""
    if not path or "://" in str(path) or os.path.isabs(path):
        return path
    return str((Path(folder) / path).resolve())


def derive_job(base: str | os.PathLike | dict | None, *layers: dict, where: str) -> JobConfig:
    """The one way to derive a job config: ``base`` (a YAML file, already resolved with
    :func:`config_relative`, or a dict) deep-updated by each layer in order, then validated.
    A validation error becomes a :class:`ConfigError` naming ``where`` and the fields."""
    data = dict(base) if isinstance(base, dict) else (load_yaml(base) if base else {})
    for layer in layers:
        data = deep_update(data, layer or {})
    try:
        return JobConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, where, JobConfig)) from None


def load_job_config(path=None, overrides=None, extra=None) -> JobConfig:
    """The training job config from a YAML file and overrides."""
    return load_config(JobConfig, path, overrides, extra)


def dump_yaml(cfg: StrictModel) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}, for MLflow params."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def commented_defaults(model: type[BaseModel], instance: BaseModel | None = None, indent: int = 0) -> str:
    """Every key of ``model`` with its default, each under its description as a comment: the
    YAML ``dasp config defaults KIND`` prints (md4all's commented default config, generated
    from the tree instead of kept by hand). Required keys are written ``null`` and marked."""
    pad = " " * indent
    lines: list[str] = []
    if indent == 0 and model.__doc__:
        lines += [f"# {line}".rstrip() for line in textwrap.dedent(model.__doc__).strip().splitlines()]
    for name, info in model.model_fields.items():
        value = getattr(instance, name) if instance is not None else info.get_default(call_default_factory=True)
        if info.description:
            lines += [f"{pad}# {line}" for line in textwrap.wrap(info.description, 96 - indent)]
        if isinstance(value, BaseModel):
            lines.append(f"{pad}{name}:")
            lines.append(commented_defaults(type(value), value, indent + 2))
        elif value is PydanticUndefined:
            lines.append(f"{pad}{name}: null  # required")
        elif isinstance(value, dict) and value:  # one entry a line; JSON is YAML
            lines.append(f"{pad}{name}:")
            lines += [f"{pad}  {json.dumps(str(k))}: {json.dumps(to_jsonable_python(v))}" for k, v in value.items()]
        else:
            lines.append(f"{pad}{name}: {json.dumps(to_jsonable_python(value))}")
    return "\n".join(lines)
