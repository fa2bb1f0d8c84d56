"""A training step against this machine's own peak; writes benchmarks/results/bench_step.json.

For the night-baseline and the DASP step of ``jobs/configs/demo.yaml`` (global batch 8, frames
[-1, 0, 1], T = 3) at each ``--sizes``:

- **FLOPs per step**, forward and backward, counted by ``torch.utils.flop_counter.FlopCounterMode``
  (matmuls and convolutions; element-wise work is not counted, so the fraction of peak is an
  upper bound on how well the counted work runs);
- **the machine's peak** on the same threads: a 2048^3 fp32 matmul and a 3x3, 64-channel conv
  (forward) at the step's size;
- **achieved GFLOP/s** of the step and its fraction of each peak;
- **time per phase**: forward hooks on the depth net, the pose net, the discriminator, L_self
  (and the photometric term, SSIM + L1, inside it), step hooks on the optimisers; what is
  left of the step is the backward passes (G and D) and the glue;
- **layouts side by side**: 1 process x 2 threads at batch 8, against 2 DDP ranks (gloo) x 1
  thread at batch 4 each, the demo's; and the all-reduce of G's gradients between 2 ranks;
- **levers side by side** in one process: eager, ``channels_last`` nets, and with
  ``--compile`` ``torch.compile`` (inductor) of the depth and pose nets;
- **a summary per step and size** (``baseline_64x160``, ``dasp_64x160``, ...): the samples/s of
  every layout and lever, the best one's ``speedup`` over today's (the demo's 2 DDP ranks, eager),
  and ``fraction_of_peak``, the eager step's GFLOP/s over the higher measured peak
  (``best_fraction_of_peak``: the best layout's).

Every time is a median of ``--repeats`` after a warm-up step. An absolute time holds only for
this machine; the ratios are the result.

Usage: .venv/bin/python benchmarks/bench_step.py [--repeats 3] [--sizes 64x160,128x224] [--compile]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import common  # noqa: E402
from dasp.config import MethodConfig  # noqa: E402
from dasp.losses import PhotometricLoss, SelfSupervisedLoss  # noqa: E402
from dasp.step import build_models, build_optimizers, set_memory_format, training_step  # noqa: E402
from pipeline.config import load_job_config  # noqa: E402
from pipeline.train.stages import method_for_stage  # noqa: E402

DEMO = Path(__file__).resolve().parents[1] / "jobs" / "configs" / "demo.yaml"
GLOBAL_BATCH = 8


def stage_method(stage: str, height: int, width: int) -> MethodConfig:
    """The demo recipe's method for ``stage`` at ``height`` x ``width``, as the trainer builds it."""
    job = load_job_config(str(DEMO), [f"stage={stage}", f"method.model.height={height}",
                                      f"method.model.width={width}"])
    return method_for_stage(job)


def synthetic_batch(method: MethodConfig, batch: int, seed: int = 0) -> tuple[dict, torch.Tensor | None]:
    """Random frames, a plausible K, identity GT poses and (for DASP) random priors."""
    g = torch.Generator().manual_seed(seed)
    h, w, f = method.model.height, method.model.width, len(method.model.frame_ids)
    K = torch.tensor([[0.58 * w, 0, w / 2], [0, 1.92 * h, h / 2], [0, 0, 1.0]]).expand(batch, 3, 3).clone()
    data = {"frames": torch.rand(batch, f, 3, h, w, generator=g), "K": K,
            "pose_gt": torch.eye(4).expand(batch, f, 4, 4).clone()}
    prior = None
    if method.discriminator.enabled:
        prior = torch.rand(batch, method.discriminator.num_frames, 1, h, w, generator=g) * 20 + 1
    return data, prior


class Step:
    """The models, optimisers and inputs of one training step, callable as ``step()``."""

    def __init__(self, method: MethodConfig, batch: int, memory_format: str = "contiguous",
                 compile_nets: bool = False, wrap=None):
        torch.manual_seed(0)
        self.method = method
        self.depth_net, self.pose_net, self.discriminator = build_models(method)
        set_memory_format((self.depth_net, self.pose_net, self.discriminator), memory_format)
        for net in (self.depth_net, self.pose_net, self.discriminator):
            if net is not None:
                net.train()
        self.opt_g, self.opt_d = build_optimizers(self.depth_net, self.pose_net, self.discriminator, method)
        self.loss_fn = SelfSupervisedLoss(method.loss, method.model.min_depth, method.model.max_depth)
        self.nets = [self.depth_net, self.pose_net, self.discriminator]
        if wrap is not None:
            self.nets = [None if n is None else wrap(n) for n in self.nets]
        if compile_nets:
            self.nets[0], self.nets[1] = torch.compile(self.nets[0]), torch.compile(self.nets[1])
        self.batch, self.prior = synthetic_batch(method, batch)

    def __call__(self) -> dict:
        depth, pose, disc = self.nets
        return training_step(depth, pose, disc, self.opt_g, self.opt_d, self.batch, self.prior, self.method,
                             loss_fn=self.loss_fn, step=100)


def median_step_s(step: Step, repeats: int) -> float:
    """After one untimed step: the allocator, oneDNN's primitives, compilation."""
    return common.median_seconds(step, repeats)


def step_flops(step: Step) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step()
    return int(counter.get_total_flops())


def phase_times(step: Step, repeats: int) -> dict:
    """Median seconds per phase of one step, from forward hooks and optimiser step hooks."""
    spent: dict[str, float] = {}
    started: dict[int, float] = {}

    def timed(module: torch.nn.Module, name: str) -> list:
        def pre(mod, args):
            started[id(mod)] = time.perf_counter()

        def post(mod, args, out):
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - started.pop(id(mod))

        return [module.register_forward_pre_hook(pre), module.register_forward_hook(post)]

    def timed_optimizer(opt, name: str) -> list:
        return [opt.register_step_pre_hook(lambda o, a, k: started.__setitem__(id(o), time.perf_counter())),
                opt.register_step_post_hook(
                    lambda o, a, k: spent.__setitem__(name, spent.get(name, 0.0) + time.perf_counter()
                                                      - started.pop(id(o))))]

    photometric = next(m for m in step.loss_fn.modules() if isinstance(m, PhotometricLoss))
    handles = [*timed(step.depth_net, "depth_forward"), *timed(step.pose_net, "pose_forward"),
               *timed(step.loss_fn, "loss_self_forward"), *timed(photometric, "photometric_ssim_l1"),
               *timed_optimizer(step.opt_g, "optimizer_g")]
    if step.discriminator is not None:
        handles += [*timed(step.discriminator, "discriminator_forward"), *timed_optimizer(step.opt_d, "optimizer_d")]
    step()
    rows = []
    try:
        for _ in range(repeats):
            spent.clear()
            t0 = time.perf_counter()
            step()
            total = time.perf_counter() - t0
            forward_like = sum(v for k, v in spent.items() if k != "photometric_ssim_l1")
            rows.append({**spent, "backward_and_rest": total - forward_like, "step": total})
    finally:
        for h in handles:
            h.remove()
    return {k: common.median([r.get(k, 0.0) for r in rows]) for k in rows[0]}


def peak_gflops(threads: int, height: int, width: int, repeats: int) -> dict:
    torch.set_num_threads(threads)
    n = 2048
    a, b = torch.rand(n, n), torch.rand(n, n)
    conv = torch.nn.Conv2d(64, 64, 3, padding=1, bias=False)
    x = torch.rand(GLOBAL_BATCH, 64, height // 2, width // 2)

    def rate(fn, flops):
        return flops / common.median_seconds(fn, repeats) / 1e9

    with torch.no_grad():
        conv_flops = 2 * x.shape[0] * 64 * x.shape[2] * x.shape[3] * 64 * 9
        return {"matmul_2048_gflops": rate(lambda: a @ b, 2 * n**3),
                "conv3x3_64_gflops": rate(lambda: conv(x), conv_flops)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ddp_rank(rank: int, world: int, port: int, stage: str, height: int, width: int, repeats: int, queue) -> None:
    """One of the 2 DDP ranks (1 thread, batch 4): its median step, and an all-reduce of G's grads."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    torch.set_num_threads(1)
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        step = Step(stage_method(stage, height, width), GLOBAL_BATCH // world, wrap=DistributedDataParallel)
        step_s = median_step_s(step, repeats)
        grads = torch.zeros(sum(p.numel() for p in step.opt_g.param_groups[0]["params"]))
        times = []
        for _ in range(repeats + 1):
            dist.barrier()
            t0 = time.perf_counter()
            dist.all_reduce(grads)
            times.append(time.perf_counter() - t0)
        if rank == 0:
            queue.put({"step_s": step_s, "allreduce_g_s": common.median(times[1:]), "grad_mib": grads.numel() * 4 / 2**20})
    finally:
        dist.destroy_process_group()


def ddp_layout(stage: str, height: int, width: int, repeats: int) -> dict:
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    port = free_port()
    procs = [ctx.Process(target=ddp_rank, args=(r, 2, port, stage, height, width, repeats, queue)) for r in range(2)]
    for p in procs:
        p.start()
    result = queue.get(timeout=1800)
    for p in procs:
        p.join()
    return result


def bench_size(stage: str, height: int, width: int, threads: int, repeats: int, compile_nets: bool) -> dict:
    torch.set_num_threads(threads)
    method = stage_method(stage, height, width)
    eager = Step(method, GLOBAL_BATCH)
    flops = step_flops(eager)
    eager_s = median_step_s(eager, repeats)
    out = {"flops_per_step": flops, "gflop_per_step": flops / 1e9,
           "phases_s": phase_times(eager, repeats),
           "levers_s": {"eager": eager_s,
                        "channels_last": median_step_s(Step(method, GLOBAL_BATCH, "channels_last"), repeats)}}
    if compile_nets:
        t0 = time.perf_counter()
        compiled = Step(method, GLOBAL_BATCH, compile_nets=True)
        compiled()
        out["compile_first_step_s"] = time.perf_counter() - t0
        out["levers_s"]["compile"] = median_step_s(compiled, repeats)
    out["achieved_gflops"] = flops / eager_s / 1e9
    ddp = ddp_layout(stage, height, width, repeats)
    out["layouts"] = {
        f"1_process_x_{threads}_threads_batch_8": {"step_s": eager_s, "samples_per_s": GLOBAL_BATCH / eager_s},
        "2_ddp_ranks_x_1_thread_batch_4": {"step_s": ddp["step_s"], "samples_per_s": GLOBAL_BATCH / ddp["step_s"]},
    }
    out["allreduce_g_s"], out["grad_mib"] = ddp["allreduce_g_s"], ddp["grad_mib"]
    return out


# Top-level summary keys: ``baseline_64x160``, ``dasp_64x160``, ...
SHORT_NAMES = {"night_baseline": "baseline"}
# The demo's layout today (jobs/configs/demo.yaml: 2 Ray Train ranks of 1 thread, eager): the
# denominator of every speedup.
TODAY = "2_ddp_ranks_x_1_thread_batch_4"


def summary(row: dict, peak: dict) -> dict:
    """One step's headline figures: every layout's samples/s (a lever timed in one process of
    ``threads`` threads counts as a layout of its own), the best one and its speedup over today's,
    and the eager step's achieved GFLOP/s as a fraction of the higher of the two measured peaks."""
    layouts = {name: layout["samples_per_s"] for name, layout in row["layouts"].items()}
    one_process = next(name for name in layouts if name.startswith("1_process"))
    for lever, seconds in row["levers_s"].items():
        if lever != "eager":
            layouts[f"{one_process}_{lever}"] = GLOBAL_BATCH / seconds
    best = max(layouts, key=layouts.get)
    top = max(peak.values())
    fraction = row["achieved_gflops"] / top
    # The best layout can be the eager step itself (one process): the same timing, rounded
    # another way, came out an ulp under `fraction` (a failed run, 2026-12-24), hence the max.
    best_fraction = max(fraction, row["flops_per_step"] * layouts[best] / GLOBAL_BATCH / 1e9 / top)
    return {"samples_per_s": layouts, "today": TODAY, "best_layout": best,
            "speedup": layouts[best] / layouts[TODAY],
            "fraction_of_peak": fraction, "best_fraction_of_peak": best_fraction}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", default="64x160,128x224", help="HxW list, comma-separated")
    parser.add_argument("--stages", default="night_baseline,dasp")
    parser.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--compile", action="store_true", help="also time torch.compile of the nets")
    parser.add_argument("--name", default="bench_step", help="results/<name>.json")
    args = parser.parse_args(argv)

    results: dict = {"repeats": args.repeats, "threads": args.threads, "global_batch": GLOBAL_BATCH, "sizes": {}}
    for size in args.sizes.split(","):
        height, width = (int(v) for v in size.lower().split("x"))
        peak = peak_gflops(args.threads, height, width, args.repeats)
        entry = {"peak": peak}
        for stage in args.stages.split(","):
            print(f"[bench_step] {stage} at {height}x{width} ...", flush=True)
            row = bench_size(stage, height, width, args.threads, args.repeats, args.compile)
            row["fraction_of_matmul_peak"] = row["achieved_gflops"] / peak["matmul_2048_gflops"]
            row["fraction_of_conv_peak"] = row["achieved_gflops"] / peak["conv3x3_64_gflops"]
            entry[stage] = row
            phases = ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in row["phases_s"].items())
            print(f"[bench_step] {stage} {height}x{width}: {row['gflop_per_step']:.1f} GFLOP/step, "
                  f"{row['achieved_gflops']:.1f} GFLOP/s ({row['fraction_of_matmul_peak']:.0%} of the matmul peak "
                  f"{peak['matmul_2048_gflops']:.0f}); {phases}; levers "
                  + ", ".join(f"{k} {v:.2f} s" for k, v in row["levers_s"].items())
                  + "; layouts " + ", ".join(f"{k} {v['samples_per_s']:.2f} samples/s"
                                             for k, v in row["layouts"].items()), flush=True)
        results["sizes"][f"{height}x{width}"] = entry
        for stage in args.stages.split(","):
            results[f"{SHORT_NAMES.get(stage, stage)}_{height}x{width}"] = summary(entry[stage], entry["peak"])
    common.write(args.name, results)
    return results


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        main()
