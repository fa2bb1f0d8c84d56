"""Monodepth2's pose decoder: ``net.0`` squeeze, ``net.1..3`` pose convs, output scaled by 0.01
(the translation by ``translation_scale``, 0.01 by default as Monodepth2)."""

from __future__ import annotations

from collections.abc import Iterable

import torch
import torch.nn as nn


class PoseDecoder(nn.Module):
    """Encoder features -> (axisangle, translation), each B x F x 1 x 3 for F predicted frames.

    ``input_features`` is a list of ``num_input_features`` feature pyramids (1 for the
    separate pose encoder that sees the stacked pair); only their coarsest maps are used.
    """

    def __init__(
        self,
        num_ch_enc: Iterable[int],
        num_input_features: int = 1,
        num_frames_to_predict_for: int = 2,
        stride: int = 1,
        translation_scale: float = 0.01,
    ):
        super().__init__()
        self.translation_scale = float(translation_scale)
        self.num_ch_enc = [int(c) for c in num_ch_enc]
        self.num_input_features = num_input_features
        self.num_frames_to_predict_for = num_frames_to_predict_for
        self.net = nn.ModuleList(
            [
                nn.Conv2d(self.num_ch_enc[-1], 256, 1),
                nn.Conv2d(num_input_features * 256, 256, 3, stride, 1),
                nn.Conv2d(256, 256, 3, stride, 1),
                nn.Conv2d(256, 6 * num_frames_to_predict_for, 1),
            ]
        )
        self.relu = nn.ReLU()

    def forward(
        self, input_features: list[list[torch.Tensor]]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        squeezed = [self.relu(self.net[0](f[-1])) for f in input_features]
        out = torch.cat(squeezed, 1)
        for i in (1, 2, 3):
            out = self.net[i](out)
            if i != 3:
                out = self.relu(out)
        out = out.mean(3).mean(2)
        # Monodepth2 scales by 0.01 so that the initial poses are near identity. Metric
        # translation (loss.lambda_velocity) may need a larger factor: see ModelConfig.
        out = out.view(-1, self.num_frames_to_predict_for, 1, 6)
        return 0.01 * out[..., :3], self.translation_scale * out[..., 3:]
