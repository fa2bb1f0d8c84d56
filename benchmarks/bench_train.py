"""Training throughput (1 vs 2 Ray workers), data-wait share, DASP vs baseline step, RSS.

Usage: python benchmarks/bench_train.py [--steps 30] [--rss-steps 500]
Writes benchmarks/results/bench_train.json. On a CPU the absolute numbers only compare
with each other; ratios are the result.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import median, rss_mib, write  # noqa: E402

H, W, BATCH = 64, 192, 4


def _dataset(root: Path) -> str:
    from pipeline.sources.synthetic import SyntheticConfig, generate_dataset

    url = str(root / "synthetic")
    generate_dataset(SyntheticConfig(height=H, width=W, num_train_day_sequences=2, num_train_night_sequences=4,
                                     num_val_sequences=1, num_test_sequences=1, frames_per_sequence=40,
                                     num_workers=0), url, progress=False)
    return url


def _priors(root: Path, windows: str) -> str:
    import torch

    from dasp.step import build_models
    from pipeline import checkpoint as ckpt_io
    from pipeline.config import JobConfig
    from pipeline.teacher.config import TeacherConfig
    from pipeline.teacher.job import run_teacher

    job = JobConfig.model_validate({"stage": "day", "method": {"model": {"height": H, "width": W}}})
    torch.manual_seed(0)
    d, p, _ = build_models(job.method, with_discriminator=False)
    ckpt = ckpt_io.save(root / "teacher", ckpt_io.Parts(d, p), step=0, job_config=job.model_dump(mode="json"))
    out = str(root / "priors")
    run_teacher(TeacherConfig(windows_url=windows, checkpoint=str(ckpt), out_url=out, tracking={"enabled": False}))
    return out


def _run(root, windows, priors, stage, workers, steps, name):
    import mlflow

    from pipeline.config import load_job_config
    from pipeline.train.driver import train

    uri = f"sqlite:///{root / 'mlflow.db'}"
    job = load_job_config(None, [
        f"name={name}", f"stage={stage}", f"data.windows_url={windows}", f"data.prior_url={priors}",
        f"method.model.height={H}", f"method.model.width={W}", f"method.optim.batch_size={BATCH}",
        f"train.num_workers={workers}", f"train.max_steps={steps}", f"train.eval_every={steps}",
        f"train.checkpoint_every={steps}", "train.log_every=1", f"train.storage_path={root / 'ray'}",
        f"tracking.tracking_uri={uri}", "tracking.log_model=false", "eval.max_val_samples=4",
        "eval.num_pictures=0", "data.reader.num_workers=0",
    ])
    t0 = time.perf_counter()
    result = train(job)
    wall = time.perf_counter() - t0
    client = mlflow.MlflowClient(uri)
    # Steady state: samples/s from the cumulative counter, past the first quarter of the run.
    rate = sorted(client.get_metric_history(result.run_id, "train/samples_per_s"), key=lambda m: m.step)
    wait = sorted(client.get_metric_history(result.run_id, "train/data_wait_frac"), key=lambda m: m.step)
    tail = [m.value for m in rate[len(rate) // 4:]]
    return {"samples_per_s": median(tail), "data_wait_frac": wait[-1].value, "wall_s": wall}


def _rss(root, windows, steps):
    samples = []
    done = threading.Event()

    def sample():
        while not done.is_set():
            samples.append((time.perf_counter(), rss_mib()))
            time.sleep(1.0)

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    try:
        _run(root, windows, None, "night_baseline", 0, steps, "rss")
    finally:
        done.set()
        thread.join()
    values = [v for _, v in samples]
    n = len(values)
    return {"steps": steps, "rss_mib_at_10pct": values[n // 10], "rss_mib_at_50pct": values[n // 2],
            "rss_mib_at_end": values[-1], "growth_mib_second_half": values[-1] - values[n // 2]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--rss-steps", type=int, default=500)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-train-"))
    windows = _dataset(root)
    priors = _priors(root, windows)
    res = {"size": [H, W], "batch_per_worker": BATCH, "threads_per_worker": 1}
    one = _run(root, windows, priors, "dasp", 1, args.steps, "w1")
    two = _run(root, windows, priors, "dasp", 2, args.steps, "w2")
    res["ray_dasp_1_worker"] = one
    res["ray_dasp_2_workers"] = two
    res["scaling_efficiency_2_workers"] = two["samples_per_s"] / (2 * one["samples_per_s"])
    dasp_local = _run(root, windows, priors, "dasp", 0, args.steps, "dasp-local")
    base_local = _run(root, windows, priors, "night_baseline", 0, args.steps, "base-local")
    res["in_process_dasp"] = dasp_local
    res["in_process_night_baseline"] = base_local
    res["dasp_step_cost_vs_baseline"] = base_local["samples_per_s"] / dasp_local["samples_per_s"]
    if args.rss_steps:
        res["rss"] = _rss(root, windows, args.rss_steps)
    write("bench_train", res)


if __name__ == "__main__":
    main()
