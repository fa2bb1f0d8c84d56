"""Teacher frames/s: Ray Data with batching (2 actors) vs a plain per-frame loop, same shards.

Usage: python benchmarks/bench_teacher.py   -> benchmarks/results/bench_teacher.json
Also copies the stage times of the last quickstart run (demo_runs/quickstart_results.json).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write  # noqa: E402

H, W = 64, 192


def main() -> None:
    import torch

    from dasp.step import build_models
    from pipeline import checkpoint as ckpt_io
    from pipeline import storage
    from pipeline.config import JobConfig
    from pipeline.shards import ReaderConfig, decode_window, iter_tar_samples, read_manifest
    from pipeline.sources.synthetic import SyntheticConfig, generate_dataset
    from pipeline.teacher import TeacherConfig, load_teacher, run_teacher

    torch.set_num_threads(1)
    root = Path(tempfile.mkdtemp(prefix="bench-teacher-"))
    windows = str(root / "synthetic")
    generate_dataset(SyntheticConfig(height=H, width=W, num_train_day_sequences=4, num_train_night_sequences=0,
                                     num_val_sequences=0, num_test_sequences=0, frames_per_sequence=34,
                                     max_samples_per_shard=32, num_workers=0), windows, progress=False)
    job = JobConfig.model_validate({"stage": "day", "method": {"model": {"height": H, "width": W}}})
    torch.manual_seed(0)
    d, p, _ = build_models(job.method, with_discriminator=False)
    ckpt = str(ckpt_io.save(root / "teacher", step=0, job_config=job.model_dump(mode="json"), depth_net=d, pose_net=p))

    t0 = time.perf_counter()
    summary = run_teacher(TeacherConfig(windows_url=windows, checkpoint=ckpt, out_url=str(root / "priors"),
                                        concurrency=2, batch_size=16, tracking={"enabled": False}))
    ray_wall = time.perf_counter() - t0

    predictor = load_teacher(ckpt, device="cpu")
    frames = 0
    t0 = time.perf_counter()
    for shard in read_manifest(windows).select("train", "day"):
        for raw in iter_tar_samples(storage.join(windows, shard.name)):
            window = decode_window(raw, ReaderConfig())
            for f in range(window["frames"].shape[0]):
                predictor(window["frames"][f : f + 1])
                frames += 1
    loop_s = time.perf_counter() - t0
    res = {
        "size": [H, W],
        "ray_data_2_actors_batched": {"frames": summary["frames"],
                                      "frames_per_s_steady": summary["frames_per_s_steady"],
                                      "frames_per_s_with_startup": summary["frames_per_s"],
                                      "wall_s_including_ray_init": ray_wall},
        "per_frame_loop_1_process": {"frames": frames, "frames_per_s": frames / loop_s},
    }
    res["speedup_steady"] = summary["frames_per_s_steady"] / res["per_frame_loop_1_process"]["frames_per_s"]
    qs = Path(__file__).resolve().parents[1] / "demo_runs" / "quickstart_results.json"
    if qs.exists():
        res["quickstart_stage_seconds"] = json.loads(qs.read_text())["timings_s"]
    write("bench_teacher", res)


if __name__ == "__main__":
    main()
