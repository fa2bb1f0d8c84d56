"""The quality study (issue 9): does *this implementation* show the paper's effects?

``dasp study --config benchmarks/studies/X.yaml [--rerun] [key=value ...]`` (or
``python benchmarks/study.py ...``) runs, in order:

1. **Data**: the synthetic day/night benchmark (or an existing window dataset), a day teacher
   trained on it (stage ``day``) and the teacher's prior shards. Each is reused when complete.
2. **Rows x seeds**: every row is a set of ``JobConfig`` overrides on one base config (the
   ablation switches, ``T``, stage ``night_baseline``), trained for the same step budget, then
   evaluated on the night *test* split. A row of ``kind: teacher`` evaluates the day teacher on
   night instead (it is trained once, so it has one "seed"). Validation metrics are logged
   during training; nothing is selected on the test split (the tables report the final step).
   A row x seed is finished when its result JSON exists (written atomically after the
   evaluation) with the same config fingerprint; a re-run reuses it (``--rerun`` redoes all).
3. **Report** in the output folder: ``tables.md`` / ``tables.json`` (Tables I, II and III,
   mean +- std over seeds), ``val_curve.png`` (validation abs_rel@60 vs step per row, from the
   MLflow metric history) and ``grid.png`` (the same test frames for every row).

Everything goes to one MLflow experiment; every run is tagged ``dasp.study``,
``dasp.study_row`` and ``dasp.seed``.

Where: ``runner.kind: local`` trains in-process (``train.num_workers=0``), optionally
``runner.parallel`` row x seeds at once as separate processes; ``runner.kind: submit`` writes one
job YAML per row x seed and the ``dasp submit train`` / ``dasp submit eval`` command lines
(``submit.sh``), runs them when ``runner.execute`` is true, and reads the test metrics back
from MLflow (the cluster's tracking server) by run name.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, model_validator

from dasp.config import StrictModel
from pipeline import storage
from pipeline.config import (
    ConfigError,
    JobConfig,
    config_relative,
    deep_update,
    derive_job,
    load_config,
    load_yaml,
)
from pipeline.study_report import METRICS, write_report

# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


class DataPrepConfig(StrictModel):
    """The benchmark data, the day teacher and its priors."""

    root: str | None = Field(None, description="Folder of data/teacher/priors; None: <output>/prep.")
    windows_url: str | None = Field(
        None, description="An existing window dataset (any fsspec URL); None generates the synthetic one.")
    synthetic: dict[str, Any] = Field(
        default_factory=dict, description="SyntheticConfig overrides (height/width follow the study's size).")
    teacher_checkpoint: str | None = Field(
        None, description="An existing day teacher (checkpoint or Monodepth2 folder); None trains one.")
    teacher_steps: int = Field(300, ge=1, description="Training budget of the day teacher (steps).")
    teacher_overrides: dict[str, Any] = Field(
        default_factory=dict, description="JobConfig overrides of the teacher's day-stage job.")
    prior_url: str | None = Field(None, description="Existing prior dataset; None runs the teacher job.")


class RowConfig(StrictModel):
    """One row of the study: a name, JobConfig overrides, and where it appears in the tables."""

    name: str = Field(description="Row id: folder names, MLflow tag dasp.study_row.")
    label: str | None = Field(None, description="Display label (default: the name).")
    kind: Literal["train", "teacher"] = Field(
        "train", description="train: train + evaluate; teacher: evaluate the day teacher on night.")
    overrides: dict[str, Any] = Field(default_factory=dict, description="JobConfig overrides (nested).")
    table1: str | None = Field(None, description="Method label in Table I (None: not in Table I).")
    table2: bool = Field(False, description="Row of Table II (its T is method.discriminator.num_frames).")
    table3: int | None = Field(None, ge=1, le=8, description="Row number # of Table III.")

    @model_validator(mode="after")
    def _name_ok(self) -> "RowConfig":
        if not self.name or any(c in self.name for c in "/\\ "):
            raise ValueError(f"row name must be non-empty without '/', '\\' or spaces, got {self.name!r}")
        return self


class RunnerConfig(StrictModel):
    """Where the rows run."""

    kind: Literal["local", "submit"] = Field("local", description="local: in-process; submit: `dasp submit`.")
    parallel: int = Field(1, ge=1, description="local: row x seeds run at once (separate processes).")
    torch_threads: int = Field(1, ge=1, description="local: torch threads per run.")
    address: str | None = Field(None, description="submit: Ray Jobs API address (default $RAY_ADDRESS).")
    submit_args: list[str] = Field(
        default_factory=list, description="submit: extra `dasp submit` options, e.g. ['--mlflow-uri', URL].")
    execute: bool = Field(False, description="submit: run the commands (else only write submit.sh).")


class GridConfig(StrictModel):
    num_frames: int = Field(4, ge=1, description="Test frames in the picture grid.")
    stride: int = Field(7, ge=1, description="Take every stride-th test window (spread over the split).")
    seed: int | None = Field(None, description="Seed whose checkpoints are shown (default: the first).")


class StudyConfig(StrictModel):
    """A quality study: base config x rows x seeds at one budget."""

    name: str = Field("study", description="Study id: run names and the MLflow experiment default.")
    description: str = Field("", description="Free text shown in tables.md (protocol, hardware).")
    base: str | None = Field(None, description="Base JobConfig YAML (relative to the study YAML).")
    base_overrides: dict[str, Any] = Field(default_factory=dict, description="Inline JobConfig overrides.")
    height: int = Field(64, description="Training (and synthetic rendering) height.")
    width: int = Field(192, description="Training (and synthetic rendering) width.")
    steps: int | None = Field(
        100, ge=1, description="Training budget of every row (steps); None: method.optim.epochs epochs.")
    eval_every: int = Field(25, ge=1, description="Validation cadence (the curve's resolution).")
    seeds: list[int] = Field([0], min_length=1, description="Seeds; every row runs once per seed.")
    rows: list[RowConfig] = Field(min_length=1)
    data: DataPrepConfig = Field(default_factory=DataPrepConfig)
    runner: RunnerConfig = Field(default_factory=RunnerConfig)
    grid: GridConfig = Field(default_factory=GridConfig)
    output: str = Field("benchmarks/results/study", description="Output folder (relative to the cwd).")
    tracking_uri: str | None = Field(None, description="MLflow URI; None: sqlite:///<output>/mlflow.db.")
    experiment: str | None = Field(None, description="MLflow experiment; None: dasp-study-<name>.")

    @model_validator(mode="after")
    def _unique_rows(self) -> "StudyConfig":
        names = [r.name for r in self.rows]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate row names: {sorted(dup)}")
        t3 = [r.table3 for r in self.rows if r.table3 is not None]
        if len(t3) != len(set(t3)):
            raise ValueError(f"duplicate Table III row numbers: {t3}")
        return self


def load_study_config(path: str | os.PathLike, overrides: list[str] | None = None) -> tuple[StudyConfig, Path]:
    """The study (its ``base`` resolved against the study file's folder) and that folder."""
    cfg = load_config(StudyConfig, path, overrides)
    folder = Path(path).resolve().parent
    return cfg.model_copy(update={"base": config_relative(cfg.base, folder)}), folder


# ---------------------------------------------------------------------------------------------
# Paths and job construction
# ---------------------------------------------------------------------------------------------


class Study:
    """A validated study with its resolved paths."""

    def __init__(self, cfg: StudyConfig, config_dir: str | os.PathLike | None = None):
        self.cfg = cfg
        self.config_dir = Path(config_dir or os.getcwd()).resolve()
        self.out = Path(cfg.output).resolve()
        self.prep = Path(cfg.data.root).resolve() if cfg.data.root else self.out / "prep"
        self.tracking_uri = cfg.tracking_uri or f"sqlite:///{self.out / 'mlflow.db'}"
        self.experiment = cfg.experiment or f"dasp-study-{cfg.name}"
        self.windows_url = cfg.data.windows_url or str(self.prep / "synthetic")
        self.prior_url = cfg.data.prior_url or str(self.prep / "priors")
        self.teacher_ckpt = cfg.data.teacher_checkpoint or str(self.prep / "teacher" / "checkpoint.pt")
        self._base = None

    # -- config ---------------------------------------------------------------------------------
    def base_dict(self) -> dict:
        """The base job file (resolved at load, or against ``config_dir``) plus ``base_overrides``."""
        if self._base is None:
            base = load_yaml(config_relative(self.cfg.base, self.config_dir)) if self.cfg.base else {}
            self._base = deep_update(base, self.cfg.base_overrides)
        return self._base

    def common(self) -> dict:
        c = self.cfg
        local = c.runner.kind == "local"
        train = {"max_steps": c.steps, "eval_every": c.eval_every, "checkpoint_every": c.steps or 1000,
                 "log_every": max(1, min(10, c.eval_every))}
        if local:  # in-process, storage next to the report; a cluster keeps the base's storage_path
            train.update(num_workers=0, torch_threads=c.runner.torch_threads, storage_path=str(self.out / "runs"))
        return {
            "method": {"model": {"height": c.height, "width": c.width}},
            "data": {"windows_url": self.windows_url, "prior_url": self.prior_url},
            "train": train,
            "tracking": {"tracking_uri": self.tracking_uri, "experiment": self.experiment},
        }

    def row(self, name: str) -> RowConfig:
        for r in self.cfg.rows:
            if r.name == name:
                return r
        raise KeyError(f"no row {name!r} in study {self.cfg.name}")

    def job(self, row: RowConfig, seed: int) -> JobConfig:
        return derive_job(self.base_dict(), self.common(), row.overrides,
                          {"name": f"{self.cfg.name}-{row.name}-s{seed}", "seed": seed},
                          where=f"study {self.cfg.name} row {row.name}")

    def teacher_job(self) -> JobConfig:
        c = self.cfg
        return derive_job(self.base_dict(), self.common(),
                          {"name": f"{c.name}-day-teacher", "stage": "day", "seed": 0,
                           "train": {"max_steps": c.data.teacher_steps, "eval_every": max(1, c.data.teacher_steps // 4),
                                     "checkpoint_every": c.data.teacher_steps}},
                          c.data.teacher_overrides, where=f"study {c.name} day teacher")

    def eval_job(self) -> JobConfig:
        """The eval/tracking sections used for the test evaluation of every row."""
        return derive_job(self.base_dict(), self.common(), {"name": f"{self.cfg.name}-eval", "stage": "night_baseline"},
                          where=f"study {self.cfg.name} evaluation")

    # -- results ----------------------------------------------------------------------------------
    def result_path(self, row: str, seed: int) -> Path:
        return self.out / "rows" / row / f"seed{seed}.json"

    def fingerprint(self, row: RowConfig, seed: int) -> str:
        if row.kind == "teacher":
            payload = {"kind": "teacher", "teacher": self.teacher_ckpt, "data": self.windows_url,
                       "eval": self.eval_job().eval.model_dump(mode="json")}
        else:
            payload = self.job(row, seed).model_dump(mode="json")
            payload.pop("tracking", None)  # where it is logged does not change the result
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]

    def load_result(self, row: RowConfig, seed: int) -> dict | None:
        p = self.result_path(row.name, seed)
        if not p.exists():
            return None
        try:
            res = json.loads(p.read_text())
        except ValueError:
            return None
        return res if res.get("fingerprint") == self.fingerprint(row, seed) else None

    def seeds_for(self, row: RowConfig) -> list[int]:
        return self.cfg.seeds[:1] if row.kind == "teacher" else list(self.cfg.seeds)


# ---------------------------------------------------------------------------------------------
# Stage 1: data, teacher, priors
# ---------------------------------------------------------------------------------------------


def prepare(study: Study) -> None:
    from pipeline import tracking

    c = study.cfg
    tracking.setup(study.tracking_uri, study.experiment)  # the driver creates db + experiment first
    needs_priors = any(r.kind == "train" and study.job(r, s).stage == "dasp"
                       for r in c.rows for s in study.seeds_for(r))
    if not c.data.windows_url:
        from pipeline.sources.synthetic import SyntheticConfig, generate_dataset

        syn = SyntheticConfig.model_validate({"height": c.height, "width": c.width, **c.data.synthetic})
        manifest = Path(study.windows_url) / "manifest.json"
        if manifest.exists():
            made_by = json.loads(manifest.read_text()).get("config") or {}
            wanted = syn.model_dump(mode="json")
            differ = sorted(k for k in wanted if k != "num_workers" and k in made_by and made_by[k] != wanted[k])
            if differ:
                raise ConfigError(f"{study.windows_url} was made with other synthetic settings ({', '.join(differ)});"
                                  f" delete it or set data.root to another folder")
            print(f"[study] reusing data {study.windows_url}", flush=True)
        else:
            print(f"[study] generating synthetic data -> {study.windows_url}", flush=True)
            generate_dataset(syn, study.windows_url)
    if not c.data.teacher_checkpoint and not Path(study.teacher_ckpt).exists():
        from pipeline.train import train

        print(f"[study] training the day teacher ({c.data.teacher_steps} steps)", flush=True)
        job = study.teacher_job()
        if c.runner.kind != "local":
            job = job.model_copy(update={"train": job.train.model_copy(update={"num_workers": 0})})
        result = train(job)
        final = Path(study.teacher_ckpt)
        final.parent.mkdir(parents=True, exist_ok=True)
        partial = final.with_suffix(".partial")
        shutil.copy(result.checkpoint_path, partial)
        partial.replace(final)
        _tag_run(study, result.run_id, "day-teacher", 0)
    if needs_priors and not c.data.prior_url:
        write_priors_in_process(study.windows_url, study.teacher_ckpt, study.prior_url,
                                study.tracking_uri, study.experiment, c.runner.torch_threads)


def write_priors_in_process(windows_url: str, checkpoint: str, out_url: str, tracking_uri: str,
                            experiment: str, torch_threads: int = 1) -> dict:
    """The teacher job with ``executor: local``: on a 2-core machine ``ray.init`` alone costs
    4-11 s and 1-2 GB, more than the priors of a small study."""
    from pipeline import teacher as teacher_mod

    cfg = teacher_mod.TeacherConfig(windows_url=windows_url, checkpoint=checkpoint, out_url=out_url,
                                    torch_threads=torch_threads, overwrite=True, executor="local",
                                    tracking={"tracking_uri": tracking_uri, "experiment": experiment})
    return teacher_mod.run_teacher(cfg)


def _tag_run(study: Study, run_id: str | None, row: str, seed: int) -> None:
    from pipeline import tracking

    logger = tracking.RunLogger(study.tracking_uri, run_id, enabled=bool(run_id))
    for k, v in {"dasp.study": study.cfg.name, "dasp.study_row": row, "dasp.seed": str(seed)}.items():
        logger.tag(k, v)


# ---------------------------------------------------------------------------------------------
# Stage 2: one row x seed
# ---------------------------------------------------------------------------------------------


def run_unit(study: Study, row: RowConfig, seed: int, rerun: bool = False) -> dict:
    """Train + evaluate one row x seed locally (or evaluate the teacher); write its result JSON."""
    import torch

    from pipeline import tracking
    from pipeline.evaluate import evaluate_checkpoint

    torch.set_num_threads(study.cfg.runner.torch_threads)
    t0 = time.perf_counter()
    ev = study.eval_job()

    def evaluate(checkpoint: str, logger: tracking.RunLogger, steps: int):
        """Validation (the training curve's sample cap), night test and day test (the domain gap)."""
        val = _evaluate_val(checkpoint, study.windows_url, ev)
        test = evaluate_checkpoint(checkpoint, study.windows_url, ev.data.test_split, ev.eval)
        day_eval = ev.eval.model_copy(update={"num_pictures": 0})
        test_day = evaluate_checkpoint(checkpoint, study.windows_url, ev.data.test_split, day_eval, domain="day")
        print(test.table(f"{row.label or row.name} (seed {seed}, test)"), flush=True)
        for key, value in {"dasp.study": study.cfg.name, "dasp.study_row": row.name, "dasp.seed": str(seed)}.items():
            logger.tag(key, value)
        logger.metrics({f"test/{k}": v for k, v in test.flat_metrics().items()}, step=steps)
        logger.metrics({f"test_day/{k}": v for k, v in test_day.flat_metrics().items()}, step=steps)
        if row.kind == "teacher":
            logger.metrics({f"val/{k}": v for k, v in val.flat_metrics().items()}, step=0)
        logger.text(test.to_json(), "study/test_metrics.json")
        if test.picture is not None:
            logger.image(test.picture, "depth/test.png")
        logger.flush()
        return val, test, test_day

    if row.kind == "teacher":
        checkpoint, train_metrics, steps, t_train = study.teacher_ckpt, {}, 0, 0.0
        with tracking.run(study.tracking_uri, study.experiment, f"{study.cfg.name}-{row.name}-s{seed}",
                          run_key=f"study/{study.cfg.name}/{row.name}/{seed}",
                          params={"checkpoint": checkpoint, "data": study.windows_url}, tags={"stage": "eval"},
                          resume=not rerun, datasets=[(study.windows_url, "evaluation")],
                          description=f"Study {study.cfg.name}: the day teacher {checkpoint}, evaluated on day and night.") as logger:
            val, test, test_day = evaluate(checkpoint, logger, steps)
        run_id = logger.run_id
    else:
        from pipeline.train import train

        job = study.job(row, seed)
        run_dir = Path(job.train.storage_path) / job.name
        if rerun and run_dir.exists():
            shutil.rmtree(run_dir)  # a re-run starts over instead of resuming the old checkpoint
        if rerun:
            job = job.model_copy(update={"train": job.train.model_copy(update={"resume": False})})
        print(f"[study] {row.name} seed {seed}: training {job.stage} for {job.train.max_steps} steps", flush=True)
        result = train(job)
        checkpoint, run_id, train_metrics = result.checkpoint_path, result.run_id, result.metrics
        steps = int(job.train.max_steps or (result.metrics or {}).get("step") or 0)
        t_train = time.perf_counter() - t0
        # The test metrics join the (finished) training run, at its last step.
        val, test, test_day = evaluate(checkpoint, tracking.RunLogger(study.tracking_uri, run_id, enabled=bool(run_id)),
                                       steps)
    res = {
        "study": study.cfg.name, "row": row.name, "seed": seed, "kind": row.kind,
        "fingerprint": study.fingerprint(row, seed), "run_id": run_id, "checkpoint": checkpoint,
        "steps": steps, "seconds": time.perf_counter() - t0, "train_seconds": t_train,
        "test": {f"{c:g}": m for c, m in test.metrics.items()}, "test_count": test.count,
        "test_health": test.health,
        "test_day": {f"{c:g}": m for c, m in test_day.metrics.items()}, "test_day_count": test_day.count,
        "test_day_health": test_day.health,
        "val": {f"{c:g}": m for c, m in val.metrics.items()}, "val_count": val.count,
        "final_train_metrics": {k: v for k, v in (train_metrics or {}).items() if isinstance(v, (int, float))},
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    storage.atomic_write_bytes(str(study.result_path(row.name, seed)), json.dumps(res, indent=2).encode())
    return res


def _evaluate_val(checkpoint: str, url: str, ev: JobConfig):
    from dasp.inference import DepthPredictor
    from pipeline.evaluate import evaluate_predictions
    from pipeline.shards import eval_loader

    predictor = DepthPredictor.load(checkpoint, device="cpu")
    loader = eval_loader(url, split=ev.data.val_split, batch_size=ev.eval.batch_size, domain="night")
    return evaluate_predictions(lambda x: predictor(x)[0], loader, ev.eval, max_samples=ev.eval.max_val_samples)


def _unit_in_child(cfg_json: str, config_dir: str, row: str, seed: int, rerun: bool) -> dict:
    study = Study(StudyConfig.model_validate_json(cfg_json), config_dir)
    return run_unit(study, study.row(row), seed, rerun)


def run_local(study: Study, todo: list[tuple[RowConfig, int]], rerun: bool) -> None:
    if study.cfg.runner.parallel <= 1 or len(todo) <= 1:
        for row, seed in todo:
            run_unit(study, row, seed, rerun)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    os.environ.setdefault("OMP_NUM_THREADS", str(study.cfg.runner.torch_threads))
    cfg_json = study.cfg.model_dump_json()
    with ProcessPoolExecutor(study.cfg.runner.parallel, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(_unit_in_child, cfg_json, str(study.config_dir), r.name, s, rerun): (r.name, s)
                   for r, s in todo}
        errors = []
        for f in as_completed(futures):
            try:
                f.result()
            except Exception as err:  # finish the others; report every failure at the end
                errors.append(f"{futures[f]}: {err!r}")
                print(f"[study] {futures[f]} failed: {err!r}", file=sys.stderr, flush=True)
        if errors:
            raise RuntimeError("study rows failed:\n  " + "\n  ".join(errors))


# -- the cluster runner --------------------------------------------------------------------------


def submit_commands(study: Study, row: RowConfig, seed: int, job_yaml: str) -> list[list[str]]:
    """The ``dasp submit`` command lines for one row x seed (train, then test evaluation)."""
    r = study.cfg.runner
    addr = ["--address", r.address] if r.address else []
    name = f"{study.cfg.name}-{row.name}-s{seed}"
    cmds = []
    if row.kind == "train":
        job = study.job(row, seed)
        cmds.append(["dasp", "submit", "train", *addr, "--config", job_yaml, "--follow", *r.submit_args])
        # The run folder of the job on the cluster's storage; `dasp eval` takes a folder holding
        # checkpoint.pt (untested against a live cluster: see the module docstring).
        checkpoint = f"{job.train.storage_path.rstrip('/')}/{job.name}"
    else:
        checkpoint = study.teacher_ckpt
    cmds.append(["dasp", "submit", "eval", *addr, "--config", job_yaml, "--checkpoint", checkpoint,
                 "--data", study.windows_url, "--split", "test", "--name", f"{name}-test", "--follow",
                 *r.submit_args])
    return cmds


def run_submit(study: Study, todo: list[tuple[RowConfig, int]]) -> None:
    """Write job YAMLs + submit.sh; with ``runner.execute``, run them and collect from MLflow."""
    import subprocess

    lines = ["#!/bin/sh", "# written by `dasp study` (runner: submit)", "set -e"]
    plan = []
    for row, seed in todo:
        job = study.eval_job() if row.kind == "teacher" else study.job(row, seed)
        path = study.out / "jobs" / f"{row.name}-s{seed}.yaml"
        storage.atomic_write_bytes(str(path), yaml.safe_dump(job.model_dump(mode="json"), sort_keys=False).encode())
        cmds = submit_commands(study, row, seed, str(path))
        lines += [shlex.join(c) for c in cmds]
        plan.append((row, seed, cmds))
    script = study.out / "submit.sh"
    storage.atomic_write_bytes(str(script), ("\n".join(lines) + "\n").encode())
    print(f"[study] wrote {script} ({len(plan)} row x seeds)", flush=True)
    if not study.cfg.runner.execute:
        return
    for row, seed, cmds in plan:
        for c in cmds:
            subprocess.run(c, check=True)
        res = collect_from_mlflow(study, row, seed)
        storage.atomic_write_bytes(str(study.result_path(row.name, seed)), json.dumps(res, indent=2).encode())


def collect_from_mlflow(study: Study, row: RowConfig, seed: int) -> dict:
    import mlflow

    client = mlflow.MlflowClient(study.tracking_uri)
    exp = client.get_experiment_by_name(study.experiment)
    name = f"{study.cfg.name}-{row.name}-s{seed}"
    found = client.search_runs([exp.experiment_id], filter_string=f"attributes.run_name = '{name}-test'",
                               order_by=["attributes.start_time DESC"], max_results=1)
    if not found:
        raise RuntimeError(f"no MLflow run {name}-test in {study.experiment}")
    m = found[0].data.metrics
    train_runs = client.search_runs([exp.experiment_id], filter_string=f"attributes.run_name = '{name}'",
                                    order_by=["attributes.start_time DESC"], max_results=1)
    run_id = train_runs[0].info.run_id if train_runs else None
    _tag_run(study, run_id, row.name, seed)
    _tag_run(study, found[0].info.run_id, row.name, seed)
    test = {cap: {k: m.get(f"test/{k}_{cap}") for k in METRICS} for cap in ("40", "60")}
    return {"study": study.cfg.name, "row": row.name, "seed": seed, "kind": row.kind,
            "fingerprint": study.fingerprint(row, seed), "run_id": run_id, "checkpoint": None,
            "steps": study.cfg.steps, "test": test, "val": {}, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------


def run_study(cfg: StudyConfig, config_dir: str | os.PathLike | None = None, rerun: bool = False,
              report_only: bool = False) -> dict:
    """Run (or complete) the study, then write the report. Returns the tables dict."""
    study = Study(cfg, config_dir)
    study.out.mkdir(parents=True, exist_ok=True)
    storage.atomic_write_bytes(str(study.out / "study.yaml"),
                               yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False).encode())
    if not report_only:
        for row in cfg.rows:  # every row's config is valid before anything starts
            for seed in study.seeds_for(row):
                study.fingerprint(row, seed)
        prepare(study)
        todo, reused = [], []
        for seed in cfg.seeds:  # seed-major: a cut-short study has every row for the first seeds
            for row in cfg.rows:
                if seed not in study.seeds_for(row):
                    continue
                if not rerun and study.load_result(row, seed) is not None:
                    reused.append(f"{row.name}/s{seed}")
                else:
                    todo.append((row, seed))
        if reused:
            print(f"[study] reusing {len(reused)} finished row x seeds: {', '.join(reused)}", flush=True)
        print(f"[study] {len(todo)} row x seeds to run", flush=True)
        if todo:
            if cfg.runner.kind == "local":
                run_local(study, todo, rerun)
            else:
                run_submit(study, todo)
    return write_report(study)


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="study", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


def add_arguments(p) -> None:
    p.add_argument("--config", required=True, help="Study YAML (benchmarks/studies/*.yaml).")
    p.add_argument("--rerun", action="store_true", help="Redo every row x seed, even finished ones.")
    p.add_argument("--report-only", action="store_true", help="Only rebuild tables, plot and grid.")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="StudyConfig overrides, e.g. steps=50.")


def run_from_args(args) -> int:
    try:
        cfg, config_dir = load_study_config(args.config, args.overrides)
        run_study(cfg, config_dir, rerun=args.rerun, report_only=args.report_only)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    return 0
