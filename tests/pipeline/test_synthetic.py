"""The synthetic world: its geometry is exact, its night is harder than its day, its samples
follow the data contract."""

from __future__ import annotations

import io
import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from pipeline.sources.synthetic import encoded_sequence, num_sequences, wants_depth, window_samples
from pipeline.sources.synthetic_config import SyntheticConfig
from pipeline.sources.synthetic_render import intrinsics, render_sequence, render_speed
from pipeline.viz import colorize_depth, contact_sheet, save_png

SMALL = {"height": 64, "width": 160, "frames_per_sequence": 6}
STILL = {"yaw_amplitude_deg": 0.0, "pitch_amplitude_deg": 0.0, "lateral_amplitude": 0.0}


def small(**kw) -> SyntheticConfig:
    return SyntheticConfig(**{**SMALL, **kw})


@pytest.fixture(scope="module")
def clean_day():
    """Day frames without sensor noise, for exact photometric checks."""
    cfg = small(day_noise_std=0.0)
    return render_sequence(cfg, 0, "day")


@pytest.fixture(scope="module")
def day_and_night():
    cfg = small()
    return render_sequence(cfg, 0, "day"), render_sequence(cfg, 0, "night")


def _samples(cfg: SyntheticConfig, split: str, domain: str):
    """Window samples of one split/domain as generate_dataset writes them, rendered in this process."""
    with_depth = wants_depth(cfg, split, None)
    for i in range(num_sequences(cfg, split, domain)):
        yield from window_samples(cfg, split, domain, encoded_sequence((cfg, split, domain, i, with_depth)))


def _luminance(frames: np.ndarray) -> np.ndarray:
    return frames.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)


def _noise_sigma(frame: np.ndarray) -> float:
    """Immerkaer's fast noise estimate: mean |Laplacian-difference| of the luminance."""
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    response = cv2.filter2D(_luminance(frame), -1, kernel)[1:-1, 1:-1]
    return float(math.sqrt(math.pi / 2) / 6 * np.abs(response).mean())


def _warp(seq, i: int, j: int, depth_scale: float = 1.0):
    """Frame j resampled into frame i with frame i's GT depth and both GT poses, and the valid mask."""
    K = seq.K
    H, W = seq.depths.shape[1:]
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    depth = seq.depths[i].astype(np.float64) * depth_scale
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    Ti, Tj = seq.poses[i], seq.poses[j]
    world = (rays * depth[..., None]) @ Ti[:3, :3].T + Ti[:3, 3]
    cam_j = (world - Tj[:3, 3]) @ Tj[:3, :3]
    z = cam_j[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (K[0, 0] * cam_j[..., 0] / z + K[0, 2]).astype(np.float32)
        v = (K[1, 1] * cam_j[..., 1] / z + K[1, 2]).astype(np.float32)
    warped = cv2.remap(seq.frames[j].astype(np.float32), u, v, cv2.INTER_LINEAR)
    depth_j = cv2.remap(seq.depths[j], u, v, cv2.INTER_NEAREST)
    dyn_j = cv2.remap(seq.dynamic[j].astype(np.uint8), u, v, cv2.INTER_NEAREST) > 0
    inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    # Not sky, not a moving car, and the same surface in frame j (no occlusion).
    valid = (depth > 0) & inside & ~seq.dynamic[i] & ~dyn_j & (np.abs(depth_j - z) < 0.03 * z)
    return warped, valid


def test_road_pixel_depth_is_the_plane_depth():
    cfg = small(**STILL)
    seq = render_sequence(cfg, 0, "day", num_frames=1)
    K = intrinsics(cfg)
    f, cy = K[1, 1], K[1, 2]
    col = cfg.width // 2 - 10  # the ego lane, nearer than any car ahead
    for v in range(cfg.height - 6, cfg.height):
        assert seq.depths[0, v, col] == pytest.approx(f * cfg.camera_height / (v - cy), rel=1e-4)


def test_road_depth_follows_the_pose_when_pitching():
    cfg = small(pitch_amplitude_deg=2.0, yaw_amplitude_deg=3.0)
    seq = render_sequence(cfg, 0, "day", num_frames=3)
    K = intrinsics(cfg)
    v, u = cfg.height - 1, cfg.width // 2 - 10
    for i in range(3):
        ray = seq.poses[i][:3, :3] @ np.linalg.solve(K, [u, v, 1.0])
        expected = -seq.poses[i][1, 3] / ray[1]  # where the ray meets y = 0, as camera z-depth
        assert seq.depths[i, v, u] == pytest.approx(expected, rel=1e-4)


def test_reprojection_with_gt_pose_and_depth_reproduces_the_next_frame(clean_day):
    seq = clean_day
    for i in range(3):
        warped, valid = _warp(seq, i, i + 1)
        assert valid.mean() > 0.5
        err = np.abs(warped - seq.frames[i]).mean(-1)[valid].mean() / 255.0
        identity = np.abs(seq.frames[i + 1].astype(np.float32) - seq.frames[i]).mean(-1)[valid].mean() / 255.0
        wrong_depth, _ = _warp(seq, i, i + 1, depth_scale=1.5)
        err_wrong = np.abs(wrong_depth - seq.frames[i]).mean(-1)[valid].mean() / 255.0
        assert err < 0.02
        assert identity > 1.5 * err
        assert err_wrong > 1.5 * err


def test_night_is_darker_and_noisier_than_day(day_and_night):
    day, night = day_and_night
    assert _luminance(night.frames).mean() <= 0.5 * _luminance(day.frames).mean()
    day_noise = np.mean([_noise_sigma(f) for f in day.frames])
    night_noise = np.mean([_noise_sigma(f) for f in night.frames])
    assert night_noise >= 3.0 * day_noise


def test_day_and_night_are_different_worlds(day_and_night):
    day, night = day_and_night
    assert not np.allclose(day.depths, night.depths)  # unpaired, as in RobotCar


def test_generation_is_deterministic_for_a_seed():
    cfg = small(frames_per_sequence=3)
    a = render_sequence(cfg, 1, "night")
    b = render_sequence(cfg, 1, "night")
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.depths, b.depths)
    np.testing.assert_array_equal(a.poses, b.poses)
    c = render_sequence(cfg, 1, "night", seed=7)
    assert not np.array_equal(a.frames, c.frames)


def test_intrinsics_match_the_image_size():
    for h, w in [(64, 160), (192, 640), (320, 576)]:
        cfg = SyntheticConfig(height=h, width=w, fov_deg=80.0)
        K = intrinsics(cfg)
        assert K[0, 2] == (w - 1) / 2 and K[1, 2] == (h - 1) / 2
        assert K[0, 0] == K[1, 1]
        assert math.degrees(2 * math.atan((w / 2) / K[0, 0])) == pytest.approx(80.0)


def test_moving_cars_move_in_world_coordinates():
    cfg = small(num_moving_cars=1, frames_per_sequence=5)  # one oncoming car
    seq = render_sequence(cfg, 0, "day")
    step = np.diff(seq.car_positions[:, 0, 2])
    assert np.all(step < -6.0 / cfg.fps)  # oncoming at >= 7 m/s
    # The car's rendered surface moves with it: its nearest world point tracks the car.
    K_inv = np.linalg.inv(seq.K)
    fronts = []
    for i in range(len(seq.frames)):
        v, u = np.nonzero(seq.dynamic[i] & (seq.depths[i] > 0))
        assert u.size > 0, "the oncoming car should be in view"
        pts = (np.stack([u, v, np.ones_like(u)], 0).T @ K_inv.T) * seq.depths[i][v, u][:, None]
        world = pts @ seq.poses[i][:3, :3].T + seq.poses[i][:3, 3]
        fronts.append(world[:, 2].min())
    np.testing.assert_allclose(np.diff(fronts), step, atol=0.05)


def test_five_frame_windows_follow_the_contract():
    cfg = small(frame_ids=[-2, -1, 0, 1, 2], num_test_sequences=1)
    seq = render_sequence(cfg, 0, "night", split="test")
    samples = list(_samples(cfg, "test", "night"))
    assert len(samples) == cfg.frames_per_sequence - 4
    s = samples[0]
    meta = s["json"]
    assert s["__key__"] == f"synthetic/test_night_0000/{meta['timestamps'][2]:09d}"
    assert meta["frame_ids"] == [-2, -1, 0, 1, 2] and meta["split"] == "test" and meta["domain"] == "night"
    assert meta["schema_version"] == 1 and meta["image_size"] == [cfg.height, cfg.width]
    np.testing.assert_allclose(meta["K"], seq.K)
    assert meta["timestamps"] == [round(t * 1e6) for t in seq.timestamps[:5]]
    for k in range(-2, 3):
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(s[f"frame{k}.png"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(rgb, seq.frames[2 + k])  # stored as RGB, losslessly
    depth = np.load(io.BytesIO(s["depth.npy"]))
    assert depth.dtype == np.float32 and depth.shape == (cfg.height, cfg.width)
    np.testing.assert_array_equal(depth, seq.depths[2])
    assert depth.max() <= cfg.max_depth and (depth == 0).any()  # sky and far range are "no measurement"


def test_train_windows_omit_depth_unless_asked():
    cfg = small(num_train_day_sequences=1)
    assert all("depth.npy" not in s for s in _samples(cfg, "train", "day"))
    cfg = small(num_train_day_sequences=1, train_depth=True, image_format="jpeg")
    first = next(_samples(cfg, "train", "day"))
    assert "depth.npy" in first and "frame0.jpg" in first


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"height": 0}, "height"),
        ({"frame_ids": [1, 2]}, "frame_ids"),
        ({"image_format": "bmp"}, "image_format"),
        ({"night_darkness": 1.5}, "night_darkness"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValidationError, match=field):
        SyntheticConfig(**kwargs)


def test_colorize_depth_and_contact_sheet(tmp_path):
    depth = np.array([[0.0, 2.0], [10.0, 50.0]], np.float32)
    rgb = colorize_depth(depth, max_depth=80.0)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0].sum() == 0  # invalid is black
    assert rgb[0, 1].sum() > rgb[1, 0].sum() > rgb[1, 1].sum()  # near is bright
    sheet = contact_sheet([[rgb, rgb], [rgb]], labels=["a", "b"], gap=1)
    assert sheet.shape == (2 * 2 + 3, 2 * 2 + 3, 3)
    save_png(tmp_path / "s.png", sheet)
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_speed_reports_frames_per_second():
    fps = render_speed(32, 96, 4)
    assert fps > 1.0


def test_generate_dataset_writes_every_split(tmp_path):
    from pipeline.shards import read_manifest
    from pipeline.sources.synthetic import generate_dataset

    cfg = small(num_train_day_sequences=1, num_train_night_sequences=1, num_val_sequences=1,
                num_test_sequences=1, frames_per_sequence=4, num_workers=0)
    url = str(tmp_path / "synthetic")
    summary = generate_dataset(cfg, url, progress=False)
    per_seq = cfg.frames_per_sequence - 2
    splits = [(split, domain) for split in ("train", "val", "test") for domain in ("day", "night")]
    assert summary["samples"] == {f"{split}/{domain}": per_seq for split, domain in splits}
    manifest = read_manifest(url)
    assert {(s.split, s.domain) for s in manifest.shards} == set(splits)
    assert sum(s.num_samples for s in manifest.shards) == 6 * per_seq
    # Day val/test carry depth, so that the teacher is scored in its own domain.
    from pipeline.shards import eval_loader

    day_test = list(eval_loader(url, split="test", domain="day", batch_size=per_seq))
    assert day_test[0]["depth"].shape[0] == per_seq and {m["domain"] for m in day_test[0]["meta"]} == {"day"}
    assert day_test[0]["pose_gt"].shape == (per_seq, 3, 4, 4)
    with pytest.raises(FileExistsError, match="overwrite"):
        generate_dataset(cfg, url, progress=False)
