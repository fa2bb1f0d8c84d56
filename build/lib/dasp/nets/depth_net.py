"""The two generator networks of Sec. III-A: the single-frame depth net and the pose net."""

from __future__ import annotations

from collections.abc import Iterable

import torch
import torch.nn as nn

from dasp.nets.depth_decoder import DepthDecoder
from dasp.nets.encoder import ResnetEncoder
from dasp.nets.pose_decoder import PoseDecoder


class DepthNet(nn.Module):
    """Encoder + depth decoder. ``encoder`` and ``decoder`` state dicts are Monodepth2's
    ``encoder.pth`` (less its height/width/use_stereo) and ``depth.pth``.

    ``height`` and ``width`` are the size it was trained at, when known (None otherwise).
    """

    def __init__(self, encoder: ResnetEncoder, decoder: DepthDecoder):
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder
        self.height: int | None = None
        self.width: int | None = None

    @classmethod
    def create(
        cls, num_layers: int = 18, weights_path: str | None = None, scales: Iterable[int] = range(4)
    ) -> "DepthNet":
        """A fresh depth net; ``weights_path`` is a local torchvision ImageNet file for the encoder."""
        encoder = ResnetEncoder(num_layers, 1, weights_path)
        return cls(encoder, DepthDecoder(encoder.num_ch_enc, scales))

    @classmethod
    def from_config(cls, model_cfg) -> "DepthNet":
        """From a :class:`dasp.config.ModelConfig`: its ResNet depth, ImageNet file, scales and size."""
        net = cls.create(
            model_cfg.num_layers, model_cfg.imagenet_weights, range(model_cfg.num_scales)
        )
        net.height, net.width = model_cfg.height, model_cfg.width
        return net

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """``images`` B x 3 x H x W in [0, 1] (H, W multiples of 32) -> sigmoid disparities,
        finest first, scale s of size B x 1 x H/2**s x W/2**s."""
        return self.decoder(self.encoder(images))


class PoseNet(nn.Module):
    """Pose encoder over 2 stacked images + pose decoder (Monodepth2 "separate_resnet").

    Monodepth2's order of the pair: (target, source) for a later source frame, and
    (source, target) for an earlier one with ``pose_vec_to_mat(..., invert=True)``; both
    then give ``T_{t->s}``.
    """

    def __init__(self, encoder: ResnetEncoder, decoder: PoseDecoder):
        super().__init__()
        if encoder.num_input_images != 2:
            raise ValueError(
                f"the pose encoder takes 2 stacked images, got {encoder.num_input_images}"
            )
        self.encoder = encoder
        self.decoder = decoder

    @classmethod
    def create(
        cls, num_layers: int = 18, weights_path: str | None = None, translation_scale: float = 0.01
    ) -> "PoseNet":
        encoder = ResnetEncoder(num_layers, 2, weights_path)
        return cls(
            encoder,
            PoseDecoder(encoder.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2,
                        translation_scale=translation_scale),
        )

    @classmethod
    def from_config(cls, model_cfg) -> "PoseNet":
        return cls.create(model_cfg.num_layers, model_cfg.imagenet_weights, model_cfg.pose_translation_scale)

    def forward(
        self, img_a: torch.Tensor, img_b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Two B x 3 x H x W images in [0, 1] -> (axisangle, translation), each B x 1 x 3.

        Monodepth2 decodes 2 frames and uses the first; we return the first likewise.
        """
        features = self.encoder(torch.cat([img_a, img_b], 1))
        axisangle, translation = self.decoder([features])
        return axisangle[:, 0], translation[:, 0]
