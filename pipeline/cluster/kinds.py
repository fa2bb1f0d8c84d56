"""The registry of job kinds: for each, its config model, how its config is loaded, and the
entry script a cluster job runs. ``dasp submit`` and ``dasp config defaults`` read it; each
kind runs through its `dasp` command (the ``jobs/*.py`` shims call the CLI), which is where its
runner is named.

Names are ``"module:attribute"`` strings, imported on first use: reading the registry imports
no torch, Ray or MLflow.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class JobKind:
    name: str
    summary: str
    config_model: str  # "module:Class", the pydantic model of the kind's YAML
    entry: str | None = None  # the script a cluster job runs (relative to the project root); None: local only
    entry_options: dict[str, bool] = field(default_factory=dict)  # entry flags besides --config: flag -> required
    loader: str | None = None  # "module:function" (path, overrides) -> config; None: the generic loader
    preset: dict[str, Any] = field(default_factory=dict)  # fields the kind fixes (a training stage)

    def model(self) -> type:
        return resolve(self.config_model)

    def load(self, path=None, overrides: list[str] | None = None):
        """The kind's config from a YAML file and ``key=value`` overrides, validated; a
        :class:`pipeline.config.ConfigError` names the file and the field."""
        if self.loader:
            loaded = resolve(self.loader)(path, overrides)
            return loaded[0] if isinstance(loaded, tuple) else loaded
        from pipeline.config import load_config

        return load_config(self.model(), path, overrides, self.preset or None)


def resolve(name: str) -> Any:
    module, _, attr = name.partition(":")
    return getattr(importlib.import_module(module), attr)


_STAGE = "pipeline.config:JobConfig"

KINDS: dict[str, JobKind] = {k.name: k for k in (
    JobKind("data", "Render the synthetic day/night window dataset into shards.",
            "pipeline.sources.synthetic_config:SyntheticConfig",
            entry="jobs/data.py", entry_options={"--out": True}),
    JobKind("train", "Ray Train: a training stage (day | dasp | night_baseline, from the config's stage).",
            _STAGE, entry="jobs/train.py"),
    JobKind("day", "Ray Train: the daytime teacher (Monodepth2 L_self on day windows).",
            _STAGE, entry="jobs/train.py", preset={"stage": "day"}),
    JobKind("dasp", "Ray Train: DASP on night windows with the day priors (Eq. 18).",
            _STAGE, entry="jobs/train.py", preset={"stage": "dasp"}),
    JobKind("night_baseline", "Ray Train: Monodepth2 on night windows only (the paper's baseline row).",
            _STAGE, entry="jobs/train.py", preset={"stage": "night_baseline"}),
    JobKind("teacher", "Ray Data: the frozen teacher's prior depth sequences, as shards.",
            "pipeline.teacher.config:TeacherConfig", entry="jobs/teacher.py",
            loader="pipeline.teacher.config:load_teacher_config"),
    JobKind("eval", "Evaluate a checkpoint on night test shards (7 metrics at 40 m and 60 m).",
            _STAGE, entry="jobs/evaluate.py",
            entry_options={"--checkpoint": True, "--data": True, "--split": False}),
    JobKind("tune", "Ray Tune: a search over the lambda weights and the LR schedule.",
            "pipeline.tune.config:TuneConfig", entry="jobs/tune.py",
            loader="pipeline.tune.config:load_tune_config"),
    JobKind("study", "The ablation study: rows x seeds, then the report (tables, figures).",
            "pipeline.study.config:StudyConfig",
            loader="pipeline.study.config:load_study_config"),
)}


def get(name: str) -> JobKind:
    try:
        return KINDS[name]
    except KeyError:
        raise KeyError(f"unknown job kind {name!r}; expected one of {', '.join(KINDS)}") from None


def submittable() -> dict[str, JobKind]:
    """The kinds a cluster job can run (those with an entry script)."""
    return {name: kind for name, kind in KINDS.items() if kind.entry}
