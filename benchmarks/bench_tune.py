"""Measured cost of a Tune trial at the tiny size; writes benchmarks/results/bench_tune.json.

- per trial: Ray worker-group start-up (first report minus one steady iteration), training
  (steady iterations), and tear-down (last report to trial end: final checkpoint, MLflow);
- the search wall time for the same trials at max_concurrent_trials 1 and 2;
- both trial executors side by side in one run: ``ray_train`` (a TorchTrainer worker group per
  trial) and ``in_process`` (``trial_in_process``: the trial trains in its own process);
- the memory of one running trial (Tune trial actor, train driver, TrainController, Train
  worker, summed RSS) and so how many trials fit at once here.

Usage: .venv/bin/python benchmarks/bench_tune.py [--trials 4] [--steps 8] [--concurrency 1 2]
       [--executors ray_train in_process]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import statistics
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from benchmarks.common import proc_stat  # noqa: E402

RESULTS = os.path.join(HERE, "results", "bench_tune.json")
RAY_PROCS = ("ray::ImplicitFunc", "ray::_TrainDriver", "ray::TrainController", "ray::RayTrainWorker")


def machine() -> dict:
    import ray
    import torch

    model = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), "?")
    mem = {line.split(":")[0]: int(line.split()[1]) for line in open("/proc/meminfo") if line.split(":")[0] in ("MemTotal", "MemAvailable")}
    return {"platform": platform.platform(), "cpu_model": model, "cpu_count": os.cpu_count(),
            "mem_total_gib": round(mem["MemTotal"] / 2**20, 1), "mem_available_gib": round(mem["MemAvailable"] / 2**20, 1),
            "load_average_at_start": os.getloadavg(), "python": platform.python_version(),
            "ray": ray.__version__, "torch": torch.__version__,
            "note": "2 cores shared with other engineers' jobs: timings are upper bounds"}


class Timing:
    """A Tune callback recording each trial's start, results and completion (driver clock)."""

    def __new__(cls):
        from ray.tune import Callback

        class _Timing(Callback):
            def __init__(self):
                self.start, self.results, self.end = {}, {}, {}

            def on_trial_start(self, iteration, trials, trial, **info):
                self.start[trial.trial_id] = time.time()

            def on_trial_result(self, iteration, trials, trial, result, **info):
                self.results.setdefault(trial.trial_id, []).append((time.time(), result["time_this_iter_s"]))

            def on_trial_complete(self, iteration, trials, trial, **info):
                self.end[trial.trial_id] = time.time()

        return _Timing()


def _descends_from(pid: int, ancestor: int) -> bool:
    """Ray workers are children of the raylet that this driver started."""
    for _ in range(16):
        try:
            pid = int(proc_stat(pid)[1])
        except (OSError, IndexError, ValueError):
            return False
        if pid == ancestor:
            return True
        if pid <= 1:
            return False
    return False


class MemorySampler(threading.Thread):
    """Peak summed RSS of the Ray processes of running trials, and the peak trial count."""

    def __init__(self):
        super().__init__(daemon=True)
        self.stop = threading.Event()
        self.samples: list[tuple[int, float]] = []  # (trial actors, GiB)

    def run(self):
        while not self.stop.wait(1.0):
            total, trials = 0, 0
            for status in glob.glob("/proc/[0-9]*/status"):
                pid = status.split("/")[2]
                try:
                    cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")[0].decode(errors="replace")
                    if not cmd.startswith(RAY_PROCS) or not _descends_from(int(pid), os.getpid()):
                        continue  # another Ray on this shared machine
                    rss = next(int(x.split()[1]) for x in open(status) if x.startswith("VmRSS"))
                except (OSError, StopIteration):
                    continue
                total += rss
                trials += cmd.startswith("ray::ImplicitFunc")  # Tune's function-trial actor
            if trials:
                self.samples.append((trials, total / 2**20))


def search_config(root: str, data: str, name: str, trials: int, steps: int, concurrency: int,
                  in_process: bool = True):
    from pipeline.tune.config import TuneConfig, check_against_job

    cfg = TuneConfig.model_validate(dict(
        name=name, storage_path=f"{root}/tune", num_samples=trials, max_concurrent_trials=concurrency,
        workers_per_trial=1, trial_in_process=in_process, seed=0, search="random",
        asha={"grace_period": steps, "max_t": steps},
        job={"stage": "night_baseline", "data": {"windows_url": data, "loader_workers": 0, "reader": {"num_workers": 0}},
             "method": {"model": {"height": 64, "width": 96}, "optim": {"batch_size": 2, "warmup_steps": 0}},
             "train": {"max_steps": steps, "eval_every": 2, "checkpoint_every": steps, "log_every": steps,
                       "num_checkpoints_kept": 1, "storage_path": f"{root}/runs"},
             "eval": {"max_val_samples": 4, "num_pictures": 0},
             "tracking": {"tracking_uri": f"sqlite:///{root}/mlflow.db", "experiment": "bench-tune", "log_model": False}},
        space={"method.optim.lr_peak": {"type": "loguniform", "lower": 1e-4, "upper": 1e-3}},
    ))
    check_against_job(cfg)
    return cfg


def in_process_seconds(cfg, root: str) -> float:
    """The same training without Ray (train.num_workers=0): the compute alone."""
    from pipeline.train.driver import train
    from pipeline.tune.config import base_job

    job = base_job(cfg).model_copy(deep=True)
    job.name, job.train.num_workers, job.tracking.enabled = "inproc", 0, False
    job.train.storage_path = f"{root}/inproc"
    t = time.perf_counter()
    train(job)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--concurrency", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--executors", nargs="+", default=["ray_train", "in_process"], choices=["ray_train", "in_process"])
    args = ap.parse_args()

    import ray

    from pipeline.sources.synthetic import SyntheticConfig, generate_dataset
    from pipeline.tune.search import run_tune

    root = tempfile.mkdtemp(prefix="bench-tune-")
    data = f"{root}/data"
    generate_dataset(SyntheticConfig(height=64, width=96, num_train_day_sequences=0, num_train_night_sequences=1,
                                     num_val_sequences=1, num_test_sequences=1, frames_per_sequence=10,
                                     num_workers=0, max_samples_per_shard=8), data, progress=False)
    out = {"machine": machine(), "size": {"height": 64, "width": 96, "batch_size": 2, "steps": args.steps,
                                          "eval_every": 2, "workers_per_trial": 1, "trials": args.trials}}
    cfg0 = search_config(root, data, "warm", 1, args.steps, 1)
    out["in_process_training_s"] = round(in_process_seconds(cfg0, root), 2)

    ray.init(num_cpus=4, include_dashboard=True, dashboard_host="127.0.0.1")
    out["ray_logical_cpus"] = 4
    runs = {}
    per_trial = []
    mem = MemorySampler()
    mem.start()
    for executor, conc in [(e, c) for e in args.executors for c in args.concurrency]:
        key = f"{executor}/{conc}"
        cfg = search_config(root, data, f"{executor}-c{conc}", args.trials, args.steps, conc,
                            in_process=executor == "in_process")
        timing = Timing()
        t = time.perf_counter()
        run_tune(cfg, callbacks=[timing])
        wall = time.perf_counter() - t
        runs[key] = {"search_wall_s": round(wall, 1), "per_trial_s": round(wall / args.trials, 1)}
        for tid, res in timing.results.items():
            first_at, _ = res[0]
            steady = statistics.median(x for _, x in res[1:]) if len(res) > 1 else 0.0
            total = timing.end[tid] - timing.start[tid]
            startup = (first_at - timing.start[tid]) - steady
            teardown = timing.end[tid] - res[-1][0]
            per_trial.append({"run": key, "total_s": total, "startup_s": startup,
                              "training_s": total - startup - teardown, "teardown_s": teardown,
                              "iteration_s": steady})
    mem.stop.set()
    ray.shutdown()

    def med(key, rows):
        return round(statistics.median(r[key] for r in rows), 2)

    for key in runs:
        rows = [r for r in per_trial if r["run"] == key]
        runs[key].update({k: med(k, rows) for k in ("total_s", "startup_s", "training_s", "teardown_s", "iteration_s")})
        runs[key]["overhead_fraction"] = round((runs[key]["startup_s"] + runs[key]["teardown_s"]) / runs[key]["total_s"], 2)
    out["by_executor_and_max_concurrent_trials"] = runs
    if {"ray_train", "in_process"} <= set(args.executors):
        out["in_process_vs_ray_train"] = {
            str(c): {"search_wall_ratio": round(runs[f"in_process/{c}"]["search_wall_s"] / runs[f"ray_train/{c}"]["search_wall_s"], 2),
                     "startup_s": [runs[f"ray_train/{c}"]["startup_s"], runs[f"in_process/{c}"]["startup_s"]]}
            for c in args.concurrency}
    print(json.dumps(runs, indent=2), flush=True)
    one = [gib for n, gib in mem.samples if n == 1]
    per_trial_gib = max(one) if one else max((g / n for n, g in mem.samples), default=float("nan"))
    out["memory"] = {"rss_per_running_trial_gib": round(per_trial_gib, 2),
                     "peak_rss_gib": round(max((g for _, g in mem.samples), default=0), 2),
                     "peak_running_trials": max((n for n, _ in mem.samples), default=0)}
    avail = out["machine"]["mem_available_gib"]
    out["fit_here"] = {
        "by_memory": int(avail // per_trial_gib),
        "by_logical_cpus": int(4 // (1 + 0.01)),
        "by_physical_cores": os.cpu_count(),
        "note": "trials that fit = min over resources; past the physical cores they only time-share",
    }
    os.makedirs(os.path.dirname(RESULTS), exist_ok=True)
    with open(RESULTS, "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=2))
    import shutil

    shutil.rmtree(root, ignore_errors=True)  # ~0.3 GB of checkpoints per trial
    return 0


if __name__ == "__main__":
    sys.exit(main())
