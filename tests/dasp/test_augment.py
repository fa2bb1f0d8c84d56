"""Monodepth2's augmentation: flips keep the geometry consistent, jitter only touches the net input."""

import pytest
import torch

from dasp import geometry
from dasp.augment import augment_windows, flip_K, flip_pose, flip_priors
from dasp.config import AugmentConfig

H, W = 24, 40


def _scene(b=2):
    torch.manual_seed(0)
    K = torch.tensor([[30.0, 0, 17.0], [0, 30.0, 11.5], [0, 0, 1]]).expand(b, 3, 3).clone()
    T = geometry.pose_vec_to_mat(torch.tensor([[0.0, 0.02, 0.0]] * b), torch.tensor([[0.3, 0.0, -0.5]] * b))
    depth = 4 + 10 * torch.rand(b, 1, H, W)
    return torch.rand(b, 3, H, W), depth, K, T


def test_warping_the_flipped_window_gives_the_flipped_warp():
    img, depth, K, T = _scene()
    K4 = geometry.K_to_4x4(K)
    plain = geometry.warp(img, depth, depth, K4, torch.linalg.inv(K4), T)
    Kf = geometry.K_to_4x4(flip_K(K, W))
    flipped = geometry.warp(img.flip(-1), depth.flip(-1), depth.flip(-1), Kf, torch.linalg.inv(Kf), flip_pose(T))
    assert torch.allclose(flipped.image, plain.image.flip(-1), atol=1e-4)
    assert torch.allclose(flipped.computed_depth, plain.computed_depth.flip(-1), atol=1e-4)


def test_flip_keeps_translation_length_and_is_an_involution():
    _, _, K, T = _scene()
    assert torch.allclose(flip_pose(flip_pose(T)), T)
    assert torch.allclose(flip_pose(T)[:, :3, 3].norm(dim=1), T[:, :3, 3].norm(dim=1))
    assert torch.allclose(flip_K(flip_K(K, W), W), K)


def test_augment_flips_frames_k_and_poses_together_and_jitters_only_the_net_input():
    img, _, K, T = _scene(4)
    frames = torch.stack([img, img, img], 1)
    pose_gt = torch.stack([T, torch.eye(4).expand(4, 4, 4), T], 1)
    batch = {"frames": frames, "K": K, "pose_gt": pose_gt}
    cfg = AugmentConfig(flip_probability=1.0, jitter_probability=1.0)
    out = augment_windows(batch, cfg, torch.Generator().manual_seed(0))
    assert torch.equal(out["frames"], frames.flip(-1))
    assert torch.allclose(out["K"], flip_K(K, W))
    assert torch.allclose(out["pose_gt"], flip_pose(pose_gt))
    assert not torch.allclose(out["frames_aug"], out["frames"])
    assert out["frames_aug"].min() >= 0 and out["frames_aug"].max() <= 1
    assert torch.equal(batch["frames"], frames), "the input batch must not change"
    # The same jitter on every frame of a window (all three frames were equal before).
    assert torch.allclose(out["frames_aug"][:, 0], out["frames_aug"][:, 2])


def test_disabled_augmentation_is_the_identity_and_priors_flip_alone():
    img, _, K, _ = _scene()
    batch = {"frames": torch.stack([img] * 3, 1), "K": K}
    assert augment_windows(batch, AugmentConfig(enabled=False)) is batch
    prior = torch.rand(2, 3, 1, H, W)
    assert torch.equal(flip_priors(prior, AugmentConfig(flip_probability=1.0)), prior.flip(-1))
    assert torch.equal(flip_priors(prior, AugmentConfig(flip_probability=0.0)), prior)
    with pytest.raises(ValueError):
        AugmentConfig(flip_probability=1.5)
