"""Measured cost of the method on this machine; writes benchmarks/results/bench_method.json.

- the depth net's forward time (median) at 320x576, batch 1, on the CPU;
- ONNX Runtime versus eager on the same input, when onnxruntime imports;
- one full DASP training step (G + D) versus a night-only step at the same size and batch
  (``bench_training_steps``), when ``dasp.step`` imports.

Usage: .venv/bin/python benchmarks/bench_method.py [--threads N] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from benchmarks.common import median, timed_runs  # noqa: E402
from dasp.inference import export_onnx  # noqa: E402
from dasp.nets import DepthNet, PoseNet  # noqa: E402

RESULTS = os.path.join(HERE, "results", "bench_method.json")


def machine() -> dict:
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda_available": torch.cuda.is_available(),
    }
    try:
        import onnxruntime

        info["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        info["onnxruntime"] = None
    return info


def median_time(fn, repeats: int, warmup: int = 1) -> dict:
    times = timed_runs(fn, repeats, warmup)
    return {"median_s": median(times), "min_s": min(times), "repeats": repeats}


def bench_forward(results: dict, height: int, width: int, repeats: int) -> None:
    torch.manual_seed(0)
    net = DepthNet.create(18).eval()
    x = torch.rand(1, 3, height, width)

    def eager():
        with torch.no_grad():
            net(x)

    results["depth_forward"] = {
        "height": height,
        "width": width,
        "batch": 1,
        "resnet": 18,
        **median_time(eager, repeats),
    }
    try:
        import onnxruntime as ort
    except ImportError:
        results["onnx_vs_eager"] = {"skipped": "onnxruntime does not import"}
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(net, os.path.join(tmp, "depth.onnx"), height, width)
        opts = ort.SessionOptions()
        # Same thread count as torch, so the comparison is of the runtimes, not of parallelism.
        opts.intra_op_num_threads = torch.get_num_threads()
        session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        feed = {"image": x.numpy()}
        onnx_t = median_time(lambda: session.run(["disp"], feed), repeats)
    eager_t = results["depth_forward"]["median_s"]
    results["onnx_vs_eager"] = {
        "onnxruntime_median_s": onnx_t["median_s"],
        "eager_median_s": eager_t,
        "speedup": eager_t / onnx_t["median_s"],
    }


def bench_training_steps(
    results: dict, height: int = 128, width: int = 224, batch: int = 2, repeats: int = 3
) -> None:
    """One full DASP step (G + D, T = 3) versus a night-only (Monodepth2 + L_self) step."""
    try:
        from dasp.config import MethodConfig, ModelConfig
        from dasp.nets.discriminator import Discriminator
        from dasp.step import training_step
    except ImportError as exc:
        results["training_steps"] = {"skipped": f"dasp.step is not importable yet: {exc}"}
        return

    torch.manual_seed(0)
    model = ModelConfig(height=height, width=width)
    frames = torch.rand(batch, len(model.frame_ids), 3, height, width)
    K = torch.tensor(
        [[0.58 * width, 0, width / 2], [0, 1.92 * height, height / 2], [0, 0, 1.0]]
    ).expand(batch, 3, 3)
    batch_dict = {"frames": frames, "K": K.clone()}

    def step_fn(adversarial: bool):
        cfg = MethodConfig(model=model)
        cfg.discriminator.enabled = adversarial
        depth_net, pose_net = DepthNet.from_config(cfg.model), PoseNet.from_config(cfg.model)
        betas = (cfg.optim.beta1, cfg.optim.beta2)
        opt_g = torch.optim.Adam(
            list(depth_net.parameters()) + list(pose_net.parameters()),
            lr=cfg.optim.lr_peak,
            betas=betas,
        )
        disc = Discriminator(cfg.discriminator) if adversarial else None
        opt_d = (
            torch.optim.Adam(disc.parameters(), lr=cfg.optim.lr_d, betas=betas)
            if adversarial
            else None
        )
        prior = (
            torch.rand(batch, cfg.discriminator.num_frames, 1, height, width) * 20 + 1
            if adversarial
            else None
        )
        depth_net.train(), pose_net.train()
        return lambda: training_step(
            depth_net, pose_net, disc, opt_g, opt_d, batch_dict, prior, cfg
        )

    dasp_t = median_time(step_fn(True), repeats)
    night_t = median_time(step_fn(False), repeats)
    results["training_steps"] = {
        "height": height,
        "width": width,
        "batch": batch,
        "num_frames": 3,
        "dasp_step_median_s": dasp_t["median_s"],
        "night_only_step_median_s": night_t["median_s"],
        "ratio": dasp_t["median_s"] / night_t["median_s"],
        "target_ratio": 1.6,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--width", type=int, default=576)
    parser.add_argument("--step-height", type=int, default=128)
    parser.add_argument("--step-width", type=int, default=224)
    parser.add_argument("--step-batch", type=int, default=2)
    parser.add_argument("--output", default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    results = {"machine": machine()}
    bench_forward(results, args.height, args.width, args.repeats)
    bench_training_steps(
        results, args.step_height, args.step_width, args.step_batch, max(1, args.repeats // 2)
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
