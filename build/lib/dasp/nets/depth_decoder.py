"""Monodepth2's depth decoder: 4-scale sigmoid disparity with skip connections.

Modules live in one ``nn.ModuleList`` named ``decoder``, in the order Monodepth2 fills its
OrderedDict: for i = 4..0, ("upconv", i, 0) then ("upconv", i, 1) (indices 0..9), then
("dispconv", s) for each scale (indices 10..13). Its release ``depth.pth`` therefore loads
key for key (``decoder.0.conv.conv.weight``, ..., ``decoder.13.conv.bias``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
import torch.nn as nn
import torch.nn.functional as F

NUM_CH_DEC = (16, 32, 64, 128, 256)


class Conv3x3(nn.Module):
    """Reflection pad 1 then 3x3 conv (Monodepth2 ``Conv3x3``; keys ``conv.weight``, ``conv.bias``)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(int(in_channels), int(out_channels), 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """Conv3x3 then ELU (Monodepth2 ``ConvBlock``; keys ``conv.conv.weight``, ``conv.conv.bias``)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Features (5 maps, finest first) -> sigmoid disparities, one per scale, finest first.

    Scale s has 1/2**s of the encoder input's resolution.
    """

    def __init__(
        self,
        num_ch_enc: Iterable[int],
        scales: Iterable[int] = range(4),
        num_output_channels: int = 1,
    ):
        super().__init__()
        self.num_ch_enc = [int(c) for c in num_ch_enc]
        self.scales = sorted(int(s) for s in scales)
        if not self.scales or min(self.scales) < 0 or max(self.scales) > 3:
            raise ValueError(f"scales must be a non-empty subset of 0..3, got {self.scales}")
        modules: list[nn.Module] = []
        self._index: dict[tuple, int] = {}
        for i in range(4, -1, -1):
            ch_in = self.num_ch_enc[-1] if i == 4 else NUM_CH_DEC[i + 1]
            self._index[("upconv", i, 0)] = len(modules)
            modules.append(ConvBlock(ch_in, NUM_CH_DEC[i]))
            ch_in = NUM_CH_DEC[i] + (self.num_ch_enc[i - 1] if i > 0 else 0)
            self._index[("upconv", i, 1)] = len(modules)
            modules.append(ConvBlock(ch_in, NUM_CH_DEC[i]))
        for s in self.scales:
            self._index[("dispconv", s)] = len(modules)
            modules.append(Conv3x3(NUM_CH_DEC[s], num_output_channels))
        self.decoder = nn.ModuleList(modules)

    def init_depth(self, depth: float, min_depth: float, max_depth: float) -> None:
        """Set every disparity conv's bias so that a zero input gives ``depth`` metres through
        :func:`dasp.geometry.disp_to_depth`: bias = logit((1/depth - 1/max) / (1/min - 1/max))."""
        if not min_depth < depth < max_depth:
            raise ValueError(f"init_depth must lie in (min_depth, max_depth) = ({min_depth}, {max_depth}), got {depth}")
        sig = (1 / depth - 1 / max_depth) / (1 / min_depth - 1 / max_depth)
        bias = math.log(sig / (1 - sig))
        with torch.no_grad():
            for s in self.scales:
                self.module_at("dispconv", s).conv.bias.fill_(bias)

    def module_at(self, *key) -> nn.Module:
        """The module Monodepth2 names ``convs[key]``, e.g. ``module_at("upconv", 4, 0)``."""
        return self.decoder[self._index[key]]

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        outputs: dict[int, torch.Tensor] = {}
        x = features[-1]
        for i in range(4, -1, -1):
            x = self.module_at("upconv", i, 0)(x)
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], 1)
            x = self.module_at("upconv", i, 1)(x)
            if i in self.scales:
                outputs[i] = torch.sigmoid(self.module_at("dispconv", i)(x))
        return [outputs[s] for s in self.scales]
