"""Oxford RobotCar (RobotCar-Night of RNW and STEPS) to window shards.

Two input layouts are accepted (``RobotCarConfig.layout``):

``raw`` -- the official dataset, one folder per sequence, plus the SDK's ``models/``
and ``extrinsics/`` folders::

    <root>/<sequence>/stereo.timestamps           "<ts> <chunk>" per line (microseconds)
    <root>/<sequence>/stereo/left/<ts>.png        8-bit GBRG Bayer mosaic, 1280x960
    <root>/<sequence>/gps/ins.csv                 INS: northing/easting/down, rpy, velocities
    <root>/<sequence>/lms_front/<ts>.bin          float64 (x, y, reflectance) triplets
    <models_dir>/stereo_wide_left.txt             "fx fy cx cy", then the 4x4 G_camera_image
    <models_dir>/stereo_wide_left_distortion_lut.bin   float64: N x-coords then N y-coords
    <extrinsics_dir>/{stereo,ins,lms_front}.txt   "x y z roll pitch yaw" (SDK convention)

Images are demosaiced (OpenCV, GBRG to RGB), undistorted with the LUT (bilinear
remap: the LUT gives, for every undistorted pixel, its position in the distorted
image), centre-cropped (1152x640 as RNW/STEPS; the DASP paper's text says 1152x672,
so both sizes are config values) and resized to the training size (576x320).

``prepared`` -- the layout RNW and STEPS distribute::

    <root>/<sequence>/rgb/<ts>.png                 demosaiced, undistorted, full size
    <root>/<sequence>/depth/<ts>.npy | <ts>_depth.npy   test ground truth (metres)
    <root>/<sequence>/intrinsic.npy                3x3 (or 4x4) K of rgb/ (else models_dir)
    <root>/<sequence>/train_split.txt, test_split.txt

Its images get the same crop and resize; its depth reaches the shard unchanged (its
size is whatever the file has; the evaluation resizes predictions to it).

Frame selection (both layouts). With RNW/STEPS split files (``train_split.txt``: frame
names in contiguous chunks separated by ``-----`` lines; ``test_split.txt``: one frame
per line), the files are the truth: training windows are built inside each listed chunk
(RNW's ``make_sequence``) and the test frames are those listed. Without them, the
documented rule is: a frame is stationary when the INS ground speed at its timestamp is
below ``min_speed`` (m/s) and is dropped; the rest split into chunks at dropped frames
and at time gaps over ``max_gap_s``; for night sequences the last ``test_fraction`` of
the sequence's time span is the test split, the ``val_fraction`` before it is val, and
the rest is train; day sequences are all train. Chunks never span a split boundary.

Test ground truth (raw layout): the ``lms_front`` scans within
``[t - gt_window_before_s, t + gt_window_after_s]`` are accumulated with the INS poses
(interpolated: positions linearly, angles linearly after unwrapping) in the INS frame at
the image time, moved into the camera by the SDK's chain
(``G_camera_posesource = T(stereo.txt) @ T(ins.txt)``, ``G_posesource_laser =
T(ins.txt)^-1 @ T(lms_front.txt)``, then ``G_camera_image^-1``), projected with the
model's pinhole K, and the nearest depth per pixel is kept, in metres (0 = no point).
Test frames onto which no point projects are dropped. It is stored at the crop resolution (``gt_resolution="crop"``, RNW/STEPS) or at the
training size (``"output"``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from pipeline.shards.samples import WindowPlace
from pipeline.sources.common import (
    CropResize,
    SourceError,
    build_windows,
    convert_source,
    make_sample,
    read_chunked_list,
    read_image,
    read_list_file,
    read_rgb,
    split_chunks,
)
from pipeline.sources.robotcar_config import RobotCarConfig
from pipeline.sources.robotcar_sdk import (
    GtSpec,
    load_raw_image,
    project_lidar,
    read_camera_model,
    read_extrinsics,
    read_ins,
    read_timestamps,
)

DATASET = "robotcar"
RAW_SIZE = (1280, 960)  # width, height of the Bumblebee XB3 images


# ----------------------------------------------------------------------------- planning


@dataclass
class WorkUnit:
    """A batch of windows of one sequence and split, converted by one task."""

    sequence: str
    domain: str
    split: str
    layout: str
    windows: list[list[int]]
    frame_ids: list[int]
    image_dir: str
    lut_path: str | None
    K_raw: np.ndarray
    geom: CropResize
    gt_geom: CropResize
    src_size: tuple[int, int]
    gt: GtSpec | None = None
    depth_paths: dict[int, str] = field(default_factory=dict)


def _frame_path(image_dir: str, ts: int) -> str:
    return os.path.join(image_dir, f"{ts}.png")


def convert_unit(unit: WorkUnit) -> list[dict]:
    """Convert the windows of one work unit into samples (runs in a Ray task)."""
    cache: dict[int, np.ndarray] = {}

    def frame(ts: int) -> np.ndarray:
        if ts not in cache:
            path = _frame_path(unit.image_dir, ts)
            img = load_raw_image(path, unit.lut_path) if unit.layout == "raw" else read_rgb(path)
            expected = unit.src_size
            if (img.shape[1], img.shape[0]) != expected:
                raise SourceError(
                    f"image {path} is {img.shape[1]}x{img.shape[0]}, expected {expected[0]}x{expected[1]}"
                )
            cache[ts] = unit.geom.apply(img)
        return cache[ts]

    K = unit.geom.adjust_K(unit.K_raw)
    samples = []
    centre = unit.frame_ids.index(0)
    for window in unit.windows:
        depth = None
        if unit.split == "test":
            ts0 = window[centre]
            if unit.layout == "prepared":
                depth = np.load(unit.depth_paths[ts0], allow_pickle=False)
            elif unit.gt is not None:
                depth = project_lidar(unit.gt, ts0, unit.gt_geom)
                if not np.any(depth > 0):
                    continue
        samples.append(
            make_sample(
                WindowPlace(DATASET, unit.sequence, unit.split, unit.domain),
                frame_ids=unit.frame_ids,
                timestamps=window,
                K=K,
                images=[frame(t) for t in window],
                depth=depth,
            )
        )
    return samples


def _split_file(cfg: RobotCarConfig, seq: str, name: str) -> str | None:
    base = os.path.join(cfg.splits_dir, seq) if cfg.splits_dir else os.path.join(cfg.root, seq)
    path = os.path.join(base, name)
    return path if os.path.isfile(path) else None


def _rule_split(t: np.ndarray, domain: str, test_fraction: float, val_fraction: float) -> np.ndarray:
    """The documented rule: last test_fraction of a night sequence's span is test, the
    val_fraction before it val, everything else (and all day frames) train."""
    split = np.array(["train"] * len(t), dtype=object)
    if domain != "night" or len(t) == 0:
        return split
    span = max(float(t[-1] - t[0]), 1.0)
    pos = (t - t[0]) / span
    if val_fraction > 0:
        split[pos >= 1 - test_fraction - val_fraction] = "val"
    if test_fraction > 0:
        split[pos >= 1 - test_fraction] = "test"
    return split


def _parse_names(names: list[str], path: str) -> list[int]:
    out = []
    for n in names:
        stem = os.path.splitext(os.path.basename(n))[0]
        try:
            out.append(int(stem))
        except ValueError as err:
            raise SourceError(f"{path}: not a frame timestamp: {n!r}") from err
    return out


def _depth_path(seq_dir: str, ts: int) -> str:
    candidates = [
        os.path.join(seq_dir, "depth", f"{ts}.npy"),
        os.path.join(seq_dir, "depth", f"{ts}_depth.npy"),
    ]
    for c in candidates:
        if os.path.isfile(c):
            return c
    raise SourceError(f"no ground-truth depth for test frame {ts}: tried {' and '.join(candidates)}")


@dataclass
class _Frames:
    """The images of one sequence, as every step of its planning needs them."""

    image_dir: str
    all_ts: list[int]
    K_raw: np.ndarray
    lut_path: str | None
    src_size: tuple[int, int]  # width, height
    G_camera_image: np.ndarray | None = None  # raw layout: the camera model's
    index: dict[int, int] = field(init=False, repr=False)  # timestamp -> position in all_ts

    def __post_init__(self) -> None:
        self.index = {ts: i for i, ts in enumerate(self.all_ts)}


def _ins_path(seq_dir: str) -> str:
    return os.path.join(seq_dir, "gps", "ins.csv")


def _image_folder(seq_dir: str, *parts: str) -> str:
    image_dir = os.path.join(seq_dir, *parts)
    if not os.path.isdir(image_dir):
        raise SourceError(f"image folder not found: {image_dir}")
    return image_dir


def _raw_frames(cfg: RobotCarConfig, seq_dir: str, models_dir: str) -> _Frames:
    """Raw layout: the frames listed in stereo.timestamps (each must exist), the camera
    model with its LUT, and the source size (of the first image; RAW_SIZE if none)."""
    image_dir = _image_folder(seq_dir, "stereo", "left")
    ts_file = os.path.join(seq_dir, "stereo.timestamps")
    all_ts = read_timestamps(ts_file)
    for ts in all_ts:
        if not os.path.isfile(_frame_path(image_dir, ts)):
            raise SourceError(
                f"{ts_file} lists {ts} but the image {_frame_path(image_dir, ts)} does not exist"
            )
    model = read_camera_model(models_dir, cfg.camera_model)
    if not os.path.isfile(model.lut_path):
        raise SourceError(f"distortion LUT not found: {model.lut_path}")
    src_w, src_h = RAW_SIZE
    if all_ts:
        src_h, src_w = read_image(_frame_path(image_dir, all_ts[0])).shape[:2]
    return _Frames(image_dir, all_ts, model.K, model.lut_path, (src_w, src_h), model.G_camera_image)


def _prepared_K(cfg: RobotCarConfig, seq_dir: str, models_dir: str) -> np.ndarray:
    """Prepared layout: K of rgb/ from <sequence>/intrinsic.npy, else the camera model."""
    k_path = os.path.join(seq_dir, "intrinsic.npy")
    model_path = os.path.join(models_dir, cfg.camera_model + ".txt")
    if os.path.isfile(k_path):
        return np.load(k_path, allow_pickle=False).astype(np.float64)[:3, :3]
    if os.path.isfile(model_path):
        return read_camera_model(models_dir, cfg.camera_model).K
    raise SourceError(f"no intrinsics: neither {k_path} nor {model_path} exists")


def _prepared_frames(cfg: RobotCarConfig, seq_dir: str, models_dir: str) -> _Frames:
    """Prepared layout: the frames of rgb/ (sorted), K and the size of the first image."""
    image_dir = _image_folder(seq_dir, "rgb")
    names = [n[:-4] for n in os.listdir(image_dir) if n.endswith(".png")]
    all_ts = sorted(_parse_names(names, image_dir))
    K_raw = _prepared_K(cfg, seq_dir, models_dir)
    if not all_ts:
        raise SourceError(f"no images in {image_dir}")
    src_h, src_w = read_image(_frame_path(image_dir, all_ts[0])).shape[:2]
    return _Frames(image_dir, all_ts, K_raw, None, (src_w, src_h))


def _listed_frames(names: list[str], path: str, frames: _Frames) -> list[int]:
    """The timestamps a split file lists; each must have an image."""
    listed = _parse_names(names, path)
    for ts in listed:
        if ts not in frames.index:
            raise SourceError(f"{path} lists {ts}, which has no image in {frames.image_dir}")
    return listed


def _moving_frames(cfg: RobotCarConfig, seq_dir: str, t_us: np.ndarray) -> np.ndarray:
    """Per frame: INS ground speed at least ``min_speed`` (no INS, prepared layout: all)."""
    ins_path = _ins_path(seq_dir)
    if os.path.isfile(ins_path):
        return read_ins(ins_path).speed_at(t_us) >= cfg.min_speed
    if cfg.layout == "raw":
        raise SourceError(f"INS file not found: {ins_path}")
    return np.ones(len(t_us), dtype=bool)


def _rule_windows(
    cfg: RobotCarConfig,
    seq_dir: str,
    domain: str,
    frames: _Frames,
    test_ts: list[int],
    test_file: str | None,
) -> tuple[dict[str, list[list[int]]], list[int]]:
    """Without train_split.txt: train and val windows of the moving frames in chunks
    (the documented rule), and the test frames (the listed ones, else the rule's)."""
    all_ts = frames.all_ts
    t_us = np.array(all_ts, dtype=np.float64)
    moving = _moving_frames(cfg, seq_dir, t_us)
    rule = _rule_split(t_us, domain, 0.0 if test_file else cfg.test_fraction, cfg.val_fraction)
    excluded = set(test_ts)
    windows: dict[str, list[list[int]]] = {"train": [], "val": []}
    for name in ("train", "val"):
        keep = moving & (rule == name) & np.array([ts not in excluded for ts in all_ts])
        for chunk in split_chunks(t_us / 1e6, keep, cfg.max_gap_s):
            windows[name].extend(build_windows([all_ts[i] for i in chunk], cfg.frame_ids))
    if not test_file:
        test_ts = [all_ts[i] for i in np.flatnonzero(moving & (rule == "test"))]
    return windows, test_ts


def _split_windows(
    cfg: RobotCarConfig, seq: str, seq_dir: str, domain: str, frames: _Frames
) -> tuple[dict[str, list[list[int]]], list[int]]:
    """Frame selection: the train and val windows, and the test frames, from the RNW/STEPS
    split files where they exist, else by the documented rule."""
    train_file = _split_file(cfg, seq, "train_split.txt")
    test_file = _split_file(cfg, seq, "test_split.txt")
    test_ts: list[int] = []
    if test_file:
        test_ts = _listed_frames(read_list_file(test_file), test_file, frames)
    if not train_file:
        return _rule_windows(cfg, seq_dir, domain, frames, test_ts, test_file)
    train: list[list[int]] = []
    for chunk in read_chunked_list(train_file):
        train.extend(build_windows(_listed_frames(chunk, train_file, frames), cfg.frame_ids))
    return {"train": train, "val": []}, test_ts


def _test_windows(frames: _Frames, test_ts: list[int], test_ids: list[int]) -> list[list[int]]:
    """A window per test frame whose neighbours (``test_ids``) all exist; others dropped."""
    all_ts, index = frames.all_ts, frames.index
    windows = []
    for ts in test_ts:
        i = index[ts]
        if all(0 <= i + f < len(all_ts) for f in test_ids):
            windows.append([all_ts[i + f] for f in test_ids])
    return windows


def _raw_gt_spec(cfg: RobotCarConfig, seq_dir: str, frames: _Frames) -> GtSpec:
    """Raw layout: what the workers need to project the LiDAR (each input checked here)."""
    extrinsics_dir = cfg.extrinsics_dir or os.path.join(cfg.root, "extrinsics")
    ins_path = _ins_path(seq_dir)
    lidar_dir = os.path.join(seq_dir, "lms_front")
    if not os.path.isdir(lidar_dir):
        raise SourceError(f"test frames need LiDAR, but {lidar_dir} does not exist")
    for name in ("ins.txt", "lms_front.txt", "stereo.txt"):
        read_extrinsics(os.path.join(extrinsics_dir, name))
    read_ins(ins_path)
    return GtSpec(
        lidar_dir=lidar_dir,
        ins_path=ins_path,
        extrinsics_dir=extrinsics_dir,
        G_camera_image=frames.G_camera_image,
        K_raw=frames.K_raw,
        before_us=cfg.gt_window_before_s * 1e6,
        after_us=cfg.gt_window_after_s * 1e6,
        min_depth=cfg.gt_min_depth,
        max_depth=cfg.gt_max_depth,
    )


def _test_ground_truth(
    cfg: RobotCarConfig,
    seq_dir: str,
    frames: _Frames,
    test_windows: list[list[int]],
    test_ids: list[int],
) -> tuple[GtSpec | None, dict[int, str]]:
    """The test frames' ground truth: a LiDAR spec (raw) or depth files (prepared)."""
    if not test_windows:
        return None, {}
    if cfg.layout == "raw":
        return _raw_gt_spec(cfg, seq_dir, frames), {}
    centre = test_ids.index(0)
    return None, {w[centre]: _depth_path(seq_dir, w[centre]) for w in test_windows}


def plan_sequence(cfg: RobotCarConfig, seq: str, domain: str) -> list[WorkUnit]:
    """Frame selection of one sequence (see the module docstring) -> work units."""
    seq_dir = os.path.join(cfg.root, seq)
    if not os.path.isdir(seq_dir):
        raise SourceError(f"sequence folder not found: {seq_dir}")
    models_dir = cfg.models_dir or os.path.join(cfg.root, "models")
    read_frames = _raw_frames if cfg.layout == "raw" else _prepared_frames
    frames = read_frames(cfg, seq_dir, models_dir)
    src_w, src_h = frames.src_size
    geom = CropResize.make(src_w, src_h, cfg.crop_width, cfg.crop_height, cfg.width, cfg.height)
    by_split, test_ts = _split_windows(cfg, seq, seq_dir, domain, frames)
    test_ids = cfg.test_frame_ids or cfg.frame_ids
    by_split["test"] = _test_windows(frames, test_ts, test_ids)
    gt, depth_paths = _test_ground_truth(cfg, seq_dir, frames, by_split["test"], test_ids)
    # The windows of every split in batches of ``windows_per_task``, one unit each.
    gt_geom = geom.crop_only() if cfg.gt_resolution == "crop" else geom
    units = []
    for split, windows in by_split.items():
        ids = test_ids if split == "test" else cfg.frame_ids
        for start in range(0, len(windows), cfg.windows_per_task):
            part = windows[start : start + cfg.windows_per_task]
            units.append(
                WorkUnit(
                    sequence=seq,
                    domain=domain,
                    split=split,
                    layout=cfg.layout,
                    windows=part,
                    frame_ids=list(ids),
                    image_dir=frames.image_dir,
                    lut_path=frames.lut_path,
                    K_raw=frames.K_raw,
                    geom=geom,
                    gt_geom=gt_geom,
                    src_size=frames.src_size,
                    gt=gt,
                    depth_paths={k: v for k, v in depth_paths.items() if any(k in w for w in part)},
                )
            )
    return units


def plan(cfg: RobotCarConfig) -> list[WorkUnit]:
    if not os.path.isdir(cfg.root):
        raise SourceError(f"RobotCar root folder not found: {cfg.root}")
    units: list[WorkUnit] = []
    for domain, seqs in (("night", cfg.night_sequences), ("day", cfg.day_sequences)):
        for seq in seqs:
            units.extend(plan_sequence(cfg, seq, domain))
    return units


def convert_robotcar(cfg: RobotCarConfig, out_url: str, overwrite: bool = False) -> dict[str, int]:
    """Convert the configured sequences to window shards under ``out_url``: one task
    per work unit, each writing one shard; the manifest last. Returns the sample count
    per ``<split>-<domain>``."""
    return convert_source(DATASET, cfg, plan(cfg), convert_unit, out_url, overwrite)
