"""nuScenes (nuScenes-Night of RNW and STEPS) to window shards, read with ``nuscenes-devkit``.

Scenes: a scene is night when its description contains "night" (case-insensitive, as
RNW/STEPS select nuScenes-Night); the other scenes are day, without those whose
description mentions rain when ``exclude_rain_day`` (RNW's day set is clear weather).

Splits: with the STEPS/RNW lists (``train_scenes_file`` / ``test_scenes_file``: one scene
name per line; ``test_samples_file``: sample tokens, to keep only those test frames), the
lists decide. Without them the rule is the devkit's official split
(``nuscenes.utils.splits.create_splits_scenes``: ``train``/``val``, or
``mini_train``/``mini_val`` for a ``-mini`` version): official val scenes are the test
split, official train scenes (and scenes in neither list) are train. Test frames are
taken from scenes whose domain is in ``test_domains`` (night, as the papers evaluate).

Windows: the camera's sample_data chain (``prev``/``next``: the 12 Hz sweeps, or only the
2 Hz keyframes with ``keyframes_only``). A frame is stationary when the ego speed (central
difference of ``ego_pose`` translations) is below ``min_speed`` (0.5 m/s); stationary
frames are dropped and break a chunk, so do gaps over ``max_gap_s``; windows are built
inside chunks (``common.build_windows``). Test frames are the keyframes of test scenes;
their windows take neighbours from the whole chain.

Images: centre-cropped horizontally and, by default, bottom-aligned vertically
(``vertical_crop="bottom"``): 1600x900 -> 1536x768 drops 132 rows of sky, which hold no
LiDAR returns and no depth cue, and keeps the road up to the bumper (CAM_FRONT sees no
ego hood). Then resized to 768x384 (the paper's size). K from ``calibrated_sensor``,
adjusted for the crop and the resize.

Test ground truth: the keyframe's LIDAR_TOP sweep mapped into CAM_FRONT with the
transforms of ``NuScenesExplorer.map_pointcloud_to_image`` (lidar -> ego at the sweep
time -> global -> ego at the image time -> camera; ``view_points`` with the camera
intrinsic), points nearer than ``gt_min_depth`` (the devkit's ``min_dist`` 1 m) dropped,
then nearest depth per pixel, metres, at the training size (``gt_resolution="output"``,
the 768x384 evaluation) or at the crop size.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.shards.samples import WindowPlace
from pipeline.sources.common import (
    ConverterConfig,
    CropResize,
    SourceError,
    VerticalCrop,
    build_windows,
    convert_source,
    make_sample,
    read_list_file,
    read_rgb,
    split_chunks,
    zbuffer_uv,
)

DATASET = "nuscenes"


class NuScenesConfig(ConverterConfig):
    """Configuration of ``convert_nuscenes`` (and of ``dasp data nuscenes``)."""

    dataroot: str = Field(description="nuScenes dataroot (holds samples/, sweeps/, <version>/).")
    version: str = Field("v1.0-trainval", description="Table folder, e.g. v1.0-trainval, v1.0-mini.")
    camera: str = Field("CAM_FRONT", description="Camera channel.")
    lidar: str = Field("LIDAR_TOP", description="LiDAR channel of the ground truth.")
    crop_width: int = Field(1536, gt=0, description="Crop width in raw pixels (centred).")
    crop_height: int = Field(768, gt=0, description="Crop height in raw pixels.")
    vertical_crop: VerticalCrop = Field(
        "bottom", description="Where the crop sits vertically (bottom: drop the sky rows)."
    )
    width: int = Field(768, gt=0, description="Stored (training) width.")
    height: int = Field(384, gt=0, description="Stored (training) height.")
    keyframes_only: bool = Field(
        False, description="Windows of 2 Hz keyframes instead of the 12 Hz camera sweeps."
    )
    min_speed: float = Field(0.5, ge=0, description="Ego speed below this (m/s) is stationary.")
    max_gap_s: float = Field(
        0.25, gt=0, description="A larger gap between frames breaks a chunk (use ~0.6 with keyframes_only)."
    )
    exclude_rain_day: bool = Field(True, description="Drop day scenes whose description says rain.")
    train_scenes_file: str | None = Field(None, description="STEPS/RNW list of training scenes.")
    test_scenes_file: str | None = Field(None, description="STEPS/RNW list of test scenes.")
    test_samples_file: str | None = Field(
        None, description="Sample tokens: keep only these test frames."
    )
    test_domains: list[Literal["day", "night"]] = Field(
        default_factory=lambda: ["night"], description="Domains whose test scenes are converted."
    )
    gt_min_depth: float = Field(1.0, ge=0, description="Points nearer are dropped (devkit min_dist).")
    gt_resolution: Literal["crop", "output"] = Field(
        "output", description="GT at the training size (768x384 evaluation) or the crop size."
    )


def _pose(rotation, translation) -> np.ndarray:
    from pyquaternion import Quaternion

    T = np.eye(4)
    T[:3, :3] = Quaternion(rotation).rotation_matrix
    T[:3, 3] = translation
    return T


@dataclass
class Frame:
    token: str
    timestamp: int
    path: str
    K: np.ndarray
    ego_T: np.ndarray  # global <- ego at the image time
    cam_T: np.ndarray  # ego <- camera
    is_key_frame: bool
    sample_token: str


@dataclass
class LidarGt:
    """The LiDAR sweep and transforms of one test frame (map_pointcloud_to_image's)."""

    path: str
    lidar_T: np.ndarray  # ego <- lidar
    lidar_ego_T: np.ndarray  # global <- ego at the sweep time


@dataclass
class WorkUnit:
    sequence: str
    domain: str
    split: str
    frame_ids: list[int]
    windows: list[list[Frame]]
    geom: CropResize
    gt_geom: CropResize
    src_size: tuple[int, int]
    gt: dict[str, LidarGt] = field(default_factory=dict)  # centre frame token -> GT
    gt_min_depth: float = 1.0
    gt_max_depth: float = 200.0


def lidar_depth(frame: Frame, gt: LidarGt, geom: CropResize, min_depth: float, max_depth: float):
    """Nearest LiDAR depth per pixel for one camera frame (the devkit's point-cloud
    mapping, then the crop/resize of the image)."""
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.geometry_utils import view_points

    if not os.path.isfile(gt.path):
        raise SourceError(f"LiDAR file not found: {gt.path}")
    try:
        pc = LidarPointCloud.from_file(gt.path)
    except ValueError as err:
        raise SourceError(f"corrupt LiDAR file {gt.path}: {err}") from err
    # lidar -> ego (sweep time) -> global -> ego (image time) -> camera
    T = np.linalg.inv(frame.cam_T) @ np.linalg.inv(frame.ego_T) @ gt.lidar_ego_T @ gt.lidar_T
    pc.transform(T)
    depths = pc.points[2, :]
    keep = (depths > min_depth) & (depths < max_depth)
    uv = view_points(pc.points[:3, keep], frame.K, normalize=True)[:2]
    uv = geom.map_points(uv)
    return zbuffer_uv(uv, depths[keep], geom.out_h, geom.out_w)


def convert_unit(unit: WorkUnit) -> list[dict]:
    """Convert the windows of one work unit into samples (runs in a Ray task)."""
    cache: dict[str, np.ndarray] = {}

    def image(f: Frame) -> np.ndarray:
        if f.token not in cache:
            img = read_rgb(f.path)
            if (img.shape[1], img.shape[0]) != unit.src_size:
                raise SourceError(
                    f"image {f.path} is {img.shape[1]}x{img.shape[0]}, expected "
                    f"{unit.src_size[0]}x{unit.src_size[1]}"
                )
            cache[f.token] = unit.geom.apply(img)
        return cache[f.token]

    centre = unit.frame_ids.index(0)
    samples = []
    for window in unit.windows:
        c = window[centre]
        depth = None
        if unit.split == "test":
            depth = lidar_depth(c, unit.gt[c.token], unit.gt_geom, unit.gt_min_depth, unit.gt_max_depth)
        samples.append(
            make_sample(
                WindowPlace(DATASET, unit.sequence, unit.split, unit.domain),
                frame_ids=unit.frame_ids,
                timestamps=[f.timestamp for f in window],
                K=unit.geom.adjust_K(c.K),
                images=[image(f) for f in window],
                depth=depth,
                poses=[f.ego_T @ f.cam_T for f in window],  # global <- camera
            )
        )
    return samples


def load_nuscenes(cfg: NuScenesConfig):
    """The devkit's NuScenes object; a missing dataroot or table folder names the path."""
    if not os.path.isdir(cfg.dataroot):
        raise SourceError(f"nuScenes dataroot not found: {cfg.dataroot}")
    tables = os.path.join(cfg.dataroot, cfg.version)
    if not os.path.isdir(tables):
        raise SourceError(f"nuScenes table folder not found: {tables}")
    for name in ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor"):
        if not os.path.isfile(os.path.join(tables, f"{name}.json")):
            raise SourceError(f"nuScenes table not found: {os.path.join(tables, name + '.json')}")
    try:
        from nuscenes.nuscenes import NuScenes
    except ImportError as err:
        raise ImportError(
            "the nuScenes converter needs nuscenes-devkit: pip install 'dasp[real]'"
        ) from err
    return NuScenes(version=cfg.version, dataroot=cfg.dataroot, verbose=False)


def scene_domain(description: str) -> str:
    """RNW/STEPS: a scene is night when its description contains "night"."""
    return "night" if "night" in description.lower() else "day"


def _official_splits(version: str) -> tuple[set[str], set[str]]:
    from nuscenes.utils.splits import create_splits_scenes

    s = create_splits_scenes()
    if version.endswith("mini"):
        return set(s["mini_train"]), set(s["mini_val"])
    return set(s["train"]), set(s["val"])


def scene_frames(nusc, scene: dict, cfg: NuScenesConfig) -> list[Frame]:
    """The camera frames of a scene in time order (sweeps via prev/next, or keyframes)."""
    first = nusc.get("sample", scene["first_sample_token"])
    if cfg.camera not in first["data"]:
        raise SourceError(f"scene {scene['name']} has no {cfg.camera} data")
    recs = []
    if cfg.keyframes_only:
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            recs.append(nusc.get("sample_data", sample["data"][cfg.camera]))
            token = sample["next"]
    else:
        sd = nusc.get("sample_data", first["data"][cfg.camera])
        while sd["prev"]:
            sd = nusc.get("sample_data", sd["prev"])
        while True:
            recs.append(sd)
            if not sd["next"]:
                break
            sd = nusc.get("sample_data", sd["next"])
    frames = []
    for sd in recs:
        path = os.path.join(cfg.dataroot, sd["filename"])
        if not os.path.isfile(path):
            raise SourceError(f"sample_data {sd['token']} names {path}, which does not exist")
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego = nusc.get("ego_pose", sd["ego_pose_token"])
        frames.append(
            Frame(
                token=sd["token"],
                timestamp=int(sd["timestamp"]),
                path=path,
                K=np.array(cs["camera_intrinsic"], dtype=np.float64),
                ego_T=_pose(ego["rotation"], ego["translation"]),
                cam_T=_pose(cs["rotation"], cs["translation"]),
                is_key_frame=bool(sd["is_key_frame"]),
                sample_token=sd["sample_token"],
            )
        )
    return frames


def ego_speeds(frames: list[Frame]) -> np.ndarray:
    """Ego speed per frame (m/s): central differences of the ego positions (one-sided
    at the ends)."""
    if len(frames) < 2:
        return np.zeros(len(frames))
    p = np.array([f.ego_T[:3, 3] for f in frames])
    t = np.array([f.timestamp for f in frames], dtype=np.float64) / 1e6
    i0 = np.clip(np.arange(len(frames)) - 1, 0, len(frames) - 1)
    i1 = np.clip(np.arange(len(frames)) + 1, 0, len(frames) - 1)
    return np.linalg.norm(p[i1] - p[i0], axis=1) / np.maximum(t[i1] - t[i0], 1e-6)


def plan(cfg: NuScenesConfig) -> list[WorkUnit]:
    nusc = load_nuscenes(cfg)
    train_list = set(read_list_file(cfg.train_scenes_file)) if cfg.train_scenes_file else None
    test_list = set(read_list_file(cfg.test_scenes_file)) if cfg.test_scenes_file else None
    test_samples = set(read_list_file(cfg.test_samples_file)) if cfg.test_samples_file else None
    if train_list is None and test_list is None:
        official_train, official_val = _official_splits(cfg.version)
    units: list[WorkUnit] = []
    for scene in sorted(nusc.scene, key=lambda s: s["name"]):
        name, desc = scene["name"], scene.get("description", "")
        domain = scene_domain(desc)
        if domain == "day" and cfg.exclude_rain_day and "rain" in desc.lower():
            continue
        if train_list is None and test_list is None:
            split = "test" if name in official_val else "train"
        elif test_list is not None and name in test_list:
            split = "test"
        elif train_list is None or name in train_list:
            split = "train"
        else:
            continue
        if split == "test" and domain not in cfg.test_domains:
            continue
        frames = scene_frames(nusc, scene, cfg)
        if not frames:
            continue
        src_img = read_rgb(frames[0].path)
        src_w, src_h = src_img.shape[1], src_img.shape[0]
        geom = CropResize.make(
            src_w, src_h, cfg.crop_width, cfg.crop_height, cfg.width, cfg.height, cfg.vertical_crop
        )
        gt_geom = geom.crop_only() if cfg.gt_resolution == "crop" else geom
        gts: dict[str, LidarGt] = {}
        if split == "train":
            ids = cfg.frame_ids
            moving = ego_speeds(frames) >= cfg.min_speed
            t = [f.timestamp / 1e6 for f in frames]
            windows = []
            for chunk in split_chunks(t, moving, cfg.max_gap_s):
                windows.extend(build_windows([frames[i] for i in chunk], ids))
        else:
            ids = cfg.test_frame_ids or cfg.frame_ids
            windows = []
            for i, f in enumerate(frames):
                if not f.is_key_frame or (test_samples is not None and f.sample_token not in test_samples):
                    continue
                if not all(0 <= i + k < len(frames) for k in ids):
                    continue
                sample = nusc.get("sample", f.sample_token)
                if cfg.lidar not in sample["data"]:
                    raise SourceError(f"test sample {f.sample_token} of {name} has no {cfg.lidar}")
                lsd = nusc.get("sample_data", sample["data"][cfg.lidar])
                lcs = nusc.get("calibrated_sensor", lsd["calibrated_sensor_token"])
                lego = nusc.get("ego_pose", lsd["ego_pose_token"])
                gts[f.token] = LidarGt(
                    path=os.path.join(cfg.dataroot, lsd["filename"]),
                    lidar_T=_pose(lcs["rotation"], lcs["translation"]),
                    lidar_ego_T=_pose(lego["rotation"], lego["translation"]),
                )
                windows.append([frames[i + k] for k in ids])
        centre = ids.index(0)
        for start in range(0, len(windows), cfg.windows_per_task):
            part = windows[start : start + cfg.windows_per_task]
            units.append(
                WorkUnit(
                    sequence=name,
                    domain=domain,
                    split=split,
                    frame_ids=list(ids),
                    windows=part,
                    geom=geom,
                    gt_geom=gt_geom,
                    src_size=(src_w, src_h),
                    gt={w[centre].token: gts[w[centre].token] for w in part} if gts else {},
                    gt_min_depth=cfg.gt_min_depth,
                    gt_max_depth=cfg.gt_max_depth,
                )
            )
    return units


def convert_nuscenes(cfg: NuScenesConfig, out_url: str, overwrite: bool = False) -> dict[str, int]:
    """Convert the selected scenes to window shards under ``out_url``: one task per work
    unit (a batch of one scene's windows), each writing one shard; the manifest last.
    Returns the sample count per ``<split>-<domain>``."""
    return convert_source(DATASET, cfg, plan(cfg), convert_unit, out_url, overwrite)
