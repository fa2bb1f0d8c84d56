"""Axial multi-head self-attention (Wang et al. 2020), the MHA_H / MHA_W of STLM and ASLM.

Used by STLM (Eq. 12) and ASLM (Eq. 15). Attention runs along one spatial axis only; the
other axis (and the batch) is folded into the batch dimension, so the cost is
O(N * H * W * L) with L the attended axis length, not O((H*W)^2).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class AxialAttention(nn.Module):
    """Multi-head self-attention along the height (``axis="h"``) or width (``axis="w"``) axis.

    Input and output are ``N x C x H x W`` for any H and W. Each column (axis "h") or row
    (axis "w") is one independent sequence, so positions only mix along ``axis``.

    Choices where the paper is silent:
    - No positional encoding: the surrounding asymmetric convolutions (Eqs. 11, 16) already
      carry local position, and without one the module is exactly permutation-equivariant
      along its axis (a property the tests check).
    - Pre-LayerNorm over channels before the q/k/v projection, for a stable discriminator;
      no residual inside, because the paper adds it explicitly (Eqs. 12 and 17).
    - When ``heads`` does not divide ``channels``, ``gcd(channels, heads)`` heads are used
      (the largest head count <= ``heads`` that keeps equal head widths and all channels).
    """

    def __init__(self, channels: int, heads: int, axis: str = "w") -> None:
        super().__init__()
        if axis not in ("h", "w"):
            raise ValueError(f"axis must be 'h' or 'w', got {axis!r}")
        if channels < 1 or heads < 1:
            raise ValueError(f"channels and heads must be >= 1, got {channels}, {heads}")
        self.channels = channels
        self.axis = axis
        self.heads = math.gcd(channels, heads)
        self.norm = nn.LayerNorm(channels)
        self.qkv = nn.Linear(channels, 3 * channels)
        self.proj = nn.Linear(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, h, w = x.shape
        if c != self.channels:
            raise ValueError(f"expected {self.channels} channels, got {c}")
        # Sequences along the attended axis: (N * other) x L x C.
        if self.axis == "w":
            seq = x.permute(0, 2, 3, 1).reshape(n * h, w, c)
        else:
            seq = x.permute(0, 3, 2, 1).reshape(n * w, h, c)
        b, length, _ = seq.shape
        q, k, v = (
            self.qkv(self.norm(seq))
            .reshape(b, length, 3, self.heads, c // self.heads)
            .permute(2, 0, 3, 1, 4)
        )
        out = F.scaled_dot_product_attention(q, k, v)
        out = self.proj(out.transpose(1, 2).reshape(b, length, c))
        if self.axis == "w":
            return out.reshape(n, h, w, c).permute(0, 3, 1, 2).contiguous()
        return out.reshape(n, w, h, c).permute(0, 3, 2, 1).contiguous()

    def extra_repr(self) -> str:
        return f"channels={self.channels}, heads={self.heads}, axis={self.axis!r}"
