"""Shared pieces of the real-dataset converters (RobotCar, nuScenes).

Everything here is plain numpy/OpenCV and knows nothing of a particular dataset:

- crop and resize an image, and adjust the intrinsics ``K`` the same way;
- split a frame sequence into contiguous chunks (gaps in time, stationary frames
  dropped) and build windows of adjacent frames inside each chunk, as RNW and STEPS
  do for their training lists (a window never spans a gap);
- encode PNG / ``.npy`` payloads and build the sample dict of ``docs/INTERFACES.md``;
- project 3D points into an image keeping the nearest depth per pixel (the ground
  truth of the RNW/STEPS evaluation protocol: metres, 0 where nothing was measured);
- run conversion work units locally or as Ray tasks; each task writes its own shard
  (``pipeline.shards.writer.write_shard``) and the driver writes the manifest last.

Pixel convention: integer pixel ``i`` covers ``[i - 0.5, i + 0.5)``, i.e. pixel
centres sit on integer coordinates (OpenCV's). A resize by ``s`` therefore maps
``u -> (u + 0.5) * s - 0.5``; the same map is applied to ``cx``/``cy``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import Field, model_validator

from dasp.config import StrictModel
from pipeline.cluster import runtime
from pipeline.shards.samples import WindowFrames, WindowPlace, window_sample
from pipeline.shards.writer import DatasetCommit, write_shard

VerticalCrop = Literal["center", "top", "bottom"]
Parallel = Literal["ray", "local"]


class ConverterConfig(StrictModel):
    """What every converter of a real dataset takes (``RobotCarConfig``, ``NuScenesConfig``
    add their layouts, crops and defaults): the windows, the LiDAR range and the Ray tasks."""

    frame_ids: list[int] = Field(default_factory=lambda: [-1, 0, 1], description="Window frames.")
    test_frame_ids: list[int] | None = Field(
        None, description="Frames of test windows (neighbours from the full frame list); None: frame_ids. "
        "Test frames whose neighbours are missing are dropped.")
    gt_max_depth: float = Field(200.0, gt=0, description="Projected LiDAR points farther are ignored (m).")
    parallel: Parallel = Field("ray", description="'ray': Ray tasks; 'local': in-process loop.")
    num_cpus: int | None = Field(None, description="CPUs of a Ray started here (None: all).")
    windows_per_task: int = Field(
        256, gt=0, description="Windows converted by one task; each task writes one shard."
    )
    max_in_flight: int = Field(8, gt=0, description="Ray tasks outstanding at once.")

    @model_validator(mode="after")
    def _frame_ids_hold_the_target(self):
        for name in ("frame_ids", "test_frame_ids"):
            ids = getattr(self, name)
            if ids is not None and 0 not in ids:
                raise ValueError(f"{name} must contain 0")
        return self


class SourceError(ValueError):
    """Bad input to a converter. The message always names the offending path."""


# ----------------------------------------------------------------------------- crop / K


@dataclass(frozen=True)
class CropResize:
    """A crop box ``(x0, y0, crop_w, crop_h)`` in the source image, then a resize to
    ``(out_w, out_h)``. ``apply`` transforms images, ``adjust_K`` the intrinsics and
    ``map_points`` pixel coordinates, all with the same geometry."""

    x0: int
    y0: int
    crop_w: int
    crop_h: int
    out_w: int
    out_h: int

    @classmethod
    def make(
        cls,
        src_w: int,
        src_h: int,
        crop_w: int,
        crop_h: int,
        out_w: int,
        out_h: int,
        vertical: VerticalCrop = "center",
    ) -> CropResize:
        if crop_w > src_w or crop_h > src_h:
            raise ValueError(
                f"crop {crop_w}x{crop_h} is larger than the source image {src_w}x{src_h}"
            )
        x0 = (src_w - crop_w) // 2
        if vertical == "center":
            y0 = (src_h - crop_h) // 2
        elif vertical == "top":
            y0 = 0
        elif vertical == "bottom":
            y0 = src_h - crop_h
        else:
            raise ValueError(f"unknown vertical crop {vertical!r}")
        return cls(x0, y0, crop_w, crop_h, out_w, out_h)

    @property
    def scale(self) -> tuple[float, float]:
        return self.out_w / self.crop_w, self.out_h / self.crop_h

    def crop_only(self) -> CropResize:
        """The same crop without the resize (ground truth kept at crop resolution)."""
        return CropResize(self.x0, self.y0, self.crop_w, self.crop_h, self.crop_w, self.crop_h)

    def apply(self, image: np.ndarray) -> np.ndarray:
        """Crop, then resize with area averaging (OpenCV INTER_AREA)."""
        crop = image[self.y0 : self.y0 + self.crop_h, self.x0 : self.x0 + self.crop_w]
        if (self.out_w, self.out_h) == (self.crop_w, self.crop_h):
            return np.ascontiguousarray(crop)
        return cv2.resize(crop, (self.out_w, self.out_h), interpolation=cv2.INTER_AREA)

    def adjust_K(self, K: np.ndarray) -> np.ndarray:
        """K of the source image -> K of the output image (see the pixel convention)."""
        sx, sy = self.scale
        out = np.array(K, dtype=np.float64).copy()
        out[0, 0] *= sx
        out[1, 1] *= sy
        out[0, 1] *= sx
        out[0, 2] = (out[0, 2] - self.x0 + 0.5) * sx - 0.5
        out[1, 2] = (out[1, 2] - self.y0 + 0.5) * sy - 0.5
        return out

    def map_points(self, uv: np.ndarray) -> np.ndarray:
        """Source pixel coordinates (2 x N) -> output pixel coordinates."""
        sx, sy = self.scale
        out = np.empty_like(uv, dtype=np.float64)
        out[0] = (uv[0] - self.x0 + 0.5) * sx - 0.5
        out[1] = (uv[1] - self.y0 + 0.5) * sy - 0.5
        return out


# ----------------------------------------------------------------------------- frames


def split_chunks(
    timestamps_s: Sequence[float], keep: Sequence[bool] | None = None, max_gap_s: float | None = None
) -> list[list[int]]:
    """Indices of maximal runs of consecutive kept frames.

    A run breaks at a dropped frame (``keep`` false: stationary, or outside the split)
    and where the time between neighbours exceeds ``max_gap_s`` (a hole in the log).
    """
    n = len(timestamps_s)
    keep = [True] * n if keep is None else list(keep)
    chunks: list[list[int]] = []
    current: list[int] = []
    for i in range(n):
        if not keep[i]:
            if current:
                chunks.append(current)
            current = []
            continue
        if current and max_gap_s is not None and timestamps_s[i] - timestamps_s[current[-1]] > max_gap_s:
            chunks.append(current)
            current = []
        current.append(i)
    if current:
        chunks.append(current)
    return chunks


def build_windows(chunk: Sequence[Any], frame_ids: Sequence[int]) -> list[list[Any]]:
    """Windows of adjacent frames inside one chunk, RNW's ``make_sequence``: for every
    centre ``i`` with all of ``i + f`` (f in frame_ids) inside the chunk, the items in
    ``frame_ids`` order. A chunk shorter than the window gives none."""
    lo, hi = min(frame_ids), max(frame_ids)
    return [[chunk[i + f] for f in frame_ids] for i in range(-lo, len(chunk) - hi)]


# ----------------------------------------------------------------------------- encoding


def encode_png(rgb: np.ndarray, path_hint: str = "") -> bytes:
    """RGB uint8 H x W x 3 -> PNG bytes (stored RGB, as the data contract says)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an RGB uint8 image, got {rgb.dtype} {rgb.shape} ({path_hint})")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"PNG encoding failed ({path_hint})")
    return buf.tobytes()


def read_image(path: str, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Read an image file; a missing or unreadable (corrupt) file raises naming the path."""
    if not os.path.isfile(path):
        raise SourceError(f"image file not found: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise SourceError(f"corrupt or unreadable image: {path}")
    return img


def read_rgb(path: str) -> np.ndarray:
    """A colour image file as RGB uint8 (OpenCV reads BGR; this converts)."""
    img = read_image(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def make_sample(place: WindowPlace, *, images: Sequence[np.ndarray], frame_ids: Sequence[int],
                timestamps: Sequence[int], K: Any, depth: np.ndarray | None = None,
                poses: Sequence[Any] | None = None) -> dict:
    """A window sample of RGB ``images`` (encoded as PNG), one per frame id: see
    :func:`pipeline.shards.samples.window_sample`."""
    frame_ids = list(frame_ids)
    if len(images) != len(frame_ids):
        raise ValueError("one image and one timestamp per frame id")
    key = f"{place.dataset}/{place.sequence}/{timestamps[frame_ids.index(0)]}"
    frames = WindowFrames(frame_ids, timestamps, [encode_png(img, key) for img in images])
    return window_sample(place, frames, K=K, image_size=images[0].shape[:2], depth=depth, poses=poses)


# ----------------------------------------------------------------------------- projection


def zbuffer_depth(
    points_cam: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    min_depth: float = 1e-3,
    max_depth: float | None = None,
) -> np.ndarray:
    """Project camera-frame points (3 x N; x right, y down, z forward, metres) with the
    pinhole ``K`` and keep the nearest depth (z) per pixel, rounding to the nearest
    pixel centre. Returns float32 H x W, 0 where no point landed."""
    pts = np.asarray(points_cam, dtype=np.float64)[:3]
    z = pts[2]
    ok = z > min_depth
    if max_depth is not None:
        ok &= z < max_depth
    pts, z = pts[:, ok], z[ok]
    uvw = np.asarray(K, dtype=np.float64)[:3, :3] @ pts
    return zbuffer_uv(uvw[:2] / uvw[2], z, height, width)


def zbuffer_uv(uv: np.ndarray, depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Pixel coordinates (2 x N) with depths -> nearest depth per pixel (float32 H x W)."""
    col = np.rint(uv[0]).astype(np.int64)
    row = np.rint(uv[1]).astype(np.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height) & (depth > 0)
    col, row, d = col[inside], row[inside], np.asarray(depth, dtype=np.float64)[inside]
    out = np.full(height * width, np.inf)
    np.minimum.at(out, row * width + col, d)
    out[np.isinf(out)] = 0.0
    return out.reshape(height, width).astype(np.float32)


# ----------------------------------------------------------------------------- running


def run_units(
    fn: Callable[[Any], Any],
    units: Sequence[Any],
    parallel: Parallel,
    num_cpus: int | None = None,
    max_in_flight: int = 8,
) -> Iterator[Any]:
    """Run ``fn(unit)`` for every unit and yield the results in ``units`` order.

    ``parallel="ray"``: each unit is a Ray task (``ray.remote``). A running Ray (e.g.
    on a cluster, or started by the caller) is used as it is; otherwise a local one is
    started with ``num_cpus`` and shut down at the end. At most ``max_in_flight``
    tasks are outstanding. ``parallel="local"``: a plain loop in this process.
    """
    if parallel == "local":
        for unit in units:
            yield fn(unit)
        return
    if parallel != "ray":
        raise ValueError(f"unknown parallel mode {parallel!r}")
    import ray

    started = runtime.start_ray(num_cpus=num_cpus, dashboard=False, quiet=True)
    try:
        remote_fn = ray.remote(num_cpus=1)(fn)
        pending: list[Any] = []
        queue = list(units)
        while queue or pending:
            while queue and len(pending) < max(1, max_in_flight):
                pending.append(remote_fn.remote(queue.pop(0)))
            yield ray.get(pending.pop(0))
    finally:
        if started:
            ray.shutdown()


@dataclass
class ShardTask:
    """One work unit and the shard URL its task writes."""

    unit: Any
    convert: Callable[[Any], list[dict]]
    url: str
    split: str
    domain: str


def run_shard_task(task: ShardTask):
    """Convert one unit and write its samples as one complete shard (atomically, with
    ``pipeline.shards.write_shard``). Returns the ShardInfo, or None for no samples."""
    samples = task.convert(task.unit)
    if not samples:
        return None
    return write_shard(task.url, samples, split=task.split, domain=task.domain, kind="windows")


def convert_to_shards(
    out_url: str,
    units: Sequence[Any],
    convert: Callable[[Any], list[dict]],
    config: dict,
    parallel: Parallel,
    num_cpus: int | None = None,
    max_in_flight: int = 8,
    overwrite: bool = False,
) -> dict[str, int]:
    """Convert every unit (``unit.split``, ``unit.domain``) in its own task; each task
    writes its own shard ``<split>-<domain>-NNNNNN.tar`` (numbered here, in plan order).
    The driver commits the dataset with :class:`pipeline.shards.writer.DatasetCommit` once
    every task has succeeded: an existing dataset is refused unless ``overwrite``, the
    manifest is written last, and shards it does not list are removed. Returns the number
    of samples per ``<split>-<domain>``."""
    commit = DatasetCommit(out_url, "windows", overwrite)
    tasks = []
    index: dict[tuple[str, str], int] = {}
    for unit in units:
        sk = (unit.split, unit.domain)
        n = index.get(sk, 0)
        index[sk] = n + 1
        name = f"{unit.split}-{unit.domain}-{n:06d}.tar"
        tasks.append(ShardTask(unit, convert, commit.shard_url(name), unit.split, unit.domain))

    infos = [info for info in run_units(run_shard_task, tasks, parallel, num_cpus, max_in_flight) if info]
    commit.commit(infos, config)
    counts: dict[str, int] = {}
    for s in infos:
        counts[f"{s.split}-{s.domain}"] = counts.get(f"{s.split}-{s.domain}", 0) + s.num_samples
    return counts


def convert_source(source: str, cfg, units: Sequence[Any], convert: Callable[[Any], list[dict]], out_url: str,
                   overwrite: bool = False) -> dict[str, int]:
    """:func:`convert_to_shards` for a source converter's config (RobotCar's, nuScenes'), whose
    ``parallel``, ``num_cpus`` and ``max_in_flight`` run the tasks and whose whole dump, with
    ``source``, is the manifest's config."""
    return convert_to_shards(out_url, units, convert, {"source": source, **cfg.model_dump()}, cfg.parallel,
                             cfg.num_cpus, cfg.max_in_flight, overwrite)


def read_list_file(path: str) -> list[str]:
    """Non-empty stripped lines of a list file; a missing file raises naming it."""
    if not os.path.isfile(path):
        raise SourceError(f"list file not found: {path}")
    with open(path) as f:
        return [line.strip() for line in f if line.strip()]


def read_chunked_list(path: str) -> list[list[str]]:
    """An RNW/STEPS ``train_split.txt``: one frame name per line, chunks of contiguous
    frames separated by lines starting with ``-----``."""
    chunks: list[list[str]] = []
    current: list[str] = []
    for line in read_list_file(path):
        if line.startswith("-----"):
            if current:
                chunks.append(current)
            current = []
        else:
            current.append(line)
    if current:
        chunks.append(current)
    return chunks
