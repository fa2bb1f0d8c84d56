"""`dasp predict` throughput: frames/s in-process and on Ray Data (2 actors), at the demo's
64x160 and the paper-like 192x640, side by side in one run, medians of 3 (after a warm-up).

A random-weight ResNet-18 depth net of each size (the weights do not change the cost), 32 PNG
frames of that size, depth written as .npy plus the preview. On a CPU the figures hold for this
machine only; bench_gpu.py is where an absolute time means something.

    python benchmarks/bench_predict.py [--frames 32] [--repeats 3]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import median, write  # noqa: E402


def _checkpoint(folder: Path, height: int, width: int) -> str:
    import torch

    from dasp.config import MethodConfig
    from dasp.step import build_models
    from pipeline import checkpoint as ckpt_io
    from pipeline.config import JobConfig

    job = JobConfig.model_validate({"stage": "day", "method": {"model": {"height": height, "width": width}}})
    torch.manual_seed(0)
    depth_net, pose_net, _ = build_models(MethodConfig.model_validate(job.method.model_dump()), with_discriminator=False)
    return str(ckpt_io.save(folder, ckpt_io.Parts(depth_net, pose_net), step=0,
                            job_config=job.model_dump(mode="json")))


def _frames(folder: Path, count: int, height: int, width: int) -> None:
    import numpy as np
    from PIL import Image

    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(count):
        Image.fromarray((rng.random((height, width, 3)) * 255).astype(np.uint8)).save(folder / f"f{i:04d}.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import ray
    import torch

    from dasp.inference import DepthPredictor
    from pipeline.predict import PredictOptions, list_inputs, model_identity, run_predict

    torch.set_num_threads(2)
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench-predict-") as tmp:
        tmp = Path(tmp)
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            for height, width in [(64, 160), (192, 640)]:
                ckpt = _checkpoint(tmp / f"ckpt{height}", height, width)
                _frames(tmp / f"in{height}", args.frames, height, width)
                root, inputs = list_inputs(str(tmp / f"in{height}"))
                predictor = DepthPredictor.load(ckpt, device="cpu")
                model_id = model_identity(ckpt, ckpt)
                row = {}
                for label, opts in [("in_process", PredictOptions(fmt="npy", progress=False)),
                                    ("ray_data_2_actors", PredictOptions(fmt="npy", progress=False, ray=True,
                                                                         actors=2))]:
                    times = []
                    for i in range(args.repeats + 1):  # the first is a warm-up (Ray's actor start-up in it)
                        out = tmp / f"out{height}-{label}-{i}"
                        t0 = time.perf_counter()
                        run_predict(predictor, ckpt, model_id, inputs, root, str(out), opts)
                        times.append(time.perf_counter() - t0)
                        shutil.rmtree(out)
                    row[label] = {"frames_per_s": round(args.frames / median(times[1:]), 2),
                                  "median_s": round(median(times[1:]), 3), "runs_s": [round(t, 3) for t in times[1:]]}
                    print(f"{height}x{width} {label}: {row[label]['frames_per_s']} frames/s", flush=True)
                results[f"{height}x{width}"] = row
        finally:
            ray.shutdown()
    write("bench_predict", {"frames": args.frames, "repeats": args.repeats, "torch_threads": 2,
                            "note": "frames/s of dasp predict (read PNG, predict, write .npy + preview), "
                                    "batch 8 in-process; Ray Data: 2 actors of 1 CPU, a new actor pool each run",
                            "results": results})


if __name__ == "__main__":
    main()
