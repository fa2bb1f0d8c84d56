"""The study's config (``StudyConfig``: data, rows, seeds, runner, grid) and ``Study``, the
validated study with its resolved paths, the job of every row x seed (``derive_job`` on one
base), its fingerprint and its stored result. :mod:`pipeline.study.run` runs it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from dasp.config import StrictModel
from pipeline.checkpoint import depth_model_sha256
from pipeline.config import (
    JobConfig,
    config_relative,
    deep_update,
    derive_job,
    load_config,
    load_yaml,
)
from pipeline.shards import DatasetError, read_manifest
from pipeline.train.stages import STAGES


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


TEACHER = "teacher"  # a row's method.model.init_from naming the study's own day teacher
# Job keys added after rows were committed; at None (their default) they leave a row's
# fingerprint as it was, so that adding a knob re-runs no finished row.
ADDED_SINCE_ROWS = [("method", "model", "init_from")]
# Keys that change what a run prints or keeps, not what it learns: never part of a row's identity.
PRINTED_OR_KEPT_ONLY = [("train", "ray_log_level"), ("train", "keep_best")]


def _subtree(tree: dict, path: list[str]) -> dict:
    """The dict at ``path`` in a nested config dict ({} where a part is missing)."""
    for part in path:
        tree = tree.get(part, {})
    return tree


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
    seeds: list[int] | None = Field(
        None, min_length=1, description="This row's seeds instead of the study's (more where its seed spread "
        "is large); a comparison with another row pairs the seeds both ran.")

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


class ClaimConfig(StrictModel):
    """One claim of the paper as two rows: ``better`` beats ``worse`` (pipeline.study.verdicts)."""

    claim: str = Field(description="The claim, in words (\"STLM helps\").")
    better: str = Field(description="The row the paper finds better (lower abs_rel).")
    worse: str = Field(description="The row it is compared with.")
    source: str = Field("", description="Where the paper says it (\"Table III #3 vs #1\").")
    paper_better: float | None = Field(None, description="The paper's abs_rel@60 of the better row.")
    paper_worse: float | None = Field(None, description="The paper's abs_rel@60 of the worse row.")


class StudyConfig(StrictModel):
    """A quality study: base config x rows x seeds at one budget."""

    name: str = Field("study", description="Study id: run names and the MLflow experiment default.")
    description: str = Field("", description="Free text shown in tables.md (protocol, hardware).")
    base: str | None = Field(None, description="Base JobConfig YAML (relative to the study YAML).")
    base_overrides: dict[str, Any] = Field(
        default_factory=dict, description="Inline JobConfig overrides of every row: the study's size "
        "(method.model.height/width, also the synthetic data's) and budget (train.max_steps, None: "
        "method.optim.epochs epochs; train.eval_every, the validation curve's resolution).")
    seeds: list[int] = Field([0], min_length=1, description="Seeds; every row runs once per seed.")
    rows: list[RowConfig] = Field(min_length=1)
    claims: list[ClaimConfig] = Field(
        default_factory=list, description="The paper's claims as row pairs, judged in the report's verdict table.")
    baseline_row: str | None = Field(
        None, description="Row the report's per-seed ratios and paired differences are taken "
        "against; None: the first row of stage night_baseline.")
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
        if self.baseline_row is not None and self.baseline_row not in names:
            raise ValueError(f"baseline_row {self.baseline_row!r} is not a row (rows: {', '.join(names)})")
        unknown = sorted({n for c in self.claims for n in (c.better, c.worse)} - set(names))
        if unknown:
            raise ValueError(f"claims name rows that are not in the study: {', '.join(unknown)} "
                             f"(rows: {', '.join(names)})")
        t3 = [r.table3 for r in self.rows if r.table3 is not None]
        if len(t3) != len(set(t3)):
            raise ValueError(f"duplicate Table III row numbers: {t3}")
        return self


def load_study_config(path: str | os.PathLike, overrides: list[str] | None = None) -> tuple[StudyConfig, Path]:
    """The study (its ``base`` resolved against the study file's folder) and that folder."""
    cfg = load_config(StudyConfig, path, overrides)
    folder = Path(path).resolve().parent
    return cfg.model_copy(update={"base": config_relative(cfg.base, folder)}), folder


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
        """What every job of the study shares beyond the base: its data, tracking and, for the
        local runner, in-process training with storage next to the report."""
        c = self.cfg
        train = {}
        if c.runner.kind == "local":  # a cluster keeps the base's storage_path
            train = {"num_workers": 0, "torch_threads": c.runner.torch_threads, "storage_path": str(self.out / "runs")}
        return {
            "data": {"windows_url": self.windows_url, "prior_url": self.prior_url},
            "train": train,
            "tracking": {"tracking_uri": self.tracking_uri, "experiment": self.experiment},
        }

    def size(self) -> tuple[int, int]:
        """(height, width) the rows train at (and the synthetic data is rendered at): the base's."""
        model = self.eval_job().method.model
        return model.height, model.width

    def steps(self) -> int | None:
        """The rows' training budget, as the base sets it (None: ``method.optim.epochs`` epochs)."""
        return self.eval_job().train.max_steps

    def baseline_row(self) -> str | None:
        """The row others are compared with seed by seed (``baseline_row``, or the first
        night-only row)."""
        if self.cfg.baseline_row:
            return self.cfg.baseline_row
        return next((r.name for r in self.cfg.rows
                     if r.kind == "train" and self.job(r, self.cfg.seeds[0]).stage == "night_baseline"), None)

    def row(self, name: str) -> RowConfig:
        for r in self.cfg.rows:
            if r.name == name:
                return r
        raise KeyError(f"no row {name!r} in study {self.cfg.name}")

    def job(self, row: RowConfig, seed: int) -> JobConfig:
        """A row x seed's job. ``method.model.init_from: teacher`` names this study's day teacher."""
        overrides = row.overrides
        if ((overrides.get("method") or {}).get("model") or {}).get("init_from") == TEACHER:
            overrides = deep_update(overrides, {"method": {"model": {"init_from": self.teacher_ckpt}}})
        return derive_job(self.base_dict(), self.common(), overrides,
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
        """A row x seed's identity: its job (where it is logged aside); for the teacher row the
        hash of the teacher checkpoint, and for the rows that read the priors the teacher hash
        their manifest records, so that re-training the teacher redoes exactly the rows it
        feeds. Paths under the study's folder count relative to it, so a moved checkout reuses
        its rows."""
        if row.kind == "teacher":
            payload = {"kind": "teacher", "teacher": self.teacher_ckpt, "data": self.windows_url,
                       "eval": self.eval_job().eval.model_dump(mode="json"),
                       "teacher_sha256": self.teacher_hash()}
        else:
            job = self.job(row, seed)
            payload = job.model_dump(mode="json")
            payload.pop("tracking", None)  # where it is logged does not change the result
            for *parents, leaf in ADDED_SINCE_ROWS:  # a knob added later, at its default, is the same job
                node = _subtree(payload, parents)
                if leaf in node and node[leaf] is None:
                    del node[leaf]
            for *parents, leaf in PRINTED_OR_KEPT_ONLY:
                _subtree(payload, parents).pop(leaf, None)
            if STAGES[job.stage].adversarial:
                payload["teacher_sha256"] = self.prior_teacher()
            if job.method.model.init_from == self.teacher_ckpt:  # started from the study's own teacher
                payload["init_from_sha256"] = self.teacher_hash()
        text = json.dumps(payload, sort_keys=True, ensure_ascii=False).replace(str(self.out), "<study>")
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def prior_teacher(self) -> str | None:
        """The teacher hash the prior shards record (None before there are any: ``prepare``
        writes them)."""
        try:
            return read_manifest(self.prior_url).config.get("teacher_sha256")
        except (FileNotFoundError, DatasetError):
            return None

    def teacher_hash(self) -> str | None:
        """The teacher checkpoint's hash (None before it exists). Only the teacher row asks."""
        if "://" in self.teacher_ckpt or not Path(self.teacher_ckpt).exists():
            return None
        return depth_model_sha256(self.teacher_ckpt)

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
        if row.kind == "teacher":
            return self.cfg.seeds[:1]
        return list(row.seeds if row.seeds is not None else self.cfg.seeds)

    def all_seeds(self) -> list[int]:
        """Every seed any row runs, in order."""
        return sorted({s for row in self.cfg.rows for s in self.seeds_for(row)})
