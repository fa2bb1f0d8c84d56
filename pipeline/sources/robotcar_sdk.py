"""Readers of the Oxford RobotCar SDK's formats: extrinsics, camera models and their
undistortion LUTs, raw Bayer images, the INS track, timestamps and LMS scans, and the
projection of accumulated LiDAR into a camera (the SDK's ``build_pointcloud`` /
``project_laser_into_camera``). :mod:`pipeline.sources.robotcar` converts with them."""

from __future__ import annotations

import csv
import functools
import math
import os
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.sources.common import CropResize, SourceError, read_image, zbuffer_depth


def se3_from_xyzrpy(v) -> np.ndarray:
    """The SDK's ``build_se3_transform``: translation, then R = Rz(yaw) Ry(pitch) Rx(roll)."""
    x, y, z, r, p, w = (float(a) for a in v)
    cr, sr, cp, sp, cw, sw = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(w), math.sin(w)
    T = np.eye(4)
    T[:3, :3] = np.array(
        [
            [cw * cp, cw * sp * sr - sw * cr, cw * sp * cr + sw * sr],
            [sw * cp, sw * sp * sr + cw * cr, sw * sp * cr - cw * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    T[:3, 3] = [x, y, z]
    return T


def read_extrinsics(path: str) -> np.ndarray:
    """An SDK extrinsics file (first line ``x y z roll pitch yaw``) as a 4x4 matrix."""
    if not os.path.isfile(path):
        raise SourceError(f"extrinsics file not found: {path}")
    with open(path) as f:
        vals = f.readline().split()
    if len(vals) != 6:
        raise SourceError(f"expected 'x y z roll pitch yaw' on the first line of {path}")
    return se3_from_xyzrpy(vals)


@dataclass
class CameraModel:
    """Intrinsics (pinhole K of the undistorted image) and ``G_camera_image``."""

    K: np.ndarray
    G_camera_image: np.ndarray
    lut_path: str


def read_camera_model(models_dir: str, name: str) -> CameraModel:
    path = os.path.join(models_dir, name + ".txt")
    lut_path = os.path.join(models_dir, name + "_distortion_lut.bin")
    if not os.path.isfile(path):
        raise SourceError(f"camera models file not found: {path}")
    try:
        with open(path) as f:
            rows = [[float(x) for x in line.split()] for line in f if line.strip()]
        fx, fy, cx, cy = rows[0][:4]
        G = np.array(rows[1:5], dtype=np.float64)
        if G.shape != (4, 4):
            raise ValueError
    except (ValueError, IndexError) as err:
        raise SourceError(
            f"camera models file {path}: expected 'fx fy cx cy' then a 4x4 G_camera_image"
        ) from err
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return CameraModel(K=K, G_camera_image=G, lut_path=lut_path)


@functools.lru_cache(maxsize=4)
def load_lut(path: str, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The SDK distortion LUT as two float32 maps (x, y) for ``cv2.remap``."""
    if not os.path.isfile(path):
        raise SourceError(f"distortion LUT not found: {path}")
    lut = np.fromfile(path, dtype=np.float64)
    if lut.size != 2 * width * height:
        raise SourceError(
            f"distortion LUT {path} has {lut.size} values, expected 2 x {width} x {height}"
        )
    lut = lut.reshape(2, height, width)
    return lut[0].astype(np.float32), lut[1].astype(np.float32)


# OpenCV 5 names the pattern by its first row (GBRG); OpenCV 4 calls the same code BayerGR.
BAYER_GBRG_TO_RGB = getattr(cv2, "COLOR_BayerGBRG2RGB", cv2.COLOR_BayerGR2RGB)


def demosaic_gbrg(raw: np.ndarray) -> np.ndarray:
    """A GBRG Bayer mosaic (row 0: G B G B ..., row 1: R G R G ...) -> RGB uint8."""
    return cv2.cvtColor(raw, BAYER_GBRG_TO_RGB)


def undistort(rgb: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return cv2.remap(rgb, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def load_raw_image(path: str, lut_path: str) -> np.ndarray:
    """Read a stereo/left Bayer PNG, demosaic it and undistort it with the LUT."""
    raw = read_image(path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2:
        raise SourceError(f"expected a single-channel Bayer image: {path} has shape {raw.shape}")
    if raw.dtype != np.uint8:
        raw = (raw >> 8).astype(np.uint8) if raw.dtype == np.uint16 else raw.astype(np.uint8)
    h, w = raw.shape
    return undistort(demosaic_gbrg(raw), load_lut(lut_path, w, h))


@dataclass
class InsTrack:
    """INS samples: timestamps (us), positions (northing, easting, down), unwrapped rpy,
    ground speed (m/s)."""

    t: np.ndarray
    xyz: np.ndarray
    rpy: np.ndarray
    speed: np.ndarray

    def speed_at(self, ts: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(ts, dtype=np.float64), self.t, self.speed)

    def poses_at(self, ts: np.ndarray) -> np.ndarray:
        """World-from-INS 4x4 poses at ``ts`` (N x 4 x 4)."""
        ts = np.asarray(ts, dtype=np.float64)
        xyz = np.stack([np.interp(ts, self.t, self.xyz[:, i]) for i in range(3)], 1)
        rpy = np.stack([np.interp(ts, self.t, self.rpy[:, i]) for i in range(3)], 1)
        return np.stack([se3_from_xyzrpy([*p, *a]) for p, a in zip(xyz, rpy, strict=True)])


@functools.lru_cache(maxsize=4)
def read_ins(path: str) -> InsTrack:
    """``gps/ins.csv`` (columns by header name, as the SDK reads them)."""
    if not os.path.isfile(path):
        raise SourceError(f"INS file not found: {path}")
    need = ["timestamp", "northing", "easting", "down", "velocity_north", "velocity_east",
            "roll", "pitch", "yaw"]
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in need if c not in (reader.fieldnames or [])]
        if missing:
            raise SourceError(f"INS file {path} lacks columns {missing}")
        try:
            rows = [[float(r[c]) for c in need] for r in reader]
        except (TypeError, ValueError) as err:
            raise SourceError(f"INS file {path}: unreadable row ({err})") from err
    if len(rows) < 2:
        raise SourceError(f"INS file {path} has fewer than 2 rows")
    a = np.array(rows)
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    return InsTrack(
        t=a[:, 0],
        xyz=a[:, 1:4],
        rpy=np.unwrap(a[:, 6:9], axis=0),
        speed=np.hypot(a[:, 4], a[:, 5]),
    )


def read_timestamps(path: str) -> list[int]:
    """``stereo.timestamps``: the first integer of every line."""
    if not os.path.isfile(path):
        raise SourceError(f"timestamps file not found: {path}")
    out = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if line.strip():
                try:
                    out.append(int(line.split()[0]))
                except ValueError as err:
                    raise SourceError(f"{path}:{n}: not a timestamp: {line.strip()!r}") from err
    return out


def read_lms_scan(path: str) -> np.ndarray:
    """An ``lms_front`` scan as 3 x N points in the laser frame (x, y, z=0)."""
    data = np.fromfile(path, dtype=np.float64)
    if data.size % 3:
        raise SourceError(f"corrupt LMS scan (size not a multiple of 3 doubles): {path}")
    scan = data.reshape(-1, 3).T.copy()
    scan[2] = 0.0
    return scan


@dataclass
class GtSpec:
    """What a worker needs to make the ground truth of raw test frames."""

    lidar_dir: str
    ins_path: str
    extrinsics_dir: str
    G_camera_image: np.ndarray
    K_raw: np.ndarray
    before_us: float
    after_us: float
    min_depth: float
    max_depth: float


def project_lidar(spec: GtSpec, ts: int, gt_geom: CropResize) -> np.ndarray:
    """Ground truth of one image: accumulated ``lms_front`` scans projected into the
    camera, nearest depth per pixel (see the module docstring for the chain)."""
    scan_ts = lidar_timestamps(spec.lidar_dir)
    sel = scan_ts[(scan_ts >= ts - spec.before_us) & (scan_ts <= ts + spec.after_us)]
    out_h, out_w = gt_geom.out_h, gt_geom.out_w
    if sel.size == 0:
        return np.zeros((out_h, out_w), np.float32)
    ins = read_ins(spec.ins_path)
    T_ins = read_extrinsics(os.path.join(spec.extrinsics_dir, "ins.txt"))
    T_lms = read_extrinsics(os.path.join(spec.extrinsics_dir, "lms_front.txt"))
    T_cam = read_extrinsics(os.path.join(spec.extrinsics_dir, "stereo.txt"))
    G_ins_laser = np.linalg.solve(T_ins, T_lms)
    poses = ins.poses_at(np.concatenate([[ts], sel]).astype(np.float64))
    origin_inv = np.linalg.inv(poses[0])
    clouds = []
    for t, pose in zip(sel, poses[1:], strict=True):
        scan = read_lms_scan(os.path.join(spec.lidar_dir, f"{t}.bin"))
        pts = np.vstack([scan, np.ones((1, scan.shape[1]))])
        clouds.append(origin_inv @ pose @ G_ins_laser @ pts)
    cloud = np.hstack(clouds)
    G_image_posesource = np.linalg.solve(spec.G_camera_image, T_cam @ T_ins)
    pts_img = (G_image_posesource @ cloud)[:3]
    K = gt_geom.adjust_K(spec.K_raw)
    return zbuffer_depth(pts_img, K, out_h, out_w, spec.min_depth, spec.max_depth)


@functools.lru_cache(maxsize=8)
def lidar_timestamps(lidar_dir: str) -> np.ndarray:
    names = [n[:-4] for n in os.listdir(lidar_dir) if n.endswith(".bin")]
    return np.array(sorted(int(n) for n in names if n.isdigit()), dtype=np.int64)
