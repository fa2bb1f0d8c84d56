"""Teacher job frames/s, side by side on the same shards, medians of ``--runs`` (default 3):

- ``ray``: the job as on a cluster, a Ray Data actor pool (2 actors, 1 torch thread each); the
  whole job counts Ray's start-up (Ray is shut down between runs), the steady rate does not;
- ``local``: ``executor: local``, batched, in this process (``torch_threads`` = all cores);
- ``loop``: the baseline, one frame per forward pass in one process (1 torch thread).

Usage: python benchmarks/bench_teacher.py [--runs 3]   -> benchmarks/results/bench_teacher.json
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import median, write  # noqa: E402

H, W = 64, 192


def per_frame_loop(ckpt: str, windows: str) -> float:
    """Frames/s of the baseline: one frame per forward pass, one thread."""
    import torch

    from pipeline import storage
    from pipeline.shards import ReaderConfig, decode_window, iter_tar_samples, read_manifest
    from pipeline.teacher.job import load_teacher

    torch.set_num_threads(1)
    predictor = load_teacher(ckpt, device="cpu")
    frames = 0
    t0 = time.perf_counter()
    for shard in read_manifest(windows).select("train", "day"):
        for raw in iter_tar_samples(storage.join(windows, shard.name)):
            window = decode_window(raw, ReaderConfig())
            for f in range(window["frames"].shape[0]):
                predictor(window["frames"][f : f + 1])
                frames += 1
    return frames / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()

    import ray
    import torch

    from dasp.step import build_models
    from pipeline import checkpoint as ckpt_io
    from pipeline.config import JobConfig
    from pipeline.sources.synthetic import SyntheticConfig, generate_dataset
    from pipeline.teacher.config import TeacherConfig
    from pipeline.teacher.job import run_teacher

    root = Path(tempfile.mkdtemp(prefix="bench-teacher-"))
    windows = str(root / "synthetic")
    generate_dataset(SyntheticConfig(height=H, width=W, num_train_day_sequences=4, num_train_night_sequences=0,
                                     num_val_sequences=0, num_test_sequences=0, frames_per_sequence=34,
                                     max_samples_per_shard=32, num_workers=0), windows, progress=False)
    job = JobConfig.model_validate({"stage": "day", "method": {"model": {"height": H, "width": W}}})
    torch.manual_seed(0)
    d, p, _ = build_models(job.method, with_discriminator=False)
    ckpt = str(ckpt_io.save(root / "teacher", step=0, job_config=job.model_dump(mode="json"), depth_net=d, pose_net=p))
    cores = os.cpu_count() or 1

    rows: dict[str, list[dict]] = {"ray": [], "local": [], "loop": []}
    for run in range(args.runs):
        for executor in ("ray", "local"):
            out = root / f"priors-{executor}-{run}"
            cfg = TeacherConfig(windows_url=windows, checkpoint=ckpt, out_url=str(out), executor=executor,
                                concurrency=2, batch_size=16, torch_threads=1 if executor == "ray" else cores,
                                tracking={"enabled": False})
            t0 = time.perf_counter()
            summary = run_teacher(cfg)
            wall = time.perf_counter() - t0
            if ray.is_initialized():
                ray.shutdown()  # the next ray run pays the start-up again, as a job does
            rows[executor].append({"frames": summary["frames"], "whole_job_frames_per_s": summary["frames"] / wall,
                                   "steady_frames_per_s": summary["frames_per_s_steady"], "wall_s": wall})
            shutil.rmtree(out, ignore_errors=True)
        rows["loop"].append({"whole_job_frames_per_s": per_frame_loop(ckpt, windows)})
        torch.set_num_threads(cores)
        print(f"run {run + 1}/{args.runs}: " + ", ".join(
            f"{k} {v[-1]['whole_job_frames_per_s']:.1f} frames/s" for k, v in rows.items()), flush=True)

    def med(executor: str, key: str) -> float:
        return round(median(r[key] for r in rows[executor]), 2)

    loop = med("loop", "whole_job_frames_per_s")
    res = {
        "size": [H, W],
        "frames_per_job": rows["ray"][0]["frames"],
        "runs": args.runs,
        "ray_data_2_actors_batched": {"whole_job_frames_per_s": med("ray", "whole_job_frames_per_s"),
                                      "steady_frames_per_s": med("ray", "steady_frames_per_s"),
                                      "wall_s": med("ray", "wall_s")},
        "local_executor_batched": {"whole_job_frames_per_s": med("local", "whole_job_frames_per_s"),
                                   "steady_frames_per_s": med("local", "steady_frames_per_s"),
                                   "wall_s": med("local", "wall_s"), "torch_threads": cores},
        "per_frame_loop_1_thread": {"frames_per_s": loop},
        "all_runs": rows,
    }
    res["vs_loop"] = {
        "ray_whole_job": round(res["ray_data_2_actors_batched"]["whole_job_frames_per_s"] / loop, 2),
        "ray_steady": round(res["ray_data_2_actors_batched"]["steady_frames_per_s"] / loop, 2),
        "local_whole_job": round(res["local_executor_batched"]["whole_job_frames_per_s"] / loop, 2),
    }
    write("bench_teacher", res)
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
