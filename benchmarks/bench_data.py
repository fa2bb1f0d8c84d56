"""Data benchmark: render speed, read throughput (local disk vs S3 side by side, and a plain
PNG-folder Dataset as the Monodepth2-style peer), and peak RSS while streaming.

    .venv/bin/python benchmarks/bench_data.py [--samples 256] [--height 96] [--width 320]

Writes benchmarks/results/bench_data.json. S3 is moto's server as a subprocess on loopback
(the same one the tests use). Throughput is decoded samples per second (3 frames each, to
float tensors, plus K and depth), one reader process, median of --repeats passes, over
shards of 64 samples: for the whole pass, and steady (from the first batch on). The
reader's own CPU time per sample is reported beside it, and moto's server's: on these 2
cores the server takes CPU from the reader, which a remote store does not. So local and S3
are also measured side by side with the reader pinned to one core and the server to another
(``store_off_core``), which is a cluster's situation: the S3 client's cost stays on the reader's core.
Peak RSS is measured in a fresh subprocess (resource.getrusage) streaming a dataset and one
10x larger; streaming must keep it flat.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import io
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402

from benchmarks.common import process_cpu_s  # noqa: E402

FRAME_IDS = [-1, 0, 1]


def machine() -> dict:
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
    }
    for pkg in ("webdataset", "fsspec", "s3fs", "moto"):
        try:
            info[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    try:
        with open("/proc/cpuinfo") as f:
            info["cpu"] = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
        with open("/proc/meminfo") as f:
            kb = int(next(line.split()[1] for line in f if line.startswith("MemTotal")))
            info["ram_gb"] = round(kb / 2**20, 1)
    except (OSError, StopIteration):
        pass
    info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return info


def _frames(rng, h, w):
    """Smooth texture + noise: compresses like a camera frame, not like white noise."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    base = []
    for _ in FRAME_IDS:
        fx, fy, ph = rng.uniform(0.01, 0.08, 2).tolist() + [rng.uniform(0, 6.28)]
        img = 0.5 + 0.3 * np.sin(xx * fx + ph)[..., None] * np.cos(yy * fy)[..., None] * rng.uniform(0.5, 1, 3)
        img += rng.normal(0, 0.03, (h, w, 3))
        base.append((np.clip(img, 0, 1) * 255).astype(np.uint8))
    return base


def _png(arr):
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def make_samples(n, h, w, seed=0):
    rng = np.random.default_rng(seed)
    K = [[0.58 * w, 0.0, w / 2], [0.0, 1.92 * h, h / 2], [0.0, 0.0, 1.0]]
    for i in range(n):
        frames = _frames(rng, h, w)
        yield {
            "__key__": f"bench/seq{i // 100:04d}/{i:09d}",
            "json": {"schema_version": 1, "dataset": "bench", "split": "test", "domain": "night",
                     "sequence": f"seq{i // 100:04d}", "frame_ids": FRAME_IDS,
                     "timestamps": [i + f / 16 for f in FRAME_IDS], "K": K, "image_size": [h, w]},
            **{f"frame{f}.png": _png(a) for f, a in zip(FRAME_IDS, frames, strict=True)},
            "depth.npy": (rng.random((h, w), dtype=np.float32) * 80).astype(np.float32),
        }


def write_dataset(url, samples, per_shard=64):  # 64: several shards, so shard boundaries count
    from pipeline.shards import ShardWriter

    with ShardWriter(url, "windows", {"bench": True}, max_samples_per_shard=per_shard, overwrite=True) as w:
        for s in samples:
            w.write(s, "test", "night")


def write_png_folder(root, samples):
    """Monodepth2 layout: <root>/<seq>/<frame>_<id>.png, K and depth beside them, a file list."""
    lines = []
    for s in samples:
        _, seq, idx = s["__key__"].split("/")
        os.makedirs(os.path.join(root, seq), exist_ok=True)
        for f in FRAME_IDS:
            with open(os.path.join(root, seq, f"{idx}_{f}.png"), "wb") as fh:
                fh.write(s[f"frame{f}.png"])
        np.save(os.path.join(root, seq, f"{idx}_depth.npy"), s["depth.npy"])
        np.save(os.path.join(root, seq, f"{idx}_K.npy"), np.asarray(s["json"]["K"], np.float32))
        lines.append(f"{seq} {idx}")
    with open(os.path.join(root, "files.txt"), "w") as fh:
        fh.write("\n".join(lines))


class PngFolderDataset(torch.utils.data.Dataset):
    """The peer: Monodepth2-style map-style Dataset over PNG files on disk."""

    def __init__(self, root):
        self.root = root
        with open(os.path.join(root, "files.txt")) as fh:
            self.items = [line.split() for line in fh if line.strip()]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        seq, idx = self.items[i]
        frames = []
        for f in FRAME_IDS:
            with Image.open(os.path.join(self.root, seq, f"{idx}_{f}.png")) as img:
                frames.append(torch.from_numpy(np.asarray(img.convert("RGB"))).permute(2, 0, 1).float() / 255)
        return {
            "frames": torch.stack(frames),
            "K": torch.from_numpy(np.load(os.path.join(self.root, seq, f"{idx}_K.npy"))),
            "depth": torch.from_numpy(np.load(os.path.join(self.root, seq, f"{idx}_depth.npy")))[None],
        }


def time_pass(make_iter, n_expected):
    return timed_pass(make_iter, n_expected)["whole"]


def pin_this_process(cpus: set[int]) -> set[int]:
    """Pin every thread of this process (the s3fs loop and prefetch threads included) to
    ``cpus``; returns the mask it had."""
    before = os.sched_getaffinity(0)
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except (ProcessLookupError, OSError):  # a thread that has just ended
            pass
    return before


def timed_pass(make_iter, n_expected, server_pid: int | None = None) -> dict:
    """One pass: samples/s for the whole pass and from the first batch on, this process's
    CPU ms per sample (all its threads) and, given its pid, the store's server's."""
    server0 = process_cpu_s(server_pid) if server_pid else 0.0
    cpu0, t0 = time.process_time(), time.perf_counter()
    n, first, t1 = 0, 0, None
    for batch in make_iter():
        n += batch["frames"].shape[0]
        if t1 is None:
            first, t1 = n, time.perf_counter()
    dt = time.perf_counter() - t0
    assert n == n_expected, (n, n_expected)
    return {"whole": n / dt, "steady": (n - first) / (time.perf_counter() - t1),
            "cpu_ms": 1000 * (time.process_time() - cpu0) / n,
            "server_cpu_ms": 1000 * (process_cpu_s(server_pid) - server0) / n if server_pid else 0.0}


def store_off_core(local, s3, n: int, server_pid: int, repeats: int) -> dict:
    """Local vs S3 with the reader (all its threads) pinned to one core and moto's server to
    another: as on a cluster, where the store's CPU is not the loader's. The S3 client's own
    cost (s3fs, aiohttp, the prefetch thread) stays on the reader's core."""
    cpus = sorted(os.sched_getaffinity(0))
    reader_cpu, server_cpu = {cpus[0]}, {cpus[1]}
    server_before = os.sched_getaffinity(server_pid)
    before = pin_this_process(reader_cpu)
    os.sched_setaffinity(server_pid, server_cpu)
    try:
        runs = {"local": [], "s3": []}
        for _ in range(repeats):  # interleaved
            runs["local"].append(timed_pass(local, n))
            runs["s3"].append(timed_pass(s3, n, server_pid))
    finally:
        pin_this_process(before)
        os.sched_setaffinity(server_pid, server_before)
    med = {k: {m: statistics.median(r[m] for r in v) for m in ("whole", "steady", "cpu_ms")}
           for k, v in runs.items()}
    return {"reader_cpu": sorted(reader_cpu), "server_cpu": sorted(server_cpu),
            **{f"{k}_median": round(v["whole"], 1) for k, v in med.items()},
            **{f"{k}_steady_median": round(v["steady"], 1) for k, v in med.items()},
            **{f"{k}_cpu_ms_per_sample": round(v["cpu_ms"], 2) for k, v in med.items()},
            **{f"{k}_runs": [round(x["whole"], 1) for x in v] for k, v in runs.items()},
            "s3_over_local": round(med["s3"]["whole"] / med["local"]["whole"], 3),
            "s3_over_local_steady": round(med["s3"]["steady"] / med["local"]["steady"], 3)}


def rss_child(url: str) -> None:
    """(subprocess) stream every sample of url; print peak RSS in MiB and the count."""
    from pipeline.shards import eval_loader

    torch.set_num_threads(1)
    baseline = _vm_kib("VmRSS")  # after imports, before streaming
    n = 0
    for batch in eval_loader(url, "test", 0, 1, batch_size=8):
        n += batch["frames"].shape[0]
    print(json.dumps({"peak_rss_mib": round(_vm_kib("VmHWM") / 1024, 1),
                      "baseline_rss_mib": round(baseline / 1024, 1), "samples": n}))


def _vm_kib(field: str) -> int:
    """VmHWM (peak) / VmRSS of this process. Unlike ru_maxrss, VmHWM starts afresh at exec,
    so the parent's size does not leak into the child's number."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def measure_rss(url: str, env) -> dict:
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--rss-child", url],
                         capture_output=True, text=True, env=env, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def paper_size_per_core(tmp: str, frames: int, repeats: int, batch_size: int) -> dict:
    """Loader capacity at the paper's size: 3-frame windows at 320x576 from rendered synthetic
    frames, stored as PNG and as JPEG (q95), read by one process with one torch thread (one
    core), median of ``repeats`` passes; plus the decode time of one frame by each library."""
    import cv2
    import torchvision.io as tvio
    from torchcodec.decoders import decode_image

    from pipeline.shards import ShardWriter, eval_loader
    from pipeline.shards.samples import WindowFrames, WindowPlace, window_sample
    from pipeline.sources.synthetic_config import SyntheticConfig
    from pipeline.sources.synthetic_render import render_sequence

    h, w = 320, 576
    seq = render_sequence(SyntheticConfig(height=h, width=w, frames_per_sequence=frames), 0, "night", split="test")
    encoders = {"png": lambda bgr: cv2.imencode(".png", bgr)[1].tobytes(),
                "jpeg": lambda bgr: cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()}
    out: dict = {"height": h, "width": w, "frames_per_sample": 3, "reader": "eval_loader, 1 process, 1 torch thread"}
    for fmt, encode in encoders.items():
        enc = [encode(cv2.cvtColor(f, cv2.COLOR_RGB2BGR)) for f in seq.frames]
        url = os.path.join(tmp, f"paper-{fmt}")
        with ShardWriter(url, "windows", {}, max_samples_per_shard=16) as writer:
            for i in range(1, frames - 1):
                frames = WindowFrames(FRAME_IDS, [i - 1, i, i + 1], enc[i - 1 : i + 2], "png" if fmt == "png" else "jpg")
                writer.write(window_sample(WindowPlace("synthetic", "s", "test", "night"), frames, K=seq.K,
                                           image_size=(h, w), depth=seq.depths[i]), "test", "night")
        n = frames - 2
        make = lambda u=url: eval_loader(u, "test", 0, 1, batch_size=batch_size)  # noqa: E731
        time_pass(make, n)
        rates = [time_pass(make, n) for _ in range(repeats)]
        data = enc[frames // 2]

        def per_frame_ms(fn, data=data):
            ts = []
            for _ in range(20):
                t0 = time.perf_counter()
                fn(data)
                ts.append(time.perf_counter() - t0)
            return round(1000 * statistics.median(ts), 2)

        out[fmt] = {
            "samples_per_s_per_core": round(statistics.median(rates), 1), "runs": [round(r, 1) for r in rates],
            "mib_per_frame": round(sum(len(e) for e in enc) / len(enc) / 2**20, 3),
            "decode_ms_per_frame": {
                "torchcodec (the reader)": per_frame_ms(lambda d: decode_image(d, mode="RGB")),
                "PIL": per_frame_ms(lambda d: np.asarray(Image.open(io.BytesIO(d)).convert("RGB"))),
                "cv2": per_frame_ms(lambda d: cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR)),
                "torchvision.io": per_frame_ms(lambda d: tvio.decode_image(torch.frombuffer(bytearray(d), dtype=torch.uint8))),
            },
        }
    gpu = os.path.join(ROOT, "benchmarks", "results", "bench_gpu.json")
    gpu_rate = None
    if os.path.exists(gpu):
        g = json.load(open(gpu))
        if g.get("device_name"):  # measured on a GPU, not the CPU test size
            gpu_rate = next((s["samples_per_s"] for s in g["training"]["steps"] if s["stage"] == "dasp"), None)
    out["gpu_dasp_samples_per_s"] = gpu_rate
    out["cores_per_gpu"] = ({fmt: round(gpu_rate / out[fmt]["samples_per_s_per_core"], 1) for fmt in encoders}
                            if gpu_rate else "needs benchmarks/results/bench_gpu.json from a GPU")
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "bench_data.json"))
    ap.add_argument("--paper-frames", type=int, default=34, help="rendered 320x576 frames (windows + 2)")
    ap.add_argument("--only-paper-size", action="store_true", help="measure only the 320x576 section")
    ap.add_argument("--rss-child")
    args = ap.parse_args()
    if args.rss_child:
        rss_child(args.rss_child)
        return 0

    torch.set_num_threads(1)
    from pipeline.shards import eval_loader
    from tests.fixtures.s3 import start_moto_server, stop_moto_server

    result: dict = {"machine": machine(), "config": vars(args).copy()}
    result["config"].pop("rss_child")

    # render speed
    try:
        from pipeline.sources.synthetic_render import render_speed
    except ImportError:
        render_speed = None
    if render_speed is not None:
        fps = [render_speed(args.height, args.width, 16) for _ in range(args.repeats)]
        result["render_fps"] = {"height": args.height, "width": args.width, "n_frames": 16,
                                "median": round(statistics.median(fps), 2), "runs": [round(x, 2) for x in fps]}

    tmp = tempfile.mkdtemp(prefix="bench_data_")
    result["paper_size"] = paper_size_per_core(tmp, args.paper_frames, args.repeats, args.batch_size)
    print(json.dumps(result["paper_size"], indent=2), flush=True)
    if args.only_paper_size:
        previous = json.load(open(args.out)) if os.path.exists(args.out) else {}
        result = {**previous, "machine": result["machine"], "paper_size": result["paper_size"],
                  "paper_size_created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=2)
        shutil.rmtree(tmp, ignore_errors=True)
        return 0
    server = start_moto_server()
    env = dict(os.environ, AWS_ENDPOINT_URL=server.endpoint_url, AWS_ACCESS_KEY_ID="testing",
               AWS_SECRET_ACCESS_KEY="testing", AWS_DEFAULT_REGION="us-east-1")
    os.environ.update({k: env[k] for k in ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID",
                                           "AWS_SECRET_ACCESS_KEY", "AWS_DEFAULT_REGION")})
    try:
        server.client().create_bucket(Bucket="bench-data")
        n, n_big = args.samples, 10 * args.samples
        small = list(make_samples(n, args.height, args.width))
        local_url, s3_url = os.path.join(tmp, "small"), "s3://bench-data/small"
        write_dataset(local_url, small)
        write_dataset(s3_url, small)
        write_png_folder(os.path.join(tmp, "pngs"), small)
        shard_mib = sum(os.path.getsize(os.path.join(local_url, f)) for f in os.listdir(local_url)) / 2**20

        def loader(url):
            return lambda: eval_loader(url, "test", 0, 1, batch_size=args.batch_size)

        peer_ds = PngFolderDataset(os.path.join(tmp, "pngs"))

        def peer():
            return torch.utils.data.DataLoader(peer_ds, batch_size=args.batch_size, num_workers=0)

        runs = {"local": [], "s3": [], "png_folder": []}
        timed_pass(loader(local_url), n)  # warm the page cache and imports
        for _ in range(args.repeats):  # interleaved, so that all see the same machine load
            runs["local"].append(timed_pass(loader(local_url), n))
            runs["s3"].append(timed_pass(loader(s3_url), n, server.process.pid))
            runs["png_folder"].append(timed_pass(peer, n))
        med = {k: {m: statistics.median(r[m] for r in v) for m in ("whole", "steady", "cpu_ms")}
               for k, v in runs.items()}
        result["read_throughput_samples_per_s"] = {
            "samples": n, "frames_per_sample": len(FRAME_IDS), "dataset_mib": round(shard_mib, 2),
            "shards": len([f for f in os.listdir(local_url) if f.endswith(".tar")]),
            "reader": "eval_loader, 1 process (num_workers=0), batch %d" % args.batch_size,
            **{f"{k}_median": round(v["whole"], 1) for k, v in med.items()},
            **{f"{k}_steady_median": round(v["steady"], 1) for k, v in med.items()},
            **{f"{k}_cpu_ms_per_sample": round(v["cpu_ms"], 2) for k, v in med.items()},
            **{f"{k}_runs": [round(x["whole"], 1) for x in v] for k, v in runs.items()},
            "s3_over_local": round(med["s3"]["whole"] / med["local"]["whole"], 3),
            "s3_over_local_steady": round(med["s3"]["steady"] / med["local"]["steady"], 3),
            "local_over_png_folder": round(med["local"]["whole"] / med["png_folder"]["whole"], 3),
            # moto's server is a Python process on these same cores; a remote store's is not
            "s3_server_cpu_ms_per_sample": round(statistics.median(r["server_cpu_ms"] for r in runs["s3"]), 2),
        }
        if len(os.sched_getaffinity(0)) >= 2:
            result["read_throughput_samples_per_s"]["store_off_core"] = store_off_core(
                loader(local_url), loader(s3_url), n, server.process.pid, args.repeats)

        # peak RSS: a dataset and one 10x larger, streamed in a fresh process
        big = make_samples(n_big, args.height, args.width, seed=1)
        big_list = list(big)
        write_dataset(os.path.join(tmp, "big"), big_list)
        write_dataset("s3://bench-data/big", big_list)
        del big_list
        rss = {}
        for name, url in (("local_small", local_url), ("local_10x", os.path.join(tmp, "big")),
                          ("s3_small", s3_url), ("s3_10x", "s3://bench-data/big")):
            rss[name] = measure_rss(url, env)
        result["peak_rss_mib"] = {
            **{k: v["peak_rss_mib"] for k, v in rss.items()},
            "baseline_after_imports": {k: v["baseline_rss_mib"] for k, v in rss.items()},
            "samples": {k: v["samples"] for k, v in rss.items()},
            "growth_local_mib": round(rss["local_10x"]["peak_rss_mib"] - rss["local_small"]["peak_rss_mib"], 1),
            "growth_s3_mib": round(rss["s3_10x"]["peak_rss_mib"] - rss["s3_small"]["peak_rss_mib"], 1),
        }
    finally:
        stop_moto_server(server)
        shutil.rmtree(tmp, ignore_errors=True)

    result["created"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(result, fh, indent=2)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
