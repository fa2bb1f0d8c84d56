"""GPU benchmark: depth inference and training steps at the paper's size; writes
``benchmarks/results/bench_gpu.json`` with the device's name.

- **Inference** of the depth net at 320x576 (RobotCar's run size), batch 1 and 8, in each mode:
  ``eager`` (fp32), ``bf16`` (autocast), ``compile`` (``torch.compile``), ``cuda_graph``
  (a captured CUDA graph of the eager fp32 forward) and ``onnxruntime`` (the exported model on
  ONNX Runtime's TensorRT or CUDA provider, whichever loads first). Frames per second are
  batch / the median of the timed repeats, after warm-up.
- **Training steps** (``dasp.step.training_step``) at 320x576, batch 8: the full DASP step
  (G + D, T = 3) and the night-only baseline step, with bf16 autocast on a GPU, in samples/s.
- **Peak GPU memory** of each (``torch.cuda.max_memory_allocated``, reset before each).
- **JPEG frame decode** of one training batch's frames (batch x 3 frames, q95): TorchCodec on
  one CPU thread, frame by frame, as the shard reader does, against TorchCodec's batched
  ``decode_jpeg(device="cuda")``, in frames/s: whether decoding on the GPU is worth building.

A mode that cannot run here is recorded with the reason (``"skipped": ...``), never silently
dropped; on a CPU the CUDA-only modes are skipped, which is how the test exercises the script
(``--tiny``: 64x96, batch 1 and 2, 2 repeats). The paper reports 163.9 fps on an RTX 3090.

Usage::

    .venv/bin/python benchmarks/bench_gpu.py                 # the paper's size, on cuda if present
    .venv/bin/python benchmarks/bench_gpu.py --tiny --output /tmp/gpu.json
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, median  # noqa: E402
from dasp.config import MethodConfig  # noqa: E402
from dasp.step import build_models, build_optimizers, training_step  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "bench_gpu.json"
INFERENCE_MODES = ("eager", "bf16", "compile", "cuda_graph", "onnxruntime")
PAPER_FPS_RTX3090 = 163.9


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mib(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None


def timed(fn, device: torch.device, warmup: int, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return median(times)


def inference_fn(mode: str, depth_net: torch.nn.Module, images: torch.Tensor, device: torch.device):
    """A no-argument callable running the depth net on ``images`` in ``mode``, or a skip reason."""
    if mode == "eager":
        return lambda: depth_net(images)[0]
    if mode == "bf16":
        if device.type != "cuda":
            return "bf16 autocast is measured on CUDA only"
        return lambda: _bf16(depth_net, images, device)
    if mode == "compile":
        if device.type != "cuda":
            return "torch.compile is measured on CUDA only (CPU inductor compiles for minutes here)"
        compiled = torch.compile(depth_net)
        return lambda: compiled(images)[0]
    if mode == "cuda_graph":
        if device.type != "cuda":
            return "CUDA graphs need a CUDA device"
        return _cuda_graph(depth_net, images, device)
    if mode == "onnxruntime":
        return _onnxruntime(depth_net, images, device)
    raise ValueError(f"unknown mode {mode!r}; choose from {INFERENCE_MODES}")


def _bf16(depth_net, images, device):
    with torch.autocast(device.type, dtype=torch.bfloat16):
        return depth_net(images)[0]


def _cuda_graph(depth_net, images, device):
    static_in = images.clone()
    stream = torch.cuda.Stream(device)
    stream.wait_stream(torch.cuda.current_stream(device))
    with torch.cuda.stream(stream):  # warm-up on a side stream, as CUDA graph capture requires
        for _ in range(3):
            depth_net(static_in)
    torch.cuda.current_stream(device).wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        static_out = depth_net(static_in)[0]

    def replay():
        graph.replay()
        return static_out

    return replay


def _onnxruntime(depth_net, images, device):
    try:
        import onnxruntime as ort
    except ImportError as err:
        return f"onnxruntime does not import: {err}"
    from dasp.inference import export_onnx

    wanted = ["TensorrtExecutionProvider", "CUDAExecutionProvider"] if device.type == "cuda" else []
    wanted.append("CPUExecutionProvider")
    providers = [p for p in wanted if p in ort.get_available_providers()]
    folder = tempfile.mkdtemp(prefix="bench_gpu_")
    path = Path(folder) / "depth.onnx"
    try:
        export_onnx(depth_net.cpu(), str(path), images.shape[-2], images.shape[-1])
        depth_net.to(device)
        session = ort.InferenceSession(str(path), providers=providers)  # holds the model in memory
    except Exception as err:  # noqa: BLE001 - a provider that fails to load is a result, not a crash
        return f"onnxruntime session failed with {providers}: {err}"
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    name = session.get_inputs()[0].name
    host = images.cpu().numpy()  # the exported batch axis is dynamic
    fn = lambda: session.run(None, {name: host})  # noqa: E731
    fn.provider = session.get_providers()[0]
    return fn


def bench_inference(depth_net, height: int, width: int, batches: list[int], modes: list[str],
                    device: torch.device, warmup: int, repeats: int) -> list[dict]:
    rows = []
    depth_net.eval()
    for batch in batches:
        images = torch.rand(batch, 3, height, width, device=device)
        for mode in modes:
            row = {"mode": mode, "batch": batch, "height": height, "width": width}
            with torch.inference_mode(mode not in ("cuda_graph", "compile")):
                try:
                    fn = inference_fn(mode, depth_net, images, device)
                    if isinstance(fn, str):
                        row["skipped"] = fn
                    else:
                        _reset_peak(device)
                        seconds = timed(fn, device, warmup, repeats)
                        row |= {"median_s": seconds, "fps": batch / seconds, "peak_mib": _peak_mib(device)}
                        if hasattr(fn, "provider"):
                            row["provider"] = fn.provider
                except Exception as err:  # noqa: BLE001 - record why a mode failed, measure the others
                    row["skipped"] = f"failed: {type(err).__name__}: {err}"
            rows.append(row)
            print(f"  inference {mode:12s} batch {batch}: "
                  + (f"{row['fps']:.1f} fps" if "fps" in row else f"skipped ({row['skipped']})"), flush=True)
    return rows


def training_row(stage: str, adversarial: bool, height: int, width: int, batch: int, device: torch.device,
                 warmup: int, repeats: int) -> dict:
    """One stage's training step, timed: bf16 autocast on CUDA (fp32 on a CPU)."""
    cfg = MethodConfig.model_validate({"model": {"height": height, "width": width}})
    torch.manual_seed(0)
    depth_net, pose_net, disc = build_models(cfg, with_discriminator=adversarial)
    depth_net, pose_net = depth_net.to(device).train(), pose_net.to(device).train()
    disc = disc.to(device) if disc is not None else None
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    k = torch.tensor([[0.58 * width, 0, width / 2], [0, 1.92 * height, height / 2], [0, 0, 1.0]])
    batch_dict = {"frames": torch.rand(batch, len(cfg.model.frame_ids), 3, height, width, device=device),
                  "K": k.expand(batch, 3, 3).clone().to(device)}
    prior = (torch.rand(batch, cfg.discriminator.num_frames, 1, height, width, device=device) * 20 + 1
             if adversarial else None)
    amp = device.type == "cuda"

    def step():
        autocast = torch.autocast(device.type, dtype=torch.bfloat16) if amp else None
        return training_step(depth_net, pose_net, disc, opt_g, opt_d, batch_dict, prior, cfg, autocast=autocast)

    _reset_peak(device)
    seconds = timed(step, device, warmup, repeats)
    print(f"  training {stage:15s} batch {batch}: {batch / seconds:.2f} samples/s", flush=True)
    return {"stage": stage, "batch": batch, "height": height, "width": width,
            "precision": "bf16 autocast" if amp else "fp32", "median_s": seconds,
            "samples_per_s": batch / seconds, "peak_mib": _peak_mib(device)}


def bench_training(height: int, width: int, batch: int, device: torch.device, warmup: int,
                   repeats: int) -> dict:
    """The full DASP step (G + D, T = 3) against the night-only step, side by side."""
    dasp = training_row("dasp", True, height, width, batch, device, warmup, repeats)
    night = training_row("night_baseline", False, height, width, batch, device, warmup, repeats)
    return {"steps": [dasp, night], "dasp_vs_night_step": dasp["median_s"] / night["median_s"]}


def _jpeg_frames(n: int, height: int, width: int) -> list[bytes]:
    """``n`` camera-like JPEGs (smooth gradients and noise, q95), as the converters write them."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    frames = []
    for i in range(n):
        img = 127 + 80 * np.sin(xx / (17 + i) + yy / 29)[..., None] + rng.normal(0, 6, (height, width, 3))
        frames.append(cv2.imencode(".jpg", np.clip(img, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
    return frames


def bench_decode(height: int, width: int, batch: int, device: torch.device, warmup: int, repeats: int) -> list[dict]:
    """A batch's JPEG frames decoded on one CPU thread (the reader's way) and on the GPU."""
    from torchcodec.decoders import decode_jpeg

    frames = _jpeg_frames(3 * batch, height, width)
    tensors = [torch.frombuffer(bytearray(f), dtype=torch.uint8) for f in frames]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cpu_s = timed(lambda: [decode_jpeg(t) for t in tensors], torch.device("cpu"), warmup, repeats)
    finally:
        torch.set_num_threads(threads)
    rows = [{"where": "cpu, 1 thread, frame by frame", "frames": len(frames), "height": height, "width": width,
             "median_s": cpu_s, "frames_per_s": len(frames) / cpu_s}]
    gpu = {"where": f"{device}, batched decode_jpeg", "frames": len(frames), "height": height, "width": width}
    if device.type != "cuda":
        gpu["skipped"] = "GPU decoding needs a CUDA device"
    else:
        try:
            _reset_peak(device)
            gpu_s = timed(lambda: decode_jpeg(tensors, device=device), device, warmup, repeats)
            gpu |= {"median_s": gpu_s, "frames_per_s": len(frames) / gpu_s, "peak_mib": _peak_mib(device),
                    "vs_one_cpu_core": cpu_s / gpu_s}
        except Exception as err:  # noqa: BLE001 - a decoder that fails here is a result
            gpu["skipped"] = f"failed: {type(err).__name__}: {err}"
    rows.append(gpu)
    for row in rows:
        print(f"  decode {row['where']:32s}: "
              + (f"{row['frames_per_s']:.0f} frames/s" if "frames_per_s" in row else f"skipped ({row['skipped']})"),
              flush=True)
    return rows


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--tiny", action="store_true", help="64x96, batches 1 and 2, 2 repeats: the CPU test size.")
    p.add_argument("--modes", nargs="+", default=list(INFERENCE_MODES), choices=INFERENCE_MODES)
    p.add_argument("--repeats", type=int, default=None, help="Timed repeats (default 20; 2 with --tiny).")
    p.add_argument("--output", default=str(RESULTS))
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if args.tiny:
        height, width, batches, train_batch, repeats, warmup = 64, 96, [1, 2], 2, 2, 1
    else:
        height, width, batches, train_batch, repeats, warmup = 320, 576, [1, 8], 8, 20, 5
    repeats = args.repeats or repeats
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    cfg = MethodConfig.model_validate({"model": {"height": height, "width": width}})
    torch.manual_seed(0)
    depth_net = build_models(cfg, with_discriminator=False)[0].to(device)
    print(f"bench_gpu on {device} ({torch.cuda.get_device_name(device) if device.type == 'cuda' else 'cpu'})",
          flush=True)
    results = {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "paper_fps_rtx3090": PAPER_FPS_RTX3090,
        "inference": bench_inference(depth_net, height, width, batches, args.modes, device, warmup, repeats),
        "training": bench_training(height, width, train_batch, device, warmup=max(1, warmup // 2),
                                   repeats=max(2, repeats // 4)),
        "jpeg_decode": bench_decode(height, width, train_batch, device, warmup, repeats),
    }
    payload = {"machine": machine(), **results}
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(payload, indent=2))
    print(f"wrote {out}")
    return payload


if __name__ == "__main__":
    main()
