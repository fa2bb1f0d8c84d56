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
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from pipeline.sources.common import (
    ConverterConfig,
    CropResize,
    SourceError,
    build_windows,
    convert_to_shards,
    make_sample,
    read_chunked_list,
    read_image,
    read_list_file,
    read_rgb,
    split_chunks,
)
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


class RobotCarConfig(ConverterConfig):
    """Configuration of ``convert_robotcar`` (and of ``dasp data robotcar``)."""

    root: str = Field(description="Folder holding one folder per sequence.")
    layout: Literal["raw", "prepared"] = Field(
        "raw", description="'raw': the official dataset; 'prepared': RNW/STEPS rgb/ + depth/."
    )
    night_sequences: list[str] = Field(
        default_factory=lambda: ["2014-12-16-18-44-24"],
        description="Night sequences (RNW/STEPS night training and test).",
    )
    day_sequences: list[str] = Field(
        default_factory=lambda: ["2014-12-09-13-21-02"],
        description="Day sequences (teacher training and day priors).",
    )
    models_dir: str | None = Field(None, description="SDK models/ folder; default <root>/models.")
    extrinsics_dir: str | None = Field(
        None, description="SDK extrinsics/ folder; default <root>/extrinsics."
    )
    splits_dir: str | None = Field(
        None,
        description="Folder with <sequence>/train_split.txt and test_split.txt; "
        "default: the sequence folder itself.",
    )
    camera_model: str = Field("stereo_wide_left", description="SDK model name of stereo/left.")
    crop_width: int = Field(1152, gt=0, description="Centre-crop width in raw pixels (RNW).")
    crop_height: int = Field(
        640, gt=0, description="Centre-crop height (RNW/STEPS 640; the paper's text says 672)."
    )
    width: int = Field(576, gt=0, description="Stored (training) width.")
    height: int = Field(320, gt=0, description="Stored (training) height.")
    min_speed: float = Field(
        0.5, ge=0, description="Frames with INS ground speed below this (m/s) are stationary."
    )
    max_gap_s: float = Field(0.2, gt=0, description="A larger gap between frames breaks a chunk.")
    test_fraction: float = Field(
        0.1, ge=0, lt=1, description="Rule without split files: last fraction of night time -> test."
    )
    val_fraction: float = Field(
        0.0, ge=0, lt=1, description="Rule without split files: fraction before the test -> val."
    )
    gt_window_before_s: float = Field(
        10.0, ge=0, description="LiDAR accumulated from this long before the image (SDK: 10 s)."
    )
    gt_window_after_s: float = Field(
        10.0, ge=0, description="... up to this long after the image (SDK: 10 s)."
    )
    gt_min_depth: float = Field(0.1, ge=0, description="Projected points nearer are ignored (m).")
    gt_resolution: Literal["crop", "output"] = Field(
        "crop", description="GT at the crop size (RNW/STEPS) or at the training size."
    )

    @model_validator(mode="after")
    def _check(self) -> RobotCarConfig:
        if self.test_fraction + self.val_fraction >= 1:
            raise ValueError("test_fraction + val_fraction must be below 1")
        return self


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
                dataset=DATASET,
                sequence=unit.sequence,
                split=unit.split,
                domain=unit.domain,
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


def plan_sequence(cfg: RobotCarConfig, seq: str, domain: str) -> list[WorkUnit]:
    """Frame selection of one sequence (see the module docstring) -> work units."""
    seq_dir = os.path.join(cfg.root, seq)
    if not os.path.isdir(seq_dir):
        raise SourceError(f"sequence folder not found: {seq_dir}")
    models_dir = cfg.models_dir or os.path.join(cfg.root, "models")
    extrinsics_dir = cfg.extrinsics_dir or os.path.join(cfg.root, "extrinsics")
    ins_path = os.path.join(seq_dir, "gps", "ins.csv")

    if cfg.layout == "raw":
        image_dir = os.path.join(seq_dir, "stereo", "left")
        if not os.path.isdir(image_dir):
            raise SourceError(f"image folder not found: {image_dir}")
        all_ts = read_timestamps(os.path.join(seq_dir, "stereo.timestamps"))
        for ts in all_ts:
            if not os.path.isfile(_frame_path(image_dir, ts)):
                raise SourceError(
                    f"{os.path.join(seq_dir, 'stereo.timestamps')} lists {ts} but the image "
                    f"{_frame_path(image_dir, ts)} does not exist"
                )
        model = read_camera_model(models_dir, cfg.camera_model)
        if not os.path.isfile(model.lut_path):
            raise SourceError(f"distortion LUT not found: {model.lut_path}")
        K_raw, lut_path = model.K, model.lut_path
        src_w, src_h = RAW_SIZE
        probe = read_image(_frame_path(image_dir, all_ts[0])) if all_ts else None
        if probe is not None:
            src_h, src_w = probe.shape[:2]
    else:
        image_dir = os.path.join(seq_dir, "rgb")
        if not os.path.isdir(image_dir):
            raise SourceError(f"image folder not found: {image_dir}")
        names = [n[:-4] for n in os.listdir(image_dir) if n.endswith(".png")]
        all_ts = sorted(_parse_names(names, image_dir))
        k_path = os.path.join(seq_dir, "intrinsic.npy")
        if os.path.isfile(k_path):
            K_raw = np.load(k_path, allow_pickle=False).astype(np.float64)[:3, :3]
        elif os.path.isfile(os.path.join(models_dir, cfg.camera_model + ".txt")):
            K_raw = read_camera_model(models_dir, cfg.camera_model).K
        else:
            raise SourceError(
                f"no intrinsics: neither {k_path} nor "
                f"{os.path.join(models_dir, cfg.camera_model + '.txt')} exists"
            )
        lut_path = None
        if not all_ts:
            raise SourceError(f"no images in {image_dir}")
        src_h, src_w = read_image(_frame_path(image_dir, all_ts[0])).shape[:2]

    geom = CropResize.make(src_w, src_h, cfg.crop_width, cfg.crop_height, cfg.width, cfg.height)
    gt_geom = geom.crop_only() if cfg.gt_resolution == "crop" else geom
    t_us = np.array(all_ts, dtype=np.float64)
    index = {ts: i for i, ts in enumerate(all_ts)}

    train_file = _split_file(cfg, seq, "train_split.txt")
    test_file = _split_file(cfg, seq, "test_split.txt")
    test_ts: list[int] = []
    if test_file:
        test_ts = _parse_names(read_list_file(test_file), test_file)
        for ts in test_ts:
            if ts not in index:
                raise SourceError(f"{test_file} lists {ts}, which has no image in {image_dir}")

    by_split: dict[str, list[list[int]]] = {"train": [], "val": [], "test": []}
    if train_file:
        for chunk in read_chunked_list(train_file):
            ts_chunk = _parse_names(chunk, train_file)
            for ts in ts_chunk:
                if ts not in index:
                    raise SourceError(f"{train_file} lists {ts}, which has no image in {image_dir}")
            by_split["train"].extend(build_windows(ts_chunk, cfg.frame_ids))
    else:
        if os.path.isfile(ins_path):
            moving = read_ins(ins_path).speed_at(t_us) >= cfg.min_speed
        elif cfg.layout == "raw":
            raise SourceError(f"INS file not found: {ins_path}")
        else:
            moving = np.ones(len(all_ts), dtype=bool)
        rule = _rule_split(
            t_us, domain, 0.0 if test_file else cfg.test_fraction, cfg.val_fraction
        )
        excluded = set(test_ts)
        for name in ("train", "val"):
            keep = moving & (rule == name) & np.array([ts not in excluded for ts in all_ts])
            for chunk in split_chunks(t_us / 1e6, keep, cfg.max_gap_s):
                by_split[name].extend(build_windows([all_ts[i] for i in chunk], cfg.frame_ids))
        if not test_file:
            test_ts = [all_ts[i] for i in np.flatnonzero(moving & (rule == "test"))]

    test_ids = cfg.test_frame_ids or cfg.frame_ids
    for ts in test_ts:
        i = index[ts]
        if all(0 <= i + f < len(all_ts) for f in test_ids):
            by_split["test"].append([all_ts[i + f] for f in test_ids])

    gt = None
    depth_paths: dict[int, str] = {}
    if by_split["test"]:
        if cfg.layout == "raw":
            lidar_dir = os.path.join(seq_dir, "lms_front")
            if not os.path.isdir(lidar_dir):
                raise SourceError(f"test frames need LiDAR, but {lidar_dir} does not exist")
            for name in ("ins.txt", "lms_front.txt", "stereo.txt"):
                read_extrinsics(os.path.join(extrinsics_dir, name))
            read_ins(ins_path)
            gt = GtSpec(
                lidar_dir=lidar_dir,
                ins_path=ins_path,
                extrinsics_dir=extrinsics_dir,
                G_camera_image=model.G_camera_image,
                K_raw=K_raw,
                before_us=cfg.gt_window_before_s * 1e6,
                after_us=cfg.gt_window_after_s * 1e6,
                min_depth=cfg.gt_min_depth,
                max_depth=cfg.gt_max_depth,
            )
        else:
            centre = test_ids.index(0)
            depth_paths = {w[centre]: _depth_path(seq_dir, w[centre]) for w in by_split["test"]}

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
                    image_dir=image_dir,
                    lut_path=lut_path,
                    K_raw=K_raw,
                    geom=geom,
                    gt_geom=gt_geom,
                    src_size=(src_w, src_h),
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
    return convert_to_shards(
        out_url,
        plan(cfg),
        convert_unit,
        {"source": DATASET, **cfg.model_dump()},
        cfg.parallel,
        cfg.num_cpus,
        cfg.max_in_flight,
        overwrite,
    )
