"""Monodepth2's training augmentation: horizontal flips and colour jitter, per window.

Each window is flipped (all its frames, its K and its GT poses) with ``flip_probability``, and
colour-jittered (the same jitter on all its frames) with ``jitter_probability``. As in
Monodepth2, the jittered frames feed the nets only (``frames_aug``); the losses compare the
un-jittered frames. The day priors are unpaired with the night windows, so they are flipped
on their own (:func:`flip_priors`).
"""

from __future__ import annotations

import torch
from torchvision.transforms.v2 import functional as TF

from dasp.config import AugmentConfig

# Mirror of the x axis: a flipped image sees the world reflected in the camera's y-z plane.
_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


def flip_K(K: torch.Tensor, width: int) -> torch.Tensor:
    """Intrinsics of the horizontally flipped image (pixel-centre convention): cx -> W - 1 - cx."""
    out = K.clone()
    out[..., 0, 2] = (width - 1) - K[..., 0, 2]
    return out


def flip_pose(T: torch.Tensor) -> torch.Tensor:
    """A relative pose seen in the mirrored world: S T S with S = diag(-1, 1, 1, 1)."""
    S = _MIRROR.to(T)
    return S @ T @ S


def _draw(generator: torch.Generator | None) -> float:
    return float(torch.rand((), generator=generator))


def _jitter(frames: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator | None) -> torch.Tensor:
    """One random brightness/contrast/saturation/hue jitter applied to all F x 3 x H x W frames."""
    def factor(amount: float) -> float:
        return 1.0 + amount * (2 * _draw(generator) - 1)

    ops = [
        lambda x: TF.adjust_brightness(x, factor(cfg.brightness)),
        lambda x: TF.adjust_contrast(x, factor(cfg.contrast)),
        lambda x: TF.adjust_saturation(x, factor(cfg.saturation)),
        lambda x: TF.adjust_hue(x, cfg.hue * (2 * _draw(generator) - 1)),
    ]
    order = torch.randperm(4, generator=generator).tolist()  # random order, as torchvision's ColorJitter
    for i in order:
        frames = ops[i](frames)
    return frames.clamp(0, 1)


def augment_windows(batch: dict, cfg: AugmentConfig, generator: torch.Generator | None = None) -> dict:
    """A copy of ``batch`` with flipped windows and ``frames_aug`` (the jittered net input).

    batch: {"frames": B x F x 3 x H x W, "K": B x 3 x 3, optional "pose_gt": B x F x 4 x 4}.
    """
    if not cfg.enabled:
        return batch
    out = dict(batch)
    frames, K = batch["frames"].clone(), batch["K"].clone()
    pose_gt = batch["pose_gt"].clone() if "pose_gt" in batch else None
    width = frames.shape[-1]
    for b in range(frames.shape[0]):
        if _draw(generator) < cfg.flip_probability:
            frames[b] = frames[b].flip(-1)
            K[b] = flip_K(K[b], width)
            if pose_gt is not None:
                pose_gt[b] = flip_pose(pose_gt[b])
    aug = frames.clone()
    for b in range(frames.shape[0]):
        if _draw(generator) < cfg.jitter_probability:
            aug[b] = _jitter(aug[b], cfg, generator)
    out.update(frames=frames, K=K, frames_aug=aug)
    if pose_gt is not None:
        out["pose_gt"] = pose_gt
    return out


def flip_priors(prior: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """Flip each B x T x 1 x H x W prior sequence with ``flip_probability``, independently of the windows."""
    if not cfg.enabled:
        return prior
    out = prior.clone()
    for b in range(prior.shape[0]):
        if _draw(generator) < cfg.flip_probability:
            out[b] = prior[b].flip(-1)
    return out

