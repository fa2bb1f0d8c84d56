"""`dasp quickstart` (and `make demo`): the whole chain on one machine, on the embedded
synthetic default, with nothing to start by hand.

1. synthetic day/night windows  2. day teacher (stage day)  3. teacher job -> priors
4. DASP on 2 Ray workers  5. night-only baseline, same budget  6. evaluate the rows: the
teacher on day and night, and DASP and the baseline at their best checkpoint on validation
(their final checkpoints are scored too, and printed below the table).

A second run reuses every stage that is already complete (its manifest or final checkpoint
exists) unless ``--fresh`` is given.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from dasp.metrics import METRIC_NAMES
from pipeline import storage, tracking
from pipeline.config import JobConfig, derive_job
from pipeline.evaluate import evaluate_job
from pipeline.quickstart.config import QuickstartConfig
from pipeline.sources.synthetic import SyntheticConfig, generate_dataset
from pipeline.teacher.config import TeacherConfig
from pipeline.teacher.job import run_teacher
from pipeline.train.driver import train

REPO = Path(__file__).resolve().parents[2]


def _data_url(qs: QuickstartConfig, root: Path) -> str:
    return storage.join(qs.data_root or str(root / "data"), "synthetic")


def _tracking_uri(root: Path) -> str:
    """$MLFLOW_TRACKING_URI where set (MLflow's convention), else a sqlite store in the run's root."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{root / 'mlflow.db'}"


def _job(qs: QuickstartConfig, root: Path, name: str, stage: str, workers: int, prior=None,
         steps: int | None = None, overrides: dict | None = None) -> JobConfig:
    """A stage's job: ``qs.base`` (the small-protocol recipe at the demo's sizes and budget) with
    this run's data, storage, checkpoints kept and tracking, then ``qs.job``, then ``steps`` (the teacher's budget)
    and ``overrides``."""
    return derive_job(REPO / qs.base, {
        "name": name, "stage": stage, "seed": qs.seed,
        "data": {"windows_url": _data_url(qs, root), "prior_url": prior,
                 "reader": {"num_workers": 0}},
        "train": {"num_workers": workers, "storage_path": str(root / "ray"),
                  "num_checkpoints_kept": qs.checkpoints_kept,
                  "keep_best": stage != "day"},  # the day teacher is read at its final checkpoint only
        "tracking": {"tracking_uri": _tracking_uri(root), "experiment": qs.experiment,
                     "log_checkpoints": qs.log_checkpoints, "log_model": stage in qs.models_logged},
    }, qs.job, {"train": {"max_steps": steps}} if steps else {}, overrides or {},
        where=f"quickstart stage {name} ({qs.base})")


@dataclass
class _Run:
    """One quickstart run: its folders and URLs, and what its stages measured."""

    qs: QuickstartConfig
    root: Path
    started: float = field(default_factory=time.perf_counter)  # wall clock of the whole run starts here
    timings: dict[str, float] = field(default_factory=dict)
    ray_startup: dict[str, float] = field(default_factory=dict)  # of each stage run on Ray: start-up before its work

    @property
    def data_url(self) -> str:
        return _data_url(self.qs, self.root)

    @property
    def prior_url(self) -> str:
        return storage.join(self.qs.data_root or str(self.root / "data"), "priors")

    @property
    def tracking_uri(self) -> str:
        return _tracking_uri(self.root)

    @property
    def teacher_ckpt(self) -> Path:
        return self.root / "teacher" / "checkpoint.pt"


def _stage(name: str) -> float:
    print(f"\n=== {name} ===", flush=True)
    return time.perf_counter()


def _stage_data(run: _Run) -> None:
    qs, data_url = run.qs, run.data_url
    t = _stage("1/6 synthetic day/night data")
    if storage.exists(storage.join(data_url, "manifest.json")):
        print(f"reusing {data_url}")
    else:
        size = _job(qs, run.root, "data", "night_baseline", 0).method.model  # render at the training size
        syn = SyntheticConfig(height=size.height, width=size.width, frames_per_sequence=qs.frames_per_sequence,
                              num_train_day_sequences=qs.day_sequences, num_train_night_sequences=qs.night_sequences,
                              num_val_sequences=1, num_test_sequences=qs.test_sequences,
                              num_val_day_sequences=1, num_test_day_sequences=qs.test_sequences)
        generate_dataset(syn, str(data_url))
    run.timings["data"] = time.perf_counter() - t


def _stage_teacher(run: _Run) -> None:
    qs, teacher_ckpt = run.qs, run.teacher_ckpt
    t = _stage("2/6 day teacher (stage day)")
    if teacher_ckpt.exists():
        print(f"reusing {teacher_ckpt}")
    else:
        result = train(_job(qs, run.root, "teacher-day", "day", qs.teacher_workers, steps=qs.teacher_steps,
                            overrides=qs.teacher_overrides))
        if qs.teacher_workers:
            run.ray_startup["teacher_training"] = result.startup_s
        teacher_ckpt.parent.mkdir(parents=True, exist_ok=True)
        storage.place_local_file(result.checkpoint_path, teacher_ckpt)
    run.timings["teacher_training"] = time.perf_counter() - t


def _stage_priors(run: _Run) -> None:
    executor = run.qs.priors_executor
    t = _stage(f"3/6 teacher job ({'Ray Data' if executor == 'ray' else 'in-process'}) -> prior shards")
    summary = run_teacher(TeacherConfig(windows_url=str(run.data_url), checkpoint=str(run.teacher_ckpt),
                                        out_url=str(run.prior_url), concurrency=2, executor=executor,
                                        tracking={"tracking_uri": run.tracking_uri, "experiment": run.qs.experiment}))
    if summary["shards_written"] and executor == "ray":
        run.ray_startup["priors"] = summary["startup_s"]
    run.timings["priors"] = time.perf_counter() - t


def _stage_student(run: _Run, label: str, name: str, stage_name: str, prior: str | None) -> tuple[Path, Path]:
    """Train one student (stage 4 DASP, 5 the baseline) unless its final checkpoint exists;
    returns its (reported, final) checkpoints: the reported one is its best on validation."""
    qs = run.qs
    number, workers = (4, qs.num_workers) if stage_name == "dasp" else (5, qs.baseline_workers)
    t = _stage(f"{number}/6 {label} ({stage_name}) " + (f"on {workers} Ray workers" if workers else "in-process"))
    final, best = run.root / name / "checkpoint.pt", run.root / name / "best.pt"
    if final.exists():
        print(f"reusing {final}")
    else:
        result = train(_job(qs, run.root, name, stage_name, workers, prior))
        if workers:
            run.ray_startup[name] = result.startup_s
        final.parent.mkdir(parents=True, exist_ok=True)
        storage.place_local_file(result.best_checkpoint_path or result.checkpoint_path, best)
        storage.place_local_file(result.checkpoint_path, final)  # last: its presence marks the stage complete
    # The reported checkpoint of a student is its best on validation (docs/DESIGN.md).
    reported = best if best.exists() else final
    run.timings[name] = time.perf_counter() - t
    return reported, final


def _stage_evaluation(run: _Run, checkpoints: dict[str, tuple[str, str]], finals: dict[str, str]) -> tuple[dict, dict]:
    """Stage 6: a test row per reported checkpoint, and one per student's final checkpoint."""
    t = _stage("6/6 evaluation on the test split (the teacher on day and night)")
    eval_job = _job(run.qs, run.root, "eval", "night_baseline", 0, steps=1)
    rows, final_rows = {}, {}
    for label, (ckpt, domain) in checkpoints.items():
        rows[label] = _test_row(eval_job, ckpt, str(run.data_url), label, domain)
    for label, ckpt in finals.items():
        final_rows[label] = _test_row(eval_job, ckpt, str(run.data_url), f"{label} (final)", "night")
    run.timings["evaluation"] = time.perf_counter() - t
    return rows, final_rows


def _report(run: _Run, rows: dict, final_rows: dict) -> None:
    """Print the table and the stage times; write ``quickstart_results.json``."""
    timings, ray_startup = run.timings, run.ray_startup
    results = run.root / "quickstart_results.json"
    print("\n" + summary_table(rows))
    print("DASP and the baseline are their best checkpoints on validation; their final ones on the test split: "
          + ", ".join(f"{label} {ratio_at_60(row):.2f}x" for label, row in final_rows.items()))
    total = time.perf_counter() - run.started
    results.write_text(json.dumps(
        {"rows": rows, "final_rows": final_rows, "reported_checkpoint": "best on validation (abs_rel@60)",
         "timings_s": timings, "ray_startup_s": ray_startup, "total_s": total}, indent=2))
    print("\nstage times: " + ", ".join(f"{k} {v:.0f}s" for k, v in timings.items()))
    print(f"total: {total:.0f}s ({total / 60:.1f} min)")
    print(ray_startup_line(ray_startup, total))
    print(f"results: {results}")
    print("browse the runs, metrics, depth pictures and checkpoints:\n  " + tracking.mlflow_ui_hint(run.tracking_uri))


def run_quickstart(qs: QuickstartConfig, fresh: bool = False) -> dict:
    """The six stages (module docstring) under ``qs.root``; returns the rows, stage times
    and Ray start-ups."""
    root = Path(qs.root).resolve()
    if fresh and root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    run = _Run(qs, root)
    _stage_data(run)
    _stage_teacher(run)
    _stage_priors(run)
    teacher = str(run.teacher_ckpt)
    checkpoints = {"teacher (day test)": (teacher, "day"), "teacher (night test)": (teacher, "night")}
    finals = {}
    for label, name, stage_name, prior in [("DASP", "dasp", "dasp", str(run.prior_url)),
                                           ("night-only Monodepth2", "night-baseline", "night_baseline", None)]:
        reported, final = _stage_student(run, label, name, stage_name, prior)
        checkpoints[label] = (str(reported), "night")
        finals[label] = str(final)
    rows, final_rows = _stage_evaluation(run, checkpoints, finals)
    _report(run, rows, final_rows)
    return {"rows": rows, "timings": run.timings, "ray_startup": run.ray_startup}


def _test_row(eval_job: JobConfig, ckpt: str, data_url: str, label: str, domain: str) -> dict:
    """One row of the summary: the checkpoint's metrics per cap on the test split, with the constant's."""
    res = evaluate_job(eval_job, ckpt, data_url, "test", name=f"eval-{label}", title=label, domain=domain)
    row: dict = {f"{cap:g}": m | {"const_abs_rel": res.health[f"const_abs_rel_{cap:g}"]}
                 for cap, m in res.metrics.items()}
    return row | {"domain": domain, "health": res.health}


def ratio_at_60(row: dict) -> float:
    """abs_rel@60 over a constant predictor's on the same frames."""
    return row["60"]["abs_rel"] / max(row["60"]["const_abs_rel"], 1e-9)


def ray_startup_line(ray_startup: dict[str, float], wall_s: float) -> str:
    """One line: Ray's start-up per stage run on Ray, and its share of the wall time."""
    if not ray_startup:
        return "Ray start-up: no stage ran on Ray this time (all reused)"
    total = sum(ray_startup.values())
    return (f"Ray start-up: {total:.0f}s of {wall_s:.0f}s ({total / max(wall_s, 1e-9):.0%}): "
            + ", ".join(f"{k} {v:.0f}s" for k, v in ray_startup.items()))


def summary_table(rows: dict) -> str:
    """The paper's columns, plus each row's ratio to a constant-depth predictor on the same frames
    (below 1: the net learned depth) and its log-depth correlation with GT."""
    head = ("| Method | Cap | Abs Rel | Sq Rel | RMSE | RMSE log | δ<1.25 | δ<1.25² | δ<1.25³ "
            "| Abs Rel of a constant | ratio | log-corr |")
    lines = [head, "|" + "---|" * 12]
    for cap in ("40", "60"):
        for label, per_cap in rows.items():
            if cap in per_cap:
                m = per_cap[cap]
                const = m.get("const_abs_rel", float("nan"))
                corr = per_cap.get("health", {}).get("log_corr", float("nan"))
                lines.append(f"| {label} | {cap} m | " + " | ".join(f"{m[k]:.3f}" for k in METRIC_NAMES)
                             + f" | {const:.3f} | {m['abs_rel'] / max(const, 1e-9):.2f}x | {corr:.2f} |")
    return "\n".join(lines)
