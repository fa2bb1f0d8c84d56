"""The synthetic day/night benchmark as a shard dataset: every split and domain rendered by
:mod:`pipeline.sources.synthetic_render` (settings in :mod:`pipeline.sources.synthetic_config`),
cut into windows and written with the one commit protocol; and its preview sheet."""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np
from tqdm.auto import tqdm

from pipeline.shards import ShardWriter
from pipeline.shards.samples import WindowFrames, WindowPlace, window_sample
from pipeline.sources.synthetic_config import DATASET_NAME, SyntheticConfig
from pipeline.sources.synthetic_render import render_sequence
from pipeline.viz import colorize_depth, contact_sheet, save_png

# --------------------------------------------------------------------------------------
# Window samples and datasets


def _encode(cfg: SyntheticConfig, image: np.ndarray) -> bytes:

    bgr = np.ascontiguousarray(image[..., ::-1])
    if cfg.image_format == "png":
        # Huffman-only is both faster and smaller here: noisy frames leave LZ matching little to find.
        params = [cv2.IMWRITE_PNG_COMPRESSION, cfg.png_compression, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        ok, buf = cv2.imencode(".png", bgr, params)
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
    if not ok:
        raise RuntimeError(f"could not encode a {image.shape} frame as {cfg.image_format}")
    return buf.tobytes()


def wants_depth(cfg: SyntheticConfig, split: str, include_depth: bool | None) -> bool:
    return (split != "train" or cfg.train_depth) if include_depth is None else include_depth


def encoded_sequence(args: tuple) -> dict:
    """Render and encode one sequence (a process-pool task): frame bytes once, shared by windows."""
    cfg, split, domain, seq_index, with_depth = args
    seq = render_sequence(cfg, seq_index, domain, split=split)
    return {
        "name": seq.name,
        "frames": [_encode(cfg, f) for f in seq.frames],
        "depths": seq.depths if with_depth else None,
        "K": seq.K,
        "timestamps_us": [int(round(t * 1e6)) for t in seq.timestamps],
        "poses": seq.poses,
    }


def window_samples(cfg: SyntheticConfig, split: str, domain: str, enc: dict) -> Iterator[dict]:
    ext = "png" if cfg.image_format == "png" else "jpg"
    ids = cfg.frame_ids
    n = len(enc["frames"])
    K = enc["K"]
    for i in range(-ids[0], n - ids[-1], cfg.window_stride):
        frames = WindowFrames(ids, [enc["timestamps_us"][i + k] for k in ids], [enc["frames"][i + k] for k in ids], ext)
        yield window_sample(
            WindowPlace(DATASET_NAME, enc["name"], split, domain), frames, K=K, image_size=(cfg.height, cfg.width),
            depth=enc["depths"][i] if enc["depths"] is not None else None,
            # An extra the contract allows: ground-truth camera-to-world poses, for pose evaluation.
            poses=[enc["poses"][i + k] for k in ids], key_timestamp=f"{enc['timestamps_us'][i]:09d}")


def num_sequences(cfg: SyntheticConfig, split: str, domain: str) -> int:
    if split == "train":
        return cfg.num_train_day_sequences if domain == "day" else cfg.num_train_night_sequences
    if domain == "day":  # the day teacher is scored in its own domain too
        return cfg.num_val_day_sequences if split == "val" else cfg.num_test_day_sequences
    return cfg.num_val_sequences if split == "val" else cfg.num_test_sequences


def _pool_init() -> None:

    cv2.setNumThreads(1)  # one render process per core; no oversubscription


def _encoded_sequences(cfg: SyntheticConfig, tasks: list[tuple], num_workers: int | None = None) -> Iterator[dict]:
    workers = cfg.num_workers if num_workers is None else num_workers
    if workers <= 0 or len(tasks) <= 1:
        for task in tasks:
            yield encoded_sequence(task)
        return

    # spawn: the parent may hold torch/Ray threads that fork would copy in a broken state.
    with ProcessPoolExecutor(min(workers, len(tasks)), mp_context=mp.get_context("spawn"), initializer=_pool_init) as ex:
        yield from ex.map(encoded_sequence, tasks)


SPLITS: tuple[tuple[str, str], ...] = (
    ("train", "day"), ("train", "night"), ("val", "day"), ("val", "night"), ("test", "day"), ("test", "night")
)


def generate_dataset(cfg: SyntheticConfig, out_url: str, overwrite: bool = False, progress: bool = True) -> dict:
    """Render every split and write it as window shards (manifest last) under out_url."""
    start = time.perf_counter()
    tasks = [
        (cfg, split, domain, i, wants_depth(cfg, split, None))
        for split, domain in SPLITS
        for i in range(num_sequences(cfg, split, domain))
    ]
    counts: dict[str, int] = {}
    n_frames = 0
    with ShardWriter(out_url, kind="windows", config=cfg.model_dump(), max_samples_per_shard=cfg.max_samples_per_shard,
                     overwrite=overwrite) as writer:
        # disable=None: no bar where stderr is not a terminal (a log file gets no \r updates)
        bar = tqdm(total=len(tasks) * cfg.frames_per_sequence, unit="frame", desc="synthetic",
                   disable=None if progress else True)
        for task, enc in zip(tasks, _encoded_sequences(cfg, tasks), strict=True):
            split, domain = task[1], task[2]
            for sample in window_samples(cfg, split, domain, enc):
                writer.write(sample, split=split, domain=domain)
                counts[f"{split}/{domain}"] = counts.get(f"{split}/{domain}", 0) + 1
            n_frames += len(enc["frames"])
            bar.update(len(enc["frames"]))
        bar.close()
    seconds = time.perf_counter() - start
    return {
        "url": out_url,
        "samples": counts,
        "num_samples": sum(counts.values()),
        "num_frames": n_frames,
        "seconds": round(seconds, 3),
        "frames_per_second": round(n_frames / seconds, 2) if seconds > 0 else None,
    }


def preview_sheet(cfg: SyntheticConfig, out_png, num_rows: int = 3) -> np.ndarray:
    """Contact sheet: rows of (day frame, its depth, night frame, its depth); returns the image."""
    n = max(cfg.frames_per_sequence, num_rows)
    day = render_sequence(cfg, 0, "day", num_frames=n)
    night = render_sequence(cfg, 0, "night", num_frames=n)
    rows, labels = [], []
    for r in range(num_rows):
        i = (r * (n - 1)) // max(num_rows - 1, 1)
        rows.append([day.frames[i], colorize_depth(day.depths[i], cfg.max_depth),
                     night.frames[i], colorize_depth(night.depths[i], cfg.max_depth)])
        labels.append([f"day t={day.timestamps[i]:.2f}s", "day depth", f"night t={night.timestamps[i]:.2f}s",
                       "night depth"])
    sheet = contact_sheet(rows, labels)
    save_png(out_png, sheet)
    return sheet
