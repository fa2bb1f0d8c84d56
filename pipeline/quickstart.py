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
import shutil
import time
from pathlib import Path

from pipeline import storage, tracking
from pipeline.config import JobConfig, derive_job
from pipeline.jobs import evaluate_job
from pipeline.quickstart_config import QuickstartConfig
from pipeline.sources.synthetic import SyntheticConfig, generate_dataset
from pipeline.teacher import run_teacher
from pipeline.teacher_config import TeacherConfig
from pipeline.train import train

REPO = Path(__file__).resolve().parents[1]


def _data_url(qs: QuickstartConfig, root: Path) -> str:
    return storage.join(qs.data_root or str(root / "data"), "synthetic")


def _job(qs: QuickstartConfig, root: Path, name: str, stage: str, steps: int, workers: int, prior=None,
         overrides: dict | None = None) -> JobConfig:
    """A stage's job: ``qs.base``'s method (the small-protocol recipe) at the quickstart's sizes,
    then ``overrides``."""
    return derive_job(REPO / qs.base, {
        "name": name, "stage": stage, "seed": qs.seed,
        "method": {"model": {"height": qs.height, "width": qs.width},
                   "optim": {"batch_size": qs.batch_size, "warmup_steps": qs.warmup_steps, "decay_epochs": []}},
        "data": {"windows_url": _data_url(qs, root), "prior_url": prior,
                 "reader": {"num_workers": 0}},
        "train": {"num_workers": workers, "max_steps": steps, "eval_every": qs.eval_every,
                  "checkpoint_every": qs.eval_every, "log_every": max(1, qs.eval_every // 5),
                  "storage_path": str(root / "ray")},
        "eval": {"max_val_samples": 32, "num_pictures": 3},
        "tracking": {"tracking_uri": f"sqlite:///{root / 'mlflow.db'}", "experiment": qs.experiment},
    }, overrides or {}, where=f"quickstart stage {name} ({qs.base})")


def run_quickstart(qs: QuickstartConfig, fresh: bool = False) -> dict:
    root = Path(qs.root).resolve()
    if fresh and root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    ray_startup: dict[str, float] = {}  # of each stage run on Ray: start-up before its work
    data_url = _data_url(qs, root)
    prior_url = storage.join(qs.data_root or str(root / "data"), "priors")

    def stage(name):
        print(f"\n=== {name} ===", flush=True)
        return time.perf_counter()

    t = stage("1/6 synthetic day/night data")
    if storage.exists(storage.join(data_url, "manifest.json")):
        print(f"reusing {data_url}")
    else:
        syn = SyntheticConfig(height=qs.height, width=qs.width, frames_per_sequence=qs.frames_per_sequence,
                              num_train_day_sequences=qs.day_sequences, num_train_night_sequences=qs.night_sequences,
                              num_val_sequences=1, num_test_sequences=qs.test_sequences,
                              num_val_day_sequences=1, num_test_day_sequences=qs.test_sequences)
        generate_dataset(syn, str(data_url))
    timings["data"] = time.perf_counter() - t

    teacher_ckpt = root / "teacher" / "checkpoint.pt"
    t = stage("2/6 day teacher (stage day)")
    if teacher_ckpt.exists():
        print(f"reusing {teacher_ckpt}")
    else:
        result = train(_job(qs, root, "teacher-day", "day", qs.teacher_steps, qs.teacher_workers,
                                overrides=qs.teacher_overrides))
        ray_startup["teacher_training"] = result.startup_s
        teacher_ckpt.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(result.checkpoint_path, teacher_ckpt.with_suffix(".partial"))
        teacher_ckpt.with_suffix(".partial").replace(teacher_ckpt)
    timings["teacher_training"] = time.perf_counter() - t

    t = stage("3/6 teacher job (Ray Data) -> prior shards")
    summary = run_teacher(TeacherConfig(windows_url=str(data_url), checkpoint=str(teacher_ckpt), out_url=str(prior_url),
                                        concurrency=2, tracking={"tracking_uri": f"sqlite:///{root / 'mlflow.db'}",
                                                                 "experiment": qs.experiment}))
    if summary["shards_written"]:
        ray_startup["priors"] = summary["startup_s"]
    timings["priors"] = time.perf_counter() - t

    checkpoints = {"teacher (day test)": (str(teacher_ckpt), "day"), "teacher (night test)": (str(teacher_ckpt), "night")}
    finals = {}
    for label, name, stage_name, prior in [("DASP", "dasp", "dasp", str(prior_url)),
                                           ("night-only Monodepth2", "night-baseline", "night_baseline", None)]:
        t = stage(f"{4 if stage_name == 'dasp' else 5}/6 {label} ({stage_name}) on {qs.num_workers} workers")
        final, best = root / name / "checkpoint.pt", root / name / "best.pt"
        if final.exists():
            print(f"reusing {final}")
        else:
            result = train(_job(qs, root, name, stage_name, qs.steps, qs.num_workers, prior))
            ray_startup[name] = result.startup_s
            final.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(result.best_checkpoint_path or result.checkpoint_path, best)
            shutil.copy(result.checkpoint_path, final)  # last: its presence marks the stage complete
        # The reported checkpoint of a student is its best on validation (docs/DESIGN.md).
        checkpoints[label] = (str(best if best.exists() else final), "night")
        finals[label] = str(final)
        timings[name] = time.perf_counter() - t

    t = stage("6/6 evaluation on the test split (the teacher on day and night)")
    eval_job = _job(qs, root, "eval", "night_baseline", 1, 0)
    rows, final_rows = {}, {}
    for label, (ckpt, domain) in checkpoints.items():
        rows[label] = _test_row(eval_job, ckpt, str(data_url), label, domain)
    for label, ckpt in finals.items():
        final_rows[label] = _test_row(eval_job, ckpt, str(data_url), f"{label} (final)", "night")
    timings["evaluation"] = time.perf_counter() - t

    print("\n" + summary_table(rows))
    print("DASP and the baseline are their best checkpoints on validation; their final ones on the test split: "
          + ", ".join(f"{label} {ratio_at_60(row):.2f}x" for label, row in final_rows.items()))
    (root / "quickstart_results.json").write_text(json.dumps(
        {"rows": rows, "final_rows": final_rows, "reported_checkpoint": "best on validation (abs_rel@60)",
         "timings_s": timings, "ray_startup_s": ray_startup}, indent=2))
    print("\nstage times: " + ", ".join(f"{k} {v:.0f}s" for k, v in timings.items()))
    print(ray_startup_line(ray_startup, sum(timings.values())))
    print(f"results: {root / 'quickstart_results.json'}")
    print("browse the runs, metrics, depth pictures and checkpoints:\n  "
          + tracking.mlflow_ui_hint(f"sqlite:///{root / 'mlflow.db'}"))
    return {"rows": rows, "timings": timings, "ray_startup": ray_startup}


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
    from dasp.metrics import METRIC_NAMES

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
